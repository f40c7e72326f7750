// Selecting K of M candidates: NMS over score order (paper §IV-E), random K, greedy coverage
// clustering (paper §V-E) and k-medoids (facility location: the K that leave every candidate
// nearest to one of them). Every selector returns a decision per candidate.
// Trajectories are M×T×2 positions (agent or world frame, metres), row-major.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace dice {

// first: the first K samples as given (a prediction set's own order; a baseline for other
// models' samples, docs/predictions.md).
enum class SelectorKind { nms, random, clustering, kmedoids, first };
SelectorKind parse_selector(const std::string& name);  // throws on anything else
const char* selector_name(SelectorKind kind);

enum class TrajDistance { endpoint, ade };
TrajDistance parse_distance(const std::string& name);  // "endpoint" | "ade"

struct Decision {
  int rank = -1;            // 0 = highest score (NMS); order of consideration for the others
  bool kept = false;
  bool filled = false;      // kept only by the fill rule (fewer than K passed the threshold)
  int suppressed_by = -1;  // the kept candidate that suppressed (covers, is the medoid of) this one
  double distance = -1;     // distance to that candidate, metres (−1 when none)
  int kept_order = -1;      // position in the kept list
};

struct Selection {
  std::vector<int> kept;             // candidate indices in the order they were kept (size K)
  std::vector<Decision> decisions;   // indexed by candidate
};

const char* distance_name(TrajDistance d);

// The one range of each selection distance, in metres: ω in [0, 1000], r in (0, 1000]. Flags,
// recorded selections, traces, shards and view states all check through it, so what one accepts
// the others read back. A kilometre is far beyond any pedestrian or road scene; past it, drawing
// ω circles and sizing suppression grids only cost time.
constexpr double kMaxSelectDistance = 1000;
double checked_omega(double omega, const std::string& where);
double checked_cluster_radius(double radius, const std::string& where);

// The selection a weights file recommends (metadata "dice_selection", docs/model.md): chosen on
// a validation split for that file's scorer, and the default of `dice predict/eval/render` and
// the viewer, which flags override. Default-constructed, it is the built-in default a file
// without the entry gets (nms, ω = 1 m, r = 1 m, endpoint distance), so old files behave as
// before.
struct SelectionSettings {
  SelectorKind selector = SelectorKind::nms;
  double omega = 1.0;           // NMS threshold, metres
  double cluster_radius = 1.0;  // clustering ADE radius, metres
  // ω means different things under the two distances, so the one it was chosen with goes along.
  TrajDistance distance = TrajDistance::endpoint;
  // k-medoids weights softmax(Ŝ / T); 0 = uniform (the file's null).
  double medoid_temperature = 0;
  // Where and how the values were chosen (split, windows, criterion), for `dice model info`:
  // empty only in the built-in default; at most kMaxChosenOnBytes, and always shown through
  // printable() (it comes from a file).
  std::string chosen_on;
  static constexpr size_t kMaxChosenOnBytes = 4096;

  // Format 2 (docs/model.md): "format": 2 and "medoid_temperature" beside format 1's fields
  // (selector, omega, cluster_radius, distance, chosen_on), whose files are still read.
  static constexpr int kFormat = 2;
  std::string to_json_text() const;
  // Strict: every field of its format present and valid, nothing else; errors start with
  // `source`.
  static SelectionSettings from_json_text(const std::string& text, const std::string& source);
  bool operator==(const SelectionSettings& o) const {
    return selector == o.selector && omega == o.omega && cluster_radius == o.cluster_radius &&
           distance == o.distance && medoid_temperature == o.medoid_temperature &&
           chosen_on == o.chosen_on;
  }
};

// endpoint: L2 between the final points; ade: mean over the T steps of the pointwise L2.
double traj_distance(const float* a, const float* b, int T, TrajDistance d);

// NMS: walk candidates by descending score (ties to the lower index); keep one if its distance
// to every kept one is > ω, until K are kept. When fewer than K pass, fill by score among the
// suppressed (fill = true; those are marked `filled`); with fill = false fewer than K may be kept.
// Decisions: rank = position in score order. A suppressed candidate records the FIRST kept one
// (in kept order, i.e. the best-scored) within ω and the distance to it; a filled one keeps that
// record. Candidates that would have passed after K were kept have suppressed_by = −1.
// Throws on K ≤ 0, K > M, ω < 0 or a NaN score.
Selection select_nms(const float* traj, int M, int T, const float* scores, int K, double omega,
                     TrajDistance distance = TrajDistance::endpoint, bool fill = true);
// K distinct candidates by a seeded Fisher–Yates shuffle (dice::Rng); the shuffle runs to the end
// so every candidate gets a rank (the order drawn); the first K drawn are kept.
Selection select_random(int M, int K, uint64_t seed);
Selection select_first(int M, int K);  // samples 0 … K − 1, rank = index
// Greedy coverage: add the candidate that most increases the number of candidates within ADE
// radius r of the kept set, K times (ties to the lower index). "Within" is ≤ r, as for NMS, so a
// candidate always covers itself. rank = kept_order for the kept, −1 for the others; a non-kept
// one records the nearest kept within r (its coverer; ties to the earlier kept) and the distance.
Selection select_clustering(const float* traj, int M, int T, int K, double radius);
// The same selection from every pair's ADE (M×M, metrics.h's pairwise_ade), for callers that
// select at several K or r on the same candidates.
Selection select_clustering_pairwise(const std::vector<double>& pairwise_ade, int M, int K,
                                     double radius);

// k-medoids: the K candidates S that minimise Σ_j w_j · min_{k∈S} d(j, k), d the endpoint or ADE
// distance, w uniform (weights null) or given (M non-negative numbers, not all 0). Greedy (add
// the candidate that lowers the sum most, K times), then best-improvement swaps (the one
// (medoid, candidate) exchange that lowers it most) until none lowers it by more than 1e-12 of
// its value. Ties go to the lower candidate index, then the earlier medoid: the result is
// deterministic. A swap puts the new medoid at the old one's place in the kept order.
// Decisions: rank = kept_order for the kept, −1 for the others; every other candidate records
// its medoid (the nearest kept, ties to the earlier kept) as suppressed_by, and the distance.
Selection select_kmedoids(const float* traj, int M, int T, int K, TrajDistance distance,
                          const float* weights = nullptr);
// The same selection from every pair's distance (M×M).
Selection select_kmedoids_pairwise(const std::vector<double>& pairwise, int M, int K,
                                   const float* weights = nullptr);
// The k-medoids weights from scores: p = softmax(Ŝ / temperature), temperature > 0 (checked).
std::vector<float> medoid_weights(const float* scores, int M, double temperature);
// The one range of the medoid temperature: (0, 1000]. Past it the weights are uniform to float
// precision; below the smallest positive double nothing is defined.
constexpr double kMaxMedoidTemperature = 1000;
double checked_medoid_temperature(double temperature, const std::string& where);
// Every pair's distance (M×M, symmetric, zero diagonal) of M trajectories of T points.
std::vector<double> pairwise_distances(const float* traj, int M, int T, TrajDistance distance);

}  // namespace dice
