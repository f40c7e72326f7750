#include "core/sampling/select.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <nlohmann/json.hpp>
#include <numeric>
#include <set>

#include "core/base/common.h"
#include "core/base/rng.h"
#include "core/io/json_strict.h"

namespace dice {

SelectorKind parse_selector(const std::string& name) {
  if (name == "nms") return SelectorKind::nms;
  if (name == "random") return SelectorKind::random;
  if (name == "clustering") return SelectorKind::clustering;
  if (name == "kmedoids") return SelectorKind::kmedoids;
  if (name == "first") return SelectorKind::first;
  fail("unknown selector '" + name + "' (valid: nms, random, clustering, kmedoids, first)");
}

const char* selector_name(SelectorKind kind) {
  switch (kind) {
    case SelectorKind::nms: return "nms";
    case SelectorKind::random: return "random";
    case SelectorKind::clustering: return "clustering";
    case SelectorKind::kmedoids:
      return "kmedoids";
    case SelectorKind::first:
      return "first";
  }
  return "nms";
}

TrajDistance parse_distance(const std::string& name) {
  if (name == "endpoint") return TrajDistance::endpoint;
  if (name == "ade") return TrajDistance::ade;
  fail("unknown trajectory distance '" + name + "' (valid: endpoint, ade)");
}

namespace {
std::string shown_number(double v) {
  char text[32];
  std::snprintf(text, sizeof text, "%.6g", v);
  return text;
}
}  // namespace

double checked_omega(double omega, const std::string& where) {
  if (!(omega >= 0 && omega <= kMaxSelectDistance))
    fail(where + ": ω = " + shown_number(omega) + " is not a distance in [0, 1000] metres");
  return omega;
}

double checked_cluster_radius(double radius, const std::string& where) {
  if (!(radius > 0 && radius <= kMaxSelectDistance))
    fail(where + ": r = " + shown_number(radius) + " is not a distance in (0, 1000] metres");
  return radius;
}

double checked_medoid_temperature(double temperature, const std::string& where) {
  if (!(temperature > 0 && temperature <= kMaxMedoidTemperature))
    fail(where + ": T = " + shown_number(temperature) +
         " is not a medoid temperature in (0, 1000]");
  return temperature;
}

const char* distance_name(TrajDistance d) { return d == TrajDistance::ade ? "ade" : "endpoint"; }

std::string SelectionSettings::to_json_text() const {
  nlohmann::ordered_json j;
  j["format"] = kFormat;
  j["selector"] = selector_name(selector);
  j["omega"] = omega;
  j["cluster_radius"] = cluster_radius;
  j["distance"] = distance_name(distance);
  if (medoid_temperature == 0)
    j["medoid_temperature"] = nullptr;
  else
    j["medoid_temperature"] = medoid_temperature;
  j["chosen_on"] = chosen_on;
  return j.dump();
}

SelectionSettings SelectionSettings::from_json_text(const std::string& text,
                                                    const std::string& source) {
  const std::string what = source + ": selection settings (metadata \"dice_selection\")";
  const nlohmann::json j = parse_json_strict(text, what);
  if (!j.is_object()) fail(what + " must be a JSON object");
  // Format 1 had no "format" field.
  int format = 1;
  if (j.contains("format")) {
    const nlohmann::json& f = j.at("format");
    if (!f.is_number_integer() || f.get<int64_t>() != kFormat)
      fail(what + ": field \"format\" must be " + std::to_string(kFormat) + " (got " +
           json_snippet(f) + "; a newer dice wrote it, or it is damaged)");
    format = kFormat;
  }
  std::set<std::string> known = {"selector", "omega", "cluster_radius", "distance", "chosen_on"};
  std::string expected = "selector, omega, cluster_radius, distance, chosen_on";
  if (format == 2) {
    known.insert({"format", "medoid_temperature"});
    expected = "format, selector, omega, cluster_radius, distance, medoid_temperature, chosen_on";
  }
  for (const auto& item : j.items())
    if (!known.count(item.key()))
      fail(what + ": unknown field \"" + printable(item.key()) + "\" (format " +
           std::to_string(format) + " has " + expected + ")");
  auto field = [&](const char* key) -> const nlohmann::json& {
    if (!j.contains(key)) fail(what + " lacks field \"" + key + "\"");
    return j.at(key);
  };
  auto bad = [&](const char* key, const std::string& expected) {
    fail(what + ": field \"" + key + "\" must be " + expected + " (got " +
         json_snippet(j.at(key)) + ")");
  };
  auto name = [&](const char* key, std::initializer_list<const char*> valid) {
    const nlohmann::json& v = field(key);
    std::string list;
    bool ok = false;
    for (const char* n : valid) {
      list += (list.empty() ? "" : " | ") + std::string(n);
      ok = ok || (v.is_string() && v.get<std::string>() == n);
    }
    if (!ok) bad(key, list);
    return v.get<std::string>();
  };
  auto metres = [&](const char* key) {
    const nlohmann::json& v = field(key);
    if (!v.is_number()) bad(key, "a distance in metres");
    return v.get<double>();
  };
  SelectionSettings s;
  s.selector =
      parse_selector(format == 1 ? name("selector", {"nms", "random", "clustering"})
                                 : name("selector", {"nms", "random", "clustering", "kmedoids"}));
  s.omega = checked_omega(metres("omega"), what + ": omega");
  s.cluster_radius = checked_cluster_radius(metres("cluster_radius"), what + ": cluster_radius");
  s.distance = parse_distance(name("distance", {"endpoint", "ade"}));
  if (format == 2) {
    const nlohmann::json& t = field("medoid_temperature");
    if (!t.is_null()) {
      if (!t.is_number())
        bad("medoid_temperature", "null (uniform weights) or a number in (0, 1000]");
      s.medoid_temperature =
          checked_medoid_temperature(t.get<double>(), what + ": medoid_temperature");
    }
  }
  const nlohmann::json& chosen = field("chosen_on");
  if (!chosen.is_string() || chosen.get<std::string>().empty() ||
      chosen.get<std::string>().size() > kMaxChosenOnBytes)
    bad("chosen_on", "a non-empty string of at most " + std::to_string(kMaxChosenOnBytes) +
                         " bytes (where and how the values were chosen)");
  s.chosen_on = chosen.get<std::string>();
  return s;
}

static double point_distance(const float* a, const float* b) {
  return std::hypot(double(a[0]) - b[0], double(a[1]) - b[1]);
}

double traj_distance(const float* a, const float* b, int T, TrajDistance d) {
  if (T < 1) fail("trajectory distance: T = " + std::to_string(T) + " must be at least 1");
  if (d == TrajDistance::endpoint) return point_distance(a + 2 * (T - 1), b + 2 * (T - 1));
  double sum = 0;
  for (int t = 0; t < T; ++t) sum += point_distance(a + 2 * t, b + 2 * t);
  return sum / T;
}

static void check_counts(int M, int K) {
  if (M < 1) fail("selection: M = " + std::to_string(M) + " must be at least 1");
  if (K <= 0) fail("selection: K = " + std::to_string(K) + " must be at least 1");
  if (K > M) {
    fail("K = " + std::to_string(K) + " exceeds M = " + std::to_string(M) + " samples");
  }
}

static void mark_kept(Selection& sel, int candidate, bool filled) {
  Decision& d = sel.decisions[candidate];
  d.kept = true;
  d.filled = filled;
  d.kept_order = int(sel.kept.size());
  sel.kept.push_back(candidate);
}

Selection select_nms(const float* traj, int M, int T, const float* scores, int K, double omega,
                     TrajDistance distance, bool fill) {
  check_counts(M, K);
  if (!(omega >= 0)) fail("NMS: threshold ω must be non-negative");
  if (!scores) fail("NMS: no scores given");
  for (int j = 0; j < M; ++j) {
    if (std::isnan(scores[j])) fail("NMS: the score of candidate " + std::to_string(j) + " is NaN");
  }
  const size_t stride = size_t(T) * 2;

  std::vector<int> order(M);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(),
                   [scores](int a, int b) { return scores[a] > scores[b]; });

  Selection sel;
  sel.decisions.assign(M, Decision());
  sel.kept.reserve(K);
  for (int r = 0; r < M; ++r) {
    const int c = order[r];
    Decision& d = sel.decisions[c];
    d.rank = r;
    for (int k : sel.kept) {
      const double dist = traj_distance(traj + c * stride, traj + k * stride, T, distance);
      if (dist <= omega) {
        d.suppressed_by = k;
        d.distance = dist;
        break;
      }
    }
    if (d.suppressed_by < 0 && int(sel.kept.size()) < K) mark_kept(sel, c, false);
  }
  if (fill) {
    for (int r = 0; r < M && int(sel.kept.size()) < K; ++r) {
      const int c = order[r];
      if (!sel.decisions[c].kept) mark_kept(sel, c, true);
    }
  }
  return sel;
}

Selection select_random(int M, int K, uint64_t seed) {
  check_counts(M, K);
  std::vector<int> perm(M);
  std::iota(perm.begin(), perm.end(), 0);
  Rng rng(seed);
  for (int i = 0; i + 1 < M; ++i) {
    const int j = i + int(rng.below(uint64_t(M - i)));
    std::swap(perm[i], perm[j]);
  }
  Selection sel;
  sel.decisions.assign(M, Decision());
  sel.kept.reserve(K);
  for (int i = 0; i < M; ++i) {
    sel.decisions[perm[i]].rank = i;
    if (i < K) mark_kept(sel, perm[i], false);
  }
  return sel;
}

Selection select_first(int M, int K) {
  check_counts(M, K);
  Selection sel;
  sel.decisions.assign(M, Decision());
  sel.kept.reserve(K);
  for (int i = 0; i < M; ++i) {
    sel.decisions[i].rank = i;
    if (i < K) mark_kept(sel, i, false);
  }
  return sel;
}

Selection select_clustering(const float* traj, int M, int T, int K, double radius) {
  check_counts(M, K);
  if (!(radius >= 0)) fail("clustering: radius r must be non-negative");
  const size_t stride = size_t(T) * 2;
  std::vector<double> dist(size_t(M) * M, 0.0);
  // Only comparisons with r read a distance (and the suppressor's, which is within r), so a
  // pair whose float estimate is clearly beyond r needs no exact value: any value above r gives
  // the same decisions. The estimate errs by about 1e-7 of the coordinates (float differences
  // and square roots); the margin below is orders of magnitude wider. This skips most of the
  // M² · T hypot calls, a few per cent of a whole evaluation.
  const double far = radius * (1 + 1e-3) + 1e-4;
  for (int a = 0; a < M; ++a) {
    for (int b = a + 1; b < M; ++b) {
      const float* ta = traj + a * stride;
      const float* tb = traj + b * stride;
      float estimate = 0;
      for (int t = 0; t < T; ++t) {
        const float dx = ta[2 * t] - tb[2 * t], dy = ta[2 * t + 1] - tb[2 * t + 1];
        estimate += std::sqrt(dx * dx + dy * dy);
      }
      const float mean = estimate / T;  // not finite: float overflow, take the exact value
      const double d = std::isfinite(mean) && mean > far
                           ? double(mean)
                           : traj_distance(ta, tb, T, TrajDistance::ade);
      dist[size_t(a) * M + b] = dist[size_t(b) * M + a] = d;
    }
  }
  return select_clustering_pairwise(dist, M, K, radius);
}

Selection select_clustering_pairwise(const std::vector<double>& dist, int M, int K,
                                     double radius) {
  check_counts(M, K);
  if (!(radius >= 0)) fail("clustering: radius r must be non-negative");
  if (dist.size() != size_t(M) * M)
    fail("clustering: " + std::to_string(dist.size()) + " pairwise distances for M = " +
         std::to_string(M) + " (expected M²)");
  Selection sel;
  sel.decisions.assign(M, Decision());
  sel.kept.reserve(K);
  std::vector<char> covered(M, 0);
  while (int(sel.kept.size()) < K) {
    int best = -1, best_gain = -1;
    for (int c = 0; c < M; ++c) {
      if (sel.decisions[c].kept) continue;
      int gain = 0;
      for (int j = 0; j < M; ++j) gain += !covered[j] && dist[size_t(c) * M + j] <= radius;
      if (gain > best_gain) {
        best = c;
        best_gain = gain;
      }
    }
    sel.decisions[best].rank = int(sel.kept.size());
    mark_kept(sel, best, false);
    for (int j = 0; j < M; ++j) covered[j] |= dist[size_t(best) * M + j] <= radius;
  }
  for (int c = 0; c < M; ++c) {
    Decision& d = sel.decisions[c];
    if (d.kept) continue;
    for (int k : sel.kept) {
      const double dk = dist[size_t(c) * M + k];
      if (dk <= radius && (d.suppressed_by < 0 || dk < d.distance)) {
        d.suppressed_by = k;
        d.distance = dk;
      }
    }
  }
  return sel;
}

std::vector<double> pairwise_distances(const float* traj, int M, int T, TrajDistance distance) {
  const size_t stride = size_t(T) * 2;
  std::vector<double> dist(size_t(M) * M, 0.0);
  for (int a = 0; a < M; ++a)
    for (int b = a + 1; b < M; ++b)
      dist[size_t(a) * M + b] = dist[size_t(b) * M + a] =
          traj_distance(traj + a * stride, traj + b * stride, T, distance);
  return dist;
}

std::vector<float> medoid_weights(const float* scores, int M, double temperature) {
  checked_medoid_temperature(temperature, "k-medoids weights");
  if (!scores) fail("k-medoids weights: no scores given (weights need the scorer's Ŝ)");
  double top = -std::numeric_limits<double>::infinity();
  for (int j = 0; j < M; ++j) {
    if (!std::isfinite(scores[j]))
      fail("k-medoids weights: the score of candidate " + std::to_string(j) + " is not finite");
    top = std::max(top, double(scores[j]));
  }
  std::vector<double> e(M);
  double sum = 0;
  for (int j = 0; j < M; ++j) sum += e[j] = std::exp((double(scores[j]) - top) / temperature);
  std::vector<float> w(M);
  for (int j = 0; j < M; ++j) w[j] = float(e[j] / sum);
  return w;
}

Selection select_kmedoids(const float* traj, int M, int T, int K, TrajDistance distance,
                          const float* weights) {
  check_counts(M, K);
  return select_kmedoids_pairwise(pairwise_distances(traj, M, T, distance), M, K, weights);
}

Selection select_kmedoids_pairwise(const std::vector<double>& dist, int M, int K,
                                   const float* weights) {
  check_counts(M, K);
  if (dist.size() != size_t(M) * M)
    fail("k-medoids: " + std::to_string(dist.size()) +
         " pairwise distances for M = " + std::to_string(M) + " (expected M²)");
  std::vector<double> w(M, 1.0);
  if (weights) {
    double total = 0;
    for (int j = 0; j < M; ++j) {
      if (!(std::isfinite(weights[j]) && weights[j] >= 0))
        fail("k-medoids: the weight of candidate " + std::to_string(j) +
             " is not a finite non-negative number");
      total += w[j] = weights[j];
    }
    if (!(total > 0)) fail("k-medoids: every weight is 0");
  }
  auto d = [&](int a, int b) { return dist[size_t(a) * M + b]; };
  constexpr double kInf = std::numeric_limits<double>::infinity();

  // Greedy: each new medoid lowers Σ w_j · nearest_j the most (the first one: the 1-medoid).
  std::vector<int> medoids;
  std::vector<char> is_medoid(M, 0);
  std::vector<double> nearest(M, kInf);
  for (int k = 0; k < K; ++k) {
    int best = -1;
    double best_cost = kInf;
    for (int c = 0; c < M; ++c) {
      if (is_medoid[c]) continue;
      double cost = 0;
      for (int j = 0; j < M; ++j) cost += w[j] * std::min(nearest[j], d(j, c));
      if (best < 0 || cost < best_cost) {
        best = c;
        best_cost = cost;
      }
    }
    medoids.push_back(best);
    is_medoid[best] = 1;
    for (int j = 0; j < M; ++j) nearest[j] = std::min(nearest[j], d(j, best));
  }

  // Swaps. For each candidate, nearest and second-nearest medoid distance and the owner (the
  // nearest medoid's place in `medoids`) make every (medoid, candidate) exchange's change one
  // pass over the candidates: removing medoid m sends m's own candidates to min(d_c, second),
  // everyone else to min(d_c, nearest).
  std::vector<int> owner(M);
  std::vector<double> second(M);
  auto assign = [&] {
    for (int j = 0; j < M; ++j) {
      double n1 = kInf, n2 = kInf;
      int o = -1;
      for (int i = 0; i < K; ++i) {
        const double dj = d(j, medoids[i]);
        if (dj < n1) {
          n2 = n1;
          n1 = dj;
          o = i;
        } else if (dj < n2) {
          n2 = dj;
        }
      }
      nearest[j] = n1;
      second[j] = n2;
      owner[j] = std::max(o, 0);  // o < 0 only if every distance is infinite
    }
  };
  auto objective = [&] {
    double sum = 0;
    for (int j = 0; j < M; ++j) sum += w[j] * nearest[j];
    return sum;
  };
  std::vector<double> change(K);
  // Each accepted swap lowers the objective by a margin, so the loop ends; the cap only guards
  // against a pathological plateau of tiny steps.
  for (int round = 0; round < 64 * M; ++round) {
    assign();
    const double tolerance = 1e-12 * std::max(1.0, objective());
    double best_change = -tolerance;
    int best_c = -1, best_i = -1;
    for (int c = 0; c < M; ++c) {
      if (is_medoid[c]) continue;
      double shared = 0;
      std::fill(change.begin(), change.end(), 0.0);
      for (int j = 0; j < M; ++j) {
        const double dc = d(j, c);
        const double stay = std::min(dc, nearest[j]);
        shared += w[j] * (stay - nearest[j]);
        change[owner[j]] += w[j] * (std::min(dc, second[j]) - stay);
      }
      for (int i = 0; i < K; ++i) {
        const double total = shared + change[i];
        if (total < best_change) {
          best_change = total;
          best_c = c;
          best_i = i;
        }
      }
    }
    if (best_c < 0) break;
    is_medoid[medoids[best_i]] = 0;
    medoids[best_i] = best_c;
    is_medoid[best_c] = 1;
  }

  Selection sel;
  sel.decisions.assign(M, Decision());
  sel.kept.reserve(K);
  for (int i = 0; i < K; ++i) {
    sel.decisions[medoids[i]].rank = i;
    mark_kept(sel, medoids[i], false);
  }
  for (int c = 0; c < M; ++c) {
    Decision& dc = sel.decisions[c];
    if (dc.kept) continue;
    for (int k : sel.kept) {
      const double dk = d(c, k);
      if (dc.suppressed_by < 0 || dk < dc.distance) {
        dc.suppressed_by = k;
        dc.distance = dk;
      }
    }
  }
  return sel;
}

}  // namespace dice
