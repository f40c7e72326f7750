// Scene sets (issue 10, the map branch): `dice synth --count N --out-dir DIR` writes DIR/train,
// DIR/val and DIR/test; `dice train --scenes DIR` trains on the train split and validates on val;
// `dice eval --scenes DIR --split S [--no-lanes]` evaluates a split with or without its lanes.
#include <catch2/catch.hpp>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "cli_util.h"
#include "core/data/dataset.h"

namespace fs = std::filesystem;

namespace {
nlohmann::json read_json(const std::string& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

// A tiny config with the map branch on: the JSON `dice model info` prints for tiny, use_map true.
std::string write_map_config(const std::string& dir) {
  const CliResult init = run_dice("model init --config tiny --seed 1 --out " + dir + "/init.safetensors");
  REQUIRE(init.status == 0);
  const CliResult info = run_dice("model info --model " + dir + "/init.safetensors");
  REQUIRE(info.status == 0);
  nlohmann::json config = nlohmann::json::parse(info.output.substr(info.output.find('{')));
  config["use_map"] = true;
  const std::string path = dir + "/tiny-map.json";
  std::ofstream(path) << config.dump(2);
  return path;
}
}  // namespace

TEST_CASE("dice synth --out-dir writes a scene set split 3:1:1 and never into a used directory") {
  const std::string dir = fresh_dir("cli_scene_set", "synth") + "/roads";
  const CliResult r = run_dice("synth --kind road --count 10 --seed 3 --steps 40 --out-dir " + dir);
  INFO(r.output);
  REQUIRE(r.status == 0);
  REQUIRE(r.output.find("6 train, 2 val, 2 test") != std::string::npos);
  REQUIRE(fs::exists(dir + "/val/road-6.json"));   // k = 3
  REQUIRE(fs::exists(dir + "/test/road-7.json"));  // k = 4
  REQUIRE(fs::exists(dir + "/train/road-3.json"));
  const std::vector<dice::Scene> val = dice::load_scene_set(dir, dice::Split::val);
  REQUIRE(val.size() == 2);
  REQUIRE(val[0].name == "road-11");  // name order: road-11 before road-6
  REQUIRE(val[1].name == "road-6");
  REQUIRE_FALSE(val[0].lanes.empty());

  const CliResult again = run_dice("synth --kind road --count 10 --seed 3 --out-dir " + dir);
  require_one_line_error(again, {"--out-dir", "not an empty directory"});
  require_one_line_error(run_dice("synth --kind road --count 4 --out-dir " + dir + "-small"),
                         {"--count"});
  require_one_line_error(run_dice("synth --kind road --count 5 --out x.json"), {"--count"});
  // Written whole: no staging folder is left beside the set.
  for (const auto& entry : fs::directory_iterator(fs::path(dir).parent_path()))
    REQUIRE(entry.path().filename().string().find(".tmp-") == std::string::npos);
  // An empty directory may be the target (it is replaced).
  const std::string empty = dir + "-empty";
  fs::create_directories(empty);
  REQUIRE(run_dice("synth --kind road --count 5 --seed 3 --steps 40 --out-dir " + empty).status == 0);
  REQUIRE(fs::exists(empty + "/train/road-3.json"));

  // One time base per set: a scene with another dt is refused by name.
  dice::Scene odd = val[0];
  odd.name = "road-odd";
  odd.dt = 0.25;
  dice::write_scene_json(odd, dir + "/val/road-odd.json");
  REQUIRE_THROWS_WITH(dice::load_scene_set(dir, dice::Split::val),
                      Catch::Contains("road-odd.json") && Catch::Contains("one time base"));
  fs::remove(dir + "/val/road-odd.json");
  // Against the train split's time base too: a whole split at another dt is refused.
  for (const auto& entry : fs::directory_iterator(dir + "/val")) {
    dice::Scene scene = dice::read_scene_json(entry.path().string());
    scene.dt = 0.25;
    dice::write_scene_json(scene, entry.path().string());
  }
  REQUIRE_THROWS_WITH(dice::load_scene_set(dir, dice::Split::val),
                      Catch::Contains("/train/") && Catch::Contains("one time base"));
  // A trailing slash names the same directory (the staging folder is beside it, not inside).
  const std::string slash = dir + "-slash/";
  REQUIRE(run_dice("synth --kind road --count 5 --seed 3 --steps 40 --out-dir " + slash).status == 0);
  REQUIRE(fs::exists(slash + "train/road-3.json"));
  require_one_line_error(run_dice("synth --kind road --count 5 --out-dir ."), {"--out-dir"});

  fs::remove_all(dir + "/test");
  REQUIRE_THROWS_WITH(dice::load_scene_set(dir, dice::Split::test),
                      Catch::Contains("no test folder"));
}

TEST_CASE("a map model trains on a scene set, dice eval --no-lanes removes exactly the lanes") {
  const std::string base = fresh_dir("cli_scene_set", "train");
  const std::string set = base + "/roads";
  REQUIRE(run_dice("synth --kind road --count 5 --seed 1 --steps 40 --vehicles 8 --out-dir " + set)
              .status == 0);
  const std::string config = write_map_config(base);
  const std::string model = base + "/map.safetensors";
  const CliResult t = run_dice("train --scenes " + set + " --stage denoiser --config " + config +
                               " --epochs 1 --limit 40 --val-limit 8 --batch 8 --seed 1 --out " +
                               model);
  INFO(t.output);
  REQUIRE(t.status == 0);
  std::ifstream log(model + ".log.jsonl");
  std::string first;
  std::getline(log, first);
  REQUIRE(nlohmann::json::parse(first)["options"]["scenes"] == set);

  const std::string common = "eval --model " + model + " --scenes " + set +
                             " --split test --samples 6 --steps 4 --ks 1 --limit 6 --seed 2 --json ";
  const CliResult with = run_dice(common + base + "/with.json");
  INFO(with.output);
  REQUIRE(with.status == 0);
  const CliResult without = run_dice(common + base + "/without.json --no-lanes");
  INFO(without.output);
  REQUIRE(without.status == 0);
  const nlohmann::json a = read_json(base + "/with.json"), b = read_json(base + "/without.json");
  REQUIRE(a["lanes"] == true);
  REQUIRE(b["lanes"] == false);
  REQUIRE(a["split"] == "test");
  REQUIRE(a["scenes"] == set);
  REQUIRE(a["agents"] == b["agents"]);  // the same windows
  // The model reads the lanes, so taking them away changes its samples.
  REQUIRE(a["oracle"]["min_ade"] != b["oracle"]["min_ade"]);

  require_one_line_error(run_dice("train --scenes " + set + " --scene x.json --stage denoiser --out " +
                                  base + "/bad.safetensors"),
                         {"--scenes"});
  require_one_line_error(run_dice("eval --model " + model + " --scenes " + set +
                                  " --data . --fold eth --json " + base + "/bad.json"),
                         {"--scenes"});
  require_one_line_error(run_dice("eval --model " + model + " --scenes " + base +
                                  "/none --json " + base + "/bad.json"),
                         {"scene-set directory not found"});
  // A result inside the set would be read as a scene by the next load of that split.
  require_one_line_error(run_dice(common + set + "/test/result.json"), {"--json", "inside the scene set"});
  REQUIRE_FALSE(fs::exists(set + "/test/result.json"));
}
