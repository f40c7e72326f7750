// The open trace form (docs/trace.md): a trace without a model config, as any sampler can write
// one. Hand-written minimal traces read; states in other frames and units become the same world
// positions; the selection is the core's; what is written reads back the same; bad input is one
// line naming the field.
#include <catch2/catch.hpp>
#include <cmath>
#include <nlohmann/json.hpp>

#include "core/base/common.h"
#include "core/io/trace_io.h"

using nlohmann::json;
using Catch::Contains;

namespace {

const std::string kMinimal = std::string(DICE_SOURCE_DIR) + "/tests/data/open_trace_minimal.json";

dice::Prediction read(const json& j) { return dice::prediction_from_trace_json(j.dump(), "o.json"); }

json minimal() { return json::parse(dice::read_file(kMinimal)); }

}  // namespace

TEST_CASE("a hand-written minimal trace reads without a model", "[trace][open]") {
  const dice::Prediction p = dice::read_trace(kMinimal);
  CHECK(p.model_free);
  CHECK(p.options.M == 3);
  CHECK(p.config.T_p == 3);
  CHECK(p.config.T_f == 3);
  CHECK(p.sampling.steps.empty());
  CHECK(p.scores.empty());
  CHECK_FALSE(p.has_truth);
  // No scores: clustering by default, K = min(20, M).
  CHECK(p.options.select.selector == dice::SelectorKind::clustering);
  CHECK(p.selection.kept.size() == 3);
  // The agent frame from the history, by dice's heading rule: heading +x, origin (1, 0).
  CHECK(p.frame.origin.x() == Approx(1));
  CHECK(p.frame.theta == Approx(0));
  CHECK(p.traj_world[2 * 3 * 1 + 5] == Approx(0.6f));   // sample 1, t = 2, y
  CHECK(p.traj_local[2 * 3 * 1 + 4] == Approx(1.5f));   // sample 1, t = 2, x − origin
}

TEST_CASE("states in the agent frame, as displacements or velocities, with a scale", "[trace][open]") {
  json j = minimal();
  j["sample"]["future"] = {{1.5, 0}, {2, 0}, {2.5, 0}};
  j["scores"] = {0.1, 2.0, -1.0};
  // The same world positions of sample 1 at one step, three ways.
  const json positions = j["samples"]["world"];
  json world = json::array({{{"label", "t = 0"}, {"time", 0.0}, {"y", positions}}});
  j["steps"] = world;
  const dice::Prediction a = read(j);
  REQUIRE(a.sampling.steps.size() == 1);
  CHECK(a.sampling.steps[0].label == "t = 0");
  CHECK(a.sampling.steps[0].time == 0.0);
  CHECK(a.has_truth);
  CHECK(a.metrics.min_fde == Approx(0).margin(1e-6));  // sample 0 is the truth
  CHECK(a.options.select.selector == dice::SelectorKind::nms);  // scores: NMS by default
  // Agent-frame velocities × 0.6 (ETH's scale): v = displacement / dt, written × 0.6.
  json v = j;
  json velocities = json::array();
  for (const auto& sample : positions) {
    json rows = json::array();
    double px = 0, py = 0;  // the agent frame's origin is the last history point (1, 0)
    for (const auto& xy : sample) {
      const double x = xy[0].get<double>() - 1, y = xy[1].get<double>();
      rows.push_back({0.6 * (x - px) / 0.4, 0.6 * (y - py) / 0.4});
      px = x, py = y;
    }
    velocities.push_back(rows);
  }
  v["states"] = {{"frame", "agent"}, {"kind", "velocities"}, {"scale", 0.6}};
  v["steps"] = json::array({{{"y", velocities}, {"x0", velocities}}});
  const dice::Prediction b = read(v);
  REQUIRE(b.sampling.steps.size() == 1);
  for (size_t i = 0; i < a.sampling.steps[0].y.size(); ++i) {
    CHECK(b.sampling.steps[0].y[i] == Approx(a.sampling.steps[0].y[i]).margin(1e-5));
    CHECK(b.sampling.steps[0].x0[i] == Approx(a.sampling.steps[0].y[i]).margin(1e-5));
  }
}

TEST_CASE("an open trace written and read again is the same trace", "[trace][open]") {
  json j = minimal();
  j["model"] = {{"name", "a flow-matching stand-in"}, {"source", "examples/flow.py"}};
  j["scores"] = {0.5, 0.25, 0.125};
  j["steps"] = json::array({{{"label", "t = 0.0"}, {"time", 0.0}, {"y", j["samples"]["world"]}},
                            {{"label", "t = 0.5"}, {"time", 0.5}, {"y", j["samples"]["world"]}}});
  j["options"] = {{"k", 2}, {"select", "nms"}, {"omega", 0.3}};
  const dice::Prediction p = read(j);
  CHECK(p.model_name == "a flow-matching stand-in");
  CHECK(p.selection.kept.size() == 2);
  const std::string once = dice::prediction_to_trace_json(p);
  const dice::Prediction q = dice::prediction_from_trace_json(once, "again.json");
  CHECK(q.model_free);
  CHECK(dice::prediction_to_trace_json(q) == once);
  CHECK(q.selection.kept == p.selection.kept);
  CHECK(q.sampling.steps[1].label == "t = 0.5");
}

TEST_CASE("bad open traces are one line naming the field", "[trace][open]") {
  json j = minimal();
  j["options"] = {{"select", "nms"}};
  CHECK_THROWS_WITH(read(j), Contains("o.json: options.select") &&
                                 Contains("clustering, kmedoids or random (which need none)"));
  j = minimal();
  j["sampels"] = 1;
  CHECK_THROWS_WITH(read(j), Contains("o.json: sampels: not a field of the open trace form"));
  j = minimal();
  j["samples"]["world"][1] = json::array({{1, 2}});
  CHECK_THROWS_WITH(read(j), Contains("samples.world[1]: expected 3 entries"));
  j = minimal();
  j["sample"]["future"] = {{1, 2}};
  CHECK_THROWS_WITH(read(j), Contains("sample.future: expected 3 entries"));
  j = minimal();
  j["states"] = {{"kind", "accelerations"}};
  CHECK_THROWS_WITH(read(j), Contains("states.kind"));
  j = minimal();
  j["scores"] = {1, 2};
  CHECK_THROWS_WITH(read(j), Contains("scores: expected 3 entries"));
  j = minimal();
  j["sample"]["frame"] = 1000000000001;
  CHECK_THROWS_WITH(read(j), Contains("o.json: sample.frame: expected an integer in "
                                      "[-1000000000000, 1000000000000]"));
  j = minimal();
  j["samples"]["world"] = json::array();
  CHECK_THROWS_WITH(read(j), Contains("samples.world: expected 1 to 10000 samples"));
}

TEST_CASE("an open trace without x0 draws its states where x0 is asked for", "[trace][open]") {
  json j = minimal();
  j["steps"] = json::array({{{"label", "only y"}, {"y", j["samples"]["world"]}}});
  const dice::Prediction p = read(j);
  REQUIRE(p.sampling.steps.size() == 1);
  CHECK(p.sampling.steps[0].x0.empty());
  CHECK(std::isnan(p.sampling.steps[0].time));
}
