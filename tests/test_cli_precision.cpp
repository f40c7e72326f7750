// `--precision` on the command line: accepted values, the one-line error, the fallback note and
// the record of what ran, in traces, eval JSON and bench rows.
#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>

#include "cli_util.h"
#include "core/base/common.h"
#include "core/base/precision.h"
#include "core/io/trace_io.h"
#include "render_prediction_fixture.h"

namespace {
const std::string kTiny = source_path("assets/models/tiny.safetensors");
const std::string kScene = source_path("assets/scenes/pedestrians.json");
const std::string kPredict =
    "predict --model " + kTiny + " --scene " + kScene + " --samples 12 --k 4";
}  // namespace

TEST_CASE("a trace records bf16 and reads it back, fp32 traces keep their old bytes", "[trace]") {
  dice::Prediction p = hand_made_prediction();
  const std::string fp32 = dice::prediction_to_trace_json(p);
  CHECK(fp32.find("precision") == std::string::npos);
  p.options.precision = dice::Precision::bf16;
  const std::string text = dice::prediction_to_trace_json(p);
  CHECK(nlohmann::json::parse(text)["options"]["precision"] == "bf16");
  const dice::Prediction q = dice::prediction_from_trace_json(text, "bf16.json");
  CHECK(q.options.precision == dice::Precision::bf16);
  CHECK(dice::prediction_to_trace_json(q) == text);
  CHECK(dice::prediction_from_trace_json(fp32, "fp32.json").options.precision ==
        dice::Precision::fp32);
  nlohmann::json bad = nlohmann::json::parse(text);
  bad["options"]["precision"] = "fp16";
  try {
    dice::prediction_from_trace_json(bad.dump(), "bad.json");
    FAIL("accepted precision fp16");
  } catch (const dice::Error& e) {
    CHECK(std::string(e.what()).find("bad.json: options.precision") == 0);
  }
}

TEST_CASE("a --precision other than fp32 or bf16 is a one-line error naming the flag") {
  for (const std::string& command :
       {kPredict + " --precision fp16", kPredict + " --precision=",
        "bench --model " + kTiny +
            " --samples 8 --ddpm-samples 0 --threads 1 --repeats 1 --precision fp32,bf8"}) {
    INFO(command);
    require_one_line_error(run_dice(command), {"--precision"});
  }
  require_one_line_error(run_dice(kPredict + " --precision half"), {"--precision", "fp32, bf16"});
}

TEST_CASE("dice predict --precision bf16 runs bf16 where the CPU has it, else notes the fallback") {
  const std::string dir = fresh_dir("cli_precision", "predict");
  const CliResult fp32 = run_dice(kPredict + " --json " + dir + "/fp32.json");
  const CliResult bf16 = run_dice(kPredict + " --precision bf16 --json " + dir + "/bf16.json");
  const CliResult off =
      run_dice(kPredict + " --precision bf16 --json " + dir + "/off.json", "DICE_DISABLE_BF16=1");
  INFO(fp32.output << bf16.output << off.output);
  REQUIRE(fp32.status == 0);
  REQUIRE(bf16.status == 0);
  REQUIRE(off.status == 0);
  CHECK(fp32.output.find("GEMMs in fp32") != std::string::npos);
  CHECK(fp32.output.find("note: --precision") == std::string::npos);
  // The forced fallback: one note line, fp32 results byte for byte.
  CHECK(off.output.rfind("note: --precision bf16: ", 0) == 0);
  CHECK(off.output.find("falls back to fp32\n") != std::string::npos);
  CHECK(off.output.find("GEMMs in fp32") != std::string::npos);
  CHECK(dice::read_file(dir + "/off.json") == dice::read_file(dir + "/fp32.json"));
  const auto trace = nlohmann::json::parse(dice::read_file(dir + "/bf16.json"));
  if (dice::cpu_has_avx512_bf16()) {
    CHECK(bf16.output.find("note:") == std::string::npos);
    CHECK(bf16.output.find("GEMMs in bf16") != std::string::npos);
    CHECK(trace["options"]["precision"] == "bf16");
    CHECK(dice::read_file(dir + "/bf16.json") != dice::read_file(dir + "/fp32.json"));
  } else {
    CHECK(bf16.output.find("falls back to fp32") != std::string::npos);
    CHECK(!trace["options"].contains("precision"));
  }
}

TEST_CASE("dice eval records the precision that ran") {
  const std::string dir = fresh_dir("cli_precision", "eval");
  const std::string base = "eval --model " + kTiny + " --scene " + kScene +
                           " --samples 8 --ks 1,4 --limit 3 --precision bf16 --json ";
  const CliResult on = run_dice(base + dir + "/on.json");
  const CliResult off = run_dice(base + dir + "/off.json", "DICE_DISABLE_BF16=1");
  INFO(on.output << off.output);
  REQUIRE(on.status == 0);
  REQUIRE(off.status == 0);
  const auto j_on = nlohmann::json::parse(dice::read_file(dir + "/on.json"));
  const auto j_off = nlohmann::json::parse(dice::read_file(dir + "/off.json"));
  CHECK(j_off["precision"] == "fp32");
  CHECK(j_on["precision"] == (dice::cpu_has_avx512_bf16() ? "bf16" : "fp32"));
  CHECK(off.output.find("falls back to fp32") != std::string::npos);
}

TEST_CASE("dice bench puts bf16 rows beside fp32 ones and reports bf16's ε̂ error") {
  const std::string dir = fresh_dir("cli_precision", "bench");
  const std::string base =
      "bench --model " + kTiny + " --samples 8 --ddpm-samples 0 --threads 1 --repeats 1 --json ";
  const CliResult both = run_dice(base + dir + "/both.json");
  const CliResult off = run_dice(base + dir + "/off.json", "DICE_DISABLE_BF16=1");
  INFO(both.output << off.output);
  REQUIRE(both.status == 0);
  REQUIRE(off.status == 0);
  const auto j_off = nlohmann::json::parse(dice::read_file(dir + "/off.json"));
  REQUIRE(j_off["rows"].size() == 1);
  CHECK(j_off["rows"][0]["precision"] == "fp32");
  CHECK(!j_off.contains("bf16_error"));
  CHECK(off.output.find("falls back to fp32") != std::string::npos);
  if (!dice::cpu_has_avx512_bf16()) return;
  const auto j = nlohmann::json::parse(dice::read_file(dir + "/both.json"));
  REQUIRE(j["rows"].size() == 2);
  CHECK(j["rows"][0]["precision"] == "fp32");
  CHECK(j["rows"][1]["precision"] == "bf16");
  CHECK(j["rows"][1]["speedup_over_fp32"].get<double>() > 0);
  CHECK(j["machine"]["bf16_peak_gflops"]["1"].get<double>() > 0);
  const auto& err = j["bf16_error"];
  REQUIRE(err["per_step"].size() == 10);
  for (const auto& step : err["per_step"]) {
    CHECK(step["relative_rms_error"].get<double>() > 0);  // bf16 did run
    CHECK(step["relative_rms_error"].get<double>() < 0.05);
  }
}
