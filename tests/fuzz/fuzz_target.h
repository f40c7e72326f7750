// The contract every fuzz target keeps: a reader given any bytes either returns or throws
// dice::Error (a one-line message). Anything else (another exception, a crash, a sanitizer
// report, a message over kMaxErrorBytes or with a newline) is a finding.
#pragma once

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <new>
#include <string>

#include "core/base/common.h"

namespace dice::fuzz {

template <typename ReadFn>
int run_reader(const uint8_t* data, size_t size, ReadFn&& read) {
  const std::string bytes(reinterpret_cast<const char*>(data), size);
  try {
    read(bytes);
  } catch (const dice::Error& e) {
    const std::string message = e.what();
    if (message.find('\n') != std::string::npos || message.size() > dice::kMaxErrorBytes + 64) {
      std::fprintf(stderr, "finding: error message is not one short line: %s\n", message.c_str());
      std::abort();
    }
  } catch (const std::bad_alloc&) {
    std::fprintf(stderr, "finding: std::bad_alloc (a size was trusted before it was checked)\n");
    std::abort();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "finding: unexpected exception: %s\n", e.what());
    std::abort();
  }
  return 0;
}

}  // namespace dice::fuzz
