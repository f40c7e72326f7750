// Split evaluation: several selections on one set of samples, and MID's input scaling.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>

#include "core/sampling/evaluate.h"
#include "core/data/synthetic.h"
#include "core/train/train_graph.h"

using namespace dice;

namespace {

struct Fixture {
  std::vector<Scene> scenes;
  std::vector<SampleRef> windows;
  DiceModel model = DiceModel::random(ModelConfig::tiny(), 11);

  Fixture() {
    PedestrianSceneOptions so;
    so.seed = 4;
    so.groups = 6;
    so.steps = 60;
    scenes.push_back(make_pedestrian_scene(so));
    WindowSpec spec;
    spec.T_p = model.config().T_p;
    spec.T_f = model.config().T_f;
    windows = enumerate_windows(scenes, spec);
  }

  EvalOptions options() const {
    EvalOptions eo;
    eo.predict.M = 24;
    eo.predict.steps = 5;
    eo.predict.seed = 3;
    eo.Ks = {1, 6};
    eo.stride = std::max<int>(1, static_cast<int>(windows.size()) / 12);
    return eo;
  }
};

void require_same(const std::vector<EvalAtK>& a, const std::vector<EvalAtK>& b, double tol) {
  REQUIRE(a.size() == b.size());
  for (size_t k = 0; k < a.size(); ++k) {
    CHECK(a[k].K == b[k].K);
    CHECK(std::abs(a[k].min_ade - b[k].min_ade) <= tol);
    CHECK(std::abs(a[k].min_fde - b[k].min_fde) <= tol);
    CHECK(std::abs(a[k].miss_rate - b[k].miss_rate) <= tol);
    CHECK(std::abs(a[k].regret - b[k].regret) <= tol);
  }
}

}  // namespace

TEST_CASE("evaluate: extra selections equal separate runs on the same samples") {
  const Fixture f;
  REQUIRE(f.windows.size() > 12);
  EvalOptions all = f.options();
  all.predict.select.selector = SelectorKind::nms;
  all.predict.select.omega = 0.3;
  SelectOptions wide = all.predict.select;
  wide.omega = 1.5;
  SelectOptions cluster = all.predict.select;
  cluster.selector = SelectorKind::clustering;
  cluster.cluster_radius = 0.4;
  SelectOptions random = all.predict.select;
  random.selector = SelectorKind::random;
  SelectOptions medoids = all.predict.select;
  medoids.selector = SelectorKind::kmedoids;
  SelectOptions weighted = medoids;
  weighted.medoid_temperature = 2;
  weighted.distance = TrajDistance::ade;
  all.extra_selections = {wide, cluster, random, medoids, weighted};
  const EvalResult together = evaluate(f.model, f.scenes, f.windows, all);
  REQUIRE(together.selections.size() == 6);
  require_same(together.at_k, together.selections[0].at_k, 0);
  CHECK(together.agents > 5);

  const std::vector<SelectOptions> each = {
      all.predict.select, wide, cluster, random, medoids, weighted};
  for (size_t s = 0; s < each.size(); ++s) {
    EvalOptions one = f.options();
    one.predict.select = each[s];
    const EvalResult alone = evaluate(f.model, f.scenes, f.windows, one);
    INFO("selection " << s);
    REQUIRE(alone.selections.size() == 1);
    require_same(together.selections[s].at_k, alone.at_k, 0);
  }
  // The selections are not all the same (else this test could not tell them apart).
  CHECK(together.selections[0].at_k[1].min_fde != together.selections[2].at_k[1].min_fde);
  CHECK(together.selections[4].at_k[1].min_fde != together.selections[0].at_k[1].min_fde);
}

TEST_CASE("evaluate: input scaling reports errors in the recording's metres") {
  // The network sees metres ÷ data_scale only, so scaling the scene by s and data_scale (and the
  // neighbour radius) by s leaves its inputs and outputs unchanged: after the ÷ s the metrics
  // must match an unscaled run up to float rounding.
  const Fixture f;
  const double s = 0.6;
  ParamSet params = ParamSet::from_model(f.model);
  params.config.data_scale *= s;
  params.config.neighbour_radius *= s;
  const DiceModel scaled_model = params.to_model();
  EvalOptions plain = f.options();
  plain.predict.select.selector = SelectorKind::random;
  SelectOptions cluster = plain.predict.select;
  cluster.selector = SelectorKind::clustering;
  cluster.cluster_radius = 0.5;
  plain.extra_selections = {cluster};
  EvalOptions scaled = plain;
  scaled.input_scale = s;
  const EvalResult a = evaluate(f.model, f.scenes, f.windows, plain);
  const EvalResult b = evaluate(scaled_model, f.scenes, f.windows, scaled);
  REQUIRE(a.agents == b.agents);
  for (size_t i = 0; i < a.selections.size(); ++i) require_same(a.selections[i].at_k, b.selections[i].at_k, 2e-4);
  CHECK(std::abs(a.oracle_ade - b.oracle_ade) < 2e-4);
  CHECK(std::abs(a.oracle_fde - b.oracle_fde) < 2e-4);

  // The same scaled scene without the matching model is a different input: the check above
  // is not vacuous.
  const EvalResult c = evaluate(f.model, f.scenes, f.windows, scaled);
  CHECK(std::abs(a.oracle_fde - c.oracle_fde) > 1e-3);

  scaled.input_scale = 0;
  CHECK_THROWS_WITH(evaluate(f.model, f.scenes, f.windows, scaled), Catch::Contains("--input-scale"));
}

namespace {

// Bit-for-bit equality of two evaluations: every mean and every agent's numbers.
void require_identical(const EvalResult& a, const EvalResult& b) {
  REQUIRE(a.agents == b.agents);
  REQUIRE(a.selections.size() == b.selections.size());
  for (size_t s = 0; s < a.selections.size(); ++s)
    for (size_t k = 0; k < a.selections[s].at_k.size(); ++k) {
      const EvalAtK &x = a.selections[s].at_k[k], &y = b.selections[s].at_k[k];
      CHECK(x.min_ade == y.min_ade);
      CHECK(x.min_fde == y.min_fde);
      CHECK(x.miss_rate == y.miss_rate);
      CHECK(x.miss_rate_max == y.miss_rate_max);
      CHECK(x.regret == y.regret);
    }
  CHECK(a.oracle_ade == b.oracle_ade);
  CHECK(a.oracle_fde == b.oracle_fde);
  CHECK(a.mean_rank_corr == b.mean_rank_corr);
  CHECK(a.mean_centrality_rank_corr == b.mean_centrality_rank_corr);
  CHECK(a.medoid_ade == b.medoid_ade);
  CHECK(a.cv_ade == b.cv_ade);
  CHECK(a.cv_fde == b.cv_fde);
  CHECK(a.cv_set_min_ade == b.cv_set_min_ade);
  CHECK(a.cv_set_min_fde == b.cv_set_min_fde);
  REQUIRE(a.per_agent.size() == b.per_agent.size());
  for (size_t i = 0; i < a.per_agent.size(); ++i) {
    const AgentEval &x = a.per_agent[i], &y = b.per_agent[i];
    REQUIRE(x.index == y.index);
    CHECK(x.min_ade == y.min_ade);
    CHECK(x.min_fde == y.min_fde);
    CHECK(x.oracle_fde == y.oracle_fde);
    CHECK(x.oracle_rank == y.oracle_rank);
    CHECK(x.medoid_fde == y.medoid_fde);
    CHECK(x.cv_ade == y.cv_ade);
    CHECK(x.cv_set_min_fde == y.cv_set_min_fde);
    CHECK(x.seed == y.seed);
    CHECK(x.select_seed == y.select_seed);
  }
}

}  // namespace

TEST_CASE("evaluation gives the same numbers on any thread count") {
  const Fixture f;
  EvalOptions eo = f.options();
  eo.extra_selections = {SelectOptions{SelectorKind::clustering, 6, 1.0, TrajDistance::endpoint, 0.4, 0}};
  eo.threads = 1;
  const EvalResult one = evaluate(f.model, f.scenes, f.windows, eo);
  REQUIRE(one.agents >= 10);
  REQUIRE(one.threads == 1);
  for (int threads : {2, 3, 7}) {
    INFO(threads << " threads");
    eo.threads = threads;
    int calls = 0, last = 0;
    const EvalResult many = evaluate(f.model, f.scenes, f.windows, eo, [&](int done, int total) {
      ++calls;  // one call at a time, counting up to the total
      CHECK(done == last + 1);
      last = done;
      CHECK(total == static_cast<int>(one.per_agent.size()));
    });
    CHECK(many.threads == std::min(threads, static_cast<int>(one.per_agent.size())));
    CHECK(calls == static_cast<int>(one.per_agent.size()));
    require_identical(one, many);
  }
}

TEST_CASE("sharded evaluation merges into exactly the unsharded numbers") {
  const Fixture f;
  EvalOptions eo = f.options();
  eo.limit = 11;  // shards of a strided and limited run are that run's windows
  const EvalResult whole = evaluate(f.model, f.scenes, f.windows, eo);
  std::vector<AgentEval> agents;
  std::vector<int> indices;
  for (int shard = 0; shard < 3; ++shard) {
    eo.shard_index = shard;
    eo.shard_count = 3;
    const EvalResult part = evaluate(f.model, f.scenes, f.windows, eo);
    for (const AgentEval& a : part.per_agent) {
      agents.push_back(a);
      indices.push_back(a.index);
    }
  }
  // Every window once, in any order: the reduction sorts by window index.
  std::reverse(agents.begin(), agents.end());
  std::sort(indices.begin(), indices.end());
  REQUIRE(std::adjacent_find(indices.begin(), indices.end()) == indices.end());
  std::vector<SelectOptions> selections = {whole.selections[0].select};
  const EvalResult merged = reduce_agent_evals(agents, selections, eo.Ks);
  require_identical(whole, merged);
  eo.shard_index = 3;
  CHECK_THROWS_WITH(evaluate(f.model, f.scenes, f.windows, eo), Catch::Contains("--shard"));
}

TEST_CASE("a cancelled evaluation stops early with the agents it finished") {
  const Fixture f;
  EvalOptions eo = f.options();
  eo.threads = 1;
  std::atomic<bool> cancel{false};
  const EvalResult r = evaluate(f.model, f.scenes, f.windows, eo, [&](int done, int) {
    if (done == 3) cancel = true;
  }, &cancel);
  CHECK(r.agents == 3);
}

namespace {

// One pedestrian at 0.5 m per step along +x for the T_p observed steps; then on along +x
// (straight) or, from the current position, along +y (a right-angle turn).
std::vector<Scene> one_walker(const ModelConfig& c, bool turn) {
  Scene s;
  s.name = turn ? "turn" : "straight";
  AgentTrack a;
  a.id = 7;
  for (int t = 0; t < c.T_p + c.T_f; ++t) {
    const double k = t - (c.T_p - 1);  // steps after the current one
    TrackPoint q;
    q.frame = 10 * t;
    q.x = turn && k > 0 ? 0 : 0.5 * k;
    q.y = turn && k > 0 ? 0.5 * k : 0;
    a.points.push_back(q);
  }
  s.agents.push_back(a);
  return {s};
}

EvalResult evaluate_walker(const DiceModel& model, bool turn) {
  const std::vector<Scene> scenes = one_walker(model.config(), turn);
  WindowSpec spec;
  spec.T_p = model.config().T_p;
  spec.T_f = model.config().T_f;
  EvalOptions eo;
  eo.predict.M = 20;
  eo.predict.steps = 5;
  eo.Ks = {20};
  return evaluate(model, scenes, enumerate_windows(scenes, spec), eo);
}

}  // namespace

TEST_CASE("evaluate: the constant-velocity reference on a straight and a turning walker") {
  const DiceModel model = DiceModel::random(ModelConfig::tiny(), 11);
  const int T = model.config().T_f;
  const EvalResult straight = evaluate_walker(model, false);
  REQUIRE(straight.agents == 1);
  CHECK(straight.cv_ade == 0);
  CHECK(straight.cv_fde == 0);
  CHECK(straight.cv_set_min_ade == 0);  // the set holds the plain CV
  CHECK(straight.cv_set_min_fde == 0);

  // A right-angle turn: step t of the CV is 0.5·t m from the truth along the diagonal, so
  // ADE = 0.5·√2·(T + 1)/2 and FDE = 0.5·√2·T. The set's nearest member is the one turned +30°
  // (60° from the truth) at speed × 0.5: 0.5·t·√(0.25 − 0.5 + 1) from step t.
  const EvalResult turn = evaluate_walker(model, true);
  REQUIRE(turn.agents == 1);
  CHECK(turn.cv_ade == Approx(0.5 * std::sqrt(2.0) * (T + 1) / 2).epsilon(1e-6));
  CHECK(turn.cv_fde == Approx(0.5 * std::sqrt(2.0) * T).epsilon(1e-6));
  CHECK(turn.cv_set_min_ade == Approx(0.5 * std::sqrt(0.75) * (T + 1) / 2).epsilon(1e-6));
  CHECK(turn.cv_set_min_fde == Approx(0.5 * std::sqrt(0.75) * T).epsilon(1e-6));
  // Means of one agent are that agent's numbers.
  CHECK(turn.per_agent[0].cv_fde == turn.cv_fde);

  // MID's input scaling: the reference is reported in the recording's metres too.
  const std::vector<Scene> scenes = one_walker(model.config(), true);
  WindowSpec spec;
  spec.T_p = model.config().T_p;
  spec.T_f = T;
  EvalOptions eo;
  eo.predict.M = 20;
  eo.predict.steps = 5;
  eo.Ks = {20};
  eo.input_scale = 0.6;
  const EvalResult scaled = evaluate(model, scenes, enumerate_windows(scenes, spec), eo);
  CHECK(scaled.cv_fde == Approx(turn.cv_fde).epsilon(1e-5));
}

TEST_CASE("evaluate: every window draws its own noise and permutation, and predict reproduces it") {
  const Fixture f;
  EvalOptions eo = f.options();
  eo.predict.select.selector = SelectorKind::random;
  eo.predict.select.seed = 8;
  const EvalResult r = evaluate(f.model, f.scenes, f.windows, eo);
  REQUIRE(r.agents >= 10);
  WindowSpec spec;
  spec.T_p = f.model.config().T_p;
  spec.T_f = f.model.config().T_f;
  std::vector<std::vector<float>> first_noise;
  std::vector<std::vector<int>> kept;
  for (int n = 0; n < 3; ++n) {
    const AgentEval& a = r.per_agent[n];
    INFO("window " << a.index);
    CHECK(a.seed == window_seed(3, a.scene, a.agent, a.frame));
    CHECK(a.select_seed == window_seed(8, a.scene, a.agent, a.frame));
    // `dice predict --seed S --select-seed R` on the window draws what was measured.
    PredictOptions po = eo.predict;
    po.seed = a.seed;
    po.select.seed = a.select_seed;
    po.select.K = 6;
    po.record_trace = true;
    const Prediction p = predict(f.model, build_sample(f.scenes, f.windows[a.index], spec), po);
    CHECK(p.metrics.min_fde == a.min_fde[1]);
    CHECK(p.metrics.oracle_fde == a.oracle_fde);
    REQUIRE(!p.sampling.steps.empty());
    first_noise.push_back(p.sampling.steps.front().y);
    kept.push_back(p.selection.kept);
  }
  // One seed for the split would start every window from the same noise and keep the same
  // random indices: the flaw this guards against.
  for (int n = 1; n < 3; ++n) {
    CHECK(first_noise[n] != first_noise[0]);
    CHECK(kept[n] != kept[0]);
  }
  // The draw belongs to the window, not to its place in a list: a stride that starts elsewhere
  // gives the shared windows the same seeds and numbers.
  EvalOptions shifted = eo;
  shifted.stride = 1;
  const EvalResult all = evaluate(f.model, f.scenes, f.windows, shifted);
  for (const AgentEval& a : r.per_agent) {
    const auto same = std::find_if(all.per_agent.begin(), all.per_agent.end(),
                                   [&](const AgentEval& b) { return b.index == a.index; });
    REQUIRE(same != all.per_agent.end());
    CHECK(same->seed == a.seed);
    CHECK(same->min_fde == a.min_fde);
  }
  CHECK(window_seed(3, "a", 1, 2) != window_seed(3, "b", 1, 2));
  CHECK(window_seed(3, "a", 1, 2) != window_seed(3, "a", 2, 2));
  CHECK(window_seed(3, "a", 1, 2) != window_seed(3, "a", 1, 3));
  CHECK(window_seed(3, "a", 1, 2) != window_seed(4, "a", 1, 2));
  CHECK(window_seed(3, "a", 1, 2) < (uint64_t{1} << 31));
}
