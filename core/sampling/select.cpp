#include "core/sampling/select.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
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
  fail("unknown selector '" + name + "' (valid: nms, random, clustering)");
}

const char* selector_name(SelectorKind kind) {
  switch (kind) {
    case SelectorKind::nms: return "nms";
    case SelectorKind::random: return "random";
    case SelectorKind::clustering: return "clustering";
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

const char* distance_name(TrajDistance d) { return d == TrajDistance::ade ? "ade" : "endpoint"; }

std::string SelectionSettings::to_json_text() const {
  nlohmann::ordered_json j;
  j["selector"] = selector_name(selector);
  j["omega"] = omega;
  j["cluster_radius"] = cluster_radius;
  j["distance"] = distance_name(distance);
  j["chosen_on"] = chosen_on;
  return j.dump();
}

SelectionSettings SelectionSettings::from_json_text(const std::string& text,
                                                    const std::string& source) {
  const std::string what = source + ": selection settings (metadata \"dice_selection\")";
  const nlohmann::json j = parse_json_strict(text, what);
  if (!j.is_object()) fail(what + " must be a JSON object");
  const std::set<std::string> known = {"selector", "omega", "cluster_radius", "distance",
                                       "chosen_on"};
  for (const auto& item : j.items())
    if (!known.count(item.key()))
      fail(what + ": unknown field \"" + printable(item.key()) +
           "\" (expected selector, omega, cluster_radius, distance, chosen_on)");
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
  s.selector = parse_selector(name("selector", {"nms", "random", "clustering"}));
  s.omega = checked_omega(metres("omega"), what + ": omega");
  s.cluster_radius = checked_cluster_radius(metres("cluster_radius"), what + ": cluster_radius");
  s.distance = parse_distance(name("distance", {"endpoint", "ade"}));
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

}  // namespace dice
