// The DICE model: parameter list, strict weight and config validation, and the forward passes
// (reference equality, determinism, thread-count, batching and permutation invariance).
// Letters: M samples, T_p / T_f steps, N neighbours, D width, dc context width.
#include <catch2/catch.hpp>
#include <cmath>
#include <set>
#include <string>
#include <vector>

#include "core/model/model.h"
#include "core/model/nn.h"
#include "core/base/rng.h"

using namespace dice;

namespace {

std::vector<float> randn(size_t n, uint64_t stream, float scale = 1.0f) {
  std::vector<float> v(n);
  normal_fill(v.data(), n, 5, stream);
  for (float& x : v) x *= scale;
  return v;
}

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

// Random init gives LN 1/0 and zero biases; perturb everything so no path hides behind them.
TensorFile perturbed_weights(const ModelConfig& c, uint64_t seed) {
  TensorFile f = DiceModel::random(c, seed).weights();
  uint64_t stream = 100;
  for (auto& kv : f.tensors) {
    const auto noise = randn(kv.second.data.size(), stream++, 0.05f);
    for (size_t i = 0; i < noise.size(); ++i) kv.second.data[i] += noise[i];
  }
  return f;
}

ModelInput make_input(const ModelConfig& c, int N, uint64_t stream) {
  ModelInput in;
  in.T_p = c.T_p;
  in.T_f = c.T_f;
  in.N = N;
  in.L = 0;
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
    for (int t = 0; t < n && t < c.T_p; ++t) in.nbr_valid[n * c.T_p + t] = 0;  // late arrivals
  in.lane_vec.resize(0, 2);
  in.lane_rel.resize(0, 2);
  return in;
}

// The denoiser written plainly with the generic ops (one sample at a time, no tiles, no packing).
std::vector<float> reference_denoise(const ModelConfig& c, const TensorFile& w, const float* y,
                                     int M, int eta, const float* context) {
  auto p = [&](const std::string& n) { return w.tensors.at(n).data.data(); };
  const int T = c.T_f, D = c.d_model, dc = c.d_context;
  const double beta = schedule_beta(c, eta);
  std::vector<float> ctx = {float(beta), float(std::sin(beta)), float(std::cos(beta))};
  ctx.insert(ctx.end(), context, context + dc);
  auto csl = [&](const std::string& name, const std::vector<float>& in, int I, int O) {
    std::vector<float> gate(O), shift(O), out(static_cast<size_t>(T) * O);
    csl_context(gate.data(), shift.data(), ctx.data(), p(name + "._hyper_gate.weight"),
                p(name + "._hyper_gate.bias"), p(name + "._hyper_bias.weight"), 3 + dc, O);
    csl_apply(out.data(), in.data(), p(name + "._layer.weight"), p(name + "._layer.bias"),
              gate.data(), shift.data(), T, I, O);
    return out;
  };
  std::vector<float> pe(static_cast<size_t>(T) * D), eps(static_cast<size_t>(M) * T * 2);
  sinusoidal_pe(pe.data(), T, D);
  for (int j = 0; j < M; ++j) {
    std::vector<float> yin(y + j * T * 2, y + (j + 1) * T * 2);
    std::vector<float> x = csl("denoiser.concat1", yin, 2, D), a(x.size()), f(x.size());
    for (size_t i = 0; i < x.size(); ++i) x[i] += pe[i];
    for (int l = 0; l < c.layers; ++l) {
      const std::string q = "denoiser.transformer.layers." + std::to_string(l);
      mha_forward(a.data(), nullptr, x.data(), x.data(), p(q + ".self_attn.in_proj_weight"),
                  p(q + ".self_attn.in_proj_bias"), p(q + ".self_attn.out_proj.weight"),
                  p(q + ".self_attn.out_proj.bias"), nullptr, 1, T, T, D, c.heads);
      for (size_t i = 0; i < x.size(); ++i) a[i] += x[i];
      layernorm_forward(x.data(), nullptr, nullptr, a.data(), p(q + ".norm1.weight"),
                        p(q + ".norm1.bias"), T, D);
      ffn_forward(f.data(), nullptr, x.data(), p(q + ".linear1.weight"), p(q + ".linear1.bias"),
                  p(q + ".linear2.weight"), p(q + ".linear2.bias"), T, D, c.ffn);
      for (size_t i = 0; i < x.size(); ++i) f[i] += x[i];
      layernorm_forward(x.data(), nullptr, nullptr, f.data(), p(q + ".norm2.weight"),
                        p(q + ".norm2.bias"), T, D);
    }
    const auto h3 = csl("denoiser.concat3", x, D, c.head_widths[0]);
    const auto h4 = csl("denoiser.concat4", h3, c.head_widths[0], c.head_widths[1]);
    const auto e = csl("denoiser.linear", h4, c.head_widths[1], 2);
    std::copy(e.begin(), e.end(), eps.begin() + j * T * 2);
  }
  return eps;
}

}  // namespace

TEST_CASE("param_specs: unique names and the documented shapes at the paper size") {
  const ModelConfig c = ModelConfig::paper();
  const auto specs = param_specs(c);
  std::set<std::string> names;
  std::map<std::string, std::vector<int64_t>> shape;
  for (const auto& s : specs) {
    REQUIRE(names.insert(s.name).second);
    REQUIRE(!s.meaning.empty());
    shape[s.name] = s.shape;
  }
  using V = std::vector<int64_t>;
  REQUIRE(shape.at("denoiser.concat1._layer.weight") == V{128, 2});
  REQUIRE(shape.at("denoiser.concat1._hyper_gate.weight") == V{128, 131});
  REQUIRE(shape.at("denoiser.concat1._hyper_bias.weight") == V{128, 131});
  REQUIRE(shape.count("denoiser.concat1._hyper_bias.bias") == 0);
  REQUIRE(shape.at("denoiser.transformer.layers.4.self_attn.in_proj_weight") == V{384, 128});
  REQUIRE(shape.at("denoiser.transformer.layers.4.linear1.weight") == V{512, 128});
  REQUIRE(shape.count("denoiser.transformer.layers.5.linear1.weight") == 0);
  REQUIRE(shape.at("denoiser.concat3._layer.weight") == V{64, 128});
  REQUIRE(shape.at("denoiser.concat4._layer.weight") == V{32, 64});
  REQUIRE(shape.at("denoiser.linear._layer.weight") == V{2, 32});
  REQUIRE(shape.at("encoder.temporal_pos") == V{9, 128});
  REQUIRE(shape.at("encoder.cls_token") == V{1, 128});
  REQUIRE(shape.at("encoder.aa.attn.in_proj_weight") == V{384, 128});
  REQUIRE(shape.at("encoder.temporal.layers.1.self_attn.out_proj.weight") == V{128, 128});
  REQUIRE(shape.at("scorer.attn.q_proj.weight") == V{128, 24 + 128});
  REQUIRE(shape.at("scorer.down.weight") == V{1, 128});
  REQUIRE(shape.at("scorer.down.bias") == V{1});
  REQUIRE(shape.count("encoder.lane_embed.vec.weight") == 0);
  ModelConfig map = c;
  map.use_map = true;
  std::set<std::string> map_names;
  for (const auto& s : param_specs(map)) map_names.insert(s.name);
  REQUIRE(map_names.count("encoder.lane_embed.vec.weight") == 1);
  REQUIRE(map_names.count("encoder.al.attn.in_proj_weight") == 1);
}

TEST_CASE("the constructor rejects a missing, misshapen, extra or non-finite tensor") {
  const ModelConfig c = ModelConfig::tiny();
  const TensorFile good = DiceModel::random(c, 1).weights();
  REQUIRE_NOTHROW(DiceModel(c, good));
  {
    TensorFile f = good;
    f.tensors.erase("denoiser.concat4._hyper_gate.bias");
    const std::string e = error_of([&] { DiceModel(c, f, "w.safetensors"); });
    REQUIRE(e.find("w.safetensors: tensor denoiser.concat4._hyper_gate.bias is missing") == 0);
  }
  {
    TensorFile f = good;
    f.tensors["denoiser.concat1._layer.weight"].shape = {64, 2};
    f.tensors["denoiser.concat1._layer.weight"].data.resize(128);
    const std::string e = error_of([&] { DiceModel(c, f, "w.safetensors"); });
    REQUIRE(e ==
            "w.safetensors: tensor denoiser.concat1._layer.weight has shape [64, 2], config "
            "expects [32, 2]; the file does not fit this config — re-run `dice train` or "
            "pass the matching --model");
  }
  {
    TensorFile f = good;
    f.tensors["denoiser.bonus"] = Tensor{{1}, {0.0f}};
    REQUIRE(error_of([&] { DiceModel(c, f); }).find("unexpected tensor denoiser.bonus") !=
            std::string::npos);
  }
  {
    TensorFile f = good;
    f.tensors["scorer.down.bias"].data[0] = std::nanf("");
    REQUIRE(error_of([&] { DiceModel(c, f); }).find("scorer.down.bias holds a non-finite") !=
            std::string::npos);
  }
  {
    TensorFile f = good;
    f.tensors["scorer.down.weight"].data.pop_back();
    REQUIRE(error_of([&] { DiceModel(c, f); }).find("scorer.down.weight holds") !=
            std::string::npos);
  }
  ModelConfig other = c;
  other.layers = 3;  // the file has two layers
  REQUIRE(error_of([&] { DiceModel(other, good); }).find("layers.2") != std::string::npos);
}

TEST_CASE("config JSON round-trips and rejects bad fields by name") {
  ModelConfig c = ModelConfig::tiny();
  c.use_map = true;
  c.data_scale = 2.5;
  c.head_widths = {12, 6};
  const ModelConfig back = ModelConfig::from_json_text(c.to_json_text(), "cfg");
  REQUIRE(back.to_json_text() == c.to_json_text());
  REQUIRE(back.use_map);
  REQUIRE(back.head_widths == std::vector<int>{12, 6});
  REQUIRE(back.data_scale == 2.5);
  REQUIRE(ModelConfig::from_json_text(ModelConfig::paper().to_json_text(), "p").d_model == 128);
  // scorer_offsets is optional (absent in files written before it existed) and round-trips.
  REQUIRE(c.to_json_text().find("scorer_offsets") == std::string::npos);
  ModelConfig o = c;
  o.scorer_offsets = true;
  REQUIRE(ModelConfig::from_json_text(o.to_json_text(), "cfg").scorer_offsets);
  REQUIRE(param_specs(o).size() == param_specs(c).size());

  auto edit = [&](const std::string& from, const std::string& to) {
    std::string t = c.to_json_text();
    const size_t at = t.find(from);
    REQUIRE(at != std::string::npos);
    t.replace(at, from.size(), to);
    return error_of([&] { ModelConfig::from_json_text(t, "cfg.json"); });
  };
  REQUIRE(edit("\"heads\": 2", "\"heads\": 3").find("\"heads\" (3) must divide \"d_model\"") !=
          std::string::npos);
  REQUIRE(edit("\"T_f\": 12", "\"T_f\": 0").find("\"T_f\"") != std::string::npos);
  REQUIRE(edit("\"d_model\": 32", "\"d_model\": \"32\"").find("\"d_model\"") != std::string::npos);
  REQUIRE(edit("\"beta_H\": 0.05", "\"beta_H\": 0.00001").find("\"beta_H\"") != std::string::npos);
  REQUIRE(edit("\"beta_1\": 0.0001", "\"beta_1\": 0").find("\"beta_1\"") != std::string::npos);
  REQUIRE(edit("\"data_scale\": 2.5", "\"data_scale\": -1").find("\"data_scale\"") !=
          std::string::npos);
  REQUIRE(edit("\"use_map\": true", "\"use_map\": 1").find("\"use_map\"") != std::string::npos);
  REQUIRE(edit("\"use_map\": true", "\"use_map\": true, \"scorer_offsets\": \"yes\"")
              .find("\"scorer_offsets\"") != std::string::npos);
  REQUIRE(edit("\"H\": 200", "\"H\": 200, \"extra\": 1").find("unknown field \"extra\"") !=
          std::string::npos);
  REQUIRE(edit("\"scorer_scale\": 5.0,", "").find("lacks field \"scorer_scale\"") !=
          std::string::npos);
  REQUIRE(error_of([] { ModelConfig::from_json_text("{", "cfg.json"); }).find("cfg.json") == 0);
}

TEST_CASE("scorer_design: absent reads as paper, residual round-trips, bad values are refused") {
  const ModelConfig c = ModelConfig::tiny();
  // Files written before the field existed have no "scorer_design": they are paper scorers.
  REQUIRE(c.to_json_text().find("scorer_design") == std::string::npos);
  REQUIRE(ModelConfig::from_json_text(c.to_json_text(), "old.json").scorer_design ==
          ScorerDesign::paper);
  ModelConfig r = c;
  r.scorer_design = ScorerDesign::residual;
  const std::string text = r.to_json_text();
  REQUIRE(text.find("\"scorer_design\": \"residual\"") != std::string::npos);
  const ModelConfig back = ModelConfig::from_json_text(text, "cfg");
  REQUIRE(back.scorer_design == ScorerDesign::residual);
  REQUIRE(back.to_json_text() == text);
  // The two designs have different tensors; the residual one has no eq. 9 projections.
  std::set<std::string> names;
  for (const auto& s : param_specs(r)) names.insert(s.name);
  REQUIRE(names.count("scorer.embed.weight"));
  REQUIRE(names.count("scorer.block.attn.in_proj_weight"));
  REQUIRE(!names.count("scorer.attn.q_proj.weight"));
  for (const auto& s : param_specs(r))
    if (s.name == "scorer.embed.weight") REQUIRE(s.shape[1] == scorer_input_width(r));
  REQUIRE(scorer_input_width(r) == 6 * c.T_f + kScorerScalarFeatures + c.d_context);

  auto with = [&](const std::string& field) {
    std::string t = c.to_json_text();
    t.replace(t.find("\"H\":"), 4, field + ", \"H\":");
    return error_of([&] { ModelConfig::from_json_text(t, "cfg.json"); });
  };
  REQUIRE(with("\"scorer_design\": \"paper\"").empty());
  REQUIRE(with("\"scorer_design\": \"resnet\"")
              .find("field \"scorer_design\" must be \"paper\" or \"residual\"") !=
          std::string::npos);
  REQUIRE(with("\"scorer_design\": 1").find("\"scorer_design\"") != std::string::npos);
  REQUIRE(with("\"scorer_design\": \"residual\", \"scorer_offsets\": true")
              .find("\"scorer_offsets\" applies to the paper scorer only") != std::string::npos);
  REQUIRE(error_of([] {
            parse_scorer_design("x", "--scorer-design");
          }).find("--scorer-design: expected \"paper\" or \"residual\"") == 0);
}

TEST_CASE("residual scorer inputs: positions, offsets, CV offsets, set and CV scalars, C") {
  ModelConfig c = ModelConfig::tiny();
  c.scorer_design = ScorerDesign::residual;
  c.T_f = 2;
  c.T_p = 3;
  c.d_context = 2;
  c.scorer_scale = 2.0;
  const int M = 2, in = scorer_input_width(c);
  // Candidate 0 is the CV extrapolation of a last step (1, 0); candidate 1 sits 2 m to its left.
  const std::vector<float> traj = {1, 0, 2, 0, 1, 2, 2, 2};
  const std::vector<float> history = {0, 0, 0.5f, 0, 1, 0};
  const std::vector<float> ctx = {7, -7};
  std::vector<float> rows(static_cast<size_t>(M) * in);
  scorer_input_rows(c, traj.data(), M, ctx.data(), history.data(), rows.data());
  const float* r0 = rows.data();
  const float* r1 = rows.data() + in;
  // positions / scale
  REQUIRE(r1[1] == Approx(1.0));
  // offsets from the mean (y mean 1): −1 m and +1 m, / scale
  REQUIRE(r0[4 + 1] == Approx(-0.5));
  REQUIRE(r1[4 + 1] == Approx(0.5));
  // offsets from the CV extrapolation (1, 0), (2, 0): zero for candidate 0, 2 m in y for 1
  for (int i = 0; i < 4; ++i) REQUIRE(r0[8 + i] == Approx(0.0).margin(1e-7));
  REQUIRE(r1[8 + 1] == Approx(1.0));
  REQUIRE(r1[8 + 3] == Approx(1.0));
  const int o = 6 * c.T_f;
  // mean ADE and endpoint distance to the other candidate: 2 m each, / scale
  REQUIRE(r0[o] == Approx(1.0));
  REQUIRE(r0[o + 1] == Approx(1.0));
  // densities exp(−d²/(2h²)) at h = 0.2, 0.4, 0.8 m for d = 2 m
  for (int b = 0; b < kScorerDensityCount; ++b) {
    const double h = kScorerDensityBandwidths[b] * c.scorer_scale;
    REQUIRE(r0[o + 2 + b] == Approx(std::exp(-0.5 * 4 / (h * h))).margin(1e-7));
  }
  // ADE / FDE to CV: 0 and 0 for candidate 0, 2 m and 2 m for candidate 1; CV travel 1·T_f m
  REQUIRE(r0[o + 5] == Approx(0.0).margin(1e-7));
  REQUIRE(r1[o + 5] == Approx(1.0));
  REQUIRE(r1[o + 6] == Approx(1.0));
  REQUIRE(r1[o + 7] == Approx(1.0));
  REQUIRE(r1[in - 2] == 7.0f);
  REQUIRE(r1[in - 1] == -7.0f);
  REQUIRE(error_of([&] {
            scorer_input_rows(c, traj.data(), M, ctx.data(), nullptr, rows.data());
          }).find("history") != std::string::npos);
}

TEST_CASE("schedule_beta is linear from beta_1 to beta_H") {
  const ModelConfig c = ModelConfig::paper();
  REQUIRE(schedule_beta(c, 1) == c.beta_1);
  REQUIRE(schedule_beta(c, c.H) == Approx(c.beta_H).epsilon(1e-15));
  REQUIRE(schedule_beta(c, 100) == Approx(1e-4 + (0.05 - 1e-4) * 99 / 199));
}

TEST_CASE("denoise equals a plain per-sample reference of the MID transformer") {
  for (ModelConfig c : {ModelConfig::tiny(), ModelConfig::paper()}) {
    if (c.d_model == 128) c.layers = 2;  // keep the reference quick
    const TensorFile w = perturbed_weights(c, 3);
    const DiceModel model(c, w);
    const int M = 13;
    const auto y = randn(M * c.T_f * 2, 1), ctx = randn(c.d_context, 2);
    std::vector<float> eps(y.size());
    model.denoise(y.data(), M, 37, ctx.data(), eps.data());
    const auto want = reference_denoise(c, w, y.data(), M, 37, ctx.data());
    for (size_t i = 0; i < eps.size(); ++i) REQUIRE(eps[i] == Approx(want[i]).margin(2e-4));
  }
}

TEST_CASE("denoise handles odd widths and a single future step (generic paths)") {
  ModelConfig c = ModelConfig::tiny();
  c.d_model = 30;
  c.heads = 3;  // head width 10: the generic attention path
  c.ffn = 23;
  c.head_widths = {7, 5};
  c.d_context = 9;
  c.enc_heads = 3;
  for (int T_f : {1, 5}) {
    c.T_f = T_f;
    const TensorFile w = perturbed_weights(c, 8);
    const DiceModel model(c, w);
    const int M = 23;
    const auto y = randn(M * c.T_f * 2, 30), ctx = randn(c.d_context, 31);
    std::vector<float> eps(y.size()), eps2(y.size());
    model.denoise(y.data(), M, 200, ctx.data(), eps.data(), 1);
    model.denoise(y.data(), M, 200, ctx.data(), eps2.data(), 2);
    REQUIRE(eps == eps2);
    const auto want = reference_denoise(c, w, y.data(), M, 200, ctx.data());
    for (size_t i = 0; i < eps.size(); ++i) REQUIRE(eps[i] == Approx(want[i]).margin(2e-4));
  }
}

TEST_CASE("denoise is deterministic and independent of the thread count and of batching") {
  const ModelConfig c = ModelConfig::tiny();
  const DiceModel model(c, perturbed_weights(c, 4));
  const int M = 37;  // several tiles and a partial one
  const auto y = randn(M * c.T_f * 2, 3), ctx = randn(c.d_context, 4);
  std::vector<float> one(y.size()), two(y.size()), again(y.size()), five(y.size());
  model.denoise(y.data(), M, 5, ctx.data(), one.data(), 1);
  model.denoise(y.data(), M, 5, ctx.data(), two.data(), 2);
  model.denoise(y.data(), M, 5, ctx.data(), five.data(), 5);
  model.denoise(y.data(), M, 5, ctx.data(), again.data(), 1);
  REQUIRE(one == two);  // bitwise
  REQUIRE(one == five);
  REQUIRE(one == again);
  for (int j = 0; j < M; ++j) {
    std::vector<float> alone(c.T_f * 2);
    model.denoise(y.data() + j * c.T_f * 2, 1, 5, ctx.data(), alone.data());
    for (int i = 0; i < c.T_f * 2; ++i)
      REQUIRE(alone[i] == Approx(one[j * c.T_f * 2 + i]).margin(1e-5));
  }
  std::vector<float> other(y.size());
  model.denoise(y.data(), M, 150, ctx.data(), other.data());
  REQUIRE(other != one);  // the step reaches the network through β
  const DiceModel same(c, perturbed_weights(c, 4));
  same.denoise(y.data(), M, 5, ctx.data(), other.data(), 2);
  REQUIRE(other == one);
  REQUIRE(error_of([&] { model.denoise(y.data(), M, 0, ctx.data(), other.data()); }).find("η") !=
          std::string::npos);
}

TEST_CASE("denoise_tile on a plan gives denoise()'s bits, tile by tile") {
  for (ModelConfig c : {ModelConfig::tiny(), ModelConfig::paper()}) {
    if (c.d_model == 128) c.layers = 2;
    const DiceModel model(c, perturbed_weights(c, 6));
    const int M = 37, tile = DiceModel::denoise_tile_samples();
    const auto y = randn(M * c.T_f * 2, 7), ctx = randn(c.d_context, 8);
    const std::vector<int> etas = {200, 5, 120};
    std::vector<Precision> precisions = {Precision::fp32};
    if (bf16_available()) precisions.push_back(Precision::bf16);
    for (Precision precision : precisions) {
      const DenoisePlan plan = model.plan_denoise(ctx.data(), etas, precision);
      REQUIRE(plan.steps() == 3);
      for (int k = 0; k < 3; ++k) {
        std::vector<float> want(y.size()), got(y.size(), -1.f);
        model.denoise(y.data(), M, etas[k], ctx.data(), want.data(), 2, precision);
        for (int s0 = 0; s0 < M; s0 += tile) {
          const size_t at = static_cast<size_t>(s0) * c.T_f * 2;
          model.denoise_tile(plan, k, y.data() + at, std::min(tile, M - s0), got.data() + at);
        }
        REQUIRE(got == want);
      }
    }
    const DenoisePlan plan = model.plan_denoise(ctx.data(), etas);
    std::vector<float> eps(y.size());
    REQUIRE(error_of([&] { model.denoise_tile(plan, 3, y.data(), 1, eps.data()); })
                .find("not in the plan") != std::string::npos);
    REQUIRE(error_of([&] { model.denoise_tile(plan, 0, y.data(), tile + 1, eps.data()); })
                .find("at most") != std::string::npos);
    REQUIRE(error_of([&] { model.plan_denoise(ctx.data(), {0}); }).find("η") != std::string::npos);
    const DiceModel other(c, perturbed_weights(c, 9));
    REQUIRE(error_of([&] { other.denoise_tile(plan, 0, y.data(), 1, eps.data()); })
                .find("another model") != std::string::npos);
  }
}

TEST_CASE("encode is invariant to neighbour order and changes when neighbours change") {
  for (bool use_map : {false, true}) {
    ModelConfig c = ModelConfig::tiny();
    c.use_map = use_map;
    const DiceModel model(c, perturbed_weights(c, 5));
    ModelInput in = make_input(c, 4, 10);
    if (use_map) {
      in.L = 3;
      in.lane_vec = Mat::Random(3, 2);
      in.lane_rel = Mat::Random(3, 2);
    }
    std::vector<float> a(c.d_context), b(c.d_context);
    model.encode(in, a.data());
    for (float v : a) REQUIRE(std::isfinite(v));
    // Reverse the neighbour order.
    ModelInput perm = in;
    for (int n = 0; n < in.N; ++n)
      for (int t = 0; t < c.T_p; ++t) {
        const int from = (in.N - 1 - n) * c.T_p + t, to = n * c.T_p + t;
        perm.nbr_disp.row(to) = in.nbr_disp.row(from);
        perm.nbr_rel.row(to) = in.nbr_rel.row(from);
        perm.nbr_valid[to] = in.nbr_valid[from];
      }
    model.encode(perm, b.data());
    for (int i = 0; i < c.d_context; ++i) REQUIRE(b[i] == Approx(a[i]).margin(1e-5));
    ModelInput moved = in;
    moved.nbr_rel(5, 0) += 1.0f;
    model.encode(moved, b.data());
    REQUIRE(b != a);
    // A neighbour never observed counts as absent.
    ModelInput ghost = in;
    ghost.N = 5;
    ghost.nbr_disp.conservativeResize(5 * c.T_p, 2);
    ghost.nbr_rel.conservativeResize(5 * c.T_p, 2);
    ghost.nbr_disp.bottomRows(c.T_p).setConstant(3.0f);
    ghost.nbr_rel.bottomRows(c.T_p).setConstant(-2.0f);
    ghost.nbr_valid.resize(5 * c.T_p, 0);
    model.encode(ghost, b.data());
    for (int i = 0; i < c.d_context; ++i) REQUIRE(b[i] == Approx(a[i]).margin(1e-5));
    ModelInput alone = make_input(c, 0, 10);
    if (use_map) {
      alone.L = 0;
    }
    model.encode(alone, b.data());
    for (float v : b) REQUIRE(std::isfinite(v));
    ModelInput wrong = in;
    wrong.nbr_valid.pop_back();
    REQUIRE(error_of([&] { model.encode(wrong, b.data()); }).find("nbr_valid") !=
            std::string::npos);
  }
}

TEST_CASE("score gives one raw score per candidate, permutation-equivariant") {
  ModelConfig c = ModelConfig::tiny();
  c.scorer_design = GENERATE(ScorerDesign::paper, ScorerDesign::residual);
  INFO("scorer_design " << scorer_design_name(c.scorer_design));
  const DiceModel model(c, perturbed_weights(c, 6));
  const int M = 9;
  const auto traj = randn(M * c.T_f * 2, 20, 3.0f), ctx = randn(c.d_context, 21),
             hist = randn(c.T_p * 2, 22, 0.5f);
  std::vector<float> s(M), sr(M), traj_rev(traj.size());
  model.score(traj.data(), M, ctx.data(), hist.data(), s.data());
  for (int j = 0; j < M; ++j)
    std::copy_n(traj.data() + (M - 1 - j) * c.T_f * 2, c.T_f * 2, traj_rev.data() + j * c.T_f * 2);
  model.score(traj_rev.data(), M, ctx.data(), hist.data(), sr.data());
  for (int j = 0; j < M; ++j) REQUIRE(sr[j] == Approx(s[M - 1 - j]).margin(1e-5));
  REQUIRE(s[0] != s[1]);
  if (c.scorer_design == ScorerDesign::paper) {
    // The paper scorer reads no history: the short form gives the same scores.
    std::vector<float> s4(M);
    model.score(traj.data(), M, ctx.data(), s4.data());
    REQUIRE(s4 == s);
  } else {
    REQUIRE(error_of([&] { model.score(traj.data(), M, ctx.data(), s.data()); }).find("history") !=
            std::string::npos);
    // The CV features make the history matter.
    const auto other = randn(c.T_p * 2, 23, 0.5f);
    std::vector<float> s2(M);
    model.score(traj.data(), M, ctx.data(), other.data(), s2.data());
    REQUIRE(s2 != s);
  }
}

TEST_CASE("score_with_attention: heads×M×M softmax rows, the same scores as score()") {
  ModelConfig c = ModelConfig::tiny();
  c.scorer_design = GENERATE(ScorerDesign::paper, ScorerDesign::residual);
  INFO("scorer_design " << scorer_design_name(c.scorer_design));
  const DiceModel model(c, perturbed_weights(c, 7));
  REQUIRE(model.scorer_heads() == c.scorer_heads);
  const int M = 11, h = model.scorer_heads();
  const auto traj = randn(M * c.T_f * 2, 30, 3.0f), ctx = randn(c.d_context, 31),
             hist = randn(c.T_p * 2, 32, 0.5f);
  std::vector<float> s(M), sa(M), attn;
  model.score(traj.data(), M, ctx.data(), hist.data(), s.data());
  model.score_with_attention(traj.data(), M, ctx.data(), hist.data(), sa.data(), &attn);
  REQUIRE(sa == s);
  REQUIRE(attn.size() == static_cast<size_t>(h) * M * M);
  double spread = 0;
  for (int r = 0; r < h * M; ++r) {
    double sum = 0;
    for (int j = 0; j < M; ++j) {
      const float w = attn[static_cast<size_t>(r) * M + j];
      REQUIRE(w >= 0.0f);
      sum += w;
      spread = std::max(spread, std::abs(w - 1.0 / M));
    }
    REQUIRE(sum == Approx(1.0).epsilon(1e-5));
  }
  // Perturbed weights give non-uniform attention (rows that merely sum to 1 could be 1/M).
  REQUIRE(spread > 1e-3);
  // A null output is allowed; M = 0 gives an empty map.
  model.score_with_attention(traj.data(), M, ctx.data(), hist.data(), sa.data(), nullptr);
  REQUIRE(sa == s);
  model.score_with_attention(traj.data(), 0, ctx.data(), hist.data(), sa.data(), &attn);
  REQUIRE(attn.empty());
}

TEST_CASE("flop counts grow linearly in M for the denoiser") {
  const ModelConfig c = ModelConfig::paper();
  REQUIRE(denoiser_flops(c, 200) == Approx(2 * denoiser_flops(c, 100)));
  REQUIRE(denoiser_flops(c, 100) == Approx(2.42e9).epsilon(0.01));
  REQUIRE(encoder_flops(c, 5, 0) > encoder_flops(c, 0, 0));
  REQUIRE(scorer_flops(c, 20) > 0);
}

// Hidden ([.doc]): prints the tensor table of docs/model.md, `dice_tests "[doc]"` to refresh it.
TEST_CASE("print the parameter table of the paper config", "[.doc]") {
  ModelConfig c = ModelConfig::paper();
  c.use_map = true;
  int64_t total = 0;
  for (const auto& s : param_specs(c)) {
    std::string shape = "[";
    int64_t n = 1;
    for (size_t i = 0; i < s.shape.size(); ++i) {
      shape += (i ? ", " : "") + std::to_string(s.shape[i]);
      n *= s.shape[i];
    }
    total += n;
    const char* init[] = {"xavier", "0", "1", "N(0, 0.02)"};
    std::printf("| `%s` | %s] | %s | %s |\n", s.name.c_str(), shape.c_str(), s.meaning.c_str(),
                init[static_cast<int>(s.init)]);
  }
  std::printf("total %lld\n", static_cast<long long>(total));
}
