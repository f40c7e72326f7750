// A trace (docs/trace.md), as `dice render --trace` and the viewer read it.
#include "core/io/trace_io.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return dice::fuzz::run_reader(data, size, [](const std::string& text) {
    (void)dice::prediction_from_trace_json(text, "fuzz.json");
  });
}
