// The DICE network (docs/model.md). Dimension letters: M samples, T_p history / T_f future
// steps, N neighbours, L lane segments, D denoiser width, dc context width, F feed-forward
// width, R token rows of one tile (S samples × T_f).
#include "core/model/model.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>

#include "core/base/rng.h"
#include "core/io/json_strict.h"
#include "core/model/nn.h"
#include "core/model/nn_bf16.h"

namespace dice {

namespace {

using json = nlohmann::ordered_json;

// The denoiser runs its samples in tiles of this many: the workspace is sized to one tile
// (so it never depends on M), the activations of a tile stay in L2, and since threads take
// whole tiles, every GEMM sees the same row count whatever the thread count.
constexpr int kTileSamples = 10;

std::string shape_text(const std::vector<int64_t>& shape) {
  std::string s = "[";
  for (size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
  return s + "]";
}

}  // namespace

// ---------------------------------------------------------------- config

const char* scorer_design_name(ScorerDesign d) {
  return d == ScorerDesign::residual ? "residual" : "paper";
}

ScorerDesign parse_scorer_design(const std::string& name, const std::string& what) {
  if (name == "paper") return ScorerDesign::paper;
  if (name == "residual") return ScorerDesign::residual;
  fail(what + ": expected \"paper\" or \"residual\" (got \"" + printable(name, 40) + "\")");
}

std::string ModelConfig::to_json_text() const {
  json j;
  j["name"] = name;
  j["T_p"] = T_p;
  j["T_f"] = T_f;
  j["dt"] = dt;
  j["data_scale"] = data_scale;
  j["neighbour_radius"] = neighbour_radius;
  j["d_context"] = d_context;
  j["enc_heads"] = enc_heads;
  j["enc_ffn"] = enc_ffn;
  j["enc_temporal_layers"] = enc_temporal_layers;
  j["use_map"] = use_map;
  j["d_model"] = d_model;
  j["heads"] = heads;
  j["ffn"] = ffn;
  j["layers"] = layers;
  j["head_widths"] = head_widths;
  j["scorer_d"] = scorer_d;
  j["scorer_heads"] = scorer_heads;
  j["scorer_ffn"] = scorer_ffn;
  j["scorer_scale"] = scorer_scale;
  if (scorer_offsets) j["scorer_offsets"] = true;  // absent = the paper's inputs (older files)
  // Absent = paper, so files written before the field existed read as what they are.
  if (scorer_design != ScorerDesign::paper) j["scorer_design"] = scorer_design_name(scorer_design);
  j["H"] = H;
  j["beta_1"] = beta_1;
  j["beta_H"] = beta_H;
  j["dropout"] = dropout;
  j["lambda"] = lambda;
  j["tau"] = tau;
  return j.dump(2);
}

ModelConfig ModelConfig::from_json_text(const std::string& text, const std::string& source_name) {
  const json j = parse_json_strict(text, source_name + ": model config");
  if (!j.is_object()) fail(source_name + ": model config must be a JSON object");
  ModelConfig c;
  std::set<std::string> seen;
  auto field = [&](const char* key) -> const json& {
    seen.insert(key);
    if (!j.contains(key)) fail(source_name + ": model config lacks field \"" + key + "\"");
    return j.at(key);
  };
  auto bad = [&](const char* key, const std::string& expected) {
    fail(source_name + ": model config field \"" + key + "\" must be " + expected + " (got " +
         json_snippet(j.at(key)) + ")");
  };
  // The upper bounds keep a hostile config from sizing gigabyte buffers before any tensor is
  // checked against it (docs/limits.md).
  auto get_int = [&](const char* key, int lo, int hi = 1000000) {
    const json& v = field(key);
    if (!v.is_number_integer() || v.get<int64_t>() < lo || v.get<int64_t>() > hi)
      bad(key, "an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
    return v.get<int>();
  };
  auto get_real = [&](const char* key, double lo, double hi, bool lo_open, bool hi_open,
                      const std::string& range) {
    const json& v = field(key);
    if (!v.is_number()) bad(key, "a number " + range);
    const double x = v.get<double>();
    if (!std::isfinite(x) || (lo_open ? x <= lo : x < lo) || (hi_open ? x >= hi : x > hi))
      bad(key, "a number " + range);
    return x;
  };
  const double inf = INFINITY;
  {
    const json& v = field("name");
    if (!v.is_string() || v.get<std::string>().empty()) bad("name", "a non-empty string");
    c.name = v.get<std::string>();
  }
  c.T_p = get_int("T_p", 1, 1000);
  c.T_f = get_int("T_f", 1, 1000);
  c.dt = get_real("dt", 0, inf, true, true, "> 0");
  c.data_scale = get_real("data_scale", 0, inf, true, true, "> 0");
  c.neighbour_radius = get_real("neighbour_radius", 0, inf, true, true, "> 0");
  c.d_context = get_int("d_context", 1, 65536);
  c.enc_heads = get_int("enc_heads", 1, 1024);
  c.enc_ffn = get_int("enc_ffn", 1, 65536);
  c.enc_temporal_layers = get_int("enc_temporal_layers", 0, 1000);
  {
    const json& v = field("use_map");
    if (!v.is_boolean()) bad("use_map", "true or false");
    c.use_map = v.get<bool>();
  }
  c.d_model = get_int("d_model", 1, 65536);
  c.heads = get_int("heads", 1, 1024);
  c.ffn = get_int("ffn", 1, 65536);
  c.layers = get_int("layers", 0, 1000);
  {
    const json& v = field("head_widths");
    if (!v.is_array() || v.size() != 2 || !v[0].is_number_integer() || !v[1].is_number_integer() ||
        v[0].get<int64_t>() < 1 || v[1].get<int64_t>() < 1 || v[0].get<int64_t>() > 1000000 ||
        v[1].get<int64_t>() > 1000000)
      bad("head_widths", "two positive integers (widths of concat3 and concat4)");
    c.head_widths = {v[0].get<int>(), v[1].get<int>()};
  }
  c.scorer_d = get_int("scorer_d", 1, 65536);
  c.scorer_heads = get_int("scorer_heads", 1, 1024);
  c.scorer_ffn = get_int("scorer_ffn", 1, 65536);
  c.scorer_scale = get_real("scorer_scale", 0, inf, true, true, "> 0");
  if (j.contains("scorer_offsets")) {
    const json& v = field("scorer_offsets");
    if (!v.is_boolean()) bad("scorer_offsets", "true or false");
    c.scorer_offsets = v.get<bool>();
  }
  if (j.contains("scorer_design")) {
    const json& v = field("scorer_design");
    if (!v.is_string() || (v.get<std::string>() != "paper" && v.get<std::string>() != "residual"))
      bad("scorer_design", "\"paper\" or \"residual\"");
    c.scorer_design = parse_scorer_design(v.get<std::string>(), "scorer_design");
    // The residual design always reads the offsets; the flag would suggest a choice it lacks.
    if (c.scorer_design == ScorerDesign::residual && c.scorer_offsets)
      fail(source_name +
           ": model config field \"scorer_offsets\" applies to the paper scorer only (the "
           "residual design always reads the offsets); remove it or set scorer_design \"paper\"");
  }
  c.H = get_int("H", 1, 100000);
  c.beta_1 = get_real("beta_1", 0, 1, true, true, "in (0, 1)");
  c.beta_H = get_real("beta_H", 0, 1, true, true, "in (0, 1)");
  if (c.beta_H < c.beta_1) bad("beta_H", "≥ beta_1 (" + std::to_string(c.beta_1) + ")");
  c.dropout = get_real("dropout", 0, 1, false, true, "in [0, 1)");
  c.lambda = get_real("lambda", 0, inf, false, true, "≥ 0");
  c.tau = get_real("tau", 0, inf, true, true, "> 0");
  auto divides = [&](const char* width_key, int width, const char* heads_key, int h) {
    if (width % h != 0)
      fail(source_name + ": model config field \"" + heads_key + "\" (" + std::to_string(h) +
           ") must divide \"" + width_key + "\" (" + std::to_string(width) + ")");
  };
  divides("d_context", c.d_context, "enc_heads", c.enc_heads);
  divides("d_model", c.d_model, "heads", c.heads);
  divides("scorer_d", c.scorer_d, "scorer_heads", c.scorer_heads);
  // Each width is bounded on its own above; their products are what allocates.
  int64_t parameters = 0;
  for (const ParamSpec& spec : param_specs(c)) {
    int64_t n = 1;
    for (int64_t d : spec.shape) n *= d;
    parameters += n;
  }
  if (parameters > kMaxModelParameters)
    fail(source_name + ": model config asks for " + std::to_string(parameters) +
         " parameters, more than the " + std::to_string(kMaxModelParameters) +
         " (1 GiB of float32) dice loads; reduce d_model, ffn, layers or the other widths");
  for (auto it = j.begin(); it != j.end(); ++it)
    if (!seen.count(it.key()))
      fail(source_name + ": model config has unknown field \"" + printable(it.key(), 40) + "\"");
  return c;
}

ModelConfig ModelConfig::paper() { return ModelConfig{}; }

ModelConfig ModelConfig::tiny() {
  ModelConfig c;
  c.name = "dice-tiny";
  c.d_context = 32;
  c.enc_heads = 2;
  c.enc_ffn = 64;
  c.enc_temporal_layers = 1;
  c.d_model = 32;
  c.heads = 2;
  c.ffn = 64;
  c.layers = 2;
  c.head_widths = {16, 8};
  c.scorer_d = 32;
  c.scorer_heads = 2;
  c.scorer_ffn = 64;
  return c;
}

double schedule_beta(const ModelConfig& config, int eta) {
  if (config.H == 1) return config.beta_1;
  return config.beta_1 + (config.beta_H - config.beta_1) * (eta - 1) / (config.H - 1);
}

// ---------------------------------------------------------------- parameters

namespace {

struct SpecBuilder {
  std::vector<ParamSpec> specs;
  void add(const std::string& name, std::vector<int64_t> shape, const std::string& meaning,
           ParamSpec::Init init) {
    specs.push_back({name, std::move(shape), meaning, init});
  }
  void linear(const std::string& name, int out, int in, const std::string& meaning,
              bool bias = true) {
    add(name + ".weight", {out, in}, meaning + " weight", ParamSpec::Init::xavier);
    if (bias) add(name + ".bias", {out}, meaning + " bias", ParamSpec::Init::zeros);
  }
  void norm(const std::string& name, int d, const std::string& meaning) {
    add(name + ".weight", {d}, meaning + " LayerNorm gain", ParamSpec::Init::ones);
    add(name + ".bias", {d}, meaning + " LayerNorm shift", ParamSpec::Init::zeros);
  }
  void mha(const std::string& name, int d, const std::string& meaning) {
    add(name + ".in_proj_weight", {3 * d, d}, meaning + " q/k/v projections (rows q, k, v)",
        ParamSpec::Init::xavier);
    add(name + ".in_proj_bias", {3 * d}, meaning + " q/k/v biases", ParamSpec::Init::zeros);
    linear(name + ".out_proj", d, d, meaning + " output projection");
  }
  // Pre-LN block: x + MHA(LN1 x, ...), then x + FFN(LN2 x).
  void block(const std::string& p, const std::string& attn, int d, int f, const std::string& what) {
    norm(p + ".norm1", d, what + " pre-attention");
    mha(p + "." + attn, d, what + " attention");
    norm(p + ".norm2", d, what + " pre-FFN");
    linear(p + ".linear1", f, d, what + " FFN first");
    linear(p + ".linear2", d, f, what + " FFN second");
  }
  void two_input_embed(const std::string& p, const std::string& a, const std::string& b, int dc,
                       const std::string& what) {
    linear(p + "." + a, dc, 2, what + " first input");
    linear(p + "." + b, dc, 2, what + " second input");
    norm(p + ".out.0", dc, what + " after the sum");
    linear(p + ".out.2", dc, dc, what + " output");
    norm(p + ".out.3", dc, what + " output");
  }
  void csl(const std::string& p, int out, int in, int ctx, const std::string& what) {
    linear(p + "._layer", out, in, what + " main linear");
    linear(p + "._hyper_gate", out, ctx, what + " context gate (sigmoid)");
    linear(p + "._hyper_bias", out, ctx, what + " context shift", false);
  }
};

}  // namespace

std::vector<ParamSpec> param_specs(const ModelConfig& c) {
  SpecBuilder s;
  const int dc = c.d_context, D = c.d_model;
  s.linear("encoder.center_embed.0", dc, 2, "encoder: target displacement embedding, first");
  s.norm("encoder.center_embed.1", dc, "encoder: target embedding");
  s.linear("encoder.center_embed.3", dc, dc, "encoder: target embedding, second");
  s.norm("encoder.center_embed.4", dc, "encoder: target embedding output");
  s.two_input_embed("encoder.nbr_embed", "disp", "rel", dc,
                    "encoder: neighbour embedding (displacement, relative position)");
  s.block("encoder.aa", "attn", dc, c.enc_ffn, "encoder agent–agent");
  s.add("encoder.cls_token", {1, dc}, "encoder: learned summary token appended after the history",
        ParamSpec::Init::normal002);
  s.add("encoder.temporal_pos", {c.T_p + 1, dc},
        "encoder: learned position embedding of the T_p steps and the CLS token",
        ParamSpec::Init::normal002);
  for (int i = 0; i < c.enc_temporal_layers; ++i)
    s.block("encoder.temporal.layers." + std::to_string(i), "self_attn", dc, c.enc_ffn,
            "encoder temporal layer " + std::to_string(i));
  s.norm("encoder.temporal_norm", dc, "encoder: final temporal");
  if (c.use_map) {
    s.two_input_embed("encoder.lane_embed", "vec", "rel", dc,
                      "encoder: lane embedding (segment vector, start − agent)");
    s.block("encoder.al", "attn", dc, c.enc_ffn, "encoder agent–lane");
  }
  const int ctx = 3 + dc;
  s.csl("denoiser.concat1", D, 2, ctx, "denoiser: input CSL 2→D");
  for (int i = 0; i < c.layers; ++i) {
    const std::string p = "denoiser.transformer.layers." + std::to_string(i);
    const std::string what = "denoiser layer " + std::to_string(i);
    s.mha(p + ".self_attn", D, what + " self-attention");
    s.linear(p + ".linear1", c.ffn, D, what + " FFN first");
    s.linear(p + ".linear2", D, c.ffn, what + " FFN second");
    s.norm(p + ".norm1", D, what + " post-attention");
    s.norm(p + ".norm2", D, what + " post-FFN");
  }
  s.csl("denoiser.concat3", c.head_widths[0], D, ctx, "denoiser: head CSL D→w0");
  s.csl("denoiser.concat4", c.head_widths[1], c.head_widths[0], ctx, "denoiser: head CSL w0→w1");
  s.csl("denoiser.linear", 2, c.head_widths[1], ctx, "denoiser: output CSL w1→2 (ε̂)");
  const int sin = scorer_input_width(c);
  if (c.scorer_design == ScorerDesign::residual) {
    const int d = c.scorer_d;
    s.linear("scorer.embed", d, sin,
             "scorer: input embedding of [τ̂, τ̂ − mean τ̂, τ̂ − CV, set and CV scalars, C]");
    s.block("scorer.block", "attn", d, c.scorer_ffn, "scorer block");
    s.norm("scorer.norm", d, "scorer: final");
    s.linear("scorer.head", 1, d, "scorer: head to one raw score");
    return s.specs;
  }
  for (const char* p : {"q_proj", "k_proj", "v_proj"})
    s.linear(std::string("scorer.attn.") + p, c.scorer_d, sin,
             std::string("scorer: ") + p[0] +
                 (c.scorer_offsets ? " projection of [τ̂/scale, (τ̂ − mean τ̂)/scale, C]"
                                   : " projection of [τ̂/scale, C]"));
  s.linear("scorer.attn.out_proj", c.scorer_d, c.scorer_d, "scorer: attention output");
  s.linear("scorer.mlp.0", c.scorer_ffn, c.scorer_d, "scorer: residual MLP first");
  s.linear("scorer.mlp.2", c.scorer_d, c.scorer_ffn, "scorer: residual MLP second");
  s.linear("scorer.down", 1, c.scorer_d, "scorer: W_down to one raw score");
  return s.specs;
}

// ---------------------------------------------------------------- cost

double denoiser_flops(const ModelConfig& c, int M) {
  const double R = static_cast<double>(M) * c.T_f, D = c.d_model, F = c.ffn;
  const double w0 = c.head_widths[0], w1 = c.head_widths[1];
  const double per_layer = R * (3 * D * D + D * D + 2 * D * F) + 2.0 * M * c.T_f * c.T_f * D;
  return 2 * (R * (2 * D + D * w0 + w0 * w1 + w1 * 2) + c.layers * per_layer);
}

double encoder_flops(const ModelConfig& c, int N, int L) {
  const double dc = c.d_context, F = c.enc_ffn, Tp = c.T_p;
  const double embed = (Tp + N * Tp) * (2 * dc + dc * dc) + N * Tp * 2 * dc;
  const double aa =
      Tp * (dc * dc + 2 * dc * dc + 2 * N * dc + dc * dc + 2 * dc * F) + N * Tp * 2 * dc * dc;
  const double T = Tp + 1;
  const double temporal = c.enc_temporal_layers * (T * (4 * dc * dc + 2 * dc * F) + 2 * T * T * dc);
  double lanes = 0;
  if (c.use_map)
    lanes = L * (2 * 2 * dc + dc * dc + 2 * dc * dc) + 4 * dc * dc + 2 * L * dc + 2 * dc * F;
  return 2 * (embed + aa + temporal + lanes);
}

double scorer_flops(const ModelConfig& c, int M) {
  const double in = scorer_input_width(c), d = c.scorer_d, f = c.scorer_ffn;
  if (c.scorer_design == ScorerDesign::residual)
    return 2 * (M * (in * d + 4 * d * d + 2 * d * f + d) + 2.0 * M * M * d);
  return 2 * (M * (3 * in * d + d * d + 2 * d * f + d) + 2.0 * M * M * d);
}

// ---------------------------------------------------------------- scorer inputs

void scorer_input_rows(const ModelConfig& c, const float* traj, int M, const float* context,
                       const float* history, float* rows) {
  const int T = c.T_f, T2 = 2 * T, in = scorer_input_width(c);
  const bool residual = c.scorer_design == ScorerDesign::residual;
  if (residual && !history)
    fail(
        "scorer inputs: the residual scorer reads the agent's history (constant-velocity "
        "features); none was given");
  const float inv = static_cast<float>(1.0 / c.scorer_scale);
  const bool offsets = residual || c.scorer_offsets;
  std::vector<float> mean(offsets ? T2 : 0, 0.f);
  if (offsets && M > 0) {
    for (int j = 0; j < M; ++j)
      for (int i = 0; i < T2; ++i) mean[i] += traj[static_cast<size_t>(j) * T2 + i];
    for (float& m : mean) m /= static_cast<float>(M);
  }
  // Constant velocity: the last history displacement repeated, so step t sits at t·x_last.
  std::vector<float> cv(residual ? T2 : 0);
  float cv_travel = 0;
  if (residual) {
    const float vx = history[2 * (c.T_p - 1)], vy = history[2 * (c.T_p - 1) + 1];
    for (int t = 0; t < T; ++t) {
      cv[2 * t] = static_cast<float>(t + 1) * vx;
      cv[2 * t + 1] = static_cast<float>(t + 1) * vy;
    }
    cv_travel = std::sqrt(vx * vx + vy * vy) * static_cast<float>(T) * inv;
  }
  auto point_dist = [](const float* a, const float* b) {
    const float dx = a[0] - b[0], dy = a[1] - b[1];
    return std::sqrt(dx * dx + dy * dy);
  };
  for (int j = 0; j < M; ++j) {
    float* row = rows + static_cast<size_t>(j) * in;
    const float* t = traj + static_cast<size_t>(j) * T2;
    int o = 0;
    for (int i = 0; i < T2; ++i) row[o++] = t[i] * inv;
    if (offsets)
      for (int i = 0; i < T2; ++i) row[o++] = (t[i] - mean[i]) * inv;
    if (residual) {
      for (int i = 0; i < T2; ++i) row[o++] = (t[i] - cv[i]) * inv;
      // Set features: how typical this sample is among the others (mean ADE, mean endpoint
      // distance, endpoint kernel densities), the quantities centrality ranks by.
      float ade_sum = 0, end_sum = 0;
      float dens[kScorerDensityCount] = {};
      const float* end_j = t + T2 - 2;
      for (int k = 0; k < M; ++k) {
        if (k == j) continue;
        const float* u = traj + static_cast<size_t>(k) * T2;
        float ade = 0;
        for (int s = 0; s < T; ++s) ade += point_dist(t + 2 * s, u + 2 * s);
        ade_sum += ade / static_cast<float>(T);
        const float e = point_dist(end_j, u + T2 - 2);
        end_sum += e;
        for (int b = 0; b < kScorerDensityCount; ++b) {
          const float h = static_cast<float>(kScorerDensityBandwidths[b] * c.scorer_scale);
          dens[b] += std::exp(-0.5f * (e * e) / (h * h));
        }
      }
      const float others = M > 1 ? 1.f / static_cast<float>(M - 1) : 0.f;
      row[o++] = ade_sum * others * inv;
      row[o++] = end_sum * others * inv;
      for (int b = 0; b < kScorerDensityCount; ++b) row[o++] = dens[b] * others;
      float cv_ade = 0;
      for (int s = 0; s < T; ++s) cv_ade += point_dist(t + 2 * s, cv.data() + 2 * s);
      row[o++] = cv_ade / static_cast<float>(T) * inv;
      row[o++] = point_dist(end_j, cv.data() + T2 - 2) * inv;
      row[o++] = cv_travel;
    }
    for (int i = 0; i < c.d_context; ++i) row[o++] = context[i];
  }
}

// ---------------------------------------------------------------- model

struct DenoiserWorkspace {
  std::vector<float> x, qkv, attn, tmp, hidden, head3, head4;
  // The bf16 path's GEMM inputs: x and attn rounded, the FFN hidden written as bf16 directly.
  std::vector<uint16_t> xb, attnb, hiddenb;
  void reserve(const ModelConfig& c, Precision precision) {
    const size_t R = static_cast<size_t>(kTileSamples) * c.T_f;
    auto grow = [](std::vector<float>& v, size_t n) {
      if (v.size() < n) v.resize(n);
    };
    grow(x, R * c.d_model);
    grow(qkv, R * 3 * c.d_model);
    grow(attn, R * c.d_model);
    grow(tmp, R * c.d_model);
    grow(hidden, R * c.ffn);
    grow(head3, R * c.head_widths[0]);
    grow(head4, R * c.head_widths[1]);
    if (precision == Precision::bf16) {
      auto grow_b = [](std::vector<uint16_t>& v, size_t n) {
        if (v.size() < n) v.resize(n);
      };
      grow_b(xb, R * bf16_row_width(c.d_model));
      grow_b(attnb, R * bf16_row_width(c.d_model));
      grow_b(hiddenb, R * bf16_row_width(c.ffn));
    }
  }
};

struct CslPacked {
  PackedLinear layer;
  const float *gate_w, *gate_b, *shift_w;
};

struct DenoiserLayer {
  PackedLinear qkv, out, lin1, lin2;
  const float *n1w, *n1b, *n2w, *n2b;
};

// The four GEMMs of a transformer layer in bf16. The CSL layers stay fp32: concat1 reads the
// 2-wide noisy sample, the last writes ε̂ itself, and together they are about 1 % of the FLOPs.
struct DenoiserLayerBf16 {
  PackedLinearBf16 qkv, out, lin1, lin2;
};

namespace {
// The packed and looked-up weights; DiceModel::Impl is this (a named type the helpers below can
// take, since Impl itself is private to DiceModel).
struct Network {
  const TensorFile* weights = nullptr;
  CslPacked concat1, concat3, concat4, out;
  std::vector<DenoiserLayer> layers;
  std::vector<float> pe_tile;  // kTileSamples·T_f × D: the PE table repeated for each sample

  const float* p(const std::string& name) const { return weights->tensors.at(name).data.data(); }

  // Made on the first bf16 call (most runs never ask for it), from the fp32 packs' [O, I] copies;
  // call_once makes concurrent first calls (eval's agent threads) safe.
  const std::vector<DenoiserLayerBf16>& bf16_layers() const {
    std::call_once(bf16_once, [this] {
      auto pack = [](const PackedLinear& l) {
        return pack_linear_bf16(l.weight.data(), l.bias.data(), l.I, l.O);
      };
      for (const DenoiserLayer& l : layers)
        bf16_packed.push_back({pack(l.qkv), pack(l.out), pack(l.lin1), pack(l.lin2)});
    });
    return bf16_packed;
  }

 private:
  mutable std::once_flag bf16_once;
  mutable std::vector<DenoiserLayerBf16> bf16_packed;
};
}  // namespace

struct DiceModel::Impl : Network {};

namespace {

PackedLinear pack_named(const TensorFile& w, const std::string& name, bool bias) {
  const Tensor& t = w.tensors.at(name + ".weight");
  return pack_linear(t.data.data(), bias ? w.tensors.at(name + ".bias").data.data() : nullptr,
                     static_cast<int>(t.shape[1]), static_cast<int>(t.shape[0]));
}

CslPacked pack_csl(const TensorFile& w, const std::string& p) {
  return {pack_named(w, p + "._layer", true), w.tensors.at(p + "._hyper_gate.weight").data.data(),
          w.tensors.at(p + "._hyper_gate.bias").data.data(),
          w.tensors.at(p + "._hyper_bias.weight").data.data()};
}

}  // namespace

DiceModel::DiceModel(const ModelConfig& config, TensorFile weights, const std::string& source_name)
    : config_(config), weights_(std::move(weights)), impl_(std::make_unique<Impl>()) {
  const std::string advice =
      "; the file does not fit this config — re-run `dice train` or pass the matching --model";
  const auto specs = param_specs(config_);
  std::set<std::string> expected;
  for (const ParamSpec& s : specs) {
    expected.insert(s.name);
    auto it = weights_.tensors.find(s.name);
    if (it == weights_.tensors.end())
      fail(source_name + ": tensor " + s.name + " is missing (config expects " +
           shape_text(s.shape) + ", " + s.meaning + ")" + advice);
    const Tensor& t = it->second;
    if (t.shape != s.shape)
      fail(source_name + ": tensor " + s.name + " has shape " + shape_text(t.shape) +
           ", config expects " + shape_text(s.shape) + advice);
    int64_t n = 1;
    for (int64_t d : s.shape) n *= d;
    if (static_cast<int64_t>(t.data.size()) != n)
      fail(source_name + ": tensor " + s.name + " holds " + std::to_string(t.data.size()) +
           " values, its shape " + shape_text(t.shape) + " needs " + std::to_string(n));
    for (size_t i = 0; i < t.data.size(); ++i)
      if (!std::isfinite(t.data[i]))
        fail(source_name + ": tensor " + s.name + " holds a non-finite value (" +
             std::to_string(t.data[i]) + ") at index " + std::to_string(i) +
             "; the weights are corrupt — re-run `dice train`");
  }
  for (const auto& kv : weights_.tensors)
    if (!expected.count(kv.first))
      fail(source_name + ": unexpected tensor " + kv.first + " " + shape_text(kv.second.shape) +
           advice);

  Impl& m = *impl_;
  m.weights = &weights_;
  m.concat1 = pack_csl(weights_, "denoiser.concat1");
  m.concat3 = pack_csl(weights_, "denoiser.concat3");
  m.concat4 = pack_csl(weights_, "denoiser.concat4");
  m.out = pack_csl(weights_, "denoiser.linear");
  for (int i = 0; i < config_.layers; ++i) {
    const std::string p = "denoiser.transformer.layers." + std::to_string(i);
    DenoiserLayer l;
    const int D = config_.d_model;
    l.qkv = pack_linear(m.p(p + ".self_attn.in_proj_weight"), m.p(p + ".self_attn.in_proj_bias"), D,
                        3 * D);
    l.out = pack_named(weights_, p + ".self_attn.out_proj", true);
    l.lin1 = pack_named(weights_, p + ".linear1", true);
    l.lin2 = pack_named(weights_, p + ".linear2", true);
    l.n1w = m.p(p + ".norm1.weight");
    l.n1b = m.p(p + ".norm1.bias");
    l.n2w = m.p(p + ".norm2.weight");
    l.n2b = m.p(p + ".norm2.bias");
    m.layers.push_back(std::move(l));
  }
  std::vector<float> pe(static_cast<size_t>(config_.T_f) * config_.d_model);
  sinusoidal_pe(pe.data(), config_.T_f, config_.d_model);
  for (int s = 0; s < kTileSamples; ++s) m.pe_tile.insert(m.pe_tile.end(), pe.begin(), pe.end());
}

DiceModel::~DiceModel() = default;
DiceModel::DiceModel(DiceModel&& other) noexcept
    : config_(std::move(other.config_)),
      weights_(std::move(other.weights_)),
      selection_(std::move(other.selection_)),
      impl_(std::move(other.impl_)) {
  if (impl_) impl_->weights = &weights_;
}
DiceModel& DiceModel::operator=(DiceModel&& other) noexcept {
  config_ = std::move(other.config_);
  weights_ = std::move(other.weights_);
  selection_ = std::move(other.selection_);
  impl_ = std::move(other.impl_);
  if (impl_) impl_->weights = &weights_;
  return *this;
}

DiceModel DiceModel::random(const ModelConfig& config, uint64_t seed) {
  Rng rng(seed);
  TensorFile file;
  for (const ParamSpec& s : param_specs(config)) {
    Tensor t;
    t.shape = s.shape;
    int64_t n = 1;
    for (int64_t d : s.shape) n *= d;
    t.data.resize(n);
    switch (s.init) {
      case ParamSpec::Init::zeros:
        std::fill(t.data.begin(), t.data.end(), 0.0f);
        break;
      case ParamSpec::Init::ones:
        std::fill(t.data.begin(), t.data.end(), 1.0f);
        break;
      case ParamSpec::Init::normal002:
        for (float& v : t.data) v = static_cast<float>(0.02 * rng.normal());
        break;
      case ParamSpec::Init::xavier: {
        const double bound = std::sqrt(6.0 / static_cast<double>(s.shape[0] + s.shape[1]));
        for (float& v : t.data) v = static_cast<float>((2 * rng.uniform() - 1) * bound);
        break;
      }
    }
    file.tensors.emplace(s.name, std::move(t));
  }
  return DiceModel(config, std::move(file), "random weights");
}

// ---------------------------------------------------------------- encoder

namespace {

// x + MHA(LN1 x, kv) then x + FFN(LN2 x), in place on x (B·Tq rows of d).
// cache (may be null) keeps the attention weights for a caller that shows them.
void pre_ln_block(float* x, const float* kv, const uint8_t* mask, int B, int Tq, int Tk, int d,
                  int heads, int f, const Network& m, const std::string& p, const std::string& attn,
                  MhaCache* cache = nullptr) {
  const size_t nq = static_cast<size_t>(B) * Tq;
  // Reused buffers (grown, never shrunk): fresh ones for the scorer's M rows page-fault on
  // every call.
  thread_local std::vector<float> ln, delta;
  ensure(ln, nq * d);
  ensure(delta, nq * d);
  layernorm_forward(ln.data(), nullptr, nullptr, x, m.p(p + ".norm1.weight"),
                    m.p(p + ".norm1.bias"), static_cast<int>(nq), d);
  // Self-attention reads its keys from the normalised queries.
  const float* keys = kv ? kv : ln.data();
  const std::string a = p + "." + attn;
  mha_forward(delta.data(), cache, ln.data(), keys, m.p(a + ".in_proj_weight"),
              m.p(a + ".in_proj_bias"), m.p(a + ".out_proj.weight"), m.p(a + ".out_proj.bias"),
              mask, B, Tq, Tk, d, heads);
  for (size_t i = 0; i < nq * d; ++i) x[i] += delta[i];
  layernorm_forward(ln.data(), nullptr, nullptr, x, m.p(p + ".norm2.weight"),
                    m.p(p + ".norm2.bias"), static_cast<int>(nq), d);
  ffn_forward(delta.data(), nullptr, ln.data(), m.p(p + ".linear1.weight"),
              m.p(p + ".linear1.bias"), m.p(p + ".linear2.weight"), m.p(p + ".linear2.bias"),
              static_cast<int>(nq), d, f);
  for (size_t i = 0; i < nq * d; ++i) x[i] += delta[i];
}

// Linear(2,dc)(a) + Linear(2,dc)(b) → LN → ReLU → Linear(dc,dc) → LN over R rows.
void two_input_embed(float* out, const float* a, const float* b, int R, int dc, const Network& m,
                     const std::string& p, const std::string& na, const std::string& nb) {
  std::vector<float> h(static_cast<size_t>(R) * dc), g(static_cast<size_t>(R) * dc);
  linear_forward(h.data(), a, m.p(p + "." + na + ".weight"), m.p(p + "." + na + ".bias"), R, 2, dc);
  linear_forward(g.data(), b, m.p(p + "." + nb + ".weight"), m.p(p + "." + nb + ".bias"), R, 2, dc);
  for (size_t i = 0; i < h.size(); ++i) h[i] += g[i];
  layernorm_forward(h.data(), nullptr, nullptr, h.data(), m.p(p + ".out.0.weight"),
                    m.p(p + ".out.0.bias"), R, dc);
  relu_forward(h.data(), h.data(), h.size());
  linear_forward(g.data(), h.data(), m.p(p + ".out.2.weight"), m.p(p + ".out.2.bias"), R, dc, dc);
  layernorm_forward(out, nullptr, nullptr, g.data(), m.p(p + ".out.3.weight"),
                    m.p(p + ".out.3.bias"), R, dc);
}

std::vector<float> scaled(const Mat& a, double scale, int rows, const std::string& what) {
  if (a.rows() != rows || (rows > 0 && a.cols() != 2))
    fail("model input: " + what + " is " + std::to_string(a.rows()) + "×" +
         std::to_string(a.cols()) + ", expected " + std::to_string(rows) + "×2");
  std::vector<float> v(static_cast<size_t>(rows) * 2);
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < 2; ++c) v[r * 2 + c] = static_cast<float>(a(r, c) / scale);
  return v;
}

}  // namespace

void DiceModel::encode(const ModelInput& in, float* context_out) const {
  const ModelConfig& c = config_;
  const Impl& m = *impl_;
  const int Tp = c.T_p, dc = c.d_context, N = in.N;
  if (in.T_p != Tp)
    fail("model input: T_p is " + std::to_string(in.T_p) + ", the model expects " +
         std::to_string(Tp));
  if (N < 0 || in.L < 0) fail("model input: negative neighbour or lane count");
  if (in.nbr_valid.size() != static_cast<size_t>(N) * Tp)
    fail("model input: nbr_valid has " + std::to_string(in.nbr_valid.size()) +
         " flags, expected N·T_p = " + std::to_string(N * Tp));
  const std::vector<float> x = scaled(in.x, c.data_scale, Tp, "x");
  const std::vector<float> nd = scaled(in.nbr_disp, c.data_scale, N * Tp, "nbr_disp");
  const std::vector<float> nr = scaled(in.nbr_rel, c.data_scale, N * Tp, "nbr_rel");

  // Centre embedding of every history step at once.
  std::vector<float> tokens(static_cast<size_t>(Tp + 1) * dc);
  {
    std::vector<float> h(static_cast<size_t>(Tp) * dc), g(static_cast<size_t>(Tp) * dc);
    const std::string p = "encoder.center_embed";
    linear_forward(h.data(), x.data(), m.p(p + ".0.weight"), m.p(p + ".0.bias"), Tp, 2, dc);
    layernorm_forward(h.data(), nullptr, nullptr, h.data(), m.p(p + ".1.weight"),
                      m.p(p + ".1.bias"), Tp, dc);
    relu_forward(h.data(), h.data(), h.size());
    linear_forward(g.data(), h.data(), m.p(p + ".3.weight"), m.p(p + ".3.bias"), Tp, dc, dc);
    layernorm_forward(tokens.data(), nullptr, nullptr, g.data(), m.p(p + ".4.weight"),
                      m.p(p + ".4.bias"), Tp, dc);
  }
  // Neighbour embeddings (all N·T_p rows as one matrix), regrouped step-major so step t's
  // keys are one contiguous group.
  std::vector<float> keys(static_cast<size_t>(N) * Tp * dc);
  std::vector<uint8_t> mask(static_cast<size_t>(N) * Tp);
  if (N > 0) {
    std::vector<float> e(static_cast<size_t>(N) * Tp * dc);
    two_input_embed(e.data(), nd.data(), nr.data(), N * Tp, dc, m, "encoder.nbr_embed", "disp",
                    "rel");
    for (int n = 0; n < N; ++n)
      for (int t = 0; t < Tp; ++t) {
        std::copy_n(e.data() + (static_cast<size_t>(n) * Tp + t) * dc, dc,
                    keys.data() + (static_cast<size_t>(t) * N + n) * dc);
        mask[static_cast<size_t>(t) * N + n] = in.nbr_valid[static_cast<size_t>(n) * Tp + t] != 0;
      }
  }
  pre_ln_block(tokens.data(), keys.data(), mask.data(), Tp, 1, N, dc, c.enc_heads, c.enc_ffn, m,
               "encoder.aa", "attn");

  // Temporal transformer over the T_p step tokens and the CLS token (last).
  std::copy_n(m.p("encoder.cls_token"), dc, tokens.data() + static_cast<size_t>(Tp) * dc);
  const float* pos = m.p("encoder.temporal_pos");
  for (size_t i = 0; i < tokens.size(); ++i) tokens[i] += pos[i];
  for (int l = 0; l < c.enc_temporal_layers; ++l)
    pre_ln_block(tokens.data(), nullptr, nullptr, 1, Tp + 1, Tp + 1, dc, c.enc_heads, c.enc_ffn, m,
                 "encoder.temporal.layers." + std::to_string(l), "self_attn");
  std::vector<float> ctx(dc);
  layernorm_forward(ctx.data(), nullptr, nullptr, tokens.data() + static_cast<size_t>(Tp) * dc,
                    m.p("encoder.temporal_norm.weight"), m.p("encoder.temporal_norm.bias"), 1, dc);

  if (c.use_map) {
    const int L = in.L;
    const std::vector<float> lv = scaled(in.lane_vec, c.data_scale, L, "lane_vec");
    const std::vector<float> lr = scaled(in.lane_rel, c.data_scale, L, "lane_rel");
    std::vector<float> lanes(static_cast<size_t>(L) * dc);
    if (L > 0)
      two_input_embed(lanes.data(), lv.data(), lr.data(), L, dc, m, "encoder.lane_embed", "vec",
                      "rel");
    pre_ln_block(ctx.data(), lanes.data(), nullptr, 1, 1, L, dc, c.enc_heads, c.enc_ffn, m,
                 "encoder.al", "attn");
  }
  std::copy(ctx.begin(), ctx.end(), context_out);
}

// ---------------------------------------------------------------- denoiser

namespace {

// Gate and shift of the four CSLs for one (η, C): computed once per call, read by every tile.
struct CslContext {
  std::vector<float> ctx, gate1, shift1, gate3, shift3, gate4, shift4, gate_out, shift_out;
};

// `bf16`: the transformer layers' weights in bf16 (null: all fp32).
void run_tile(float* eps_out, const float* y, int S, const ModelConfig& c, const Network& m,
              const CslContext& g, const std::vector<DenoiserLayerBf16>* bf16,
              DenoiserWorkspace& ws) {
  const int R = S * c.T_f, D = c.d_model, Db = bf16_row_width(D), Fb = bf16_row_width(c.ffn);
  float* x = ws.x.data();
  Epilogue e1;
  e1.col_scale = g.gate1.data();
  e1.col_shift = g.shift1.data();
  e1.residual = m.pe_tile.data();
  e1.ldr = D;
  linear_packed(x, D, y, 2, R, m.concat1.layer, e1);
  Epilogue add_x;
  add_x.residual = x;
  add_x.ldr = D;
  Epilogue relu;
  relu.relu = true;
  for (size_t i = 0; i < m.layers.size(); ++i) {
    const DenoiserLayer& l = m.layers[i];
    // Post-norm (PyTorch TransformerEncoderLayer default): x = LN1(x + SA(x)); x = LN2(x + FFN(x)).
    // In bf16 only the GEMM operands are rounded: the residual x, attention, softmax and layer
    // norms stay fp32.
    if (bf16) {
      const DenoiserLayerBf16& lb = (*bf16)[i];
      to_bf16_rows(ws.xb.data(), Db, x, D, R, D);
      linear_packed_bf16(ws.qkv.data(), 3 * D, ws.xb.data(), Db, R, lb.qkv);
    } else {
      linear_packed(ws.qkv.data(), 3 * D, x, D, R, l.qkv);
    }
    attention_forward(ws.attn.data(), D, nullptr, ws.qkv.data(), 3 * D, ws.qkv.data() + D, 3 * D,
                      ws.qkv.data() + 2 * D, 3 * D, nullptr, S, c.T_f, c.T_f, D, c.heads);
    if (bf16) {
      const DenoiserLayerBf16& lb = (*bf16)[i];
      to_bf16_rows(ws.attnb.data(), Db, ws.attn.data(), D, R, D);
      linear_packed_bf16(ws.tmp.data(), D, ws.attnb.data(), Db, R, lb.out, add_x);
      layernorm_forward(x, nullptr, nullptr, ws.tmp.data(), l.n1w, l.n1b, R, D);
      to_bf16_rows(ws.xb.data(), Db, x, D, R, D);
      linear_packed_bf16_to_bf16(ws.hiddenb.data(), Fb, ws.xb.data(), Db, R, lb.lin1, relu);
      linear_packed_bf16(ws.tmp.data(), D, ws.hiddenb.data(), Fb, R, lb.lin2, add_x);
    } else {
      linear_packed(ws.tmp.data(), D, ws.attn.data(), D, R, l.out, add_x);
      layernorm_forward(x, nullptr, nullptr, ws.tmp.data(), l.n1w, l.n1b, R, D);
      linear_packed(ws.hidden.data(), c.ffn, x, D, R, l.lin1, relu);
      linear_packed(ws.tmp.data(), D, ws.hidden.data(), c.ffn, R, l.lin2, add_x);
    }
    layernorm_forward(x, nullptr, nullptr, ws.tmp.data(), l.n2w, l.n2b, R, D);
  }
  const int w0 = c.head_widths[0], w1 = c.head_widths[1];
  Epilogue e3, e4, eo;
  e3.col_scale = g.gate3.data();
  e3.col_shift = g.shift3.data();
  e4.col_scale = g.gate4.data();
  e4.col_shift = g.shift4.data();
  eo.col_scale = g.gate_out.data();
  eo.col_shift = g.shift_out.data();
  linear_packed(ws.head3.data(), w0, x, D, R, m.concat3.layer, e3);
  linear_packed(ws.head4.data(), w1, ws.head3.data(), w0, R, m.concat4.layer, e4);
  linear_packed(eps_out, 2, ws.head4.data(), w1, R, m.out.layer, eo);
}

void csl_gates(std::vector<float>& gate, std::vector<float>& shift, const CslPacked& csl,
               const std::vector<float>& ctx) {
  const int O = csl.layer.O;
  gate.resize(O);
  shift.resize(O);
  csl_context(gate.data(), shift.data(), ctx.data(), csl.gate_w, csl.gate_b, csl.shift_w,
              static_cast<int>(ctx.size()), O);
}

// The four CSLs' gates and shifts at step η for context C (d_context floats).
void step_gates(CslContext& g, const ModelConfig& c, const Network& m, int eta,
                const float* context) {
  const double beta = schedule_beta(c, eta);
  g.ctx.resize(3 + c.d_context);
  g.ctx[0] = static_cast<float>(beta);
  g.ctx[1] = static_cast<float>(std::sin(beta));
  g.ctx[2] = static_cast<float>(std::cos(beta));
  std::copy_n(context, c.d_context, g.ctx.begin() + 3);
  csl_gates(g.gate1, g.shift1, m.concat1, g.ctx);
  csl_gates(g.gate3, g.shift3, m.concat3, g.ctx);
  csl_gates(g.gate4, g.shift4, m.concat4, g.ctx);
  csl_gates(g.gate_out, g.shift_out, m.out, g.ctx);
}

// The calling thread's workspace, grown for `precision` on first use.
DenoiserWorkspace& thread_workspace(const ModelConfig& c, Precision precision) {
  thread_local DenoiserWorkspace ws;
  ws.reserve(c, precision);
  return ws;
}

void check_eta(const ModelConfig& c, int eta) {
  if (eta < 1 || eta > c.H)
    fail("denoise: step η = " + std::to_string(eta) + " is outside 1.." + std::to_string(c.H));
}

}  // namespace

struct DenoisePlan::Data {
  const void* model = nullptr;            // the network the gates were computed for
  Precision precision = Precision::fp32;  // effective: fp32 where the CPU lacks bf16
  std::vector<CslContext> steps;
};
DenoisePlan::DenoisePlan() = default;
DenoisePlan::~DenoisePlan() = default;
DenoisePlan::DenoisePlan(DenoisePlan&&) noexcept = default;
DenoisePlan& DenoisePlan::operator=(DenoisePlan&&) noexcept = default;
int DenoisePlan::steps() const { return data_ ? static_cast<int>(data_->steps.size()) : 0; }

int DiceModel::denoise_tile_samples() { return kTileSamples; }

DenoisePlan DiceModel::plan_denoise(const float* context, const std::vector<int>& etas,
                                    Precision precision) const {
  const ModelConfig& c = config_;
  DenoisePlan plan;
  plan.data_ = std::make_unique<DenoisePlan::Data>();
  plan.data_->model = impl_.get();
  plan.data_->precision = effective_precision(precision);
  if (plan.data_->precision == Precision::bf16) impl_->bf16_layers();  // converted here, once
  plan.data_->steps.resize(etas.size());
  for (size_t k = 0; k < etas.size(); ++k) {
    check_eta(c, etas[k]);
    step_gates(plan.data_->steps[k], c, *impl_, etas[k], context);
  }
  return plan;
}

void DiceModel::denoise_tile(const DenoisePlan& plan, int k, const float* y, int S,
                             float* eps_out) const {
  if (!plan.data_ || k < 0 || k >= plan.steps())
    fail("denoise_tile: step " + std::to_string(k) + " is not in the plan (" +
         std::to_string(plan.steps()) + " steps)");
  if (plan.data_->model != impl_.get())
    fail("denoise_tile: the plan was made by another model (plan_denoise on this one)");
  if (S < 0 || S > kTileSamples)
    fail("denoise_tile: " + std::to_string(S) + " samples, at most " +
         std::to_string(kTileSamples) + " at once");
  if (S == 0) return;
  const Precision precision = plan.data_->precision;
  const std::vector<DenoiserLayerBf16>* bf16 =
      precision == Precision::bf16 ? &impl_->bf16_layers() : nullptr;
  run_tile(eps_out, y, S, config_, *impl_, plan.data_->steps[k], bf16,
           thread_workspace(config_, precision));
}

void DiceModel::denoise(const float* y, int M, int eta, const float* context, float* eps_out,
                        int threads, Precision precision) const {
  const ModelConfig& c = config_;
  if (M < 0) fail("denoise: negative sample count " + std::to_string(M));
  check_eta(c, eta);
  if (threads < 1) fail("denoise: thread count must be ≥ 1 (got " + std::to_string(threads) + ")");
  if (M == 0) return;
  const Impl& m = *impl_;
  precision = effective_precision(precision);
  const std::vector<DenoiserLayerBf16>* bf16 =
      precision == Precision::bf16 ? &m.bf16_layers() : nullptr;

  // Caller-thread buffers: resized once, then reused by every later call.
  thread_local CslContext g;
  step_gates(g, c, m, eta, context);

  // Inside the parallel region `g` would name each worker's own thread_local copy: pass the
  // caller's through a pointer.
  const CslContext* gates = &g;
  const int tiles = (M + kTileSamples - 1) / kTileSamples;
  const int team = std::min(threads, tiles);
  const size_t per_sample = static_cast<size_t>(c.T_f) * 2;
  // Every worker (also with one thread, so Eigen's fallback GEMM never spawns its own threads)
  // runs the whole network on one tile at a time with its own workspace. Tiles are handed out
  // dynamically: a tile's result does not depend on which thread computes it, and a thread
  // slowed by another process on its core then simply takes fewer tiles.
#pragma omp parallel num_threads(team)
  {
    DenoiserWorkspace& ws = thread_workspace(c, precision);
#pragma omp for schedule(dynamic, 1)
    for (int t = 0; t < tiles; ++t) {
      const int s0 = t * kTileSamples, S = std::min(kTileSamples, M - s0);
      run_tile(eps_out + s0 * per_sample, y + s0 * per_sample, S, c, m, *gates, bf16, ws);
    }
  }
}

// ---------------------------------------------------------------- scorer

void DiceModel::score(const float* traj, int M, const float* context, float* scores_out) const {
  if (config_.scorer_design == ScorerDesign::residual)
    fail("score: the residual scorer reads the agent's history; pass it (score with history)");
  score_with_attention(traj, M, context, nullptr, scores_out, nullptr);
}

void DiceModel::score(const float* traj, int M, const float* context, const float* history,
                      float* scores_out) const {
  score_with_attention(traj, M, context, history, scores_out, nullptr);
}

void DiceModel::score_with_attention(const float* traj, int M, const float* context,
                                     const float* history, float* scores_out,
                                     std::vector<float>* attention_out) const {
  const ModelConfig& c = config_;
  const Impl& m = *impl_;
  if (M < 0) fail("score: negative sample count " + std::to_string(M));
  if (attention_out) attention_out->assign(static_cast<size_t>(c.scorer_heads) * M * M, 0.f);
  if (M == 0) return;
  const int in = scorer_input_width(c), d = c.scorer_d;
  // Reused per thread (grown, never shrunk): fresh M-row buffers page-fault on every call.
  thread_local std::vector<float> S, x, z, q, k, v, a, A, hidden, H;
  ensure(S, static_cast<size_t>(M) * in);
  scorer_input_rows(c, traj, M, context, history, S.data());
  const size_t Md = static_cast<size_t>(M) * d;

  if (c.scorer_design == ScorerDesign::residual) {
    // E = embed(S); one pre-LN block over the M rows; LN; head. The row's own embedding reaches
    // the head through the residual path, which eq. 9 lacks.
    ensure(x, Md);
    ensure(z, Md);
    linear_forward(x.data(), S.data(), m.p("scorer.embed.weight"), m.p("scorer.embed.bias"), M, in,
                   d);
    thread_local MhaCache cache;
    pre_ln_block(x.data(), nullptr, nullptr, 1, M, M, d, c.scorer_heads, c.scorer_ffn, m,
                 "scorer.block", "attn", &cache);
    layernorm_forward(z.data(), nullptr, nullptr, x.data(), m.p("scorer.norm.weight"),
                      m.p("scorer.norm.bias"), M, d);
    linear_forward(scores_out, z.data(), m.p("scorer.head.weight"), m.p("scorer.head.bias"), M, d,
                   1);
    if (attention_out) std::copy(cache.probs.begin(), cache.probs.end(), attention_out->begin());
    return;
  }

  for (std::vector<float>* buffer : {&q, &k, &v, &a, &A, &H}) ensure(*buffer, Md);
  ensure(hidden, static_cast<size_t>(M) * c.scorer_ffn);
  linear_forward(q.data(), S.data(), m.p("scorer.attn.q_proj.weight"),
                 m.p("scorer.attn.q_proj.bias"), M, in, d);
  linear_forward(k.data(), S.data(), m.p("scorer.attn.k_proj.weight"),
                 m.p("scorer.attn.k_proj.bias"), M, in, d);
  linear_forward(v.data(), S.data(), m.p("scorer.attn.v_proj.weight"),
                 m.p("scorer.attn.v_proj.bias"), M, in, d);
  attention_forward(a.data(), d, attention_out ? attention_out->data() : nullptr, q.data(), d,
                    k.data(), d, v.data(), d, nullptr, 1, M, M, d, c.scorer_heads);
  linear_forward(A.data(), a.data(), m.p("scorer.attn.out_proj.weight"),
                 m.p("scorer.attn.out_proj.bias"), M, d, d);
  ffn_forward(H.data(), hidden.data(), A.data(), m.p("scorer.mlp.0.weight"),
              m.p("scorer.mlp.0.bias"), m.p("scorer.mlp.2.weight"), m.p("scorer.mlp.2.bias"), M, d,
              c.scorer_ffn);
  for (size_t i = 0; i < Md; ++i) H[i] += A[i];
  linear_forward(scores_out, H.data(), m.p("scorer.down.weight"), m.p("scorer.down.bias"), M, d, 1);
}

}  // namespace dice
