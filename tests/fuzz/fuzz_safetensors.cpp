// A weights file: the safetensors container, then the model config in its metadata and the
// tensors checked against it, as `dice predict --model` loads it.
#include "core/model/model.h"
#include "core/io/safetensors.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return dice::fuzz::run_reader(data, size, [](const std::string& bytes) {
    dice::TensorFile file = dice::parse_safetensors(bytes, "fuzz.safetensors");
    (void)dice::DiceModel::from_tensor_file(std::move(file), "fuzz.safetensors");
  });
}
