// Evaluation over a dataset split: one prediction per agent, then the selection and metrics at
// each K. Used by `dice eval` and by the viewer's failure finder.
#pragma once

#include <atomic>
#include <functional>
#include <string>
#include <vector>

#include "core/data/dataset.h"
#include "core/sampling/predict.h"

namespace dice {

struct EvalOptions {
  PredictOptions predict;            // M, steps, sampler, threads, selector, ω, …; the seeds are
                                     // hashed with each window (window_seed)
  std::vector<int> Ks = {1, 5, 10, 20};
  int limit = 0;                     // evaluate only the first `limit` agents (0 = all)
  int stride = 1;                    // or every stride-th agent (spread over the split)
  // More selections scored on the same samples (a sweep of ω or r costs no extra sampling).
  // The first entry of EvalResult::selections is always predict.select.
  std::vector<SelectOptions> extra_selections;
  // MID's ETH convention: scene coordinates × input_scale before the model sees them, errors
  // reported back in the recording's metres (÷ input_scale). 1 = off.
  double input_scale = 1.0;
  // Agents evaluated at once, one prediction per thread (0 = every core). The numbers do not
  // depend on it: each agent's prediction is the same on any thread, and the means are summed
  // in window order after all agents are done.
  int threads = 0;
  // Only every shard_count-th chosen window from offset shard_index (after stride and limit):
  // n shards evaluated anywhere and merged (merge_agent_evals) give the unsharded numbers.
  int shard_index = 0, shard_count = 1;
  // Called from the worker threads with each measured window's index and prediction (in the
  // recording's metres), one call per window, in no order: what --write-predictions keeps.
  std::function<void(int window_index, const Prediction& prediction)> keep_prediction;
};
using KeepPrediction = std::function<void(int window_index, const Prediction& prediction)>;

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

// One agent's numbers at one K for one selection: what EvalAtK averages.
struct AgentAtK {
  double min_ade = 0, min_fde = 0, regret = 0;
  bool miss = false, miss_max = false;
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
  // The constant-velocity reference (metrics.h): ADE/FDE of the one CV prediction, and
  // minADE/minFDE over the fixed 20-member CV set. No model involved.
  double cv_ade = 0, cv_fde = 0;
  double cv_set_min_ade = 0, cv_set_min_fde = 0;
  int oracle_rank = 0;  // score rank of the oracle (best-ψ) candidate, 0 = top;
                        // −1 without scores
  // The seeds this window's prediction used (window_seed of the run's --seed / --select-seed):
  // `dice predict --seed S --select-seed R` on the same window draws the same samples.
  uint64_t seed = 0, select_seed = 0;
  std::vector<std::vector<AgentAtK>> at;  // [selection][K], selections as in EvalResult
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
  // The constant-velocity reference, means over agents: the standard ADE/FDE of one CV
  // prediction, and minADE20/minFDE20 of the fixed CV set (kCvSetSize members).
  double cv_ade = 0, cv_fde = 0;
  double cv_set_min_ade = 0, cv_set_min_fde = 0;
  int agents = 0;
  double wall_seconds = 0;
  double agents_per_second = 0;
  int threads = 1;                        // agents evaluated at once
  std::vector<AgentEval> per_agent;       // in window order
};

// The windows a run chooses, in order, before sharding: every `stride`-th of `count`, the first
// `limit` of those (0 = all). Shard i of n holds the positions p ≡ i (mod n) of this list.
std::vector<int> chosen_windows(int count, int stride, int limit);

// The seed of one window's draw: a hash of the run's seed and the window's identity (scene,
// agent, frame), so every window starts from its own noise and random-K permutation, and a
// window's draw does not depend on the stride, the shard, the thread or which list it came from
// (dice eval and the viewer's failure finder agree). 31 bits, so it fits every seed field.
uint64_t window_seed(uint64_t seed, const std::string& scene, int64_t agent, int64_t frame);

using ProgressFn = std::function<void(int done, int total)>;

// `progress` is called from the worker threads, one call at a time; `cancel`, when given and
// set, stops the evaluation early (the result then holds the agents finished so far).
EvalResult evaluate(const DiceModel& model, const std::vector<Scene>& scenes,
                    const std::vector<SampleRef>& windows, const EvalOptions& options,
                    const ProgressFn& progress = {}, const std::atomic<bool>* cancel = nullptr);

class PredictionSet;

// A prediction set's windows measured as evaluate() measures a model's (docs/predictions.md):
// options.predict.select and extra_selections at every K, with predict.select.seed hashed with
// each window for random selection; the sampling fields of options.predict and input_scale are
// not used. Refuses a set without ground truth, and NMS (or weighted k-medoids) without scores.
EvalResult evaluate_set(const PredictionSet& set, const EvalOptions& options,
                        const ProgressFn& progress = {}, const std::atomic<bool>* cancel = nullptr);

// One window's numbers from its prediction (samples, scores, truth; metres): every selection at
// every K, the oracle, rank correlations, centrality and the constant-velocity references.
// `scale` is the input scale the model saw (the CV reference reads the model input).
void measure_window(Prediction& prediction, int window_index, uint64_t select_seed,
                    const std::vector<SelectOptions>& selections, const std::vector<int>& Ks,
                    double scale, AgentEval& out);

// The means of EvalResult from per-agent numbers, summed in window order (sorted by index
// here): evaluate() ends with it, and merging shards' agents with it gives exactly the
// unsharded result. `selections` and `Ks` say what each AgentEval::at holds.
EvalResult reduce_agent_evals(std::vector<AgentEval> agents,
                              const std::vector<SelectOptions>& selections,
                              const std::vector<int>& Ks);

}  // namespace dice
