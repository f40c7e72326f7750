// Evaluation over a dataset split: one prediction per agent, then the selection and metrics at
// each K. Used by `dice eval` and by the viewer's failure finder.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "core/dataset.h"
#include "core/predict.h"

namespace dice {

struct EvalOptions {
  PredictOptions predict;            // M, steps, sampler, seed, threads, selector, ω, …
  std::vector<int> Ks = {1, 5, 10, 20};
  int limit = 0;                     // evaluate only the first `limit` agents (0 = all)
  int stride = 1;                    // or every stride-th agent (spread over the split)
  // More selections scored on the same samples (a sweep of ω or r costs no extra sampling).
  // The first entry of EvalResult::selections is always predict.select.
  std::vector<SelectOptions> extra_selections;
  // MID's ETH convention: scene coordinates × input_scale before the model sees them, errors
  // reported back in the recording's metres (÷ input_scale). 1 = off.
  double input_scale = 1.0;
};

struct EvalAtK {
  int K = 0;
  double min_ade = 0, min_fde = 0;   // means over agents
  double miss_rate = 0;              // MR_K: final point > 2 m for every kept trajectory
  double miss_rate_max = 0;          // the max-pointwise variant
  double regret = 0;                 // mean minFDE_K(kept) − minFDE_M(all)
};

struct SelectionEval {
  SelectOptions select;              // K is the largest of EvalOptions::Ks
  std::vector<EvalAtK> at_k;
};

struct AgentEval {
  int index = 0;                     // window index in the split
  std::string scene;
  int64_t agent = 0, frame = 0;
  std::vector<double> min_ade, min_fde;  // per K, same order as EvalOptions::Ks
  double oracle_ade = 0, oracle_fde = 0;
  double rank_corr = 0;              // NaN when undefined
  double centrality_rank_corr = 0;   // Spearman(centrality_scores, −ψ); NaN when undefined
  double medoid_ade = 0, medoid_fde = 0;  // of the most central candidate
  int oracle_rank = 0;               // score rank of the oracle (best-ψ) candidate, 0 = top
};

struct EvalResult {
  std::vector<EvalAtK> at_k;              // of the first selection (predict.select)
  std::vector<SelectionEval> selections;  // predict.select, then extra_selections
  double oracle_ade = 0, oracle_fde = 0;  // best of all M
  double mean_rank_corr = 0;              // over agents where it is defined
  int rank_corr_agents = 0;
  // The parameter-free reference (metrics.h centrality_scores): its mean rank correlation and
  // the mean ADE/FDE of its top-1 (the medoid), beside the scorer's.
  double mean_centrality_rank_corr = 0;
  double medoid_ade = 0, medoid_fde = 0;
  int agents = 0;
  double wall_seconds = 0;
  std::vector<AgentEval> per_agent;
};

using ProgressFn = std::function<void(int done, int total)>;

EvalResult evaluate(const DiceModel& model, const std::vector<Scene>& scenes,
                    const std::vector<SampleRef>& windows, const EvalOptions& options,
                    const ProgressFn& progress = {});

}  // namespace dice
