// Selection settings recorded in a weights file (issue 10): written by `dice model
// set-selection` and `dice eval --write-selection`, shown by `dice model info`, the defaults of
// predict and eval, each flag overriding its own field.
#include <catch2/catch.hpp>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "cli_util.h"
#include "core/base/common.h"
#include "core/model/model.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

const std::string kTiny = source_path("assets/models/tiny.safetensors");
const std::string kScene = source_path("assets/scenes/pedestrians.json");

std::string fresh_dir(const std::string& name) { return ::fresh_dir("cli_selection", name); }

// tiny.safetensors with clustering, ω = 0.4 m (ade distance), r = 1.7 m recorded.
std::string recorded_model(const std::string& dir) {
  const std::string out = dir + "/recorded.safetensors";
  const CliResult r = run_dice("model set-selection --model " + kTiny +
                               " --select clustering --omega 0.4 --radius 1.7 --distance ade "
                               "--chosen-on 'a test, no split' --out " +
                               out);
  INFO(r.output);
  REQUIRE(r.status == 0);
  return out;
}

std::string predict_line(const std::string& model, const std::string& extra) {
  const CliResult r = run_dice("predict --model " + model + " --scene " + kScene +
                               " --samples 8 --steps 5 --k 2 " + extra);
  INFO(r.output);
  REQUIRE(r.status == 0);
  const size_t at = r.output.find("kept K = 2 by ");
  REQUIRE(at != std::string::npos);
  return r.output.substr(at, r.output.find(';', at) - at);
}

json eval_json(const std::string& model, const std::string& extra, const std::string& out) {
  const CliResult r =
      run_dice("eval --model " + model + " --scene " + kScene +
               " --samples 8 --steps 5 --ks 1,4 --limit 3 --json " + out + " " + extra);
  INFO(r.output);
  REQUIRE(r.status == 0);
  return json::parse(dice::read_file(out));
}

}  // namespace

TEST_CASE("dice model set-selection records the settings, info shows them, the tensors stay") {
  const std::string dir = fresh_dir("set");
  const std::string model = recorded_model(dir);
  const CliResult info = run_dice("model info --model " + model);
  INFO(info.output);
  REQUIRE(info.status == 0);
  const std::string first = info.output.substr(0, info.output.find('\n'));
  CHECK(first.find("content hash verified") != std::string::npos);
  CHECK(first.find("\"selector\":\"clustering\"") != std::string::npos);
  CHECK(first.find("\"chosen_on\":\"a test, no split\"") != std::string::npos);
  // Everything after the first line is still the config JSON alone.
  CHECK_NOTHROW(json::parse(info.output.substr(info.output.find('\n') + 1)));
  const CliResult old_info = run_dice("model info --model " + kTiny);
  CHECK(old_info.output.find("selection (the default of predict, eval, render and the viewer): "
                             "none recorded") != std::string::npos);

  const dice::DiceModel a = dice::DiceModel::load(kTiny), b = dice::DiceModel::load(model);
  REQUIRE(b.selection_defaults());
  CHECK(b.selection_defaults()->cluster_radius == 1.7);
  for (const auto& [name, t] : a.weights().tensors)
    REQUIRE(b.weights().tensors.at(name).data == t.data);

  // Only the named fields change; --clear removes the entry.
  const std::string again = dir + "/again.safetensors";
  REQUIRE(run_dice("model set-selection --model " + model +
                   " --omega 0.8 --chosen-on again --out " + again)
              .status == 0);
  const auto s = dice::DiceModel::load(again).selection_defaults();
  REQUIRE(s);
  CHECK(s->selector == dice::SelectorKind::clustering);
  CHECK(s->omega == 0.8);
  CHECK(s->cluster_radius == 1.7);
  CHECK(s->chosen_on == "again");
  const std::string cleared = dir + "/cleared.safetensors";
  REQUIRE(run_dice("model set-selection --model " + model + " --clear --out " + cleared).status ==
          0);
  CHECK(!dice::DiceModel::load(cleared).selection_defaults());

  require_one_line_error(run_dice("model set-selection --model " + kTiny +
                                  " --omega 1e10 --chosen-on x "
                                  "--out " +
                                  dir + "/x.safetensors"),
                         {"--omega: ω = 1e+10 is not a distance in [0, 1000] metres"});
  require_one_line_error(run_dice("model set-selection --model " + kTiny +
                                  " --radius 0 --chosen-on x --out " + dir + "/x.safetensors"),
                         {"--radius: r = 0 is not a distance in (0, 1000] metres"});
  require_one_line_error(run_dice("model set-selection --model " + kTiny + " --omega 0.5 --out " +
                                  dir + "/x.safetensors"),
                         {"--chosen-on"});
  require_one_line_error(run_dice("model set-selection --model " + kTiny +
                                  " --clear --omega 1 --out " + dir + "/x.safetensors"),
                         {"--clear", "--omega"});
  require_one_line_error(run_dice("model set-selection --model " + model +
                                  " --select best "
                                  "--chosen-on x --out " +
                                  dir + "/x.safetensors"),
                         {"unknown selector 'best'"});
  require_one_line_error(
      run_dice("model set-selection --model " + model + " --omega 1 --chosen-on x --out " + model),
      {"--out", "--model"});
  CHECK(!fs::exists(dir + "/x.safetensors"));
}

TEST_CASE("predict: the recorded selection is the default, each flag overrides its field") {
  const std::string dir = fresh_dir("predict");
  const std::string model = recorded_model(dir);
  // An old file: the built-in defaults, as before.
  CHECK(predict_line(kTiny, "") == "kept K = 2 by nms (ω = 1 m)");
  CHECK(predict_line(model, "") == "kept K = 2 by clustering (r = 1.7 m)");
  CHECK(predict_line(model, "--radius 0.9") == "kept K = 2 by clustering (r = 0.9 m)");
  // --select nms keeps the recorded ω (and its distance): only the selector was overridden.
  CHECK(predict_line(model, "--select nms") == "kept K = 2 by nms (ω = 0.4 m)");
  CHECK(predict_line(model, "--select nms --omega 2") == "kept K = 2 by nms (ω = 2 m)");
  const CliResult r = run_dice("predict --model " + model + " --scene " + kScene +
                               " --samples 8 --steps 5 --k 2 --json " + dir + "/t.json");
  CHECK(r.output.find("selection recorded in the model (flags override it): clustering") !=
        std::string::npos);
  CHECK(run_dice("predict --model " + kTiny + " --scene " + kScene + " --samples 8 --steps 5 --k 2")
            .output.find("selection recorded") == std::string::npos);
}

TEST_CASE("eval: --selections nms,clustering,random takes the recorded ω and r") {
  const std::string dir = fresh_dir("eval");
  const std::string model = recorded_model(dir);
  const json j = eval_json(model, "--selections nms,clustering,random", dir + "/r.json");
  REQUIRE(j["selections"].size() == 3);
  CHECK(j["selections"][0]["select"] == "nms");
  CHECK(j["selections"][0]["omega"] == 0.4);
  CHECK(j["selections"][0]["label"] == "nms (ω = 0.4 m)");
  CHECK(j["selections"][1]["select"] == "clustering");
  CHECK(j["selections"][1]["cluster_radius"] == 1.7);
  CHECK(j["model_selection"]["selector"] == "clustering");
  CHECK(j["distance"] == "ade");
  // A value in the list overrides, as before; an old file gives the built-in 1 m.
  const json k = eval_json(model, "--selections nms:0.6,clustering", dir + "/k.json");
  CHECK(k["selections"][0]["omega"] == 0.6);
  CHECK(k["selections"][1]["cluster_radius"] == 1.7);
  const json old = eval_json(kTiny, "--selections nms,clustering", dir + "/old.json");
  CHECK(old["selections"][0]["omega"] == 1.0);
  CHECK(old["selections"][1]["cluster_radius"] == 1.0);
  CHECK(old["model_selection"].is_null());
  CHECK(old["distance"] == "endpoint");
  // Without --selections the recorded selector runs, and --omega overrides ω alone.
  const json plain = eval_json(model, "--omega 0.9", dir + "/plain.json");
  CHECK(plain["select"] == "clustering");
  CHECK(plain["omega"] == 0.9);
  CHECK(plain["cluster_radius"] == 1.7);
}

TEST_CASE("eval --write-selection refuses the test split, scene files, shards and no candidates") {
  const std::string dir = fresh_dir("refuse");
  const std::string out = dir + "/chosen.safetensors";
  const std::string base = "eval --model " + kTiny + " --samples 8 --steps 5 --limit 2 ";
  require_one_line_error(
      run_dice(base + "--fold zara1 --selections nms:0.5,nms:1 --write-selection " + out),
      {"--write-selection", "refusing to choose", "test split"});
  require_one_line_error(run_dice(base +
                                  "--fold zara1 --split test --selections nms:0.5,nms:1 "
                                  "--write-selection " +
                                  out),
                         {"test split", "--split val"});
  require_one_line_error(
      run_dice(base + "--scene " + kScene + " --selections nms:0.5 --write-selection " + out),
      {"--write-selection", "not a scene file"});
  require_one_line_error(run_dice(base + "--fold zara1 --split val --write-selection " + out),
                         {"--write-selection", "--selections"});
  require_one_line_error(run_dice(base +
                                  "--fold zara1 --split val --selections nms:1 --shard 0/2 "
                                  "--write-selection " +
                                  out),
                         {"--write-selection", "shard"});
  CHECK(!fs::exists(out));
}

TEST_CASE("eval --write-selection on a val split records the lowest minFDE at the largest K") {
  const std::string data = data_dir_or_empty();
  if (data.empty()) {
    WARN("ETH/UCY data not found (set DICE_DATA): skipped");
    return;
  }
  const std::string dir = fresh_dir("choose");
  const std::string out = dir + "/chosen.safetensors";
  const CliResult r = run_dice("eval --model " + kTiny + " --data " + data +
                               " --fold zara1 --split val --stride 40 --limit 6 --samples 12 "
                               "--steps 5 --ks 1,6 "
                               "--selections nms:0.2,nms:1.5,clustering:0.3,clustering:2,random "
                               "--json " +
                               dir + "/sweep.json --write-selection " + out);
  INFO(r.output);
  REQUIRE(r.status == 0);
  const json j = json::parse(dice::read_file(dir + "/sweep.json"));
  // By hand from the sweep's JSON: the best entry overall, the best nms, the best clustering.
  const json& sel = j["selections"];
  const auto best = [&](const std::string& kind) {
    size_t b = sel.size();
    for (size_t s = 0; s < sel.size(); ++s)
      if ((kind.empty() || sel[s]["select"] == kind) &&
          (b == sel.size() ||
           sel[s]["at_k"][1]["min_fde"].get<double>() < sel[b]["at_k"][1]["min_fde"].get<double>()))
        b = s;
    return b;
  };
  const auto s = dice::DiceModel::load(out).selection_defaults();
  REQUIRE(s);
  CHECK(dice::selector_name(s->selector) == sel[best("")]["select"].get<std::string>());
  CHECK(s->omega == sel[best("nms")]["omega"].get<double>());
  CHECK(s->cluster_radius == sel[best("clustering")]["cluster_radius"].get<double>());
  CHECK(s->distance == dice::TrajDistance::endpoint);
  CHECK(s->chosen_on.find("zara1 val, 6 of ") == 0);
  CHECK(s->chosen_on.find("by the lowest minFDE6") != std::string::npos);
  CHECK(s->chosen_on.find("entries nms:0.2, nms:1.5, clustering:0.3, clustering:2, random") !=
        std::string::npos);
  // The written file is the same weights, and eval on it now defaults to the choice.
  const dice::DiceModel a = dice::DiceModel::load(kTiny), b = dice::DiceModel::load(out);
  for (const auto& [name, t] : a.weights().tensors)
    REQUIRE(b.weights().tensors.at(name).data == t.data);
  CHECK(b.content_hash_verified());
}

TEST_CASE("eval --part held evaluates the val windows dice train --candidates val holds out") {
  const std::string base = "eval --model " + kTiny + " --samples 4 --steps 5 --ks 1 ";
  require_one_line_error(run_dice(base + "--scene " + kScene + " --part held"),
                         {"--part", "--split val"});
  require_one_line_error(run_dice(base + "--fold zara1 --split test --part held"),
                         {"--part", "--split val"});
  require_one_line_error(run_dice(base + "--fold zara1 --split val --part some"),
                         {"--part", "held or fit"});
  const std::string data = data_dir_or_empty();
  if (data.empty()) {
    WARN("ETH/UCY data not found (set DICE_DATA): skipped");
    return;
  }
  const std::string dir = fresh_dir("part");
  const auto agents = [&](const std::string& extra, const std::string& name) {
    const std::string out = dir + "/" + name + ".json";
    const CliResult r = run_dice(base + "--data " + data + " --fold zara1 --split val --per-agent " +
                                 extra + " --json " + out);
    INFO(r.output);
    REQUIRE(r.status == 0);
    std::vector<std::string> where;
    const json j = json::parse(dice::read_file(out));
    for (const json& a : j["per_agent"])
      where.push_back(a["scene"].get<std::string>() + "/" + std::to_string(a["agent"].get<int>()) +
                      "@" + std::to_string(a["frame"].get<int>()));
    return where;
  };
  // Blocks of 20 windows, every fifth held out: windows 80..82 are the first three held ones,
  // 0..2 the first three of the fitted part.
  const std::vector<std::string> all = agents("--limit 83", "all");
  REQUIRE(all.size() == 83);
  const std::vector<std::string> held = agents("--part held --limit 3", "held");
  const std::vector<std::string> fit = agents("--part fit --limit 3", "fit");
  CHECK(held == std::vector<std::string>(all.begin() + 80, all.end()));
  CHECK(fit == std::vector<std::string>(all.begin(), all.begin() + 3));
}

TEST_CASE("k-medoids from the command line: a selector, swept uniform and weighted, recorded") {
  const std::string dir = fresh_dir("kmedoids");
  const std::string line = predict_line(kTiny, "--select kmedoids");
  CHECK(line.find("kmedoids") != std::string::npos);
  const json j = eval_json(kTiny, "--selections kmedoids,kmedoids:4,nms,random", dir + "/r.json");
  REQUIRE(j["selections"].size() == 4);
  CHECK(j["selections"][0]["select"] == "kmedoids");
  CHECK(j["selections"][0]["medoid_temperature"].is_null());
  CHECK(j["selections"][0]["label"] == "kmedoids (endpoint, uniform)");
  CHECK(j["selections"][1]["medoid_temperature"] == 4.0);
  CHECK(j["selections"][1]["label"] == "kmedoids (endpoint, T = 4)");
  for (const json& s : j["selections"])
    for (const json& row : s["at_k"])
      CHECK(row["min_fde"].get<double>() >= j["oracle"]["min_fde"].get<double>() - 1e-12);
  // Bad temperatures: one line naming the flag.
  for (const char* bad :
       {"--select kmedoids --medoid-temperature 0", "--select kmedoids --medoid-temperature -1",
        "--select kmedoids --medoid-temperature 1e9"}) {
    const CliResult r = run_dice("predict --model " + kTiny + " --scene " + kScene +
                                 " --samples 8 --steps 5 --k 2 " + std::string(bad));
    INFO(bad << ": " << r.output);
    CHECK(r.status != 0);
    CHECK(r.output.find("--medoid-temperature: T = ") != std::string::npos);
  }
  const CliResult sweep =
      run_dice("eval --model " + kTiny + " --scene " + kScene +
               " --samples 8 --steps 5 --selections kmedoids:0 --json " + dir + "/bad.json");
  CHECK(sweep.status != 0);
  CHECK(sweep.output.find("'kmedoids:0': T = 0 is not a medoid temperature") != std::string::npos);
  // Recorded in a weights file (format 2), and the default of predict from then on.
  const std::string out = dir + "/km.safetensors";
  const CliResult set =
      run_dice("model set-selection --model " + kTiny +
               " --select kmedoids --medoid-temperature 8 --chosen-on 'a test' --out " + out);
  INFO(set.output);
  REQUIRE(set.status == 0);
  const dice::DiceModel m = dice::DiceModel::load(out);
  REQUIRE(m.selection_defaults());
  CHECK(m.selection_defaults()->selector == dice::SelectorKind::kmedoids);
  CHECK(m.selection_defaults()->medoid_temperature == 8);
  CHECK(predict_line(out, "").find("kmedoids") != std::string::npos);
}
