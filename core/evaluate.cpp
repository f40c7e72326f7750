#include "core/evaluate.h"

#include <algorithm>
#include <chrono>
#include <cmath>

#include "core/scene.h"

namespace dice {

EvalResult evaluate(const DiceModel& model, const std::vector<Scene>& scenes,
                    const std::vector<SampleRef>& windows, const EvalOptions& options,
                    const ProgressFn& progress) {
  const auto start = std::chrono::steady_clock::now();
  const ModelConfig& config = model.config();
  if (options.Ks.empty()) fail("eval: no K given");
  for (int K : options.Ks)
    if (K < 1 || K > options.predict.M)
      fail("--k: K = " + std::to_string(K) + " must be between 1 and M = " +
           std::to_string(options.predict.M));
  if (options.stride < 1) fail("--stride: must be at least 1");
  if (!(options.input_scale > 0) || !std::isfinite(options.input_scale))
    fail("--input-scale: expected a factor > 0, got " + std::to_string(options.input_scale));
  PredictOptions po = options.predict;
  po.record_trace = false;
  po.select.K = *std::max_element(options.Ks.begin(), options.Ks.end());
  validate_options(po, config);

  WindowSpec spec;
  spec.T_p = config.T_p;
  spec.T_f = config.T_f;
  spec.neighbour_radius = config.neighbour_radius;
  std::vector<int> chosen;
  for (int i = 0; i < static_cast<int>(windows.size()); i += options.stride) {
    chosen.push_back(i);
    if (options.limit > 0 && static_cast<int>(chosen.size()) >= options.limit) break;
  }

  const double scale = options.input_scale;
  std::vector<Scene> scaled;
  if (scale != 1.0) {
    scaled = scenes;
    for (Scene& s : scaled) {
      for (AgentTrack& t : s.agents)
        for (TrackPoint& q : t.points) {
          q.x *= scale;
          q.y *= scale;
        }
      for (Lane& l : s.lanes)
        for (Vec2& q : l.points) q *= scale;
    }
  }
  const std::vector<Scene>& model_scenes = scale != 1.0 ? scaled : scenes;

  std::vector<SelectOptions> selections = {po.select};
  for (SelectOptions so : options.extra_selections) {
    so.K = po.select.K;
    selections.push_back(so);
  }
  EvalResult r;
  const size_t nK = options.Ks.size();
  r.selections.resize(selections.size());
  for (size_t s = 0; s < selections.size(); ++s) {
    r.selections[s].select = selections[s];
    r.selections[s].at_k.resize(nK);
    for (size_t k = 0; k < nK; ++k) r.selections[s].at_k[k].K = options.Ks[k];
  }
  double corr_sum = 0, central_sum = 0;
  int central_n = 0;
  for (size_t n = 0; n < chosen.size(); ++n) {
    const AgentSample sample = build_sample(model_scenes, windows[chosen[n]], spec);
    if (static_cast<int>(sample.future.size()) != config.T_f) continue;
    Prediction p = predict(model, sample, po);
    if (scale != 1.0) {
      // Back to the recording's metres: metrics, miss radius and ω/r then mean what they say.
      const float inv = static_cast<float>(1.0 / scale);
      for (std::vector<float>* v : {&p.traj_local, &p.traj_world, &p.truth_local, &p.truth_world})
        for (float& x : *v) x *= inv;
    }
    AgentEval a;
    a.index = chosen[n];
    a.scene = sample.scene_name;
    a.agent = sample.agent_id;
    a.frame = sample.frame;
    for (size_t s = 0; s < selections.size(); ++s)
    for (size_t k = 0; k < nK; ++k) {
      SelectOptions so = selections[s];
      so.K = options.Ks[k];
      reselect(p, so);
      const AgentMetrics& m = p.metrics;
      EvalAtK& e = r.selections[s].at_k[k];
      e.min_ade += m.min_ade;
      e.min_fde += m.min_fde;
      e.miss_rate += m.miss ? 1 : 0;
      e.miss_rate_max += m.miss_max ? 1 : 0;
      e.regret += m.regret;
      if (s != 0) continue;
      a.min_ade.push_back(m.min_ade);
      a.min_fde.push_back(m.min_fde);
      if (k == 0) {
        a.oracle_ade = m.oracle_ade;
        a.oracle_fde = m.oracle_fde;
        a.rank_corr = m.rank_corr;
        const int M = p.options.M, T = p.config.T_f;
        const std::vector<double> central = centrality_scores(p.traj_local.data(), M, T);
        std::vector<double> neg_psi(M);
        for (int j = 0; j < M; ++j) neg_psi[j] = -m.psi_all[j];
        a.centrality_rank_corr = spearman(central, neg_psi);
        const int medoid = static_cast<int>(std::max_element(central.begin(), central.end()) - central.begin());
        a.medoid_ade = m.ade_all[medoid];
        a.medoid_fde = m.fde_all[medoid];
        a.oracle_rank = 0;
        const float oracle_score = p.scores[m.oracle_index];
        for (float s : p.scores) a.oracle_rank += s > oracle_score ? 1 : 0;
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
    r.per_agent.push_back(std::move(a));
    if (progress) progress(static_cast<int>(n + 1), static_cast<int>(chosen.size()));
  }
  r.agents = static_cast<int>(r.per_agent.size());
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
  }
  r.at_k = r.selections[0].at_k;
  r.mean_centrality_rank_corr = central_n > 0 ? central_sum / central_n : NAN;
  r.mean_rank_corr = r.rank_corr_agents > 0 ? corr_sum / r.rank_corr_agents : NAN;
  r.wall_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return r;
}

}  // namespace dice
