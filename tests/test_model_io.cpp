// Weights files: save → load reproduces the model exactly; a file that does not fit says so.
#include <catch2/catch.hpp>
#include <cmath>

#include "core/model/model.h"
#include "core/io/safetensors.h"
#include "core/sampling/predict.h"
#include <nlohmann/json.hpp>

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

TEST_CASE("the bundled tiny model loads with the tiny config and equals dice model init --seed 1") {
  const std::string path = std::string(DICE_SOURCE_DIR) + "/assets/models/tiny.safetensors";
  const DiceModel tiny = DiceModel::load(path);
  REQUIRE(tiny.config().to_json_text() == ModelConfig::tiny().to_json_text());
  // The file is reproducible: the same random weights as `dice model init --config tiny --seed 1`.
  const DiceModel again = DiceModel::random(ModelConfig::tiny(), 1);
  REQUIRE(tiny.weights().tensors.size() == again.weights().tensors.size());
  for (const auto& [name, t] : again.weights().tensors) {
    INFO(name);
    const auto it = tiny.weights().tensors.find(name);
    REQUIRE(it != tiny.weights().tensors.end());
    REQUIRE(it->second.shape == t.shape);
    REQUIRE(it->second.data == t.data);
  }
  // It runs: one context and one denoiser call give finite numbers.
  ModelInput in;
  in.T_p = tiny.config().T_p;
  in.x = Mat::Zero(in.T_p, 2);
  for (int t = 1; t < in.T_p; ++t) in.x(t, 0) = 0.4f;
  std::vector<float> ctx(tiny.config().d_context), y(3 * tiny.config().T_f * 2, 0.5f), eps(y.size());
  tiny.encode(in, ctx.data());
  tiny.denoise(y.data(), 3, 7, ctx.data(), eps.data());
  for (float v : ctx) REQUIRE(std::isfinite(v));
  for (float v : eps) REQUIRE(std::isfinite(v));
}

TEST_CASE("recorded selection settings: saved, loaded back, optional, validated") {
  DiceModel a = DiceModel::random(ModelConfig::tiny(), 4);
  // A file without them (every file before them): none, and the built-in defaults apply.
  a.save("model_io_nosel.safetensors");
  const DiceModel plain = DiceModel::load("model_io_nosel.safetensors");
  CHECK(!plain.selection_defaults());
  const SelectOptions builtin = default_select_options(plain);
  CHECK(builtin.selector == SelectorKind::nms);
  CHECK(builtin.omega == 1.0);
  CHECK(builtin.cluster_radius == 1.0);
  CHECK(builtin.distance == TrajDistance::endpoint);

  SelectionSettings s;
  s.selector = SelectorKind::clustering;
  s.omega = 0.35;
  s.cluster_radius = 1.25;
  s.distance = TrajDistance::ade;
  s.chosen_on = "zara1 val, test case";
  a.set_selection_defaults(s);
  a.save("model_io_sel.safetensors");
  const DiceModel b = DiceModel::load("model_io_sel.safetensors");
  REQUIRE(b.selection_defaults());
  CHECK(*b.selection_defaults() == s);
  CHECK(b.content_hash_verified());  // the hash covers the new entry
  const SelectOptions o = default_select_options(b);
  CHECK(o.selector == SelectorKind::clustering);
  CHECK(o.omega == 0.35);
  CHECK(o.cluster_radius == 1.25);
  CHECK(o.distance == TrajDistance::ade);
  // The tensors are untouched: the same bytes as the file without the entry.
  for (const auto& [name, t] : plain.weights().tensors)
    REQUIRE(b.weights().tensors.at(name).data == t.data);

  // Saved again without them: gone.
  DiceModel c = DiceModel::load("model_io_sel.safetensors");
  c.set_selection_defaults(std::nullopt);
  c.save("model_io_sel_cleared.safetensors");
  CHECK(!DiceModel::load("model_io_sel_cleared.safetensors").selection_defaults());

  // A bad entry names the file and the field.
  const auto refuse = [&](const std::string& text, const std::string& fragment) {
    TensorFile f = read_safetensors("model_io_sel.safetensors");
    f.metadata["dice_selection"] = text;
    write_safetensors(f, "model_io_badsel.safetensors");
    INFO(text);
    REQUIRE_THROWS_WITH(DiceModel::load("model_io_badsel.safetensors"),
                        Catch::Contains("model_io_badsel.safetensors") &&
                            Catch::Contains(fragment));
  };
  const std::string good = s.to_json_text();
  CHECK(SelectionSettings::from_json_text(good, "x") == s);
  refuse("[1]", "must be a JSON object");
  refuse("{", "invalid JSON");
  nlohmann::json j = nlohmann::json::parse(good);
  j["omega"] = 1e308;  // the one range of ω (select.h): [0, 1000] m
  refuse(j.dump(), "omega: ω = 1e+308 is not a distance in [0, 1000] metres");
  j = nlohmann::json::parse(good);
  j["selector"] = "best";
  refuse(j.dump(), "\"selector\" must be nms | random | clustering");
  j = nlohmann::json::parse(good);
  j.erase("chosen_on");
  refuse(j.dump(), "lacks field \"chosen_on\"");
  j = nlohmann::json::parse(good);
  j["k"] = 20;
  refuse(j.dump(), "unknown field \"k\"");
  j = nlohmann::json::parse(good);
  j["format"] = 3;
  refuse(j.dump(), "field \"format\" must be 2");
  j = nlohmann::json::parse(good);
  j["medoid_temperature"] = 0;
  refuse(j.dump(), "medoid_temperature: T = 0 is not a medoid temperature in (0, 1000]");
  j = nlohmann::json::parse(good);
  j.erase("medoid_temperature");
  refuse(j.dump(), "lacks field \"medoid_temperature\"");
}

TEST_CASE(
    "selection settings: format 2 records k-medoids and its temperature, format 1 still "
    "reads") {
  SelectionSettings s;
  s.selector = SelectorKind::kmedoids;
  s.medoid_temperature = 8;
  s.chosen_on = "eth val";
  const nlohmann::json j = nlohmann::json::parse(s.to_json_text());
  CHECK(j.at("format") == 2);
  CHECK(j.at("selector") == "kmedoids");
  CHECK(j.at("medoid_temperature") == 8.0);
  CHECK(SelectionSettings::from_json_text(s.to_json_text(), "x") == s);
  s.medoid_temperature = 0;  // uniform: null in the file
  CHECK(nlohmann::json::parse(s.to_json_text()).at("medoid_temperature").is_null());
  CHECK(SelectionSettings::from_json_text(s.to_json_text(), "x") == s);

  // What dice wrote before format 2 (the bundled models' entries).
  const std::string v1 = R"({"selector":"nms","omega":0.5,"cluster_radius":1.0,)"
                         R"("distance":"endpoint","chosen_on":"eth val"})";
  const SelectionSettings old = SelectionSettings::from_json_text(v1, "old.safetensors");
  CHECK(old.selector == SelectorKind::nms);
  CHECK(old.omega == 0.5);
  CHECK(old.medoid_temperature == 0);
  // Format 1 knew neither the selector nor the field.
  CHECK_THROWS_WITH(SelectionSettings::from_json_text(
                        R"({"selector":"kmedoids","omega":0.5,"cluster_radius":1.0,)"
                        R"("distance":"endpoint","chosen_on":"x"})",
                        "old.safetensors"),
                    Catch::Contains("\"selector\" must be nms | random | clustering (got"));
  CHECK_THROWS_WITH(SelectionSettings::from_json_text(
                        R"({"selector":"nms","omega":0.5,"cluster_radius":1.0,)"
                        R"("distance":"endpoint","medoid_temperature":null,"chosen_on":"x"})",
                        "old.safetensors"),
                    Catch::Contains("unknown field \"medoid_temperature\" (format 1"));
}
