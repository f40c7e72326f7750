#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <set>
#include <string>
#include <vector>

#include "core/base/common.h"
#include "core/base/rng.h"
#include "core/sampling/metrics.h"
#include "core/sampling/select.h"

using namespace dice;

namespace {

// Straight trajectories of T = 2 steps ending at (x, y): the first point is halfway there, so
// the endpoint distance between two of them is the distance of their ends, and ADE is 3/4 of it.
std::vector<float> straight_lines(const std::vector<std::pair<float, float>>& ends) {
  std::vector<float> traj;
  for (auto [x, y] : ends) {
    traj.insert(traj.end(), {0.5f * x, 0.5f * y, x, y});
  }
  return traj;
}

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST_CASE("trajectory distances: endpoint and ADE") {
  const std::vector<float> a = {0, 0, 1, 0, 2, 0}, b = {0, 1, 1, 2, 5, 4};
  REQUIRE(traj_distance(a.data(), b.data(), 3, TrajDistance::endpoint) == Approx(5.0));
  REQUIRE(traj_distance(a.data(), b.data(), 3, TrajDistance::ade) == Approx((1 + 2 + 5) / 3.0));
  REQUIRE(traj_distance(a.data(), a.data(), 3, TrajDistance::ade) == 0.0);
  REQUIRE_THROWS_AS(traj_distance(a.data(), b.data(), 0, TrajDistance::ade), Error);
}

TEST_CASE("NMS walks by score and suppresses within omega") {
  // Ends on the x-axis at 0, 1, 5, 5.5, 10; scores put candidate 1 first.
  const std::vector<float> traj = straight_lines({{0, 0}, {1, 0}, {5, 0}, {5.5f, 0}, {10, 0}});
  const std::vector<float> scores = {0.5f, 0.9f, 0.1f, 0.7f, 0.2f};
  const Selection sel = select_nms(traj.data(), 5, 2, scores.data(), 3, 2.0);
  // Score order: 1, 3, 0, 4, 2. Keep 1; keep 3 (4.5 away); 0 is 1 from 1 → suppressed;
  // keep 4 (4.5 from 3); 2 would be suppressed by 3 anyway.
  REQUIRE(sel.kept == std::vector<int>{1, 3, 4});
  REQUIRE(sel.decisions[1].rank == 0);
  REQUIRE(sel.decisions[3].rank == 1);
  REQUIRE(sel.decisions[0].rank == 2);
  REQUIRE(sel.decisions[4].rank == 3);
  REQUIRE(sel.decisions[2].rank == 4);
  REQUIRE(sel.decisions[0].kept == false);
  REQUIRE(sel.decisions[0].suppressed_by == 1);
  REQUIRE(sel.decisions[0].distance == Approx(1.0));
  REQUIRE(sel.decisions[2].suppressed_by == 3);
  REQUIRE(sel.decisions[2].distance == Approx(0.5));
  for (int k = 0; k < 3; ++k) {
    const Decision& d = sel.decisions[sel.kept[k]];
    REQUIRE(d.kept);
    REQUIRE_FALSE(d.filled);
    REQUIRE(d.kept_order == k);
    REQUIRE(d.suppressed_by == -1);
    REQUIRE(d.distance == -1);
  }
}

TEST_CASE("NMS: exactly omega apart suppresses, the first kept in kept order is recorded") {
  // 0 at x=0 kept, 1 at x=4 kept (> ω = 3), 2 at x=2 is within ω of both: recorded is 0,
  // the first kept, even though 1 is equally near.
  const std::vector<float> traj = straight_lines({{0, 0}, {4, 0}, {2, 0}, {3, 0}});
  const std::vector<float> scores = {3, 2, 1, 0};
  const Selection sel = select_nms(traj.data(), 4, 2, scores.data(), 2, 3.0, TrajDistance::endpoint,
                                   false);
  REQUIRE(sel.kept == std::vector<int>{0, 1});
  REQUIRE(sel.decisions[2].suppressed_by == 0);
  REQUIRE(sel.decisions[2].distance == Approx(2.0));
  REQUIRE(sel.decisions[3].suppressed_by == 0);  // exactly ω = 3 from 0: suppressed
  REQUIRE(sel.decisions[3].distance == Approx(3.0));
}

TEST_CASE("NMS fills by score among the suppressed when too few pass") {
  // All within 1 m; ω = 2: only the best passes, the rest fill in score order.
  const std::vector<float> traj = straight_lines({{0, 0}, {0.5f, 0}, {0, 0.5f}, {0.2f, 0.2f}});
  const std::vector<float> scores = {0.1f, 0.4f, 0.3f, 0.2f};
  const Selection filled = select_nms(traj.data(), 4, 2, scores.data(), 3, 2.0);
  REQUIRE(filled.kept == std::vector<int>{1, 2, 3});
  REQUIRE_FALSE(filled.decisions[1].filled);
  REQUIRE(filled.decisions[2].filled);
  REQUIRE(filled.decisions[3].filled);
  REQUIRE(filled.decisions[2].kept);
  REQUIRE(filled.decisions[2].kept_order == 1);
  REQUIRE(filled.decisions[2].suppressed_by == 1);  // who suppressed it in the threshold pass
  REQUIRE_FALSE(filled.decisions[0].kept);
  const Selection strict = select_nms(traj.data(), 4, 2, scores.data(), 3, 2.0,
                                      TrajDistance::endpoint, false);
  REQUIRE(strict.kept == std::vector<int>{1});
}

TEST_CASE("NMS: ties in score go to the lower index, omega = 0 keeps the top K by score") {
  const std::vector<float> traj = straight_lines({{0, 0}, {1, 0}, {2, 0}, {3, 0}});
  const std::vector<float> scores = {1, 2, 2, 2};
  const Selection sel = select_nms(traj.data(), 4, 2, scores.data(), 3, 0.0);
  REQUIRE(sel.kept == std::vector<int>{1, 2, 3});
  REQUIRE(sel.decisions[0].rank == 3);
  REQUIRE(sel.decisions[0].suppressed_by == -1);  // passed the threshold but K were kept
}

TEST_CASE("NMS with the ADE distance differs from the endpoint distance") {
  // Same end, different middles: endpoint distance 0, ADE distance 2 (middle 4 apart).
  const std::vector<float> traj = {0, 0, 10, 0, 0, 4, 10, 0};
  const std::vector<float> scores = {1, 0};
  REQUIRE(select_nms(traj.data(), 2, 2, scores.data(), 2, 1.0, TrajDistance::endpoint, false)
              .kept.size() == 1);
  REQUIRE(select_nms(traj.data(), 2, 2, scores.data(), 2, 1.0, TrajDistance::ade, false)
              .kept.size() == 2);
}

TEST_CASE("NMS refuses bad K, omega and scores") {
  const std::vector<float> traj(20 * 4, 0.0f), scores(20, 0.0f);
  REQUIRE(error_of([&] { select_nms(traj.data(), 20, 2, scores.data(), 30, 1.0); }) ==
          "K = 30 exceeds M = 20 samples");
  REQUIRE_THROWS_AS(select_nms(traj.data(), 20, 2, scores.data(), 0, 1.0), Error);
  REQUIRE_THROWS_AS(select_nms(traj.data(), 20, 2, scores.data(), -1, 1.0), Error);
  REQUIRE_THROWS_AS(select_nms(traj.data(), 20, 2, scores.data(), 5, -0.1), Error);
  std::vector<float> bad = scores;
  bad[7] = std::numeric_limits<float>::quiet_NaN();
  REQUIRE(error_of([&] { select_nms(traj.data(), 20, 2, bad.data(), 5, 1.0); }).find("7") !=
          std::string::npos);
}

TEST_CASE("random selection draws K distinct candidates, seeded") {
  const Selection a = select_random(20, 5, 42);
  REQUIRE(a.kept.size() == 5);
  REQUIRE(std::set<int>(a.kept.begin(), a.kept.end()).size() == 5);
  std::set<int> ranks;
  for (int j = 0; j < 20; ++j) ranks.insert(a.decisions[j].rank);
  REQUIRE(ranks.size() == 20);  // every candidate has a distinct draw position
  for (int k = 0; k < 5; ++k) {
    REQUIRE(a.decisions[a.kept[k]].rank == k);
    REQUIRE(a.decisions[a.kept[k]].kept_order == k);
  }
  REQUIRE(select_random(20, 5, 42).kept == a.kept);
  REQUIRE(select_random(20, 5, 43).kept != a.kept);
  REQUIRE(select_random(20, 8, 42).kept[4] == a.kept[4]);  // a larger K extends the draw
  REQUIRE(select_random(20, 20, 1).kept.size() == 20);
  // Every candidate gets drawn first about equally often.
  std::vector<int> first(4, 0);
  for (uint64_t seed = 0; seed < 4000; ++seed) ++first[select_random(4, 1, seed).kept[0]];
  for (int c : first) REQUIRE(std::abs(c - 1000) < 5 * 27);  // binomial sd √(4000·¼·¾) ≈ 27
  REQUIRE_THROWS_AS(select_random(5, 6, 0), Error);
  REQUIRE_THROWS_AS(select_random(5, 0, 0), Error);
}

TEST_CASE("clustering covers the most candidates greedily") {
  // Three groups on the x-axis: 4 around x=0, 2 around x=10, 1 at x=20 (ADE = 3/4 · end distance
  // for these straight lines, so r = 1 covers ends within 4/3).
  const std::vector<float> traj =
      straight_lines({{20, 0}, {0, 0}, {10, 0}, {0.5f, 0}, {-0.5f, 0}, {11, 0}, {0, 1}});
  const Selection sel = select_clustering(traj.data(), 7, 2, 3, 1.0);
  // Candidate 1 (x=0) covers 1, 3, 4, 6 (4); then 2 (x=10) covers 2, 5 (5 is 1 away: ADE 0.75);
  // then 0 covers itself.
  REQUIRE(sel.kept == std::vector<int>{1, 2, 0});
  REQUIRE(sel.decisions[3].suppressed_by == 1);
  REQUIRE(sel.decisions[3].distance == Approx(0.375));
  REQUIRE(sel.decisions[5].suppressed_by == 2);
  REQUIRE(sel.decisions[5].distance == Approx(0.75));
  REQUIRE(sel.decisions[0].rank == 2);
  REQUIRE(sel.decisions[6].rank == -1);
  // With K = 1 and a tie in coverage the lower index wins.
  const std::vector<float> pair = straight_lines({{0, 0}, {100, 0}});
  REQUIRE(select_clustering(pair.data(), 2, 2, 1, 1.0).kept == std::vector<int>{0});
  // Once everything is covered, further picks go to the lowest index not yet kept.
  const Selection all = select_clustering(traj.data(), 7, 2, 5, 100.0);
  REQUIRE(all.kept == std::vector<int>{0, 1, 2, 3, 4});
  REQUIRE(all.decisions[5].suppressed_by == 2);  // the nearest kept
  REQUIRE_THROWS_AS(select_clustering(traj.data(), 7, 2, 8, 1.0), Error);
  REQUIRE_THROWS_AS(select_clustering(traj.data(), 7, 2, 2, -1.0), Error);
}

TEST_CASE("clustering: a candidate outside every kept radius records no coverer") {
  const std::vector<float> traj = straight_lines({{0, 0}, {0.1f, 0}, {50, 0}});
  const Selection sel = select_clustering(traj.data(), 3, 2, 1, 1.0);
  REQUIRE(sel.kept == std::vector<int>{0});
  REQUIRE(sel.decisions[1].suppressed_by == 0);
  REQUIRE(sel.decisions[2].suppressed_by == -1);
  REQUIRE(sel.decisions[2].distance == -1);
}

TEST_CASE("selector and distance names parse and print") {
  for (SelectorKind k : {SelectorKind::nms, SelectorKind::random, SelectorKind::clustering,
                         SelectorKind::kmedoids, SelectorKind::first})
    REQUIRE(parse_selector(selector_name(k)) == k);
  REQUIRE(parse_distance("ade") == TrajDistance::ade);
  REQUIRE(parse_distance(distance_name(TrajDistance::endpoint)) == TrajDistance::endpoint);
  REQUIRE(error_of([] { parse_selector("kmeans"); }) ==
          "unknown selector 'kmeans' (valid: nms, random, clustering, kmedoids, first)");
  REQUIRE(error_of([] { parse_distance("fde"); }).find("endpoint, ade") != std::string::npos);
}

TEST_CASE("first keeps the first K samples in their order") {
  const Selection s = select_first(6, 3);
  REQUIRE(s.kept == std::vector<int>({0, 1, 2}));
  for (int i = 0; i < 6; ++i) {
    CHECK(s.decisions[i].rank == i);
    CHECK(s.decisions[i].kept == (i < 3));
  }
  CHECK_THAT(error_of([] { select_first(4, 5); }), Catch::Contains("K"));
}

TEST_CASE("clustering's far-pair shortcut decides exactly as exact ADE distances do") {
  // The greedy cover of select_clustering, written out with every distance exact
  // (traj_distance), against the library, which skips the exact value for pairs its float
  // estimate puts clearly beyond r. Candidates sit on rings whose ADEs to each other fall
  // inside, at and just beyond r and its 0.1 % margin.
  const int T = 12, M = 60, K = 20;
  for (double radius : {0.0, 0.05, 0.5, 2.0}) {
    std::vector<float> traj(static_cast<size_t>(M) * T * 2);
    Rng rng(static_cast<uint64_t>(radius * 1000) + 3);
    for (int j = 0; j < M; ++j) {
      const double angle = 0.37 * j, reach = radius * (0.2 + 0.6 * (j % 7) / 6.0) + 1e-3 * j;
      for (int t = 0; t < T; ++t) {
        const double f = (t + 1.0) / T;
        traj[(static_cast<size_t>(j) * T + t) * 2] =
            static_cast<float>(3.0 + f * (1.0 + reach * std::cos(angle)) + 1e-4 * rng.uniform());
        traj[(static_cast<size_t>(j) * T + t) * 2 + 1] =
            static_cast<float>(-1.0 + f * reach * std::sin(angle));
      }
    }
    std::vector<double> dist(static_cast<size_t>(M) * M, 0.0);
    for (int a = 0; a < M; ++a)
      for (int b = 0; b < M; ++b)
        if (a != b)
          dist[static_cast<size_t>(a) * M + b] =
              traj_distance(&traj[static_cast<size_t>(a) * T * 2],
                            &traj[static_cast<size_t>(b) * T * 2], T, TrajDistance::ade);
    std::vector<int> kept;
    std::vector<char> covered(M, 0), is_kept(M, 0);
    while (static_cast<int>(kept.size()) < K) {
      int best = -1, best_gain = -1;
      for (int c = 0; c < M; ++c) {
        if (is_kept[c]) continue;
        int gain = 0;
        for (int j = 0; j < M; ++j)
          gain += !covered[j] && dist[static_cast<size_t>(c) * M + j] <= radius;
        if (gain > best_gain) best = c, best_gain = gain;
      }
      kept.push_back(best);
      is_kept[best] = 1;
      for (int j = 0; j < M; ++j) covered[j] |= dist[static_cast<size_t>(best) * M + j] <= radius;
    }
    const Selection sel = select_clustering(traj.data(), M, T, K, radius);
    REQUIRE(sel.kept == kept);
    // The shared matrix (eval computes it once per window) holds the same exact distances,
    // both ways round, and clustering on it decides the same.
    const std::vector<double> pairs = pairwise_ade(traj.data(), M, T);
    REQUIRE(pairs == dist);
    const Selection from_pairs = select_clustering_pairwise(pairs, M, K, radius);
    REQUIRE(from_pairs.kept == sel.kept);
    for (int c = 0; c < M; ++c) {
      REQUIRE(from_pairs.decisions[c].suppressed_by == sel.decisions[c].suppressed_by);
      REQUIRE(from_pairs.decisions[c].distance == sel.decisions[c].distance);
      REQUIRE(from_pairs.decisions[c].rank == sel.decisions[c].rank);
      REQUIRE(from_pairs.decisions[c].kept_order == sel.decisions[c].kept_order);
    }
    for (int c = 0; c < M; ++c) {
      if (is_kept[c]) continue;
      int by = -1;
      double d_by = 0;
      for (int k : kept) {
        const double dk = dist[static_cast<size_t>(c) * M + k];
        if (dk <= radius && (by < 0 || dk < d_by)) by = k, d_by = dk;
      }
      REQUIRE(sel.decisions[c].suppressed_by == by);
      if (by >= 0) REQUIRE(sel.decisions[c].distance == d_by);
    }
  }
}

namespace {

double medoid_cost(const std::vector<double>& d, int M, const std::vector<int>& kept,
                   const std::vector<double>& w) {
  double sum = 0;
  for (int j = 0; j < M; ++j) {
    double best = std::numeric_limits<double>::infinity();
    for (int k : kept) best = std::min(best, d[size_t(j) * M + k]);
    sum += w[j] * best;
  }
  return sum;
}

}  // namespace

TEST_CASE("k-medoids: one medoid per cluster, each candidate records its medoid") {
  // Two clusters of three ends: around (0, 0) and around (10, 0); their centres are 1 and 4.
  const std::vector<float> traj =
      straight_lines({{-0.5f, 0}, {0, 0}, {0.5f, 0.1f}, {9.5f, 0}, {10, 0}, {10.5f, 0.1f}});
  const Selection sel = select_kmedoids(traj.data(), 6, 2, 2, TrajDistance::endpoint);
  REQUIRE(sel.kept.size() == 2);
  CHECK(std::set<int>(sel.kept.begin(), sel.kept.end()) == std::set<int>{1, 4});
  for (int j = 0; j < 6; ++j) {
    const Decision& d = sel.decisions[j];
    if (d.kept) {
      CHECK(d.rank == d.kept_order);
      CHECK(d.suppressed_by == -1);
      continue;
    }
    CHECK(d.rank == -1);
    CHECK(d.suppressed_by == (j < 3 ? 1 : 4));
    CHECK(d.distance == Approx(traj_distance(&traj[j * 4], &traj[d.suppressed_by * 4], 2,
                                             TrajDistance::endpoint)));
  }
}

TEST_CASE("k-medoids ends at a local optimum no single swap improves, at or below greedy's cost") {
  Rng rng(7);
  for (int trial = 0; trial < 40; ++trial) {
    const int M = 6 + trial % 9, K = 1 + trial % 4, T = 3;
    std::vector<float> traj(size_t(M) * T * 2);
    for (float& v : traj) v = static_cast<float>(4 * rng.uniform() - 2);
    for (TrajDistance dist : {TrajDistance::endpoint, TrajDistance::ade}) {
      std::vector<double> w(M, 1.0);
      std::vector<float> wf(M);
      const bool weighted = trial % 2 == 1;
      for (int j = 0; j < M; ++j) wf[j] = static_cast<float>(w[j] = weighted ? rng.uniform() : 1.0);
      const std::vector<double> d = pairwise_distances(traj.data(), M, T, dist);
      const Selection sel =
          select_kmedoids(traj.data(), M, T, K, dist, weighted ? wf.data() : nullptr);
      REQUIRE(sel.kept.size() == size_t(K));
      const double cost = medoid_cost(d, M, sel.kept, w);
      // Greedy alone, by brute force.
      std::vector<int> greedy;
      for (int k = 0; k < K; ++k) {
        int best = -1;
        double best_cost = 0;
        for (int c = 0; c < M; ++c) {
          if (std::find(greedy.begin(), greedy.end(), c) != greedy.end()) continue;
          std::vector<int> with = greedy;
          with.push_back(c);
          const double cc = medoid_cost(d, M, with, w);
          if (best < 0 || cc < best_cost) best = c, best_cost = cc;
        }
        greedy.push_back(best);
      }
      CHECK(cost <= medoid_cost(d, M, greedy, w) + 1e-12);
      // No exchange of one medoid for one other candidate lowers the cost.
      for (int i = 0; i < K; ++i)
        for (int c = 0; c < M; ++c) {
          if (std::find(sel.kept.begin(), sel.kept.end(), c) != sel.kept.end()) continue;
          std::vector<int> swapped = sel.kept;
          swapped[i] = c;
          INFO("trial " << trial << " swap medoid " << i << " for " << c);
          CHECK(medoid_cost(d, M, swapped, w) >= cost - 1e-9 * std::max(1.0, cost));
        }
      // The pairwise entry point gives the same selection.
      const Selection again = select_kmedoids_pairwise(d, M, K, weighted ? wf.data() : nullptr);
      CHECK(again.kept == sel.kept);
    }
  }
}

TEST_CASE(
    "k-medoids: ties go to the lower index, zero weights do not count, bad input is refused") {
  // Four identical candidates: any one is a 1-medoid; the lowest index is taken.
  const std::vector<float> same = straight_lines({{1, 1}, {1, 1}, {1, 1}, {1, 1}});
  CHECK(select_kmedoids(same.data(), 4, 2, 1, TrajDistance::endpoint).kept == std::vector<int>{0});
  CHECK(select_kmedoids(same.data(), 4, 2, 2, TrajDistance::endpoint).kept ==
        std::vector<int>{0, 1});
  // Weight only on the far cluster: its centre is the 1-medoid, not the dense cluster's.
  const std::vector<float> traj = straight_lines({{0, 0}, {0.1f, 0}, {0.2f, 0}, {5, 0}, {5.2f, 0}});
  CHECK(select_kmedoids(traj.data(), 5, 2, 1, TrajDistance::endpoint).kept == std::vector<int>{2});
  const std::vector<float> far = {0, 0, 0, 1, 1};
  CHECK(select_kmedoids(traj.data(), 5, 2, 1, TrajDistance::endpoint, far.data()).kept[0] >= 3);
  const std::vector<float> zero(5, 0.f), negative = {1, 1, -1, 1, 1};
  const std::vector<float> nan = {1, 1, std::nanf(""), 1, 1};
  CHECK_THAT(
      error_of([&] { select_kmedoids(traj.data(), 5, 2, 1, TrajDistance::endpoint, zero.data()); }),
      Catch::Contains("every weight is 0"));
  CHECK_THAT(error_of([&] {
               select_kmedoids(traj.data(), 5, 2, 1, TrajDistance::endpoint, negative.data());
             }),
             Catch::Contains("weight of candidate 2"));
  CHECK_THAT(
      error_of([&] { select_kmedoids(traj.data(), 5, 2, 1, TrajDistance::endpoint, nan.data()); }),
      Catch::Contains("weight of candidate 2"));
  CHECK_THAT(error_of([&] { select_kmedoids(traj.data(), 5, 2, 6, TrajDistance::endpoint); }),
             Catch::Contains("exceeds M = 5"));
  CHECK_THAT(error_of([&] {
               select_kmedoids_pairwise({0, 1, 1}, 2, 1);
             }),
             Catch::Contains("expected M²"));
}

TEST_CASE("k-medoids weights are softmax(score / T), and T is checked") {
  const std::vector<float> scores = {1, 2, 3};
  const std::vector<float> w = medoid_weights(scores.data(), 3, 2.0);
  const double z = std::exp(0.5) + std::exp(1.0) + std::exp(1.5);
  CHECK(w[0] == Approx(std::exp(0.5) / z));
  CHECK(w[2] == Approx(std::exp(1.5) / z));
  CHECK_THAT(error_of([&] { medoid_weights(scores.data(), 3, 0); }),
             Catch::Contains("T = 0 is not a medoid temperature in (0, 1000]"));
  CHECK_THAT(error_of([&] { medoid_weights(scores.data(), 3, 1e9); }),
             Catch::Contains("not a medoid temperature"));
  const std::vector<float> bad = {1, INFINITY, 0};
  CHECK_THAT(error_of([&] { medoid_weights(bad.data(), 3, 1); }),
             Catch::Contains("score of candidate 1 is not finite"));
  CHECK(parse_selector("kmedoids") == SelectorKind::kmedoids);
  CHECK(std::string(selector_name(SelectorKind::kmedoids)) == "kmedoids");
}
