#include <catch2/catch.hpp>

#include <cmath>
#include <vector>

#include "core/base/common.h"
#include "core/sampling/metrics.h"

using namespace dice;

TEST_CASE("ADE, FDE, max pointwise and psi by hand") {
  // Errors per step: 0, 1, 5 (a 3-4-5 triangle at the end).
  const std::vector<float> gt = {0, 0, 1, 0, 2, 0};
  const std::vector<float> pred = {0, 0, 1, 1, 5, 4};
  REQUIRE(ade(pred.data(), gt.data(), 3) == Approx(2.0));
  REQUIRE(fde(pred.data(), gt.data(), 3) == Approx(5.0));
  REQUIRE(max_pointwise(pred.data(), gt.data(), 3) == Approx(5.0));
  REQUIRE(psi(pred.data(), gt.data(), 3, 1.5) == Approx(2.0 + 7.5));
  // The worst point need not be the last one.
  const std::vector<float> loop = {0, 3, 1, 0, 2, 0};
  REQUIRE(max_pointwise(loop.data(), gt.data(), 3) == Approx(3.0));
  REQUIRE(fde(loop.data(), gt.data(), 3) == 0.0);
  REQUIRE(ade(gt.data(), gt.data(), 3) == 0.0);
  REQUIRE_THROWS_AS(ade(gt.data(), gt.data(), 0), Error);
  REQUIRE_THROWS_AS(fde(gt.data(), gt.data(), 0), Error);
}

TEST_CASE("spearman: perfect, reversed, ties and undefined cases") {
  REQUIRE(spearman({1, 2, 3, 4}, {10, 20, 30, 40}) == Approx(1.0));
  REQUIRE(spearman({1, 2, 3, 4}, {1, 4, 9, 100}) == Approx(1.0));  // any monotone map
  REQUIRE(spearman({1, 2, 3, 4}, {4, 3, 2, 1}) == Approx(-1.0));
  // Hand-computed with average ranks: a = {1, 2, 2, 3} → ranks {1, 2.5, 2.5, 4};
  // b = {1, 3, 2, 4} → ranks {1, 3, 2, 4}. Centred: {−1.5, 0, 0, 1.5}, {−1.5, .5, −.5, 1.5};
  // Σab = 4.5, Σa² = 4.5, Σb² = 5 → ρ = 4.5/√22.5 = 0.948683.
  REQUIRE(spearman({1, 2, 2, 3}, {1, 3, 2, 4}) == Approx(4.5 / std::sqrt(22.5)));
  // Ties on both sides in the same places are still a perfect correlation.
  REQUIRE(spearman({5, 5, 1, 7}, {2, 2, 0, 9}) == Approx(1.0));
  // No association: ranks {1,2,3,4} vs {2,4,1,3}: Σd² = 1+4+4+1 = 10, ρ = 1 − 6·10/60 = 0.
  REQUIRE(spearman({1, 2, 3, 4}, {2, 4, 1, 3}) == Approx(0.0).margin(1e-12));
  REQUIRE(std::isnan(spearman({1, 1, 1}, {1, 2, 3})));
  REQUIRE(std::isnan(spearman({1, 2, 3}, {4, 4, 4})));
  REQUIRE(std::isnan(spearman({1}, {2})));
  REQUIRE(std::isnan(spearman({}, {})));
  REQUIRE(std::isnan(spearman({1, NAN, 3}, {1, 2, 3})));
  REQUIRE_THROWS_AS(spearman({1, 2}, {1, 2, 3}), Error);
}

namespace {

// Four candidates of T = 2 steps against a truth that walks along x: (1, 0), (2, 0).
const std::vector<float> kTruth = {1, 0, 2, 0};
const std::vector<float> kCandidates = {
    1, 0, 2, 0,    // 0: perfect (ADE 0, FDE 0)
    1, 3, 2, 0,    // 1: ends right, 3 m off midway (ADE 1.5, FDE 0, max 3)
    1, 0, 2, 2.5f, // 2: ends 2.5 m off (ADE 1.25, FDE 2.5)
    1, 1, 2, 1,    // 3: 1 m off throughout (ADE 1, FDE 1)
};

}  // namespace

TEST_CASE("agent metrics by hand") {
  const std::vector<float> scores = {0.1f, 0.2f, 0.3f, 0.4f};
  const AgentMetrics m = agent_metrics(kCandidates.data(), 4, 2, kTruth.data(), {2, 3}, scores);
  REQUIRE(m.ade_all == std::vector<double>{0, 1.5, 1.25, 1});
  REQUIRE(m.fde_all == std::vector<double>{0, 0, 2.5, 1});
  REQUIRE(m.psi_all[2] == Approx(1.25 + 1.5 * 2.5));
  REQUIRE(m.min_ade == Approx(1.0));
  REQUIRE(m.min_fde == Approx(1.0));
  REQUIRE_FALSE(m.miss);      // 3 ends within 2 m
  REQUIRE_FALSE(m.miss_max);  // 3 is never more than 1 m off
  REQUIRE(m.oracle_ade == 0.0);
  REQUIRE(m.oracle_fde == 0.0);
  REQUIRE(m.oracle_index == 0);
  REQUIRE(m.regret == Approx(1.0));
  // ψ = {0, 1.5, 5, 2.5}: −ψ ranks {4, 3, 1, 2}; scores ranks {1, 2, 3, 4} → Σd² = 9+1+4+4 = 18,
  // ρ = 1 − 6·18/60 = −0.8.
  REQUIRE(m.rank_corr == Approx(-0.8));
}

TEST_CASE("agent metrics: min ADE and min FDE come from different candidates") {
  // Kept {1, 3}: the best ADE is 3's (1.0), the best FDE is 1's (0).
  const AgentMetrics m = agent_metrics(kCandidates.data(), 4, 2, kTruth.data(), {1, 3}, {});
  REQUIRE(m.min_ade == Approx(1.0));
  REQUIRE(m.min_fde == 0.0);
  REQUIRE(m.regret == 0.0);
  REQUIRE(std::isnan(m.rank_corr));
}

TEST_CASE("agent metrics: miss by final point and miss by max pointwise error") {
  // Kept {1}: ends on the truth (no miss) but is 3 m off midway (a devkit-style miss).
  const AgentMetrics one = agent_metrics(kCandidates.data(), 4, 2, kTruth.data(), {1}, {});
  REQUIRE_FALSE(one.miss);
  REQUIRE(one.miss_max);
  // Kept {2}: 2.5 m off at the end → both.
  const AgentMetrics two = agent_metrics(kCandidates.data(), 4, 2, kTruth.data(), {2}, {});
  REQUIRE(two.miss);
  REQUIRE(two.miss_max);
  // A threshold above 2.5 makes it a hit; exactly at the threshold is not a miss.
  REQUIRE_FALSE(agent_metrics(kCandidates.data(), 4, 2, kTruth.data(), {2}, {}, 1.5, 2.5).miss);
  // Perfect scores: the ranking of scores equals that of −ψ.
  const std::vector<float> perfect = {9, 7, 1, 5};
  REQUIRE(agent_metrics(kCandidates.data(), 4, 2, kTruth.data(), {0}, perfect).rank_corr ==
          Approx(1.0));
}

TEST_CASE("agent metrics refuse bad input") {
  REQUIRE_THROWS_AS(agent_metrics(kCandidates.data(), 4, 2, kTruth.data(), {}, {}), Error);
  REQUIRE_THROWS_AS(agent_metrics(kCandidates.data(), 4, 2, kTruth.data(), {4}, {}), Error);
  REQUIRE_THROWS_AS(agent_metrics(kCandidates.data(), 4, 2, kTruth.data(), {-1}, {}), Error);
  REQUIRE_THROWS_AS(agent_metrics(kCandidates.data(), 4, 2, kTruth.data(), {0}, {1, 2}), Error);
}

TEST_CASE("centrality_scores: minus the mean ADE to the other candidates") {
  // T = 1: ADE is the distance between the points 0, 1 and 3 on the x axis.
  const std::vector<float> traj = {0, 0, 1, 0, 3, 0};
  const std::vector<double> c = dice::centrality_scores(traj.data(), 3, 1);
  REQUIRE(c.size() == 3);
  CHECK(c[0] == Approx(-2.0));
  CHECK(c[1] == Approx(-1.5));
  CHECK(c[2] == Approx(-2.5));
  // T = 2 averages over the steps; one candidate has a single score of 0.
  const std::vector<float> two = {0, 0, 0, 0, 0, 3, 0, 4};
  const std::vector<double> c2 = dice::centrality_scores(two.data(), 2, 2);
  CHECK(c2[0] == Approx(-3.5));
  CHECK(c2[1] == Approx(-3.5));
  CHECK(dice::centrality_scores(two.data(), 1, 2) == std::vector<double>{0.0});
  CHECK_THROWS(dice::centrality_scores(two.data(), 0, 2));
}

TEST_CASE("metrics in two parts equal agent_metrics for every kept set") {
  // Random candidates: the candidates' part once, then many kept sets, as dice eval does.
  const int M = 30, T = 12;
  std::vector<float> traj(static_cast<size_t>(M) * T * 2), truth(T * 2);
  uint64_t state = 11;
  auto next = [&state] {
    state = state * 6364136223846793005ull + 1442695040888963407ull;
    return static_cast<float>((state >> 40) % 4000) / 1000.0f - 2.0f;
  };
  for (float& v : traj) v = next();
  for (float& v : truth) v = next();
  std::vector<float> scores(M);
  for (float& v : scores) v = next();
  const AgentMetrics base = candidate_metrics(traj.data(), M, T, truth.data(), scores, 1.5);
  for (const std::vector<int>& kept :
       {std::vector<int>{0}, std::vector<int>{5, 3, 29}, std::vector<int>{7, 8, 9, 10, 11, 12}}) {
    const AgentMetrics want = agent_metrics(traj.data(), M, T, truth.data(), kept, scores, 1.5, 1.0);
    const AgentMetrics got = kept_metrics(base, traj.data(), M, T, truth.data(), kept, 1.0);
    REQUIRE(got.min_ade == want.min_ade);
    REQUIRE(got.min_fde == want.min_fde);
    REQUIRE(got.miss == want.miss);
    REQUIRE(got.miss_max == want.miss_max);
    REQUIRE(got.oracle_ade == want.oracle_ade);
    REQUIRE(got.oracle_fde == want.oracle_fde);
    REQUIRE(got.oracle_index == want.oracle_index);
    REQUIRE(got.regret == want.regret);
    REQUIRE(got.rank_corr == want.rank_corr);
    REQUIRE(got.psi_all == want.psi_all);
  }
  REQUIRE_THROWS_AS(kept_metrics(base, traj.data(), M, T, truth.data(), {}), Error);
  REQUIRE_THROWS_AS(kept_metrics(base, traj.data(), M, T, truth.data(), {M}), Error);
  REQUIRE_THROWS_AS(kept_metrics(base, traj.data(), M - 1, T, truth.data(), {0}), Error);
  // The centrality from the shared pairwise matrix is the one computed on its own.
  const std::vector<double> pairs = pairwise_ade(traj.data(), M, T);
  REQUIRE(centrality_scores(pairs, M) == centrality_scores(traj.data(), M, T));
  for (int i = 0; i < M; ++i)
    for (int j = 0; j < M; ++j)
      REQUIRE(pairs[static_cast<size_t>(i) * M + j] ==
              (i == j ? 0.0 : ade(&traj[static_cast<size_t>(std::min(i, j)) * T * 2],
                                  &traj[static_cast<size_t>(std::max(i, j)) * T * 2], T)));
  REQUIRE_THROWS_AS(centrality_scores(pairs, M - 1), Error);
}

TEST_CASE("constant velocity: the last step repeated, and the fixed set of 20 around it") {
  float cv[2 * 3];
  constant_velocity(0.5, -0.25, 3, cv);
  CHECK(std::vector<float>(cv, cv + 6) == std::vector<float>{0.5f, -0.25f, 1.f, -0.5f, 1.5f, -0.75f});
  // A straight line at constant speed is its own CV extrapolation.
  const std::vector<float> straight = {0.5f, -0.25f, 1.f, -0.5f, 1.5f, -0.75f};
  CHECK(ade(cv, straight.data(), 3) == 0);
  CHECK(fde(cv, straight.data(), 3) == 0);

  const int T = 4;
  std::vector<float> set(kCvSetSize * T * 2);
  constant_velocity_set(1.0, 0.0, T, set.data());
  // The plain CV is a member, bit for bit.
  float plain[2 * T];
  constant_velocity(1.0, 0.0, T, plain);
  CHECK(std::vector<float>(set.begin() + kCvPlainMember * T * 2,
                           set.begin() + (kCvPlainMember + 1) * T * 2) ==
        std::vector<float>(plain, plain + 2 * T));
  // Member 0: turned by −30°, speed × 0.5; the last member: +30°, × 1.25.
  const double r = M_PI / 6;
  CHECK(set[2 * (T - 1)] == Approx(T * 0.5 * std::cos(r)));
  CHECK(set[2 * (T - 1) + 1] == Approx(-T * 0.5 * std::sin(r)));
  const float* last = set.data() + (kCvSetSize - 1) * T * 2;
  CHECK(last[2 * (T - 1)] == Approx(T * 1.25 * std::cos(r)));
  CHECK(last[2 * (T - 1) + 1] == Approx(T * 1.25 * std::sin(r)));
  // A standing agent: every member stands.
  constant_velocity_set(0, 0, T, set.data());
  for (float v : set) CHECK(v == 0);
  CHECK_THROWS(constant_velocity(1, 0, 0, cv));
}
