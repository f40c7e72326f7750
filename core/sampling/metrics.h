// Displacement metrics against ground truth. Trajectories are T×2 positions, metres.
// minADE_K and minFDE_K are minimised independently over the K kept, then averaged over agents.
#pragma once

#include <vector>

namespace dice {

// All throw dice::Error when T < 1.
double ade(const float* pred, const float* gt, int T);
double fde(const float* pred, const float* gt, int T);
double max_pointwise(const float* pred, const float* gt, int T);
// ψ = ADE + λ·FDE (eq. 12)
double psi(const float* pred, const float* gt, int T, double lambda);

// Spearman rank correlation with average ranks for ties; NaN when either side is constant, has
// fewer than 2 values or contains a NaN. Throws when the sizes differ.
double spearman(const std::vector<double>& a, const std::vector<double>& b);

struct AgentMetrics {
  double min_ade = 0, min_fde = 0;   // over the kept set
  bool miss = false;                 // every kept final point > threshold from the truth
  bool miss_max = false;             // every kept one has a max pointwise error > threshold
  double oracle_ade = 0, oracle_fde = 0;  // best of all M
  double rank_corr = 0;              // Spearman(scores, −ψ); NaN when undefined
  double regret = 0;                 // minFDE_K(kept) − minFDE_M(all)
  int oracle_index = -1;             // argmin ψ over all M
  std::vector<double> ade_all, fde_all, psi_all;  // per candidate
};

// A parameter-free reference for the scorer: −(mean ADE of candidate j to the other M − 1),
// high for candidates in the dense middle of the set. A well-calibrated generator's best sample
// is more often central than not, so Spearman(centrality, −ψ) is the bar a trained scorer
// should clear. M = 1 gives {0}.
std::vector<double> centrality_scores(const float* traj, int M, int T);

// Every pair's ADE, M×M row-major: [i][j] = [j][i] = ade(traj_i, traj_j) for i < j, zeros on
// the diagonal. Computed once, it serves the centrality below and clustering at every K and r
// (select_clustering_pairwise) with the same values those compute on their own.
std::vector<double> pairwise_ade(const float* traj, int M, int T);
std::vector<double> centrality_scores(const std::vector<double>& pairwise_ade, int M);

// The constant-velocity reference (docs/eval.md): v = the last observed displacement (position
// at the current step minus the one before, metres per step: ModelInput::x's last row, the
// extrapolation the residual scorer reads) repeated, so future step t = 1…T sits at t·v from
// the current position. out: T×2, positions relative to the current one (agent frame if v is).
void constant_velocity(double vx, double vy, int T, float* out);

// A fixed K = 20 set of constant-velocity extrapolations, so the CV reference can be scored by
// minADE20/minFDE20 like a sampler: v turned by each of kCvHeadingsDeg and scaled by each of
// kCvSpeedFactors (heading-major: member h·4 + s). The grid was fixed before any evaluation and
// is never tuned; it holds the plain CV (0°, ×1) as member kCvPlainMember.
constexpr double kCvHeadingsDeg[] = {-30, -15, 0, 15, 30};
constexpr double kCvSpeedFactors[] = {0.5, 0.75, 1.0, 1.25};
constexpr int kCvSetSize = 20;
constexpr int kCvPlainMember = 2 * 4 + 2;
void constant_velocity_set(double vx, double vy, int T, float* out);  // kCvSetSize×T×2

// traj: M×T×2; kept: indices; scores may be empty (then rank_corr = NaN). A miss is a final
// (or max pointwise) error strictly greater than the threshold. Oracle ADE and FDE are minimised
// independently over all M; oracle_index is the argmin of ψ (ties to the lower index). Throws on
// an empty kept set, an index outside 0..M−1, or scores whose size is neither 0 nor M.
AgentMetrics agent_metrics(const float* traj, int M, int T, const float* gt,
                           const std::vector<int>& kept, const std::vector<float>& scores,
                           double lambda = 1.5, double miss_threshold = 2.0);
// agent_metrics in two parts, for many kept sets of the same candidates: what does not depend
// on the kept set (per candidate, oracle, rank correlation), then the kept set's part.
// kept_metrics(candidate_metrics(…), …) is agent_metrics(…), value for value.
AgentMetrics candidate_metrics(const float* traj, int M, int T, const float* gt,
                               const std::vector<float>& scores, double lambda = 1.5);
AgentMetrics kept_metrics(AgentMetrics candidates, const float* traj, int M, int T,
                          const float* gt, const std::vector<int>& kept,
                          double miss_threshold = 2.0);

}  // namespace dice
