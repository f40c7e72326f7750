#include "render/colour_scale.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "core/base/common.h"

namespace dice::render {

ColourScale parse_colour_scale(const std::string& name) {
  if (name == "rank") return ColourScale::rank;
  if (name == "probability" || name == "p") return ColourScale::probability;
  if (name == "robust") return ColourScale::robust;
  if (name == "range" || name == "minmax") return ColourScale::range;
  fail("colour scale '" + name + "': expected rank, probability, robust or range");
}

const char* colour_scale_name(ColourScale s) {
  switch (s) {
    case ColourScale::rank:
      return "rank";
    case ColourScale::probability:
      return "probability";
    case ColourScale::robust:
      return "robust";
    default:
      return "range";
  }
}

const char* colour_scale_label(ColourScale s) {
  switch (s) {
    case ColourScale::rank:
      return "Ŝ rank";
    case ColourScale::probability:
      return "softmax p";
    case ColourScale::robust:
      return "Ŝ, 5–95 %";
    default:
      return "score Ŝ";
  }
}

namespace {

double percentile(std::vector<double> sorted, double q) {
  if (sorted.empty()) return 0;
  const double at = q * (sorted.size() - 1);
  const size_t i = static_cast<size_t>(std::floor(at));
  const size_t j = std::min(sorted.size() - 1, i + 1);
  return sorted[i] + (at - i) * (sorted[j] - sorted[i]);
}

}  // namespace

ColourMapping colour_mapping(const std::vector<float>& scores, const std::vector<float>& probs,
                             ColourScale scale) {
  ColourMapping m;
  const size_t M = scores.size();
  if (M == 0) return m;
  for (float s : scores)
    if (!std::isfinite(s)) return m;
  m.unit.resize(M);
  switch (scale) {
    case ColourScale::rank: {
      std::vector<size_t> order(M);
      std::iota(order.begin(), order.end(), 0);
      std::stable_sort(order.begin(), order.end(),
                       [&](size_t a, size_t b) { return scores[a] < scores[b]; });
      // Equal scores share the rank of the first of them, so ties get one colour.
      size_t rank = 0;
      for (size_t r = 0; r < M; ++r) {
        if (r > 0 && scores[order[r]] != scores[order[r - 1]]) rank = r;
        m.unit[order[r]] = M > 1 ? static_cast<double>(rank) / (M - 1) : 1.0;
      }
      m.low = 0;
      m.high = static_cast<double>(M > 0 ? M - 1 : 0);
      m.quantity = "score rank";
      break;
    }
    case ColourScale::probability: {
      if (probs.size() != M) {
        m.unit.clear();
        return m;
      }
      const double top = *std::max_element(probs.begin(), probs.end());
      for (size_t j = 0; j < M; ++j) m.unit[j] = top > 0 ? probs[j] / top : 0.5;
      m.low = 0;
      m.high = top;
      m.quantity = "p";
      break;
    }
    case ColourScale::robust:
    case ColourScale::range: {
      std::vector<double> sorted(scores.begin(), scores.end());
      std::sort(sorted.begin(), sorted.end());
      const bool robust = scale == ColourScale::robust;
      m.low = robust ? percentile(sorted, 0.05) : sorted.front();
      m.high = robust ? percentile(sorted, 0.95) : sorted.back();
      for (size_t j = 0; j < M; ++j)
        m.unit[j] =
            m.high > m.low ? std::clamp((scores[j] - m.low) / (m.high - m.low), 0.0, 1.0) : 0.5;
      m.quantity = "score Ŝ";
      break;
    }
  }
  return m;
}

}  // namespace dice::render
