#include "render/style.h"

#include <algorithm>
#include <cmath>

#include "render/font.h"

namespace dice::render {

const Style& default_style() {
  static const Style style;
  return style;
}

namespace {

// Viridis (van der Walt and Smith, matplotlib 2.0) as its published evenly spaced palettes
// give it: the 10-colour (k/9) and 11-colour (k/10) samplings. Between them a quadratic
// through the three nearest samples follows the curve's bends (the turn to yellow at the top)
// to within a few 1/255 steps of the full 256-entry table; the tests check it against OpenCV's.
struct ViridisSample {
  double t;
  unsigned rgb;
};
constexpr ViridisSample kViridis[] = {
    {0.0, 0x440154},     {0.1, 0x482576},     {1 / 9.0, 0x482878}, {0.2, 0x414487},
    {2 / 9.0, 0x3E4A89}, {0.3, 0x35608D},     {3 / 9.0, 0x31688E}, {0.4, 0x2A788E},
    {4 / 9.0, 0x26828E}, {0.5, 0x21908C},     {5 / 9.0, 0x1F9E89}, {0.6, 0x22A884},
    {6 / 9.0, 0x35B779}, {0.7, 0x43BF71},     {7 / 9.0, 0x6DCD59}, {0.8, 0x7AD151},
    {8 / 9.0, 0xB4DE2C}, {0.9, 0xBBDF27},     {1.0, 0xFDE725}};
constexpr int kViridisCount = sizeof kViridis / sizeof kViridis[0];

}  // namespace

Color viridis(double t) {
  if (!(t > 0)) t = 0;  // also catches NaN
  if (t > 1) t = 1;
  int k = 0;
  while (k + 2 < kViridisCount && kViridis[k + 1].t <= t) ++k;
  int j = (k > 0 && t - kViridis[k].t < kViridis[k + 1].t - t) ? k - 1 : k;
  j = std::min(j, kViridisCount - 3);
  float out[3];
  for (int ch = 0; ch < 3; ++ch) {
    const int shift = 16 - 8 * ch;
    double value = 0;
    for (int q = 0; q < 3; ++q) {
      double basis = 1;  // Lagrange basis over anchors j, j+1, j+2
      for (int w = 0; w < 3; ++w)
        if (w != q) basis *= (t - kViridis[j + w].t) / (kViridis[j + q].t - kViridis[j + w].t);
      value += basis * ((kViridis[j + q].rgb >> shift) & 0xFF);
    }
    out[ch] = static_cast<float>(std::clamp(value / 255.0, 0.0, 1.0));
  }
  return {out[0], out[1], out[2], 1.f};
}

std::vector<Color> viridis_ramp(int n) {
  std::vector<Color> out;
  for (int i = 0; i < n; ++i) out.push_back(viridis(n == 1 ? 1.0 : double(i) / (n - 1)));
  return out;
}

std::vector<LegendEntry> legend_entries(const Style& s, bool with_nms, bool score_colours,
                                        bool lanes, bool omega_circles) {
  using K = LegendEntry::Kind;
  std::vector<LegendEntry> e;
  if (lanes) e.push_back({K::line, s.lanes, "lanes"});
  e.push_back({K::line, s.history, "history"});
  e.push_back({K::dashed_line, s.ground_truth, "ground truth"});
  e.push_back({K::marker, s.target, "target p_t"});
  e.push_back({K::line, s.neighbours, "neighbours"});
  if (with_nms) {
    e.push_back({K::line, score_colours ? viridis(0.85) : s.kept, "kept (by score)"});
    e.push_back({K::line, s.suppressed, "suppressed"});
    if (omega_circles) e.push_back({K::ring, s.omega_circle, "NMS radius ω"});
  } else {
    e.push_back({K::line, score_colours ? viridis(0.6) : s.samples,
                 score_colours ? "samples (by score)" : "samples"});
  }
  return e;
}

Rect draw_legend(DrawList& list, const std::vector<LegendEntry>& entries, Point at,
                 const Style& s, int clip) {
  const double size = s.label_size, row = size * 1.5, swatch = 22, pad = 6;
  double text_w = 0;
  for (const LegendEntry& e : entries)
    text_w = std::max(text_w, default_font().text_width(e.label, size));
  Rect box{at.x, at.y, pad * 3 + swatch + text_w, pad * 2 + row * entries.size()};
  list.add(FilledRect{box, s.background.with_alpha(0.9f), s.frame, 1.0, clip});
  for (size_t i = 0; i < entries.size(); ++i) {
    const LegendEntry& e = entries[i];
    const double cy = box.y + pad + row * (i + 0.5), x0 = box.x + pad, x1 = x0 + swatch;
    switch (e.kind) {
      case LegendEntry::Kind::line:
      case LegendEntry::Kind::dashed_line: {
        Polyline l{{{x0, cy}, {x1, cy}}, 2.0, e.color, {}, Cap::butt, Join::miter, false, clip};
        if (e.kind == LegendEntry::Kind::dashed_line) l.dash = {5, 3};
        list.add(l);
        break;
      }
      case LegendEntry::Kind::marker:
        list.add(Marker{{0.5 * (x0 + x1), cy}, MarkerShape::circle, s.marker_size, e.color,
                        s.history, 1.0, clip});
        break;
      case LegendEntry::Kind::ring:
        list.add(Circle{{0.5 * (x0 + x1), cy}, row * 0.4, Color{0, 0, 0, 0}, e.color, 1.0,
                        s.omega_dash, clip});
        break;
    }
    list.add(Text{e.label, {x1 + pad, cy}, size, Anchor::left, s.text, clip});
  }
  return box;
}

}  // namespace dice::render
