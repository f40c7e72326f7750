// Scene JSON (docs/scene.md) through the reader, then through window enumeration, as
// `dice predict --scene` uses it.
#include "core/data/dataset.h"
#include "core/data/scene.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return dice::fuzz::run_reader(data, size, [](const std::string& text) {
    dice::Scene scene = dice::parse_scene_json(text, "fuzz.json");
    dice::WindowSpec spec;
    spec.require_future = false;
    const std::vector<dice::Scene> scenes = {scene};
    const auto windows = dice::enumerate_windows(scenes, spec);
    if (!windows.empty()) (void)dice::build_sample(scenes, windows.front(), spec);
  });
}
