// Weights files: save → load reproduces the model exactly; a file that does not fit says so.
#include <catch2/catch.hpp>

#include "core/model.h"
#include "core/safetensors.h"

using namespace dice;

TEST_CASE("a saved model loads back with the same config, tensors and outputs") {
  const DiceModel a = DiceModel::random(ModelConfig::tiny(), 4);
  a.save("model_io_roundtrip.safetensors");
  const DiceModel b = DiceModel::load("model_io_roundtrip.safetensors");
  REQUIRE(b.config().to_json_text() == a.config().to_json_text());
  REQUIRE(b.weights().tensors.size() == a.weights().tensors.size());
  for (const auto& [name, t] : a.weights().tensors) {
    INFO(name);
    REQUIRE(b.weights().tensors.at(name).data == t.data);
  }
  const int M = 3, T = a.config().T_f;
  std::vector<float> y(M * T * 2, 0.25f), ctx(a.config().d_context, 0.1f), ea(y.size()), eb(y.size());
  a.denoise(y.data(), M, 17, ctx.data(), ea.data());
  b.denoise(y.data(), M, 17, ctx.data(), eb.data());
  REQUIRE(ea == eb);
}

TEST_CASE("loading a file without a config or with a missing tensor names the file") {
  const DiceModel a = DiceModel::random(ModelConfig::tiny(), 4);
  TensorFile f = a.weights();
  f.metadata.erase("dice_config");
  write_safetensors(f, "model_io_noconfig.safetensors");
  REQUIRE_THROWS_WITH(DiceModel::load("model_io_noconfig.safetensors"),
                      Catch::Contains("model_io_noconfig.safetensors"));
  TensorFile g = a.weights();
  g.metadata["dice_config"] = a.config().to_json_text();
  g.metadata["format"] = "dice-model-v1";
  g.tensors.erase("scorer.down.weight");
  write_safetensors(g, "model_io_missing.safetensors");
  REQUIRE_THROWS_WITH(DiceModel::load("model_io_missing.safetensors"),
                      Catch::Contains("scorer.down.weight"));
}
