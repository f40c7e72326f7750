// The prediction pipeline end to end, in process, on a random tiny model.
#include <catch2/catch.hpp>

#include <cmath>
#include <nlohmann/json.hpp>

#include "core/sampling/predict.h"

using namespace dice;

namespace {

AgentSample walking_sample(const ModelConfig& c) {
  AgentSample s;
  s.scene_name = "unit";
  s.agent_id = 7;
  s.frame = 70;
  s.dt = c.dt;
  for (int t = 0; t < c.T_p; ++t) s.history.emplace_back(3.0 + 0.3 * t, -1.0 + 0.4 * t);
  for (int t = 1; t <= c.T_f; ++t) s.future.emplace_back(3.0 + 0.3 * (c.T_p - 1 + t), -1.0 + 0.4 * (c.T_p - 1) + 0.35 * t);
  Neighbour n;
  n.id = 2;
  for (int t = 0; t < c.T_p; ++t) {
    n.history.emplace_back(4.0 + 0.2 * t, 0.5);
    n.valid.push_back(t > 1);
  }
  s.neighbours.push_back(n);
  return s;
}

}  // namespace

TEST_CASE("predict: shapes, frames and selection agree") {
  const DiceModel model = DiceModel::random(ModelConfig::tiny(), 3);
  const ModelConfig& c = model.config();
  const AgentSample s = walking_sample(c);
  PredictOptions o;
  o.M = 16;
  o.steps = 5;
  o.select.K = 4;
  o.select.omega = 0.2;
  const Prediction p = predict(model, s, o);
  REQUIRE(p.sampling.steps.size() == 5);
  REQUIRE(p.traj_local.size() == size_t(16 * c.T_f * 2));
  REQUIRE(p.selection.kept.size() == 4);
  REQUIRE(p.has_truth);
  // world = R·local + p_t for every point
  for (size_t i = 0; i < p.traj_local.size(); i += 2) {
    const Vec2 w = p.frame.to_world(Vec2(p.traj_local[i], p.traj_local[i + 1]));
    REQUIRE(std::abs(w.x() - p.traj_world[i]) < 1e-4);
    REQUIRE(std::abs(w.y() - p.traj_world[i + 1]) < 1e-4);
  }
  // the final samples are the last step's x̂0 (DDIM ends at ᾱ_0 = 1)
  const TraceStep& last = p.sampling.steps.back();
  REQUIRE(last.eta_next == 0);
  for (size_t i = 0; i < last.x0.size(); ++i) REQUIRE(std::abs(last.x0[i] - p.sampling.y0[i]) < 1e-5);
  double sum = 0;
  for (float q : p.probs) sum += q;
  REQUIRE(std::abs(sum - 1.0) < 1e-5);
  // metrics use the truth in the agent frame
  REQUIRE(std::abs(p.truth_local[0] - p.frame.to_local(s.future[0]).x()) < 1e-5);
  REQUIRE(p.metrics.min_fde >= p.metrics.oracle_fde - 1e-9);
}

TEST_CASE("reselect changes only the selection") {
  const DiceModel model = DiceModel::random(ModelConfig::tiny(), 5);
  PredictOptions o;
  o.M = 20;
  o.select.K = 5;
  Prediction p = predict(model, walking_sample(model.config()), o);
  const std::vector<float> before = p.traj_local;
  SelectOptions s = o.select;
  s.selector = SelectorKind::clustering;
  s.K = 3;
  reselect(p, s);
  REQUIRE(p.selection.kept.size() == 3);
  REQUIRE(p.traj_local == before);
  REQUIRE(p.options.select.selector == SelectorKind::clustering);
}

TEST_CASE("growing M keeps the first samples' noise and (nearly) their results") {
  const DiceModel model = DiceModel::random(ModelConfig::tiny(), 9);
  const AgentSample s = walking_sample(model.config());
  PredictOptions o;
  o.M = 6;
  o.select.K = 2;
  const Prediction small = predict(model, s, o);
  o.M = 13;
  const Prediction big = predict(model, s, o);
  const size_t n = small.sampling.y0.size();
  for (size_t i = 0; i < n; ++i) {
    REQUIRE(small.sampling.steps[0].y[i] == big.sampling.steps[0].y[i]);
    REQUIRE(std::abs(small.sampling.y0[i] - big.sampling.y0[i]) < 1e-4);
  }
}

TEST_CASE("options that do not fit are rejected by name") {
  const ModelConfig c = ModelConfig::tiny();
  PredictOptions o;
  o.M = 5;
  o.select.K = 6;
  REQUIRE_THROWS_WITH(validate_options(o, c), Catch::Contains("--k"));
  o.select.K = 2;
  o.steps = 7;
  REQUIRE_THROWS_WITH(validate_options(o, c), Catch::Contains("γ"));
  o.steps = 10;
  o.sampler = SamplerKind::ddpm;
  REQUIRE_THROWS_WITH(validate_options(o, c), Catch::Contains("DDPM"));
}

TEST_CASE("trace JSON has every documented top-level field") {
  const DiceModel model = DiceModel::random(ModelConfig::tiny(), 1);
  PredictOptions o;
  o.M = 8;
  o.select.K = 3;
  const Prediction p = predict(model, walking_sample(model.config()), o);
  const auto j = nlohmann::json::parse(prediction_to_trace_json(p));
  for (const char* key : {"format", "version", "model", "options", "sample", "frame", "context",
                          "steps", "samples", "scores", "probs", "selection", "truth", "metrics"})
    REQUIRE(j.contains(key));
  REQUIRE(j["steps"][0]["x0"][7][11][1].is_number());
  REQUIRE(j["selection"]["decisions"].size() == 8);
  REQUIRE(j["metrics"]["per_candidate"].size() == 8);
}
