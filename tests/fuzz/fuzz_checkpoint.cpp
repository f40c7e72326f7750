// A training checkpoint's state: the container, then "train_state" range-checked against a
// run of 80 epochs of 1000 steps and "train_options" as strict JSON, as `dice train --resume`
// reads them before it touches the optimiser.
#include "core/io/json_strict.h"
#include "core/io/safetensors.h"
#include "core/train/train.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return dice::fuzz::run_reader(data, size, [](const std::string& bytes) {
    // Raw state text on its own (most inputs), or a whole checkpoint container.
    if (bytes.size() < 8 || bytes[0] == '{') {
      (void)dice::parse_train_state(bytes, "fuzz.ckpt: train_state", 80, 1000);
      return;
    }
    const dice::TensorFile file = dice::parse_safetensors(bytes, "fuzz.ckpt");
    if (auto it = file.metadata.find("train_options"); it != file.metadata.end())
      (void)dice::parse_json_strict(it->second, "fuzz.ckpt: train_options");
    if (auto it = file.metadata.find("train_state"); it != file.metadata.end())
      (void)dice::parse_train_state(it->second, "fuzz.ckpt: train_state", 80, 1000);
  });
}
