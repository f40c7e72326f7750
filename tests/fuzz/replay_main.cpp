// Without libFuzzer (the GCC build), each fuzz target becomes a replay tool: it runs every file
// of the given directories (the seed corpus and the regression inputs) through the target once.
// `--time-limit S` makes an input that takes longer than S seconds a finding, as libFuzzer's
// -timeout does: a reader that is quadratic in its input fails like one that crashes.
#include <chrono>
#include <cstdint>
#include <cstdlib>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "core/base/common.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size);

int main(int argc, char** argv) {
  size_t inputs = 0;
  double time_limit = 0;
  int first = 1;
  if (argc > 2 && std::string(argv[1]) == "--time-limit") {
    time_limit = std::atof(argv[2]);
    first = 3;
  }
  double slowest = 0;
  std::string slowest_input;
  for (int i = first; i < argc; ++i) {
    std::vector<std::filesystem::path> files;
    std::error_code ec;
    if (std::filesystem::is_directory(argv[i], ec)) {
      for (const auto& entry : std::filesystem::directory_iterator(argv[i]))
        if (entry.is_regular_file()) files.push_back(entry.path());
    } else {
      files.push_back(argv[i]);
    }
    for (const auto& file : files) {
      const std::string bytes = dice::read_file(file.string());
      const auto start = std::chrono::steady_clock::now();
      LLVMFuzzerTestOneInput(reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size());
      const double seconds =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
      if (seconds > slowest) slowest = seconds, slowest_input = file.string();
      if (time_limit > 0 && seconds > time_limit) {
        std::printf("finding: %s (%zu bytes) took %.1f s, more than the %.0f s limit\n",
                    file.string().c_str(), bytes.size(), seconds, time_limit);
        return 1;
      }
      ++inputs;
    }
  }
  std::printf("replayed %zu inputs; slowest %.3f s (%s)\n", inputs, slowest, slowest_input.c_str());
  return inputs > 0 ? 0 : 1;
}
