// Training graphs: parameter sets, forward equality with the inference model, whole-model
// gradient checks (double-precision twins against central differences, then float against
// double), dropout, threads, scorer targets; plus a hidden throughput benchmark.
//
// Letters: B agents, M candidates, T = T_f, T_p history steps, N neighbours, L lanes, dc
// context width.
#ifndef __clang__  // clang has no such warning group and would warn about the pragma
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // Eigen + AVX-512, GCC bug 105593
#endif
#pragma GCC diagnostic ignored "-Wuninitialized"       // the same, at -O2
#include <catch2/catch.hpp>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "core/sampling/diffusion.h"
#include "core/sampling/metrics.h"
#include "core/model/model.h"
#include "core/train/optim.h"
#include "core/base/rng.h"
#include "core/train/train_graph.h"

using namespace dice;

namespace {

std::vector<float> randn(size_t n, uint64_t stream, float scale = 1.0f) {
  std::vector<float> v(n);
  normal_fill(v.data(), n, 21, stream);
  for (float& x : v) x *= scale;
  return v;
}

// Random init has zero biases and LayerNorm 1/0; perturb so no path hides behind them.
DiceModel perturbed_model(const ModelConfig& c, uint64_t seed) {
  TensorFile f = DiceModel::random(c, seed).weights();
  uint64_t stream = 1000;
  for (auto& kv : f.tensors) {
    const auto noise = randn(kv.second.data.size(), stream++, 0.05f);
    for (size_t i = 0; i < noise.size(); ++i) kv.second.data[i] += noise[i];
  }
  return DiceModel(c, std::move(f));
}

// N neighbours (neighbour n missing for its first n steps), L lanes.
ModelInput make_input(const ModelConfig& c, int N, int L, uint64_t stream) {
  ModelInput in;
  in.T_p = c.T_p;
  in.T_f = c.T_f;
  in.N = N;
  in.L = L;
  auto fill = [&](Mat& m, int rows, uint64_t s) {
    m.resize(rows, 2);
    const auto v = randn(static_cast<size_t>(rows) * 2, s, 0.7f);
    for (int i = 0; i < rows * 2; ++i) m.data()[i] = v[i];
  };
  fill(in.x, c.T_p, stream);
  in.x.row(0).setZero();
  fill(in.nbr_disp, N * c.T_p, stream + 1);
  fill(in.nbr_rel, N * c.T_p, stream + 2);
  in.nbr_valid.assign(static_cast<size_t>(N) * c.T_p, 1);
  for (int n = 0; n < N; ++n)
    for (int t = 0; t < n && t < c.T_p; ++t) in.nbr_valid[n * c.T_p + t] = 0;
  fill(in.lane_vec, L, stream + 3);
  fill(in.lane_rel, L, stream + 4);
  return in;
}

struct Stage1Data {
  std::vector<ModelInput> inputs;
  DenoiserBatch batch;
};

// Agents with 0..3 neighbours (so padding and fully masked steps occur) and 0..2 lanes.
Stage1Data make_stage1(const ModelConfig& c, int B, uint64_t stream) {
  Stage1Data d;
  for (int b = 0; b < B; ++b)
    d.inputs.push_back(make_input(c, (b * 2) % 4, b % 3, stream + 10 * b));
  for (const auto& in : d.inputs) d.batch.inputs.push_back(&in);
  d.batch.y0 = randn(static_cast<size_t>(B) * c.T_f * 2, stream + 500, 0.5f);
  d.batch.eps = randn(static_cast<size_t>(B) * c.T_f * 2, stream + 501);
  for (int b = 0; b < B; ++b) d.batch.eta.push_back(1 + (37 * b + 5) % c.H);
  return d;
}

ScorerBatch make_stage2(const ModelConfig& c, int B, int M, uint64_t stream) {
  ScorerBatch s;
  s.B = B;
  s.M = M;
  s.context = randn(static_cast<size_t>(B) * c.d_context, stream);
  s.traj = randn(static_cast<size_t>(B) * M * c.T_f * 2, stream + 1, 3.0f);
  const auto truth = randn(static_cast<size_t>(B) * c.T_f * 2, stream + 2, 3.0f);
  for (int b = 0; b < B; ++b) {
    const float* tr = s.traj.data() + static_cast<size_t>(b) * M * c.T_f * 2;
    const float* gt = truth.data() + static_cast<size_t>(b) * c.T_f * 2;
    const auto t = scorer_target(tr, M, c.T_f, gt, c.lambda, 5.0);
    s.target.insert(s.target.end(), t.begin(), t.end());
    for (int j = 0; j < M; ++j)
      s.psi.push_back(static_cast<float>(psi(tr + j * c.T_f * 2, gt, c.T_f, c.lambda)));
  }
  s.history = randn(static_cast<size_t>(B) * c.T_p * 2, stream + 3, 0.7f);
  return s;
}

using DVecs = std::vector<std::vector<double>>;

double rel(double a, double b) {
  return std::abs(a - b) / std::max({std::abs(a), std::abs(b), 1e-12});
}

std::vector<std::vector<double>> to_double(const std::vector<std::vector<float>>& v) {
  std::vector<std::vector<double>> d;
  for (const auto& t : v) d.emplace_back(t.begin(), t.end());
  return d;
}

bool in_stage(const std::string& name, int stage) {
  const bool scorer = name.rfind("scorer.", 0) == 0;
  return stage == 2 ? scorer : !scorer;
}

// Whole-model check of one stage: for EVERY tensor, the directional derivative along a random
// unit direction and three single entries, central differences of the double-precision loss
// against its backward. Returns the worst relative error of each kind.
template <typename LossFn>
std::pair<double, double> check_all_tensors(const ParamSet& params, int stage, LossFn loss) {
  auto values = to_double(params.values);
  std::vector<std::vector<double>> grads;
  for (const auto& t : values) grads.emplace_back(t.size(), 0.0);
  loss(values, &grads);
  const double h = 1e-6;
  // Errors are relative to max(|numeric|, |analytic|, kFloor): the differences carry noise of
  // about 1e-16·loss/h ≈ 1e-11, so a gradient that is exactly zero (the scorer's key bias:
  // adding a constant to every key shifts each query's scores alike) is checked in absolute
  // terms, to 1e-9, while the gradients here are 1e-3..1.
  const double kFloor = 1e-4;
  // ReLU kinks: at h = 1e-5 a unit crossed its kink inside ±h for a few single entries (1%
  // errors that vanish at 1e-7) and for one direction (5e-4); h = 1e-6 costs noise ~1e-9
  // (1e-5 of the floor) and crosses none here.
  const double h_entry = 1e-6;
  double worst_dir = 0, worst_entry = 0;
  int checked = 0;
  for (size_t i = 0; i < values.size(); ++i) {
    const std::string& name = params.specs[i].name;
    auto& v = values[i];
    if (!in_stage(name, stage)) {
      // The other stage's tensors get no gradient at all.
      for (double g : grads[i]) REQUIRE(g == 0);
      continue;
    }
    ++checked;
    const auto dir_f = randn(v.size(), 7000 + i);
    std::vector<double> dir(dir_f.begin(), dir_f.end());
    double norm = 0;
    for (double x : dir) norm += x * x;
    norm = std::sqrt(norm);
    double analytic = 0;
    for (size_t j = 0; j < v.size(); ++j) analytic += (dir[j] /= norm) * grads[i][j];
    const std::vector<double> keep = v;
    for (size_t j = 0; j < v.size(); ++j) v[j] = keep[j] + h * dir[j];
    const double up = loss(values, nullptr);
    for (size_t j = 0; j < v.size(); ++j) v[j] = keep[j] - h * dir[j];
    const double down = loss(values, nullptr);
    v = keep;
    const double numeric = (up - down) / (2 * h);
    const double err =
        std::abs(numeric - analytic) / std::max({std::abs(numeric), std::abs(analytic), kFloor});
    if (err > 1e-5) WARN(name << ": directional numeric " << numeric << " analytic " << analytic);
    worst_dir = std::max(worst_dir, err);
    for (int e = 0; e < 3; ++e) {
      const size_t j = (static_cast<size_t>(i) * 7919 + e * 104729) % v.size();
      const double x = v[j];
      v[j] = x + h_entry;
      const double u = loss(values, nullptr);
      v[j] = x - h_entry;
      const double d = loss(values, nullptr);
      v[j] = x;
      const double num = (u - d) / (2 * h_entry);
      const double er =
          std::abs(num - grads[i][j]) / std::max({std::abs(num), std::abs(grads[i][j]), kFloor});
      if (er > 1e-4) WARN(name << "[" << j << "]: numeric " << num << " analytic " << grads[i][j]);
      worst_entry = std::max(worst_entry, er);
    }
  }
  REQUIRE(checked > 10);
  return {worst_dir, worst_entry};
}

ModelConfig small_config(bool map) {
  ModelConfig c = ModelConfig::tiny();
  c.layers = 1;
  c.enc_temporal_layers = 2;  // two, so the stacked-layer path is exercised too
  c.use_map = map;
  c.dropout = 0.2;
  return c;
}

}  // namespace

TEST_CASE("ParamSet round-trips through a model file, refs carry the decay flags", "[grad]") {
  const ModelConfig c = ModelConfig::tiny();
  const DiceModel model = perturbed_model(c, 3);
  ParamSet p = ParamSet::from_model(model);
  REQUIRE(p.specs.size() == param_specs(c).size());
  const TensorFile f = p.to_tensor_file();
  REQUIRE(f.metadata.at("format") == "dice-model-v1");
  REQUIRE(ModelConfig::from_json_text(f.metadata.at("dice_config"), "m").to_json_text() ==
          c.to_json_text());
  const std::string path = "train_graph_roundtrip.safetensors";
  write_safetensors(f, path);
  const DiceModel back = DiceModel::load(path);
  std::remove(path.c_str());
  for (const auto& kv : model.weights().tensors)
    REQUIRE(back.weights().tensors.at(kv.first).data == kv.second.data);
  REQUIRE(p.to_model().weights().tensors.at("scorer.down.weight").data ==
          model.weights().tensors.at("scorer.down.weight").data);
  ParamSet q = ParamSet::from_tensors(c, f, "file");
  REQUIRE(q.values == p.values);
  TensorFile broken = f;
  broken.tensors.erase("encoder.cls_token");
  REQUIRE_THROWS_AS(ParamSet::from_tensors(c, broken, "file"), Error);
  REQUIRE_THROWS_AS(p.index("encoder.nope"), Error);

  p.value("denoiser.linear._layer.bias")[1] = 4.0f;
  REQUIRE(p.values[p.index("denoiser.linear._layer.bias")][1] == 4.0f);
  const auto refs = p.refs({"encoder.", "denoiser."});
  size_t decayed = 0;
  for (const ParamRef& r : refs) {
    REQUIRE(r.name.rfind("scorer.", 0) != 0);
    const bool matrix =
        r.name.find("weight") != std::string::npos && p.specs[p.index(r.name)].shape.size() == 2;
    REQUIRE(r.decay == matrix);  // xavier matrices only: not biases, norms or tokens
    decayed += r.decay;
  }
  REQUIRE(decayed > 0);
  for (const ParamRef& r : p.refs({"scorer."})) REQUIRE(r.name.rfind("scorer.", 0) == 0);
  for (const char* token : {"encoder.cls_token", "encoder.temporal_pos", "encoder.aa.norm1.weight"})
    for (const ParamRef& r : refs)
      if (r.name == token) REQUIRE_FALSE(r.decay);
}

TEST_CASE("stage-1 graph forward equals DiceModel::encode and ::denoise", "[grad]") {
  for (bool map : {false, true}) {
    ModelConfig c = ModelConfig::tiny();
    c.use_map = map;
    const DiceModel model = perturbed_model(c, 5);
    const ParamSet params = ParamSet::from_model(model);
    const Stage1Data d = make_stage1(c, 7, 40);
    const Schedule s = Schedule::linear(c.H, c.beta_1, c.beta_H);
    for (int threads : {1, 2}) {
      DenoiserTrainGraph graph(c, threads);
      const double loss = graph.forward(params, d.batch);
      const auto& eps_hat = graph.last_eps_hat();
      const auto& ctx = graph.last_context();
      REQUIRE(eps_hat.size() == d.inputs.size() * c.T_f * 2);
      double sq = 0;
      for (size_t b = 0; b < d.inputs.size(); ++b) {
        std::vector<float> C(c.d_context), y(c.T_f * 2), e(c.T_f * 2);
        model.encode(d.inputs[b], C.data());
        for (int i = 0; i < c.d_context; ++i)
          REQUIRE(std::abs(ctx[b * c.d_context + i] - C[i]) <= 1e-5f * (1 + std::abs(C[i])));
        q_sample(y.data(), d.batch.y0.data() + b * c.T_f * 2, d.batch.eps.data() + b * c.T_f * 2,
                 y.size(), s, d.batch.eta[b]);
        model.denoise(y.data(), 1, d.batch.eta[b], C.data(), e.data());
        for (int i = 0; i < c.T_f * 2; ++i) {
          REQUIRE(std::abs(eps_hat[b * c.T_f * 2 + i] - e[i]) <= 1e-5f * (1 + std::abs(e[i])));
          const double diff = e[i] - d.batch.eps[b * c.T_f * 2 + i];
          sq += diff * diff;
        }
      }
      REQUIRE(rel(loss, sq / eps_hat.size()) < 1e-5);
    }
  }
}

TEST_CASE("a batch's speed factors equal scaled copies of its inputs, bit for bit", "[grad]") {
  ModelConfig c = ModelConfig::tiny();
  c.use_map = true;
  const ParamSet params = ParamSet::from_model(perturbed_model(c, 6));
  const Stage1Data d = make_stage1(c, 5, 60);
  DenoiserBatch by_factor = d.batch, by_copy = d.batch;
  const std::vector<float> speed = {0.5f, 1.0f, 1.7f, 2.0f, 0.61f};
  std::vector<ModelInput> copies = d.inputs;
  by_factor.speed = speed;
  for (size_t b = 0; b < copies.size(); ++b) {
    for (Mat* m : {&copies[b].x, &copies[b].nbr_disp, &copies[b].nbr_rel, &copies[b].lane_vec,
                   &copies[b].lane_rel})
      *m *= speed[b];
    by_copy.inputs[b] = &copies[b];
  }
  for (int threads : {1, 2}) {
    DenoiserTrainGraph g1(c, threads), g2(c, threads);
    REQUIRE(g1.forward(params, by_factor) == g2.forward(params, by_copy));
    REQUIRE(g1.last_eps_hat() == g2.last_eps_hat());
    REQUIRE(g1.last_context() == g2.last_context());
    DenoiserTrainGraph plain(c, threads);
    plain.forward(params, d.batch);
    REQUIRE(plain.last_context() != g1.last_context());
  }
  by_factor.speed.pop_back();
  DenoiserTrainGraph g(c, 1);
  REQUIRE_THROWS_WITH(g.forward(params, by_factor), Catch::Contains("speed factors"));
}

TEST_CASE("stage-2 graph forward equals DiceModel::score and its loss is the mean cross-entropy",
          "[grad]") {
  ModelConfig c = ModelConfig::tiny();
  const int variant = GENERATE(0, 1, 2);  // paper, paper with offsets, residual
  c.scorer_offsets = variant == 1;
  if (variant == 2) c.scorer_design = ScorerDesign::residual;
  INFO("variant " << variant);
  const DiceModel model = perturbed_model(c, 6);
  const ParamSet params = ParamSet::from_model(model);
  const int B = 5, M = 7;
  const ScorerBatch batch = make_stage2(c, B, M, 60);
  ScorerTrainGraph graph(c, 2);
  const double loss = graph.forward(params, batch);
  double ce = 0;
  for (int b = 0; b < B; ++b) {
    std::vector<float> sc(M);
    model.score(batch.traj.data() + b * M * c.T_f * 2, M, batch.context.data() + b * c.d_context,
                batch.history.data() + b * c.T_p * 2, sc.data());
    double mx = -1e30, sum = 0;
    for (int j = 0; j < M; ++j) {
      REQUIRE(std::abs(graph.last_scores()[b * M + j] - sc[j]) <= 1e-5f * (1 + std::abs(sc[j])));
      mx = std::max(mx, double(sc[j]));
    }
    for (int j = 0; j < M; ++j) sum += std::exp(sc[j] - mx);
    for (int j = 0; j < M; ++j) ce -= batch.target[b * M + j] * (sc[j] - mx - std::log(sum));
  }
  REQUIRE(rel(loss, ce / B) < 1e-5);
}

TEST_CASE("stage-1 whole-model gradient check (ε-MSE) on every tensor", "[grad]") {
  for (bool map : {false, true}) {
    const ModelConfig c = small_config(map);
    const ParamSet params = ParamSet::from_model(perturbed_model(c, 8));
    const Stage1Data d = make_stage1(c, 4, 80);
    const auto [dir, entry] = check_all_tensors(
        params, 1, [&](const DVecs& v, DVecs* g) { return denoiser_loss_f64(c, v, d.batch, g); });
    // Double precision, h = 1e-6: truncation O(h²) is negligible and rounding O(1e-16/h)
    // ≈ 1e-10, so a correct gradient agrees to ~1e-6 of the floor or better (measured: 2e-6
    // directional, 8e-6 single entries); a wrong or missing term is off by O(1).
    INFO("use_map " << map << ": worst directional " << dir << ", worst entry " << entry);
    WARN("stage 1 (use_map " << map << "): worst relative error, directional " << dir
                             << ", single entries " << entry);
    REQUIRE(dir < 1e-5);
    REQUIRE(entry < 1e-4);
  }
}

TEST_CASE("stage-2 whole-model gradient check (scorer cross-entropy) on every tensor", "[grad]") {
  ModelConfig c = small_config(false);
  c.scorer_offsets = GENERATE(false, true);
  INFO("scorer_offsets " << c.scorer_offsets);
  const ParamSet params = ParamSet::from_model(perturbed_model(c, 9));
  const ScorerBatch batch = make_stage2(c, 3, 6, 90);
  const auto [dir, entry] = check_all_tensors(
      params, 2, [&](const DVecs& v, DVecs* g) { return scorer_loss_f64(c, v, batch, g); });
  WARN("stage 2: worst relative error, directional " << dir << ", single entries " << entry);
  REQUIRE(dir < 1e-5);
  REQUIRE(entry < 1e-4);
}

TEST_CASE("residual scorer whole-model gradient check, CE and rank losses, dropout off and on",
          "[grad]") {
  ModelConfig c = small_config(false);
  c.scorer_design = ScorerDesign::residual;
  const ScorerLoss loss = GENERATE(ScorerLoss::ce, ScorerLoss::rank);
  const bool dropout = GENERATE(false, true);
  INFO("loss " << scorer_loss_name(loss) << " dropout " << dropout);
  const ParamSet params = ParamSet::from_model(perturbed_model(c, 19));
  const ScorerBatch batch = make_stage2(c, 3, 6, 290);
  const Rng masks(78);
  const Rng* rng = dropout ? &masks : nullptr;
  REQUIRE(scorer_loss_f64(c, to_double(params.values), batch, nullptr, rng, loss) > 0);
  const auto [dir, entry] = check_all_tensors(params, 2, [&](const DVecs& v, DVecs* g) {
    return scorer_loss_f64(c, v, batch, g, rng, loss);
  });
  WARN("residual scorer (" << scorer_loss_name(loss) << ", dropout " << dropout
                           << "): worst directional " << dir << ", single entries " << entry);
  REQUIRE(dir < 1e-5);
  REQUIRE(entry < 1e-4);
}

TEST_CASE("float residual graph gives the double graph's gradients with 1 and 2 threads",
          "[grad]") {
  ModelConfig c = small_config(false);
  c.scorer_design = ScorerDesign::residual;
  ParamSet params = ParamSet::from_model(perturbed_model(c, 20));
  const ScorerBatch sb = make_stage2(c, 5, 6, 310);
  for (ScorerLoss loss : {ScorerLoss::ce, ScorerLoss::rank}) {
    auto values = to_double(params.values);
    std::vector<std::vector<double>> g;
    for (const auto& t : values) g.emplace_back(t.size(), 0.0);
    const double l = scorer_loss_f64(c, values, sb, &g, nullptr, loss);
    for (int threads : {1, 2}) {
      Rng rng(1);
      params.zero_grads();
      ScorerTrainGraph scorer(c, threads, loss);
      REQUIRE(rel(scorer.forward_backward(params, sb, false, rng), l) < 1e-5);
      for (size_t i = 0; i < values.size(); ++i) {
        double num = 0, den = 0;
        for (size_t j = 0; j < values[i].size(); ++j) {
          num += (params.grads[i][j] - g[i][j]) * (params.grads[i][j] - g[i][j]);
          den += g[i][j] * g[i][j];
        }
        INFO(params.specs[i].name << " threads " << threads);
        REQUIRE(std::sqrt(num) <= 1e-3 * std::sqrt(den) + 1e-6);
      }
    }
  }
}

namespace {

// Agents whose future continues the last history step at constant velocity (plus 0.3 m noise),
// with candidates scattered around the truth at spreads from 0.2 to 3 m: the good candidates
// are the ones near the CV extrapolation, learnable from the scorer's inputs but not written
// into them as a score.
ScorerBatch cv_world(const ModelConfig& c, int B, int M, uint64_t stream) {
  ScorerBatch s;
  s.B = B;
  s.M = M;
  const int T = c.T_f;
  s.context = randn(static_cast<size_t>(B) * c.d_context, stream);
  s.history = randn(static_cast<size_t>(B) * c.T_p * 2, stream + 1, 0.5f);
  const auto noise = randn(static_cast<size_t>(B) * T * 2, stream + 2, 0.3f);
  const auto scatter = randn(static_cast<size_t>(B) * M * T * 2, stream + 3);
  const auto spread = randn(static_cast<size_t>(B) * M, stream + 4);
  for (int b = 0; b < B; ++b) {
    const float vx = s.history[(b * c.T_p + c.T_p - 1) * 2],
                vy = s.history[(b * c.T_p + c.T_p - 1) * 2 + 1];
    std::vector<float> truth(T * 2);
    for (int t = 0; t < T; ++t) {
      truth[t * 2] = (t + 1) * vx + noise[(b * T + t) * 2];
      truth[t * 2 + 1] = (t + 1) * vy + noise[(b * T + t) * 2 + 1];
    }
    for (int j = 0; j < M; ++j) {
      const float r = 0.2f + 2.8f / (1.0f + std::exp(-2.0f * spread[b * M + j]));
      for (int i = 0; i < T * 2; ++i)
        s.traj.push_back(truth[i] + r * scatter[(static_cast<size_t>(b) * M + j) * T * 2 + i]);
    }
    const float* tr = s.traj.data() + static_cast<size_t>(b) * M * T * 2;
    const auto t = scorer_target(tr, M, T, truth.data(), c.lambda, 1.0);
    s.target.insert(s.target.end(), t.begin(), t.end());
    for (int j = 0; j < M; ++j)
      s.psi.push_back(static_cast<float>(psi(tr + j * T * 2, truth.data(), T, c.lambda)));
  }
  return s;
}

double mean_spearman(const std::vector<float>& scores, const ScorerBatch& b) {
  double sum = 0;
  for (int a = 0; a < b.B; ++a) {
    std::vector<double> sc(b.M), neg_psi(b.M);
    for (int j = 0; j < b.M; ++j) sc[j] = scores[a * b.M + j], neg_psi[j] = -b.psi[a * b.M + j];
    sum += spearman(sc, neg_psi);
  }
  return sum / b.B;
}

}  // namespace

TEST_CASE("the residual scorer learns to rank held-out agents (CE and rank losses)", "[grad]") {
  ModelConfig c = ModelConfig::tiny();
  c.scorer_design = ScorerDesign::residual;
  c.dropout = 0;
  const ScorerLoss loss = GENERATE(ScorerLoss::ce, ScorerLoss::rank);
  INFO("loss " << scorer_loss_name(loss));
  ParamSet params = ParamSet::from_model(DiceModel::random(c, 21));
  const ScorerBatch train = cv_world(c, 48, 16, 400), held_out = cv_world(c, 48, 16, 900);
  AdamWConfig ac;
  ac.lr = 3e-3;
  AdamW opt(ac, params.refs({"scorer."}));
  ScorerTrainGraph graph(c, 1, loss);
  Rng rng(2);
  const double first = graph.forward(params, held_out);
  const double rho_before = mean_spearman(graph.last_scores(), held_out);
  for (int step = 0; step < 150; ++step) {
    params.zero_grads();
    graph.forward_backward(params, train, false, rng);
    opt.clip_gradients();
    opt.step(ac.lr);
  }
  const double last = graph.forward(params, held_out);
  const double rho_after = mean_spearman(graph.last_scores(), held_out);
  WARN("residual scorer, " << scorer_loss_name(loss) << ": held-out loss " << first << " → " << last
                           << ", Spearman ρ " << rho_before << " → " << rho_after);
  REQUIRE(last < 0.9 * first);
  REQUIRE(rho_after > 0.5);
  REQUIRE(rho_after > rho_before + 0.3);
}

TEST_CASE("gradient check with dropout on (fixed masks) for both stages", "[grad]") {
  // Same checks, with the dropout masks held fixed across evaluations: the loss is then a
  // smooth function of the parameters again, and the masks' backward paths are covered.
  const ModelConfig c = small_config(true);
  const ParamSet params = ParamSet::from_model(perturbed_model(c, 14));
  const Stage1Data d = make_stage1(c, 4, 190);
  const ScorerBatch sb = make_stage2(c, 3, 6, 195);
  const Rng masks(77);
  const auto [dir1, entry1] = check_all_tensors(params, 1, [&](const DVecs& v, DVecs* g) {
    return denoiser_loss_f64(c, v, d.batch, g, &masks);
  });
  const auto [dir2, entry2] = check_all_tensors(
      params, 2, [&](const DVecs& v, DVecs* g) { return scorer_loss_f64(c, v, sb, g, &masks); });
  WARN("with dropout: stage 1 worst " << dir1 << " / " << entry1 << ", stage 2 worst " << dir2
                                      << " / " << entry2);
  REQUIRE(denoiser_loss_f64(c, to_double(params.values), d.batch, nullptr, &masks) !=
          denoiser_loss_f64(c, to_double(params.values), d.batch, nullptr));
  REQUIRE(dir1 < 1e-5);
  REQUIRE(entry1 < 1e-4);
  REQUIRE(dir2 < 1e-5);
  REQUIRE(entry2 < 1e-4);
}

TEST_CASE("float graphs give the double graphs' gradients with 1 and 2 threads", "[grad]") {
  const ModelConfig c = small_config(true);
  ParamSet params = ParamSet::from_model(perturbed_model(c, 10));
  const Stage1Data d = make_stage1(c, 6, 100);
  const ScorerBatch sb = make_stage2(c, 5, 6, 110);
  auto values = to_double(params.values);
  std::vector<std::vector<double>> g1, g2;
  for (const auto& t : values) g1.emplace_back(t.size(), 0.0), g2.emplace_back(t.size(), 0.0);
  const double l1 = denoiser_loss_f64(c, values, d.batch, &g1);
  const double l2 = scorer_loss_f64(c, values, sb, &g2);
  for (int threads : {1, 2}) {
    Rng rng(1);
    params.zero_grads();
    DenoiserTrainGraph graph(c, threads);
    REQUIRE(rel(graph.forward_backward(params, d.batch, false, rng), l1) < 1e-5);
    ScorerTrainGraph scorer(c, threads);
    REQUIRE(rel(scorer.forward_backward(params, sb, false, rng), l2) < 1e-5);
    // Per tensor, ‖g_float − g_double‖ / ‖g_double‖: float rounding through the whole network
    // gives ~1e-6..1e-5 (plus ~1e-8 absolute noise where the true gradient is 0, e.g. the
    // scorer's key bias); 1e-3 would still catch a thread's slice missing or counted twice.
    for (size_t i = 0; i < values.size(); ++i) {
      double num = 0, den = 0;
      for (size_t j = 0; j < values[i].size(); ++j) {
        const double ref = g1[i][j] + g2[i][j];
        num += (params.grads[i][j] - ref) * (params.grads[i][j] - ref);
        den += ref * ref;
      }
      INFO(params.specs[i].name << " threads " << threads);
      REQUIRE(std::sqrt(num) <= 1e-3 * std::sqrt(den) + 1e-6);
    }
  }
}

TEST_CASE("the stage-1 graph with bf16 GEMMs stays near the double graph's loss and gradients",
          "[grad]") {
  // Where bf16 cannot run, asking a graph for it is an error naming why (dice train falls back).
  set_bf16_disabled(true);
  REQUIRE_THROWS_WITH(DenoiserTrainGraph(small_config(true), 1, Precision::bf16),
                      Catch::Contains("bf16 GEMMs asked for, but"));
  set_bf16_disabled(false);
  if (!bf16_available()) {
    WARN("this CPU has no AVX512-BF16 (or DICE_DISABLE_BF16 is set): bf16 graphs not tested");
    return;
  }
  const ModelConfig c = small_config(true);
  ParamSet params = ParamSet::from_model(perturbed_model(c, 10));
  const Stage1Data d = make_stage1(c, 6, 100);
  auto values = to_double(params.values);
  std::vector<std::vector<double>> ref;
  for (const auto& t : values) ref.emplace_back(t.size(), 0.0);
  const double l1 = denoiser_loss_f64(c, values, d.batch, &ref);
  for (int threads : {1, 2}) {
    Rng rng(1);
    params.zero_grads();
    DenoiserTrainGraph graph(c, threads, Precision::bf16);
    const double loss = graph.forward_backward(params, d.batch, false, rng);
    // Every GEMM operand rounded to 8 mantissa bits: this small random model's loss moves by
    // ~0.4 % and its gradients by ~6 % over all tensors (1-25 % per tensor, ReLUs flipping near
    // 0 among it; the float graph is within 1e-5). A wrong operand layout or a lost K chunk
    // puts them off by O(1).
    REQUIRE(rel(loss, l1) < 2e-2);
    double num = 0, den = 0;
    for (size_t i = 0; i < values.size(); ++i)
      for (size_t j = 0; j < values[i].size(); ++j) {
        num += (params.grads[i][j] - ref[i][j]) * (params.grads[i][j] - ref[i][j]);
        den += ref[i][j] * ref[i][j];
      }
    INFO("threads " << threads);
    REQUIRE(std::sqrt(num) <= 0.15 * std::sqrt(den));
    // Validation runs the model as inference does: fp32, within float rounding of double.
    REQUIRE(rel(graph.forward(params, d.batch), l1) < 1e-5);
  }
}

TEST_CASE("dropout is on only when training and deterministic per seed and thread count",
          "[grad]") {
  const ModelConfig c = small_config(false);
  ParamSet params = ParamSet::from_model(perturbed_model(c, 11));
  const Stage1Data d = make_stage1(c, 6, 120);
  DenoiserTrainGraph graph(c, 2);
  const double eval = graph.forward(params, d.batch);
  Rng a(5), b(5), other(6);
  const double ta = graph.forward_backward(params, d.batch, true, a);
  const auto grads_a = params.grads;
  params.zero_grads();
  const double tb = graph.forward_backward(params, d.batch, true, b);
  REQUIRE(ta == tb);
  REQUIRE(params.grads == grads_a);
  REQUIRE(graph.forward_backward(params, d.batch, true, other) != ta);
  REQUIRE(ta != eval);
  Rng e(5);
  REQUIRE(rel(graph.forward_backward(params, d.batch, false, e), eval) < 1e-12);

  ScorerTrainGraph scorer(c, 1);
  const ScorerBatch sb = make_stage2(c, 4, 5, 130);
  Rng s1(2), s2(2);
  const double ev = scorer.forward(params, sb);
  const double tr = scorer.forward_backward(params, sb, true, s1);
  REQUIRE(tr != ev);
  REQUIRE(scorer.forward_backward(params, sb, true, s2) == tr);
}

TEST_CASE("a few AdamW steps on one batch lower both losses", "[grad]") {
  const ModelConfig c = ModelConfig::tiny();
  ParamSet params = ParamSet::from_model(DiceModel::random(c, 12));
  const Stage1Data d = make_stage1(c, 8, 140);
  const ScorerBatch sb = make_stage2(c, 6, 8, 150);
  AdamWConfig ac;
  ac.lr = 2e-3;
  AdamW stage1(ac, params.refs({"encoder.", "denoiser."}));
  AdamW stage2(ac, params.refs({"scorer."}));
  DenoiserTrainGraph graph(c);
  ScorerTrainGraph scorer(c);
  Rng rng(1);
  const double first1 = graph.forward(params, d.batch), first2 = scorer.forward(params, sb);
  for (int step = 0; step < 30; ++step) {
    params.zero_grads();
    graph.forward_backward(params, d.batch, false, rng);
    stage1.clip_gradients();
    stage1.step(ac.lr);
    params.zero_grads();
    scorer.forward_backward(params, sb, false, rng);
    stage2.step(ac.lr);
  }
  REQUIRE(graph.forward(params, d.batch) < 0.8 * first1);
  REQUIRE(scorer.forward(params, sb) < 0.95 * first2);
}

TEST_CASE("scorer_target is softmax(−ψ/τ) with ψ = ADE + λ·FDE", "[grad]") {
  const int M = 4, T = 3;
  const auto traj = randn(M * T * 2, 160, 2.0f), truth = randn(T * 2, 161, 2.0f);
  const auto t = scorer_target(traj.data(), M, T, truth.data(), 1.5, 0.7);
  double sum = 0, z = 0;
  std::vector<double> w(M);
  for (int j = 0; j < M; ++j)
    z += (w[j] = std::exp(-psi(traj.data() + j * T * 2, truth.data(), T, 1.5) / 0.7));
  for (int j = 0; j < M; ++j) {
    REQUIRE(std::abs(t[j] - w[j] / z) < 1e-6);
    sum += t[j];
  }
  REQUIRE(std::abs(sum - 1) < 1e-6);
  REQUIRE_THROWS_AS(scorer_target(traj.data(), 0, T, truth.data(), 1.5, 1.0), Error);
  REQUIRE_THROWS_AS(scorer_target(traj.data(), M, T, truth.data(), 1.5, 0.0), Error);
}

TEST_CASE("bad batches are refused with a message", "[grad]") {
  const ModelConfig c = ModelConfig::tiny();
  ParamSet params = ParamSet::from_model(DiceModel::random(c, 13));
  Stage1Data d = make_stage1(c, 2, 170);
  DenoiserTrainGraph graph(c);
  d.batch.eta[1] = c.H + 1;
  REQUIRE_THROWS_AS(graph.forward(params, d.batch), Error);
  d.batch.eta[1] = 1;
  d.batch.y0.pop_back();
  REQUIRE_THROWS_AS(graph.forward(params, d.batch), Error);
  ScorerBatch sb = make_stage2(c, 2, 3, 180);
  {
    ScorerBatch no_psi = sb;
    no_psi.psi.clear();
    REQUIRE_NOTHROW(ScorerTrainGraph(c).forward(params, no_psi));  // CE reads no ψ
    REQUIRE_THROWS_WITH(ScorerTrainGraph(c, 1, ScorerLoss::rank).forward(params, no_psi),
                        Catch::Contains("rank loss needs"));
    ModelConfig r = c;
    r.scorer_design = ScorerDesign::residual;
    const ParamSet rp = ParamSet::from_model(DiceModel::random(r, 13));
    ScorerBatch no_history = sb;
    no_history.history.clear();
    REQUIRE_THROWS_WITH(ScorerTrainGraph(r).forward(rp, no_history),
                        Catch::Contains("residual scorer needs"));
  }
  sb.target.pop_back();
  ScorerTrainGraph scorer(c);
  REQUIRE_THROWS_AS(scorer.forward(params, sb), Error);
  ModelConfig other = c;
  other.layers = 3;
  DenoiserTrainGraph wrong(other);
  d.batch.y0.push_back(0);
  REQUIRE_THROWS_AS(wrong.forward(params, d.batch), Error);
  REQUIRE_NOTHROW(graph.forward(params, d.batch));
  ParamSet short_tensor = params;
  short_tensor.values[3].pop_back();
  REQUIRE_THROWS_AS(graph.forward(short_tensor, d.batch), Error);
  ParamSet short_grad = params;
  short_grad.grads[5].pop_back();
  Rng rng(1);
  REQUIRE_THROWS_AS(graph.forward_backward(short_grad, d.batch, false, rng), Error);
}

TEST_CASE("stage-1 training throughput at the paper size", "[.bench]") {
  const ModelConfig c = ModelConfig::paper();
  ParamSet params = ParamSet::from_model(DiceModel::random(c, 1));
  const int B = 32;
  std::vector<ModelInput> inputs;
  DenoiserBatch batch;
  for (int b = 0; b < B; ++b) inputs.push_back(make_input(c, 1 + b % 6, 0, 200 + 10 * b));
  for (const auto& in : inputs) batch.inputs.push_back(&in);
  batch.y0 = randn(B * c.T_f * 2, 300);
  batch.eps = randn(B * c.T_f * 2, 301);
  for (int b = 0; b < B; ++b) batch.eta.push_back(1 + (b * 37) % c.H);
  for (int threads : {1, 2}) {
    DenoiserTrainGraph graph(c, threads);
    Rng rng(1);
    graph.forward_backward(params, batch, true, rng);  // workspaces reach their size
    const int steps = 20;
    const auto t0 = std::chrono::steady_clock::now();
    for (int s = 0; s < steps; ++s) {
      params.zero_grads();
      graph.forward_backward(params, batch, true, rng);
    }
    const double sec = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::printf("stage 1, paper size, batch %d, %d thread(s): %.1f ms/step, %.0f agents/s\n", B,
                threads, 1e3 * sec / steps, B * steps / sec);
  }
}
