// End-to-end checks of the `dice` command line: the bundled default runs, traces are
// byte-identical for the same flags, and every kind of bad input is a one-line error with a
// non-zero exit (never a crash: a crash would show as status >= 128).
#include <algorithm>
#include <catch2/catch.hpp>
#include <cstdio>
#include <nlohmann/json.hpp>

#include "cli_util.h"
#include "core/base/common.h"
#include "core/base/precision.h"

namespace {
const std::string kTiny = source_path("assets/models/tiny.safetensors");
const std::string kScene = source_path("assets/scenes/pedestrians.json");

// One line of error text (plus nothing else) and a clean non-zero exit.
void require_clean_error(const CliResult& r, const std::string& needle) {
  INFO(r.output);
  REQUIRE(r.status == 1);
  REQUIRE(r.output.find(needle) != std::string::npos);
  REQUIRE(std::count(r.output.begin(), r.output.end(), '\n') == 1);
}
}  // namespace

TEST_CASE("dice predict on the bundled default writes a trace and a summary") {
  const CliResult r = run_dice("predict --model " + kTiny + " --scene " + kScene +
                               " --samples 30 --k 5 --json cli_trace_a.json");
  INFO(r.output);
  REQUIRE(r.status == 0);
  REQUIRE(r.output.find("trace written") != std::string::npos);
  const auto trace = nlohmann::json::parse(dice::read_file("cli_trace_a.json"));
  REQUIRE(trace["format"] == "dice-trace");
  REQUIRE(trace["steps"].size() == 10);
  REQUIRE(trace["steps"][0]["y"].size() == 30);
  REQUIRE(trace["selection"]["kept"].size() == 5);
  REQUIRE(trace["context"].size() == trace["model"]["config"]["d_context"].get<size_t>());
}

TEST_CASE("the same seed and flags give a byte-identical trace") {
  const std::string flags = " --model " + kTiny + " --scene " + kScene +
                            " --index 3 --samples 24 --k 6 --omega 0.5 --json ";
  REQUIRE(run_dice("predict" + flags + "cli_trace_b1.json --seed 11").status == 0);
  REQUIRE(run_dice("predict" + flags + "cli_trace_b2.json --seed 11").status == 0);
  REQUIRE(run_dice("predict" + flags + "cli_trace_b3.json --seed 11 --threads 2").status == 0);
  const std::string a = dice::read_file("cli_trace_b1.json");
  REQUIRE(a == dice::read_file("cli_trace_b2.json"));
  REQUIRE(a == dice::read_file("cli_trace_b3.json"));
  REQUIRE(run_dice("predict" + flags + "cli_trace_b4.json --seed 12").status == 0);
  REQUIRE(a != dice::read_file("cli_trace_b4.json"));
}

TEST_CASE("DDPM walks all H steps and records each") {
  const CliResult r = run_dice("predict --model " + kTiny + " --scene " + kScene +
                               " --sampler ddpm --samples 4 --k 2 --json cli_trace_ddpm.json");
  INFO(r.output);
  REQUIRE(r.status == 0);
  const auto trace = nlohmann::json::parse(dice::read_file("cli_trace_ddpm.json"));
  const int H = trace["model"]["config"]["H"].get<int>();
  REQUIRE(trace["steps"].size() == static_cast<size_t>(H));
  REQUIRE(trace["steps"][H - 1]["eta_next"] == 0);
}

TEST_CASE("impossible flags are one-line errors") {
  const std::string base = "predict --model " + kTiny + " --scene " + kScene;
  require_clean_error(run_dice(base + " --samples 10 --k 20"), "exceeds M = 10");
  require_clean_error(run_dice(base + " --steps 7"), "γ");
  require_clean_error(run_dice(base + " --samples abc"), "--samples: expected an integer");
  require_clean_error(run_dice(base + " --omega nan"), "--omega");
  require_clean_error(run_dice(base + " --select greedy"), "greedy");
  require_clean_error(run_dice(base + " --sampler ddpm --steps 10"), "DDPM");
  require_clean_error(run_dice(base + " --frobnicate 3"), "unknown flag --frobnicate");
  require_clean_error(run_dice(base + " --index 100000"), "--index");
  require_clean_error(run_dice(base + " --agent 987654"), "agent 987654");
  require_clean_error(run_dice("predict --model /nonexistent/m.safetensors --scene " + kScene),
                      "/nonexistent/m.safetensors");
  require_clean_error(run_dice("data --data /tmp --fold atlantis"), "atlantis");
}

TEST_CASE("broken input files are one-line errors naming the file") {
  dice::write_file_atomic("cli_truncated.safetensors", dice::read_file(kTiny).substr(0, 100));
  require_clean_error(run_dice("predict --model cli_truncated.safetensors --scene " + kScene),
                      "cli_truncated.safetensors");
  dice::write_file_atomic("cli_bad_scene.json", "{\"format\": \"dice-scene\", \"version\": 1,");
  require_clean_error(run_dice("predict --model " + kTiny + " --scene cli_bad_scene.json"),
                      "cli_bad_scene.json");
}

TEST_CASE("dice data prints the standard split sizes") {
  const std::string dir = data_dir_or_empty();
  if (dir.empty()) {
    WARN("ETH/UCY data not found (set DICE_DATA or place it at " DICE_TEST_DATA_DIR "); skipping");
    return;
  }
  const CliResult r = run_dice("data --data " + dir + " --fold eth --json");
  INFO(r.output);
  REQUIRE(r.status == 0);
  const auto j = nlohmann::json::parse(r.output);
  REQUIRE(j == nlohmann::json::parse(R"({"fold":"eth","train":30307,"val":5422,"test":364})"));
}

TEST_CASE("dice bench writes a table of rows") {
  const CliResult r = run_dice("bench --model " + kTiny +
                               " --samples 8 --ddpm-samples 0 --threads 1 --repeats 1"
                               " --precision fp32 --json cli_bench.json");
  INFO(r.output);
  REQUIRE(r.status == 0);
  const auto j = nlohmann::json::parse(dice::read_file("cli_bench.json"));
  REQUIRE(j["rows"].size() == 1);
  REQUIRE(j["rows"][0]["median_ms"].get<double>() > 0);
  REQUIRE(j["machine"]["fma_peak_gflops"]["1"].get<double>() > 0);
  REQUIRE(!j.contains("train_rows"));
}

TEST_CASE("dice bench --train adds a training row per stage and thread count") {
  const CliResult r = run_dice("bench --model " + kTiny +
                               " --train-only --threads 1,2 --repeats 1 --precision fp32"
                               " --json cli_bench_train.json");
  INFO(r.output);
  REQUIRE(r.status == 0);
  const auto j = nlohmann::json::parse(dice::read_file("cli_bench_train.json"));
  REQUIRE(j["rows"].empty());
  REQUIRE(j["train_rows"].size() == 4);
  for (const auto& row : j["train_rows"]) {
    CHECK(row["batch"] == 32);
    CHECK(row["precision"] == "fp32");
    CHECK(row["agents_per_second"].get<double>() > 0);
    CHECK(row["gflops"].get<double>() > 0);
  }
  CHECK(j["train_rows"][0]["stage"] == "denoiser");
  CHECK(j["train_rows"][1]["stage"] == "scorer");
  CHECK(j["train_rows"][1]["M"] == 100);

  // With bf16 (where the CPU has it) stage 1 gets a second row with its ratio; stage 2 has none.
  if (!dice::bf16_available()) {
    WARN("no AVX512-BF16 here: the bf16 training row is not tested");
    return;
  }
  const CliResult b = run_dice("bench --model " + kTiny +
                               " --train-only --threads 1 --repeats 1 --precision fp32,bf16"
                               " --json cli_bench_train_bf16.json");
  INFO(b.output);
  REQUIRE(b.status == 0);
  const auto k = nlohmann::json::parse(dice::read_file("cli_bench_train_bf16.json"));
  REQUIRE(k["train_rows"].size() == 3);
  CHECK(k["train_rows"][0]["precision"] == "fp32");
  CHECK(k["train_rows"][1]["stage"] == "denoiser");
  CHECK(k["train_rows"][1]["precision"] == "bf16");
  CHECK(k["train_rows"][1]["speedup_over_fp32"].get<double>() > 0);
  CHECK(k["train_rows"][2]["stage"] == "scorer");
  CHECK(k["train_rows"][2]["precision"] == "fp32");
}
