// The `dice` command line on the real ETH/UCY data (skipped, with a warning, when it is absent):
// `dice data --json` prints exactly the standard split sizes for all five folds, and
// `dice predict --data` with every flag of the issue writes a complete, reproducible trace.
#include <unistd.h>

#include <catch2/catch.hpp>

#include <cstdio>

#include <nlohmann/json.hpp>
#include <string>

#include "cli_util.h"
#include "core/base/common.h"

namespace {
const std::string kTiny = source_path("assets/models/tiny.safetensors");

std::string data_or_skip() {
  const std::string dir = data_dir_or_empty();
  if (dir.empty()) WARN("ETH/UCY data not found (set DICE_DATA or place it at " DICE_TEST_DATA_DIR
                        "); skipping");
  return dir;
}
}  // namespace

TEST_CASE("dice data --json prints exactly the standard counts of every fold") {
  const std::string dir = data_or_skip();
  if (dir.empty()) return;
  const char* expected[] = {
      R"({"fold":"eth","train":30307,"val":5422,"test":364})",
      R"({"fold":"hotel","train":29676,"val":5203,"test":1197})",
      R"({"fold":"univ","train":9874,"val":2800,"test":24334})",
      R"({"fold":"zara1","train":28577,"val":5184,"test":2356})",
      R"({"fold":"zara2","train":26076,"val":4262,"test":5910})",
  };
  for (const char* line : expected) {
    const std::string fold = nlohmann::json::parse(line)["fold"];
    const CliResult r = run_dice("data --data " + dir + " --fold " + fold + " --json");
    INFO(r.output);
    REQUIRE(r.status == 0);
    REQUIRE(r.output == std::string(line) + "\n");
  }
}

TEST_CASE("dice predict on ETH with every flag: complete trace and byte-identical reruns") {
  const std::string dir = data_or_skip();
  if (dir.empty()) return;
  const int M = 12, S = 5, K = 4;
  for (const std::string select : {"nms", "random", "clustering"}) {
    INFO(select);
    const std::string flags = "predict --model " + kTiny + " --data " + dir +
                              " --fold eth --split test --agent 51 --index 1 --samples " +
                              std::to_string(M) + " --steps " + std::to_string(S) + " --k " +
                              std::to_string(K) + " --select " + select +
                              " --omega 0.7 --seed 5 --json ";
    const std::string a = "cli_data_" + select + "_a.json", b = "cli_data_" + select + "_b.json";
    const CliResult r = run_dice(flags + a);
    INFO(r.output);
    REQUIRE(r.status == 0);
    REQUIRE(r.output.find("biwi_eth agent 51") != std::string::npos);
    REQUIRE(r.output.find("minADE_4") != std::string::npos);
    REQUIRE(run_dice(flags + b + " --threads 2").status == 0);
    REQUIRE(dice::read_file(a) == dice::read_file(b));

    const auto t = nlohmann::json::parse(dice::read_file(a));
    const auto& config = t["model"]["config"];
    const size_t T = config["T_f"].get<size_t>();
    REQUIRE(t["sample"]["scene"] == "biwi_eth");
    REQUIRE(t["sample"]["agent"] == 51);
    REQUIRE(t["sample"]["future"].size() == T);
    REQUIRE(t["options"]["select"] == select);
    REQUIRE(t["options"]["seed"] == 5);
    REQUIRE(t["options"]["omega"] == 0.7);
    REQUIRE(t["options"]["gamma"] == config["H"].get<int>() / S);
    REQUIRE(t["context"].size() == config["d_context"].get<size_t>());
    REQUIRE(t["steps"].size() == size_t(S));
    for (const auto& step : t["steps"]) {
      for (const char* field : {"y", "eps", "x0"}) {
        REQUIRE(step[field].size() == size_t(M));
        REQUIRE(step[field][M - 1].size() == T);
        REQUIRE(step[field][M - 1][T - 1].size() == 2);
      }
    }
    REQUIRE(t["steps"][S - 1]["eta_next"] == 0);
    REQUIRE(t["samples"]["world"].size() == size_t(M));
    REQUIRE(t["scores"].size() == size_t(M));
    REQUIRE(t["selection"]["kept"].size() == size_t(K));
    REQUIRE(t["selection"]["decisions"].size() == size_t(M));
    REQUIRE(t["metrics"]["per_candidate"].size() == size_t(M));
    REQUIRE(t["truth"]["world"].size() == T);
  }
}

TEST_CASE("dice eval on a fold: every selection of --selections on one set of samples, JSON and text") {
  const std::string dir = data_or_skip();
  if (dir.empty()) return;
  const std::string out = "cli_eval_" + std::to_string(::getpid()) + ".json";
  const CliResult r = run_dice("eval --model " + kTiny + " --data " + dir +
                               " --fold eth --limit 6 --stride 20 --samples 12 --steps 5 --ks 1,4"
                               " --selections nms:0.5,clustering:0.4,random --json " + out);
  INFO(r.output);
  REQUIRE(r.status == 0);
  const nlohmann::json j = nlohmann::json::parse(dice::read_file(out));
  std::remove(out.c_str());
  CHECK(j["agents"] == 6);
  REQUIRE(j["selections"].size() == 3);
  CHECK(j["selections"][1]["select"] == "clustering");
  CHECK(j["selections"][1]["cluster_radius"] == 0.4);
  CHECK(j["at_k"] == j["selections"][0]["at_k"]);
  CHECK(j["at_k"][1]["K"] == 4);
  // min over more kept trajectories cannot be larger
  for (const auto& s : j["selections"])
    CHECK(s["at_k"][1]["min_ade"].get<double>() <= s["at_k"][0]["min_ade"].get<double>() + 1e-12);
  CHECK(j["centrality"]["mean_rank_corr"].is_number());
  CHECK(r.output.find("select clustering (r = 0.4 m)") != std::string::npos);
  CHECK(r.output.find("centrality") != std::string::npos);
}
