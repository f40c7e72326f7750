#include "core/sampling/metrics.h"

#include <algorithm>
#include <cmath>
#include <iterator>
#include <limits>
#include <numeric>
#include <string>

#include "core/base/common.h"

namespace dice {

static void check_steps(int T) {
  if (T < 1) fail("metrics: T = " + std::to_string(T) + " must be at least 1");
}

static double point_error(const float* pred, const float* gt, int t) {
  return std::hypot(double(pred[2 * t]) - gt[2 * t], double(pred[2 * t + 1]) - gt[2 * t + 1]);
}

double ade(const float* pred, const float* gt, int T) {
  check_steps(T);
  double sum = 0;
  for (int t = 0; t < T; ++t) sum += point_error(pred, gt, t);
  return sum / T;
}

double fde(const float* pred, const float* gt, int T) {
  check_steps(T);
  return point_error(pred, gt, T - 1);
}

double max_pointwise(const float* pred, const float* gt, int T) {
  check_steps(T);
  double worst = 0;
  for (int t = 0; t < T; ++t) worst = std::max(worst, point_error(pred, gt, t));
  return worst;
}

void constant_velocity(double vx, double vy, int T, float* out) {
  check_steps(T);
  for (int t = 0; t < T; ++t) {
    out[2 * t] = static_cast<float>((t + 1) * vx);
    out[2 * t + 1] = static_cast<float>((t + 1) * vy);
  }
}

void constant_velocity_set(double vx, double vy, int T, float* out) {
  static_assert(std::size(kCvHeadingsDeg) * std::size(kCvSpeedFactors) == kCvSetSize);
  static_assert(kCvHeadingsDeg[kCvPlainMember / 4] == 0 && kCvSpeedFactors[kCvPlainMember % 4] == 1);
  int member = 0;
  for (double degrees : kCvHeadingsDeg) {
    const double a = degrees * M_PI / 180, c = std::cos(a), s = std::sin(a);
    for (double factor : kCvSpeedFactors) {
      constant_velocity(factor * (c * vx - s * vy), factor * (s * vx + c * vy), T,
                        out + static_cast<size_t>(member) * T * 2);
      ++member;
    }
  }
}

double psi(const float* pred, const float* gt, int T, double lambda) {
  return ade(pred, gt, T) + lambda * fde(pred, gt, T);
}

// Ranks 1..n with tied values sharing the mean of the ranks they span.
static std::vector<double> average_ranks(const std::vector<double>& v) {
  const size_t n = v.size();
  std::vector<size_t> order(n);
  std::iota(order.begin(), order.end(), size_t(0));
  std::sort(order.begin(), order.end(), [&v](size_t a, size_t b) { return v[a] < v[b]; });
  std::vector<double> rank(n);
  for (size_t i = 0; i < n;) {
    size_t j = i;
    while (j + 1 < n && v[order[j + 1]] == v[order[i]]) ++j;
    const double mean_rank = 0.5 * double(i + j) + 1.0;
    for (size_t k = i; k <= j; ++k) rank[order[k]] = mean_rank;
    i = j + 1;
  }
  return rank;
}

double spearman(const std::vector<double>& a, const std::vector<double>& b) {
  if (a.size() != b.size()) {
    fail("spearman: sizes differ (" + std::to_string(a.size()) + " vs " +
         std::to_string(b.size()) + ")");
  }
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const size_t n = a.size();
  if (n < 2) return nan;
  for (size_t i = 0; i < n; ++i)
    if (std::isnan(a[i]) || std::isnan(b[i])) return nan;
  const std::vector<double> ra = average_ranks(a), rb = average_ranks(b);
  const double mean = 0.5 * double(n + 1);  // the mean of any average-rank vector
  double sab = 0, saa = 0, sbb = 0;
  for (size_t i = 0; i < n; ++i) {
    const double da = ra[i] - mean, db = rb[i] - mean;
    sab += da * db;
    saa += da * da;
    sbb += db * db;
  }
  if (saa == 0 || sbb == 0) return nan;
  return sab / std::sqrt(saa * sbb);
}

std::vector<double> centrality_scores(const float* traj, int M, int T) {
  check_steps(T);
  if (M < 1) fail("centrality: M = " + std::to_string(M) + " must be at least 1");
  return centrality_scores(pairwise_ade(traj, M, T), M);
}

std::vector<double> pairwise_ade(const float* traj, int M, int T) {
  check_steps(T);
  if (M < 1) fail("pairwise ADE: M = " + std::to_string(M) + " must be at least 1");
  const size_t stride = size_t(T) * 2;
  std::vector<double> d(size_t(M) * M, 0.0);
  for (int i = 0; i < M; ++i)
    for (int j = i + 1; j < M; ++j)
      d[size_t(i) * M + j] = d[size_t(j) * M + i] = ade(traj + i * stride, traj + j * stride, T);
  return d;
}

std::vector<double> centrality_scores(const std::vector<double>& pairwise, int M) {
  if (M < 1) fail("centrality: M = " + std::to_string(M) + " must be at least 1");
  if (pairwise.size() != size_t(M) * M)
    fail("centrality: " + std::to_string(pairwise.size()) + " pairwise distances for M = " +
         std::to_string(M) + " (expected M²)");
  std::vector<double> sum(M, 0.0);
  for (int i = 0; i < M; ++i)
    for (int j = i + 1; j < M; ++j) {
      const double d = pairwise[size_t(i) * M + j];
      sum[i] += d;
      sum[j] += d;
    }
  std::vector<double> out(M, 0.0);
  if (M > 1)
    for (int i = 0; i < M; ++i) out[i] = -sum[i] / (M - 1);
  return out;
}

AgentMetrics agent_metrics(const float* traj, int M, int T, const float* gt,
                           const std::vector<int>& kept, const std::vector<float>& scores,
                           double lambda, double miss_threshold) {
  check_steps(T);
  if (M < 1) fail("metrics: M = " + std::to_string(M) + " must be at least 1");
  if (kept.empty()) fail("metrics: no kept candidates");
  return kept_metrics(candidate_metrics(traj, M, T, gt, scores, lambda), traj, M, T, gt, kept,
                      miss_threshold);
}

AgentMetrics candidate_metrics(const float* traj, int M, int T, const float* gt,
                               const std::vector<float>& scores, double lambda) {
  check_steps(T);
  if (M < 1) fail("metrics: M = " + std::to_string(M) + " must be at least 1");
  if (!scores.empty() && int(scores.size()) != M) {
    fail("metrics: " + std::to_string(scores.size()) + " scores for M = " + std::to_string(M) +
         " candidates");
  }
  const size_t stride = size_t(T) * 2;
  AgentMetrics m;
  m.ade_all.resize(M);
  m.fde_all.resize(M);
  m.psi_all.resize(M);
  for (int j = 0; j < M; ++j) {
    m.ade_all[j] = ade(traj + j * stride, gt, T);
    m.fde_all[j] = fde(traj + j * stride, gt, T);
    m.psi_all[j] = m.ade_all[j] + lambda * m.fde_all[j];
  }
  m.oracle_ade = *std::min_element(m.ade_all.begin(), m.ade_all.end());
  m.oracle_fde = *std::min_element(m.fde_all.begin(), m.fde_all.end());
  m.oracle_index = int(std::min_element(m.psi_all.begin(), m.psi_all.end()) - m.psi_all.begin());
  if (scores.empty()) {
    m.rank_corr = std::numeric_limits<double>::quiet_NaN();
  } else {
    std::vector<double> s(scores.begin(), scores.end()), neg_psi(M);
    for (int j = 0; j < M; ++j) neg_psi[j] = -m.psi_all[j];
    m.rank_corr = spearman(s, neg_psi);
  }
  return m;
}

AgentMetrics kept_metrics(AgentMetrics m, const float* traj, int M, int T, const float* gt,
                          const std::vector<int>& kept, double miss_threshold) {
  check_steps(T);
  if (kept.empty()) fail("metrics: no kept candidates");
  if (m.ade_all.size() != size_t(M) || m.fde_all.size() != size_t(M))
    fail("metrics: candidate metrics for " + std::to_string(m.ade_all.size()) +
         " candidates, M = " + std::to_string(M));
  const size_t stride = size_t(T) * 2;
  const double inf = std::numeric_limits<double>::infinity();
  m.min_ade = m.min_fde = inf;
  m.miss = m.miss_max = true;
  for (int k : kept) {
    if (k < 0 || k >= M) {
      fail("metrics: kept index " + std::to_string(k) + " outside 0.." + std::to_string(M - 1));
    }
    m.min_ade = std::min(m.min_ade, m.ade_all[k]);
    m.min_fde = std::min(m.min_fde, m.fde_all[k]);
    if (m.fde_all[k] <= miss_threshold) m.miss = false;
    if (max_pointwise(traj + k * stride, gt, T) <= miss_threshold) m.miss_max = false;
  }
  m.regret = m.min_fde - m.oracle_fde;
  return m;
}

}  // namespace dice
