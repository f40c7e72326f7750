// Reading traces back: a hand-made Prediction survives write → read → write byte for byte, and
// malformed traces fail naming the file and the field.
#include <catch2/catch.hpp>
#include <nlohmann/json.hpp>

#include "core/io/trace_io.h"
#include "render_prediction_fixture.h"

using nlohmann::json;

namespace {

std::string trace_without(const std::string& text, const std::function<void(json&)>& edit) {
  json j = json::parse(text);
  edit(j);
  return j.dump();
}

}  // namespace

TEST_CASE("a trace reads back into the Prediction that wrote it", "[trace]") {
  dice::Prediction p = hand_made_prediction();
  p.metrics.rank_corr = NAN;  // written as null, read back as NaN
  const std::string text = dice::prediction_to_trace_json(p);
  const dice::Prediction q = dice::prediction_from_trace_json(text, "fixture.json");
  CHECK(dice::prediction_to_trace_json(q) == text);
  CHECK(q.options.M == 6);
  CHECK(q.options.steps == 2);
  CHECK(q.sampling.steps.size() == 2);
  CHECK(q.sampling.steps[1].x0 == p.sampling.steps[1].x0);
  CHECK(q.traj_world == p.traj_world);
  CHECK(q.selection.decisions[4].suppressed_by == 3);
  CHECK(std::isnan(q.metrics.rank_corr));
  CHECK(q.frame.R(0, 1) == Approx(-1));  // rebuilt from θ
  CHECK(q.frame.R(1, 0) == Approx(1));
  CHECK(q.input.T_p == 3);
  CHECK(q.sample.neighbours[0].valid == std::vector<uint8_t>{1, 0, 1});

  p.has_truth = false;
  p.sample.future.clear();
  const std::string no_truth = dice::prediction_to_trace_json(p);
  const dice::Prediction r = dice::prediction_from_trace_json(no_truth, "fixture.json");
  CHECK_FALSE(r.has_truth);
  CHECK(dice::prediction_to_trace_json(r) == no_truth);
}

TEST_CASE("malformed traces name the file and the field", "[trace]") {
  const std::string text = dice::prediction_to_trace_json(hand_made_prediction());
  using Catch::Contains;
  auto read = [](const std::string& t) { return dice::prediction_from_trace_json(t, "t.json"); };
  CHECK_THROWS_WITH(read("{"), Contains("t.json: invalid JSON"));
  CHECK_THROWS_WITH(read(trace_without(text, [](json& j) { j["format"] = "other"; })),
                    Contains("t.json: format"));
  CHECK_THROWS_WITH(read(trace_without(text, [](json& j) { j["version"] = 2; })),
                    Contains("version 2"));
  CHECK_THROWS_WITH(read(trace_without(text, [](json& j) { j["steps"][1].erase("x0"); })),
                    Contains("t.json: steps[1].x0: missing"));
  CHECK_THROWS_WITH(read(trace_without(text, [](json& j) { j["samples"]["world"][5][2] = {1}; })),
                    Contains("t.json: samples.world[5][2]: expected 2 entries, found 1"));
  CHECK_THROWS_WITH(read(trace_without(text, [](json& j) { j["scores"][0] = "high"; })),
                    Contains("t.json: scores[0]: expected a number"));
  CHECK_THROWS_WITH(read(trace_without(text, [](json& j) { j["options"]["select"] = "best"; })),
                    Contains("options.select: expected \"nms\" | \"random\" | \"clustering\""));
  CHECK_THROWS_WITH(read(trace_without(text, [](json& j) { j["selection"]["kept"] = {0}; })),
                    Contains("selection.kept: expected 2 entries"));
  CHECK_THROWS_WITH(read(trace_without(text, [](json& j) { j["metrics"] = nullptr; })),
                    Contains("truth and metrics"));
  CHECK_THROWS_WITH(read(trace_without(text, [](json& j) { j["model"]["config"].erase("T_f"); })),
                    Contains("t.json: model.config"));
  // Frame ids within ±10^12, as in scenes and open traces (docs/limits.md).
  CHECK_THROWS_WITH(read(trace_without(text, [](json& j) { j["sample"]["frame"] = 1000000000001; })),
                    Contains("t.json: sample.frame: expected an integer in [-1000000000000, "
                             "1000000000000]"));
  CHECK_THROWS_WITH(
      read(trace_without(text, [](json& j) { j["sample"]["frame"] = -1000000000001; })),
      Contains("t.json: sample.frame"));
  CHECK(read(trace_without(text, [](json& j) { j["sample"]["frame"] = -1000000000000; }))
            .sample.frame == -1000000000000);
  CHECK_THROWS_WITH(dice::read_trace("/nonexistent/trace.json"), Contains("/nonexistent/trace.json"));
}
