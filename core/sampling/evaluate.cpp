#include "core/sampling/evaluate.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <exception>
#include <limits>
#include <mutex>
#include <thread>

#include "core/base/rng.h"
#include "core/data/scene.h"
#include "core/io/prediction_set.h"

namespace dice {

namespace {

std::vector<Scene> scaled_scenes(const std::vector<Scene>& scenes, double scale) {
  std::vector<Scene> scaled = scenes;
  for (Scene& s : scaled) {
    for (AgentTrack& t : s.agents)
      for (TrackPoint& q : t.points) {
        q.x *= scale;
        q.y *= scale;
      }
    for (Lane& l : s.lanes)
      for (Vec2& q : l.points) q *= scale;
  }
  return scaled;
}

// One window: the prediction, then every selection at every K on its samples. Returns false
// when the window has no complete future (nothing to measure).
bool evaluate_agent(const DiceModel& model, const std::vector<Scene>& scenes, const SampleRef& ref,
                    int window_index, const WindowSpec& spec, const PredictOptions& po,
                    const std::vector<SelectOptions>& selections, const std::vector<int>& Ks,
                    double scale, const KeepPrediction& keep, AgentEval& a) {
  const ModelConfig& config = model.config();
  const AgentSample sample = build_sample(scenes, ref, spec);
  if (static_cast<int>(sample.future.size()) != config.T_f) return false;
  // One seed for the whole split would start sample j of every window from the same noise and
  // give random-K one permutation: a split would measure one draw, not many.
  PredictOptions window_po = po;
  window_po.seed = window_seed(po.seed, sample.scene_name, sample.agent_id, sample.frame);
  const uint64_t select_seed =
      window_seed(po.select.seed, sample.scene_name, sample.agent_id, sample.frame);
  window_po.select.seed = select_seed;
  Prediction p = predict(model, sample, window_po);
  if (scale != 1.0) {
    // Back to the recording's metres: metrics, miss radius and ω/r then mean what they say.
    const float inv = static_cast<float>(1.0 / scale);
    for (std::vector<float>* v : {&p.traj_local, &p.traj_world, &p.truth_local, &p.truth_world})
      for (float& x : *v) x *= inv;
  }
  a.seed = window_po.seed;
  measure_window(p, window_index, select_seed, selections, Ks, scale, a);
  if (keep) keep(window_index, p);
  return true;
}

}  // namespace

void measure_window(Prediction& p, int window_index, uint64_t select_seed,
                    const std::vector<SelectOptions>& selections, const std::vector<int>& Ks,
                    double scale, AgentEval& a) {
  const ModelConfig& config = p.config;
  a.index = window_index;
  a.scene = p.sample.scene_name;
  a.agent = p.sample.agent_id;
  a.frame = p.sample.frame;
  a.select_seed = select_seed;
  a.at.assign(selections.size(), std::vector<AgentAtK>(Ks.size()));
  const bool endpoint_medoids =
      std::any_of(selections.begin(), selections.end(), [](const SelectOptions& so) {
        return so.selector == SelectorKind::kmedoids && so.distance == TrajDistance::endpoint;
      });
  const ReselectCache cache = make_reselect_cache(p, endpoint_medoids);
  for (size_t s = 0; s < selections.size(); ++s) {
    for (size_t k = 0; k < Ks.size(); ++k) {
      SelectOptions so = selections[s];
      so.K = Ks[k];
      so.seed = select_seed;
      reselect(p, so, cache);
      const AgentMetrics& m = p.metrics;
      a.at[s][k] = {m.min_ade, m.min_fde, m.regret, m.miss, m.miss_max};
      if (s != 0 || k != 0) continue;
      a.oracle_ade = m.oracle_ade;
      a.oracle_fde = m.oracle_fde;
      a.rank_corr = m.rank_corr;
      const int M = p.options.M;
      const std::vector<double> central = centrality_scores(cache.pairwise_ade, M);
      std::vector<double> neg_psi(M);
      for (int j = 0; j < M; ++j) neg_psi[j] = -m.psi_all[j];
      a.centrality_rank_corr = spearman(central, neg_psi);
      const int medoid =
          static_cast<int>(std::max_element(central.begin(), central.end()) - central.begin());
      a.medoid_ade = m.ade_all[medoid];
      a.medoid_fde = m.fde_all[medoid];
      // Without scores (a prediction set may have none) the oracle has no score rank.
      a.oracle_rank = p.scores.empty() ? -1 : 0;
      if (!p.scores.empty()) {
        const float oracle_score = p.scores[m.oracle_index];
        for (float score : p.scores) a.oracle_rank += score > oracle_score ? 1 : 0;
      }
    }
  }
  {
    // From the history the model saw, back in the recording's metres like everything above.
    const int T = config.T_f, last = config.T_p - 1;
    const double inv = 1.0 / scale;
    const double vx = p.input.x(last, 0) * inv, vy = p.input.x(last, 1) * inv;
    std::vector<float> cv(static_cast<size_t>(kCvSetSize) * T * 2);
    constant_velocity(vx, vy, T, cv.data());
    a.cv_ade = ade(cv.data(), p.truth_local.data(), T);
    a.cv_fde = fde(cv.data(), p.truth_local.data(), T);
    constant_velocity_set(vx, vy, T, cv.data());
    a.cv_set_min_ade = a.cv_set_min_fde = INFINITY;
    for (int j = 0; j < kCvSetSize; ++j) {
      const float* member = cv.data() + static_cast<size_t>(j) * T * 2;
      a.cv_set_min_ade = std::min(a.cv_set_min_ade, ade(member, p.truth_local.data(), T));
      a.cv_set_min_fde = std::min(a.cv_set_min_fde, fde(member, p.truth_local.data(), T));
    }
  }
  for (const AgentAtK& e : a.at[0]) {
    a.min_ade.push_back(e.min_ade);
    a.min_fde.push_back(e.min_fde);
  }
}

namespace {

// The windows a run takes after stride, limit and sharding, in window order.
std::vector<int> run_windows(int count, const EvalOptions& options) {
  std::vector<int> chosen;
  const std::vector<int> run = chosen_windows(count, options.stride, options.limit);
  for (size_t position = 0; position < run.size(); ++position)
    if (static_cast<int>(position) % options.shard_count == options.shard_index)
      chosen.push_back(run[position]);
  return chosen;
}

void check_run_options(const EvalOptions& options, int M) {
  if (options.Ks.empty()) fail("eval: no K given");
  for (int K : options.Ks)
    if (K < 1 || K > M)
      fail("--k: K = " + std::to_string(K) + " must be between 1 and M = " + std::to_string(M));
  if (options.stride < 1) fail("--stride: must be at least 1");
  if (options.threads < 0) fail("--threads: must be at least 1 (or 0 for every core)");
  if (options.shard_count < 1 || options.shard_index < 0 ||
      options.shard_index >= options.shard_count)
    fail("--shard: expected i/n with 0 <= i < n, got " + std::to_string(options.shard_index) + "/" +
         std::to_string(options.shard_count));
}

// Runs measure(n) for every position n of `count` on `threads` workers; the numbers do not
// depend on the thread count (each position's result is its own).
void run_parallel(size_t count, int threads, const std::function<bool(size_t)>& measure,
                  std::vector<char>& measured, const ProgressFn& progress,
                  const std::atomic<bool>* cancel) {
  measured.assign(count, 0);
  std::atomic<size_t> next{0};
  std::atomic<int> done{0};
  std::mutex progress_mutex;
  std::exception_ptr first_error;
  std::atomic<bool> failed{false};
  const auto work = [&] {
    for (;;) {
      if (failed || (cancel && cancel->load())) return;
      const size_t n = next.fetch_add(1);
      if (n >= count) return;
      try {
        measured[n] = measure(n);
      } catch (...) {
        std::lock_guard<std::mutex> lock(progress_mutex);
        if (!first_error) first_error = std::current_exception();
        failed = true;
        return;
      }
      const int finished = ++done;
      if (progress) {
        std::lock_guard<std::mutex> lock(progress_mutex);
        progress(finished, static_cast<int>(count));
      }
    }
  };
  if (threads == 1) {
    work();
  } else {
    std::vector<std::thread> pool;
    for (int t = 0; t < threads; ++t) pool.emplace_back(work);
    for (std::thread& t : pool) t.join();
  }
  if (first_error) std::rethrow_exception(first_error);
}

// The measured windows' means, with the run's threads and its wall time since `start`.
EvalResult finish_run(std::vector<AgentEval> results, const std::vector<char>& measured,
                      const std::vector<SelectOptions>& selections, const std::vector<int>& Ks,
                      int threads, std::chrono::steady_clock::time_point start) {
  std::vector<AgentEval> agents;
  agents.reserve(results.size());
  for (size_t n = 0; n < results.size(); ++n)
    if (measured[n]) agents.push_back(std::move(results[n]));
  EvalResult r = reduce_agent_evals(std::move(agents), selections, Ks);
  r.threads = threads;
  r.wall_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  r.agents_per_second = r.wall_seconds > 0 ? r.agents / r.wall_seconds : 0;
  return r;
}

int worker_count(const EvalOptions& options, size_t windows) {
  const int hardware = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  return std::max(
      1, std::min(options.threads > 0 ? options.threads : hardware, static_cast<int>(windows)));
}

}  // namespace

uint64_t window_seed(uint64_t seed, const std::string& scene, int64_t agent, int64_t frame) {
  uint64_t name = 1469598103934665603ull;  // FNV-1a of the scene name
  for (const unsigned char c : scene) name = (name ^ c) * 1099511628211ull;
  const uint64_t window = hash_key(name, static_cast<uint64_t>(agent), static_cast<uint64_t>(frame));
  return hash_key(seed, 0x5eedf0e1d0ull, window) >> 33;
}

EvalResult reduce_agent_evals(std::vector<AgentEval> agents,
                              const std::vector<SelectOptions>& selections,
                              const std::vector<int>& Ks) {
  std::sort(agents.begin(), agents.end(),
            [](const AgentEval& a, const AgentEval& b) { return a.index < b.index; });
  EvalResult r;
  const size_t nK = Ks.size();
  r.selections.resize(selections.size());
  for (size_t s = 0; s < selections.size(); ++s) {
    r.selections[s].select = selections[s];
    r.selections[s].at_k.resize(nK);
    for (size_t k = 0; k < nK; ++k) r.selections[s].at_k[k].K = Ks[k];
  }
  double corr_sum = 0, central_sum = 0;
  int central_n = 0;
  for (const AgentEval& a : agents) {
    if (a.at.size() != selections.size())
      fail("evaluation: agent " + std::to_string(a.index) + " has " + std::to_string(a.at.size()) +
           " selections, expected " + std::to_string(selections.size()));
    for (size_t s = 0; s < selections.size(); ++s) {
      if (a.at[s].size() != nK)
        fail("evaluation: agent " + std::to_string(a.index) + " has " +
             std::to_string(a.at[s].size()) + " K values, expected " + std::to_string(nK));
      for (size_t k = 0; k < nK; ++k) {
        const AgentAtK& m = a.at[s][k];
        EvalAtK& e = r.selections[s].at_k[k];
        e.min_ade += m.min_ade;
        e.min_fde += m.min_fde;
        e.miss_rate += m.miss ? 1 : 0;
        e.miss_rate_max += m.miss_max ? 1 : 0;
        e.regret += m.regret;
      }
    }
    r.oracle_ade += a.oracle_ade;
    r.oracle_fde += a.oracle_fde;
    if (std::isfinite(a.rank_corr)) {
      corr_sum += a.rank_corr;
      ++r.rank_corr_agents;
    }
    if (std::isfinite(a.centrality_rank_corr)) {
      central_sum += a.centrality_rank_corr;
      ++central_n;
    }
    r.medoid_ade += a.medoid_ade;
    r.medoid_fde += a.medoid_fde;
    r.cv_ade += a.cv_ade;
    r.cv_fde += a.cv_fde;
    r.cv_set_min_ade += a.cv_set_min_ade;
    r.cv_set_min_fde += a.cv_set_min_fde;
  }
  r.agents = static_cast<int>(agents.size());
  if (r.agents > 0) {
    const double inv = 1.0 / r.agents;
    for (SelectionEval& se : r.selections)
      for (EvalAtK& e : se.at_k) {
        e.min_ade *= inv;
        e.min_fde *= inv;
        e.miss_rate *= inv;
        e.miss_rate_max *= inv;
        e.regret *= inv;
      }
    r.oracle_ade *= inv;
    r.oracle_fde *= inv;
    r.medoid_ade *= inv;
    r.medoid_fde *= inv;
    r.cv_ade *= inv;
    r.cv_fde *= inv;
    r.cv_set_min_ade *= inv;
    r.cv_set_min_fde *= inv;
  }
  r.at_k = r.selections.empty() ? std::vector<EvalAtK>{} : r.selections[0].at_k;
  r.mean_centrality_rank_corr = central_n > 0 ? central_sum / central_n : NAN;
  r.mean_rank_corr = r.rank_corr_agents > 0 ? corr_sum / r.rank_corr_agents : NAN;
  r.per_agent = std::move(agents);
  return r;
}

std::vector<int> chosen_windows(int count, int stride, int limit) {
  std::vector<int> out;
  for (int i = 0; i < count && (limit <= 0 || static_cast<int>(out.size()) < limit); i += stride)
    out.push_back(i);
  return out;
}

EvalResult evaluate(const DiceModel& model, const std::vector<Scene>& scenes,
                    const std::vector<SampleRef>& windows, const EvalOptions& options,
                    const ProgressFn& progress, const std::atomic<bool>* cancel) {
  const auto start = std::chrono::steady_clock::now();
  const ModelConfig& config = model.config();
  check_run_options(options, options.predict.M);
  if (!(options.input_scale > 0) || !std::isfinite(options.input_scale))
    fail("--input-scale: expected a factor > 0, got " + std::to_string(options.input_scale));
  PredictOptions po = options.predict;
  po.record_trace = false;
  po.threads = 1;  // parallel over agents instead: no team start-up per denoiser call
  po.select.K = *std::max_element(options.Ks.begin(), options.Ks.end());
  validate_options(po, config);

  WindowSpec spec;
  spec.T_p = config.T_p;
  spec.T_f = config.T_f;
  spec.neighbour_radius = config.neighbour_radius;
  const std::vector<int> chosen = run_windows(static_cast<int>(windows.size()), options);

  const double scale = options.input_scale;
  const std::vector<Scene> scaled = scale != 1.0 ? scaled_scenes(scenes, scale) : std::vector<Scene>{};
  const std::vector<Scene>& model_scenes = scale != 1.0 ? scaled : scenes;

  std::vector<SelectOptions> selections = {po.select};
  for (SelectOptions so : options.extra_selections) {
    so.K = po.select.K;
    selections.push_back(so);
  }

  const int threads = worker_count(options, chosen.size());
  std::vector<AgentEval> results(chosen.size());
  std::vector<char> measured;
  run_parallel(
      chosen.size(), threads,
      [&](size_t n) {
        return evaluate_agent(model, model_scenes, windows[chosen[n]], chosen[n], spec, po,
                              selections, options.Ks, scale, options.keep_prediction, results[n]);
      },
      measured, progress, cancel);

  return finish_run(std::move(results), measured, selections, options.Ks, threads, start);
}

EvalResult evaluate_set(const PredictionSet& set, const EvalOptions& options,
                        const ProgressFn& progress, const std::atomic<bool>* cancel) {
  const auto start = std::chrono::steady_clock::now();
  const int M = set.samples();
  check_run_options(options, M);
  if (!set.has_future())
    fail(set.paths().front() +
         ": the set has no tensor \"future\" (the ground truth): there is nothing to measure "
         "(docs/predictions.md)");
  const int K = *std::max_element(options.Ks.begin(), options.Ks.end());
  std::vector<SelectOptions> selections = {options.predict.select};
  for (const SelectOptions& so : options.extra_selections) selections.push_back(so);
  for (SelectOptions& so : selections) {
    so.K = K;
    if (so.selector == SelectorKind::nms && !set.has_scores())
      fail(
          "--select nms: NMS ranks by score and this set has no tensor \"scores\"; use "
          "clustering, kmedoids, random or first (which need none)");
    if (so.selector == SelectorKind::kmedoids && so.medoid_temperature != 0 && !set.has_scores())
      fail(
          "--medoid-temperature: weighted k-medoids weighs by score and this set has no "
          "tensor \"scores\"; use uniform weights (kmedoids without :T)");
  }
  if (set.windows() > std::numeric_limits<int>::max()) fail("prediction set: too many windows");
  const std::vector<int> chosen = run_windows(static_cast<int>(set.windows()), options);
  const int threads = worker_count(options, chosen.size());
  std::vector<AgentEval> results(chosen.size());
  std::vector<char> measured;
  const uint64_t seed = options.predict.select.seed;
  run_parallel(
      chosen.size(), threads,
      [&](size_t n) {
        const int index = chosen[n];
        Prediction p = set.unselected_prediction(index, false);
        const uint64_t select_seed =
            window_seed(seed, p.sample.scene_name, p.sample.agent_id, p.sample.frame);
        measure_window(p, index, select_seed, selections, options.Ks, 1.0, results[n]);
        return true;
      },
      measured, progress, cancel);
  return finish_run(std::move(results), measured, selections, options.Ks, threads, start);
}

}  // namespace dice
