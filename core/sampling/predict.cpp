#include "core/sampling/predict.h"

#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>

namespace dice {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

std::vector<float> positions_to_flat(const std::vector<Vec2>& points) {
  std::vector<float> out;
  out.reserve(points.size() * 2);
  for (const Vec2& p : points) {
    out.push_back(static_cast<float>(p.x()));
    out.push_back(static_cast<float>(p.y()));
  }
  return out;
}

}  // namespace

std::vector<float> score_probabilities(const std::vector<float>& scores) {
  double top = -INFINITY, sum = 0;
  for (float s : scores) top = std::max(top, double(s));
  for (float s : scores) sum += std::exp(double(s) - top);
  std::vector<float> probs;
  probs.reserve(scores.size());
  for (float s : scores) probs.push_back(static_cast<float>(std::exp(double(s) - top) / sum));
  return probs;
}

std::string selection_label(const SelectOptions& s) {
  char buf[64];
  if (s.selector == SelectorKind::nms)
    std::snprintf(buf, sizeof buf, "nms (ω = %.3g m)", s.omega);
  else if (s.selector == SelectorKind::clustering)
    std::snprintf(buf, sizeof buf, "clustering (r = %.3g m)", s.cluster_radius);
  else if (s.selector == SelectorKind::kmedoids && s.medoid_temperature == 0)
    std::snprintf(buf, sizeof buf, "kmedoids (%s, uniform)", distance_name(s.distance));
  else if (s.selector == SelectorKind::kmedoids)
    std::snprintf(buf, sizeof buf, "kmedoids (%s, T = %.3g)", distance_name(s.distance),
                  s.medoid_temperature);
  else if (s.selector == SelectorKind::first)
    std::snprintf(buf, sizeof buf, "first (as given)");
  else
    std::snprintf(buf, sizeof buf, "random");
  return buf;
}

SelectOptions default_select_options(const DiceModel& model) {
  const SelectionSettings s = model.selection_defaults().value_or(SelectionSettings{});
  SelectOptions o;
  o.selector = s.selector;
  o.omega = s.omega;
  o.cluster_radius = s.cluster_radius;
  o.distance = s.distance;
  o.medoid_temperature = s.medoid_temperature;
  return o;
}

void validate_options(const PredictOptions& o, const ModelConfig& config) {
  if (o.M < 1 || o.M > kMaxSamples)
    fail("--samples: M = " + std::to_string(o.M) + " is not in [1, " +
         std::to_string(kMaxSamples) + "]");
  if (o.threads < 1) fail("--threads: must be at least 1");
  if (o.sampler == SamplerKind::ddim) {
    if (o.steps < 1 || o.steps > config.H)
      fail("--steps: S = " + std::to_string(o.steps) + " must be between 1 and H = " +
           std::to_string(config.H));
    if (config.H % o.steps != 0)
      fail("--steps: S = " + std::to_string(o.steps) + " gives γ = H/S = " +
           std::to_string(config.H) + "/" + std::to_string(o.steps) +
           ", not an integer; γ must divide H = " + std::to_string(config.H));
  } else if (o.steps != config.H) {
    fail("--steps: DDPM walks every one of the H = " + std::to_string(config.H) +
         " steps; pass --steps " + std::to_string(config.H) + " or use --sampler ddim");
  }
  // Above 1 the added noise outgrows the signal the step keeps (σ² > 1 − ᾱ_next); far above,
  // σ overflows and the failure would only surface later as NaN scores.
  if (!(o.eta_ddim >= 0 && o.eta_ddim <= 1))
    fail("--eta-ddim: η_DDIM = " + std::to_string(o.eta_ddim) +
         " must be in [0, 1] (0 = deterministic DDIM, 1 = DDPM-like noise)");
  if (o.select.K < 1) fail("--k: K = " + std::to_string(o.select.K) + " must be at least 1");
  if (o.select.K > o.M)
    fail("--k: K = " + std::to_string(o.select.K) + " exceeds M = " + std::to_string(o.M) +
         " samples");
  checked_omega(o.select.omega, "--omega");
  checked_cluster_radius(o.select.cluster_radius, "--radius");
  if (o.select.medoid_temperature != 0)
    checked_medoid_temperature(o.select.medoid_temperature, "--medoid-temperature");
}

std::vector<float> model_units_to_local(const std::vector<float>& y, int M, int T, double scale) {
  std::vector<float> out(static_cast<size_t>(M) * T * 2);
  for (int m = 0; m < M; ++m) {
    double px = 0, py = 0;  // eq. 17: positions are the running sum of displacements
    for (int t = 0; t < T; ++t) {
      const size_t i = (static_cast<size_t>(m) * T + t) * 2;
      px += scale * y[i];
      py += scale * y[i + 1];
      out[i] = static_cast<float>(px);
      out[i + 1] = static_cast<float>(py);
    }
  }
  return out;
}

std::vector<float> local_to_world(const std::vector<float>& local, const AgentFrame& frame) {
  std::vector<float> out(local.size());
  for (size_t i = 0; i + 1 < local.size(); i += 2) {
    const Vec2 w = frame.to_world(Vec2(local[i], local[i + 1]));
    out[i] = static_cast<float>(w.x());
    out[i + 1] = static_cast<float>(w.y());
  }
  return out;
}

namespace {

void reselect_with(Prediction& p, const SelectOptions& s, const ReselectCache* cache) {
  const int M = p.options.M, T = p.config.T_f;
  if (s.K < 1 || s.K > M)
    fail("--k: K = " + std::to_string(s.K) + " must be between 1 and M = " + std::to_string(M));
  if (s.selector == SelectorKind::nms && static_cast<int>(p.scores.size()) != M)
    fail(
        "--select nms: NMS ranks by score and these samples have no scores; use clustering, "
        "kmedoids or random (which need none)");
  if (s.selector == SelectorKind::kmedoids && s.medoid_temperature != 0 &&
      static_cast<int>(p.scores.size()) != M)
    fail(
        "--medoid-temperature: weighted k-medoids weighs by score and these samples have no "
        "scores; leave it out for uniform weights");
  const auto start = Clock::now();
  switch (s.selector) {
    case SelectorKind::nms:
      p.selection = select_nms(p.traj_local.data(), M, T, p.scores.data(), s.K, s.omega, s.distance);
      break;
    case SelectorKind::random:
      p.selection = select_random(M, s.K, s.seed);
      break;
    case SelectorKind::first:
      p.selection = select_first(M, s.K);
      break;
    case SelectorKind::clustering:
      p.selection = cache ? select_clustering_pairwise(cache->pairwise_ade, M, s.K, s.cluster_radius)
                          : select_clustering(p.traj_local.data(), M, T, s.K, s.cluster_radius);
      break;
    case SelectorKind::kmedoids: {
      std::vector<float> weights;
      if (s.medoid_temperature != 0)
        weights = medoid_weights(p.scores.data(), M, s.medoid_temperature);
      const float* w = weights.empty() ? nullptr : weights.data();
      const std::vector<double>* pairwise = nullptr;
      if (cache && s.distance == TrajDistance::ade) pairwise = &cache->pairwise_ade;
      if (cache && s.distance == TrajDistance::endpoint && !cache->pairwise_endpoint.empty())
        pairwise = &cache->pairwise_endpoint;
      if (pairwise)
        p.selection = select_kmedoids_pairwise(*pairwise, M, s.K, w);
      else
        p.selection = select_kmedoids(p.traj_local.data(), M, T, s.K, s.distance, w);
      break;
    }
  }
  p.timing.selection_ms = ms_since(start);
  p.options.select = s;
  if (!p.has_truth) return;
  if (cache && cache->has_candidates)
    p.metrics = kept_metrics(cache->candidates, p.traj_local.data(), M, T, p.truth_local.data(),
                             p.selection.kept);
  else
    p.metrics = agent_metrics(p.traj_local.data(), M, T, p.truth_local.data(), p.selection.kept,
                              p.scores, p.config.lambda);
}

}  // namespace

void reselect(Prediction& p, const SelectOptions& s) { reselect_with(p, s, nullptr); }

void reselect(Prediction& p, const SelectOptions& s, const ReselectCache& cache) {
  reselect_with(p, s, &cache);
}

ReselectCache make_reselect_cache(const Prediction& p, bool with_endpoint_distances) {
  const int M = p.options.M, T = p.config.T_f;
  ReselectCache cache;
  cache.pairwise_ade = pairwise_ade(p.traj_local.data(), M, T);
  if (with_endpoint_distances)
    cache.pairwise_endpoint = pairwise_distances(p.traj_local.data(), M, T, TrajDistance::endpoint);
  if (p.has_truth) {
    cache.has_candidates = true;
    cache.candidates =
        candidate_metrics(p.traj_local.data(), M, T, p.truth_local.data(), p.scores, p.config.lambda);
  }
  return cache;
}

Prediction predict(const DiceModel& model, const AgentSample& sample, const PredictOptions& options,
                   const std::string& model_source) {
  const ModelConfig& config = model.config();
  validate_options(options, config);
  if (static_cast<int>(sample.history.size()) != config.T_p)
    fail("sample " + sample.scene_name + " agent " + std::to_string(sample.agent_id) + ": has " +
         std::to_string(sample.history.size()) + " history steps, the model expects T_p = " +
         std::to_string(config.T_p));
  const auto total_start = Clock::now();
  Prediction p;
  p.config = config;
  p.model_source = model_source;
  p.options = options;
  p.options.precision = effective_precision(options.precision);
  p.sample = sample;
  p.frame = make_agent_frame(sample.history);
  p.input = make_model_input(sample, p.frame);
  const int M = options.M, T = config.T_f;

  auto start = Clock::now();
  p.context.assign(config.d_context, 0.f);
  model.encode(p.input, p.context.data());
  p.timing.encoder_ms = ms_since(start);

  SamplerConfig sc;
  sc.kind = options.sampler;
  sc.gamma = options.sampler == SamplerKind::ddim ? config.H / options.steps : 1;
  sc.eta_ddim = options.eta_ddim;
  sc.seed = options.seed;
  sc.M = M;
  sc.T = T;
  sc.record_trace = options.record_trace;
  const Schedule schedule = Schedule::linear(config.H, config.beta_1, config.beta_H);
  const float* context = p.context.data();
  const int threads = options.threads;
  const Precision precision = p.options.precision;
  start = Clock::now();
  const DenoisePlan plan = model.plan_denoise(context, sampler_steps(schedule, sc), precision);
  TileEps tiles;
  tiles.tile = DiceModel::denoise_tile_samples();
  tiles.run = [&](int k, const float* y, int S, float* eps) {
    model.denoise_tile(plan, k, y, S, eps);
  };
  p.sampling = run_sampler(schedule, sc, tiles, threads);
  p.timing.denoiser_ms = ms_since(start);

  p.traj_local = model_units_to_local(p.sampling.y0, M, T, config.data_scale);
  p.traj_world = local_to_world(p.traj_local, p.frame);

  start = Clock::now();
  p.scores.assign(M, 0.f);
  model.score(p.traj_local.data(), M, context, p.input.x.data(), p.scores.data());
  p.probs = score_probabilities(p.scores);
  p.timing.scorer_ms = ms_since(start);

  if (static_cast<int>(sample.future.size()) == T) {
    p.has_truth = true;
    p.truth_world = positions_to_flat(sample.future);
    std::vector<Vec2> local;
    for (const Vec2& w : sample.future) local.push_back(p.frame.to_local(w));
    p.truth_local = positions_to_flat(local);
  }
  reselect(p, options.select);
  p.timing.total_ms = ms_since(total_start);
  return p;
}

// ---- trace JSON (docs/trace.md) ------------------------------------------------------------

namespace {

using nlohmann::json;

// The shortest decimal that reads back as the same float, so traces are compact and exact.
double shortest(float v) {
  if (!std::isfinite(v)) return v;
  char buf[32];
  auto res = std::to_chars(buf, buf + sizeof buf, v);
  return std::strtod(std::string(buf, res.ptr).c_str(), nullptr);
}

json flat(const float* v, size_t n) {
  json a = json::array();
  for (size_t i = 0; i < n; ++i) a.push_back(shortest(v[i]));
  return a;
}

// [M][T][2] nested arrays from a flat row-major buffer.
json nested(const std::vector<float>& v, int M, int T) {
  json out = json::array();
  for (int m = 0; m < M; ++m) {
    json sample = json::array();
    for (int t = 0; t < T; ++t) {
      const size_t i = (static_cast<size_t>(m) * T + t) * 2;
      sample.push_back({shortest(v[i]), shortest(v[i + 1])});
    }
    out.push_back(std::move(sample));
  }
  return out;
}

json points(const std::vector<Vec2>& pts) {
  json a = json::array();
  for (const Vec2& p : pts) a.push_back({p.x(), p.y()});
  return a;
}

json number_or_null(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

}  // namespace

namespace {

// The window as both trace forms write it.
json sample_json(const AgentSample& sample) {
  json nbrs = json::array();
  for (const Neighbour& n : sample.neighbours)
    nbrs.push_back({{"id", n.id}, {"history", points(n.history)}, {"valid", n.valid}});
  json lanes = json::array();
  for (const Lane& l : sample.lanes) lanes.push_back({{"id", l.id}, {"points", points(l.points)}});
  return {{"scene", sample.scene_name}, {"agent", sample.agent_id},
          {"frame", sample.frame},      {"dt", sample.dt},
          {"history", points(sample.history)},
          {"future", points(sample.future)},
          {"neighbours", nbrs},         {"lanes", lanes}};
}

// The open form (docs/trace.md): what a model-free trace holds, with the states as world
// positions and the selection as options, so reading it again gives the same prediction.
std::string open_trace_json(const Prediction& p) {
  const int M = p.options.M, T = p.config.T_f;
  json j;
  j["format"] = "dice-trace";
  j["version"] = 1;
  json model = json::object();
  if (!p.model_name.empty()) model["name"] = p.model_name;
  if (!p.model_source.empty()) model["source"] = p.model_source;
  if (!model.empty()) j["model"] = model;
  j["sample"] = sample_json(p.sample);
  j["samples"] = {{"world", nested(p.traj_world, M, T)}};
  if (!p.scores.empty()) j["scores"] = flat(p.scores.data(), p.scores.size());
  if (!p.sampling.steps.empty()) {
    j["states"] = {{"frame", "world"}, {"kind", "positions"}, {"scale", 1}};
    json steps = json::array();
    const auto world_of = [&](const std::vector<float>& y) {
      return nested(local_to_world(model_units_to_local(y, M, T, 1.0), p.frame), M, T);
    };
    for (const TraceStep& st : p.sampling.steps) {
      json step = json::object();
      if (!st.label.empty()) step["label"] = st.label;
      if (std::isfinite(st.time)) step["time"] = st.time;
      step["y"] = world_of(st.y);
      if (!st.x0.empty()) step["x0"] = world_of(st.x0);
      steps.push_back(step);
    }
    j["steps"] = steps;
  }
  const SelectOptions& s = p.options.select;
  j["options"] = {{"k", s.K},
                  {"select", selector_name(s.selector)},
                  {"omega", s.omega},
                  {"cluster_radius", s.cluster_radius},
                  {"distance", distance_name(s.distance)},
                  {"select_seed", s.seed}};
  if (s.medoid_temperature != 0) j["options"]["medoid_temperature"] = s.medoid_temperature;
  return j.dump(1) + "\n";
}

}  // namespace

std::string prediction_to_trace_json(const Prediction& p) {
  if (p.model_free) return open_trace_json(p);
  const int M = p.options.M, T = p.config.T_f;
  json j;
  j["format"] = "dice-trace";
  j["version"] = 1;
  j["model"] = {{"source", path_to_json(p.model_source)}, {"config", json::parse(p.config.to_json_text())}};
  const PredictOptions& o = p.options;
  j["options"] = {{"samples", o.M},
                  {"steps", o.sampler == SamplerKind::ddim ? o.steps : p.config.H},
                  {"gamma", o.sampler == SamplerKind::ddim ? p.config.H / o.steps : 1},
                  {"sampler", o.sampler == SamplerKind::ddim ? "ddim" : "ddpm"},
                  {"eta_ddim", o.eta_ddim},
                  {"seed", o.seed},
                  {"k", o.select.K},
                  {"select", selector_name(o.select.selector)},
                  {"omega", o.select.omega},
                  {"distance", o.select.distance == TrajDistance::endpoint ? "endpoint" : "ade"},
                  {"cluster_radius", o.select.cluster_radius},
                  {"select_seed", o.select.seed}};
  if (o.select.medoid_temperature != 0)
    j["options"]["medoid_temperature"] = o.select.medoid_temperature;
  // Written only for bf16, so fp32 traces keep the bytes of traces made before the option.
  if (o.precision == Precision::bf16) j["options"]["precision"] = precision_name(o.precision);
  j["sample"] = sample_json(p.sample);
  j["frame"] = {{"origin", {p.frame.origin.x(), p.frame.origin.y()}}, {"theta", p.frame.theta}};
  j["context"] = flat(p.context.data(), p.context.size());
  json steps = json::array();
  for (size_t s = 0; s < p.sampling.steps.size(); ++s) {
    const TraceStep& st = p.sampling.steps[s];
    steps.push_back({{"index", s},
                     {"eta", st.eta},
                     {"eta_next", st.eta_next},
                     {"alpha_bar", st.alpha_bar},
                     {"alpha_bar_next", st.alpha_bar_next},
                     {"y", nested(st.y, M, T)},
                     {"eps", nested(st.eps, M, T)},
                     {"x0", nested(st.x0, M, T)}});
  }
  j["steps"] = steps;
  j["samples"] = {{"y0", nested(p.sampling.y0, M, T)},
                  {"local", nested(p.traj_local, M, T)},
                  {"world", nested(p.traj_world, M, T)}};
  j["scores"] = flat(p.scores.data(), p.scores.size());
  j["probs"] = flat(p.probs.data(), p.probs.size());
  json decisions = json::array();
  for (size_t c = 0; c < p.selection.decisions.size(); ++c) {
    const Decision& d = p.selection.decisions[c];
    decisions.push_back({{"candidate", c},
                         {"rank", d.rank},
                         {"kept", d.kept},
                         {"filled", d.filled},
                         {"kept_order", d.kept_order},
                         {"suppressed_by", d.suppressed_by},
                         {"distance", d.distance}});
  }
  j["selection"] = {{"kept", p.selection.kept}, {"decisions", decisions}};
  if (p.has_truth) {
    j["truth"] = {{"local", nested(p.truth_local, 1, T)[0]}, {"world", nested(p.truth_world, 1, T)[0]}};
    const AgentMetrics& m = p.metrics;
    json per = json::array();
    for (int c = 0; c < M; ++c)
      per.push_back({{"ade", m.ade_all[c]}, {"fde", m.fde_all[c]}, {"psi", m.psi_all[c]}});
    j["metrics"] = {{"min_ade", m.min_ade},
                    {"min_fde", m.min_fde},
                    {"miss", m.miss},
                    {"miss_max", m.miss_max},
                    {"oracle_ade", m.oracle_ade},
                    {"oracle_fde", m.oracle_fde},
                    {"oracle_index", m.oracle_index},
                    {"rank_corr", number_or_null(m.rank_corr)},
                    {"regret", m.regret},
                    {"per_candidate", per}};
  } else {
    j["truth"] = nullptr;
    j["metrics"] = nullptr;
  }
  return j.dump(1) + "\n";
}

void write_trace(const Prediction& p, const std::string& path) {
  write_file_atomic(path, prediction_to_trace_json(p));
}

}  // namespace dice
