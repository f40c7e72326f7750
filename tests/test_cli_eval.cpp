// `dice eval` through the command line: thread-count independence, sharding and merging.
#include <catch2/catch.hpp>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "cli_util.h"
#include "core/base/common.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

const std::string kTiny = source_path("assets/models/tiny.safetensors");
const std::string kScene = source_path("assets/scenes/pedestrians.json");

std::string fresh_dir(const std::string& name) { return ::fresh_dir("cli_eval", name); }

std::string eval_command(const std::string& extra) {
  return "eval --model " + kTiny + " --scene " + kScene +
         " --samples 8 --steps 5 --ks 1,4 --selections nms:0.5,clustering:0.5,random --limit 14 " +
         extra;
}

json run_eval(const std::string& extra, const std::string& out) {
  const CliResult r = run_dice(eval_command(extra + " --json " + out));
  INFO(r.output);
  REQUIRE(r.status == 0);
  return json::parse(dice::read_file(out));
}

// The numbers of an evaluation (what a merge must reproduce), without timings and layout.
json numbers(const json& j) {
  json n;
  for (const char* key : {"agents", "at_k", "selections", "oracle", "mean_rank_corr", "centrality",
                          "constant_velocity"})
    n[key] = j.at(key);
  return n;
}

}  // namespace

TEST_CASE("dice eval: the same numbers on 1 and 2 threads, agents/s in the JSON") {
  const std::string dir = fresh_dir("threads");
  const json one = run_eval("--threads 1", dir + "/one.json");
  const json two = run_eval("--threads 2", dir + "/two.json");
  REQUIRE(one["agents"].get<int>() == 14);
  CHECK(one["threads"] == 1);
  CHECK(two["threads"] == 2);
  CHECK(one["agents_per_second"].get<double>() > 0);
  CHECK(numbers(one) == numbers(two));
}

TEST_CASE("dice eval --shard i/n and dice eval merge give exactly the unsharded numbers") {
  const std::string dir = fresh_dir("shards");
  const json whole = run_eval("--per-agent", dir + "/whole.json");
  std::string shards;
  for (int i = 0; i < 3; ++i) {
    const std::string path = dir + "/s" + std::to_string(i) + ".json";
    const json part = run_eval("--threads 1 --shard " + std::to_string(i) + "/3", path);
    CHECK(part["shard"]["index"] == i);
    CHECK(part["shard"]["count"] == 3);
    CHECK(part["per_agent"].size() == part["agents"].get<size_t>());
    shards += " " + path;
  }
  const CliResult merged = run_dice("eval merge" + shards + " --per-agent --json " + dir + "/merged.json");
  INFO(merged.output);
  REQUIRE(merged.status == 0);
  const json m = json::parse(dice::read_file(dir + "/merged.json"));
  CHECK(numbers(m) == numbers(whole));
  CHECK(m["per_agent"] == whole["per_agent"]);
  CHECK(m["merged_shards"] == 3);
  // The constant-velocity reference is in both and was summed from the shards' agents.
  CHECK(whole["constant_velocity"]["set_K"] == 20);
  CHECK(m["constant_velocity"]["fde"].get<double>() > 0);
  CHECK(m["per_agent"][0].contains("cv_set_min_fde"));

  // Refusals: a missing shard, a shard twice, a shard of another run, bad --shard values.
  const std::string s0 = dir + "/s0.json", s1 = dir + "/s1.json", s2 = dir + "/s2.json";
  CliResult r = run_dice("eval merge " + s0 + " " + s1 + " --json " + dir + "/x.json");
  CHECK(r.status == 1);
  CHECK(r.output.find("shard 2/3 is missing") != std::string::npos);
  r = run_dice("eval merge " + s0 + " " + s0 + " " + s1 + " " + s2 + " --json " + dir + "/x.json");
  CHECK(r.output.find("s0.json: shard 0/3 is given twice") != std::string::npos);
  run_eval("--seed 5 --shard 2/3", dir + "/other.json");
  r = run_dice("eval merge " + s0 + " " + s1 + " " + dir + "/other.json --json " + dir + "/x.json");
  CHECK(r.output.find("other.json: run.seed: this shard comes from another evaluation than") != std::string::npos);
  r = run_dice("eval merge " + dir + "/whole.json --json " + dir + "/x.json");
  CHECK(r.output.find("not a shard") != std::string::npos);
  // A shard from before each window had its own seed drew other samples: not mergeable.
  json old = json::parse(dice::read_file(s2));
  for (auto& agent : old["per_agent"]) agent.erase("seed");
  std::ofstream(dir + "/old.json") << old.dump();
  r = run_dice("eval merge " + s0 + " " + s1 + " " + dir + "/old.json --json " + dir + "/x.json");
  CHECK(r.status == 1);
  CHECK(r.output.find("old.json: per_agent[0]: no seed") != std::string::npos);
  for (const std::string bad : {"3/3", "1", "a/2", "0/0", "-1/2"}) {
    r = run_dice(eval_command("--shard " + bad));
    INFO(bad << ": " << r.output);
    CHECK(r.status == 1);
    CHECK(r.output.find("--shard") != std::string::npos);
  }
  CHECK(!fs::exists(dir + "/x.json"));
}
