// ETH/UCY text (frame agent x y per line) through the reader and window enumeration.
#include "core/data/dataset.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return dice::fuzz::run_reader(data, size, [](const std::string& text) {
    dice::Scene scene = dice::parse_eth_ucy(text, "fuzz.txt");
    dice::WindowSpec spec;
    const std::vector<dice::Scene> scenes = {scene};
    const auto windows = dice::enumerate_windows(scenes, spec);
    if (!windows.empty()) (void)dice::build_sample(scenes, windows.back(), spec);
  });
}
