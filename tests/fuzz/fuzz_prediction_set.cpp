// A prediction set (docs/predictions.md), as `dice eval --predictions` opens it: the container,
// the metadata and shapes, every value; then each window as the evaluation reads it.
#include "core/io/prediction_set.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return dice::fuzz::run_reader(data, size, [](const std::string& bytes) {
    const dice::PredictionSet set = dice::PredictionSet::from_bytes(bytes, "fuzz.safetensors");
    dice::SelectOptions first;
    first.selector = dice::SelectorKind::first;
    first.K = 1;
    for (int64_t i = 0; i < set.windows() && i < 64; ++i) (void)set.prediction(i, first);
  });
}
