// Every colour and line weight the figures use, in one place, so the PNG, the SVG, the video
// and the viewer agree and a legend can be generated rather than written by hand.
// The fixed hues come from the Okabe–Ito palette (distinguishable with the common colour-vision
// deficiencies); scores use viridis (perceptually uniform, lighter = higher, as the paper).
#pragma once

#include <string>
#include <vector>

#include "render/draw_list.h"

namespace dice::render {

struct Style {
  Color background = rgb_hex(0xFFFFFF);
  Color panel_background = rgb_hex(0xFAFAFA);
  Color grid = rgb_hex(0xE6E6E6);
  Color frame = rgb_hex(0x7F7F7F);
  Color text = rgb_hex(0x1A1A1A);

  Color history = rgb_hex(0x1A1A1A);
  Color ground_truth = rgb_hex(0xD55E00);    // vermillion
  Color samples = rgb_hex(0x0072B2, 0.45f);  // blue, used when samples are not score-coloured
  Color kept = rgb_hex(0x0072B2);
  Color suppressed = rgb_hex(0x9A9A9A, 0.55f);
  Color suppression_link = rgb_hex(0x9A9A9A, 0.8f);
  Color target = rgb_hex(0xE69F00);          // orange: the current position p_t
  Color neighbours = rgb_hex(0x56B4E9, 0.8f);  // sky blue
  // A light tan: lanes are context, and the grey is the suppressed samples'.
  Color lanes = rgb_hex(0xD9C7A0);
  Color omega_circle = rgb_hex(0xCC79A7, 0.9f);  // reddish purple

  double history_width = 2.0;
  double truth_width = 2.2;
  std::vector<double> truth_dash = {7, 4};
  double sample_width = 1.0;
  double kept_width = 1.8;
  double suppressed_width = 0.9;
  double neighbour_width = 1.2;
  double lane_width = 3.0;
  double omega_width = 0.9;
  std::vector<double> omega_dash = {3, 3};
  double marker_size = 7;
  double title_size = 13;
  double label_size = 10.5;
};

const Style& default_style();

// Viridis at t ∈ [0, 1] (clamped); NaN gives the low end.
Color viridis(double t);
// `n` evenly spaced colours from low to high, for a ColorBar.
std::vector<Color> viridis_ramp(int n);

// What each colour means, for legends; `with_nms` adds kept / suppressed / ω entries.
struct LegendEntry {
  enum class Kind { line, dashed_line, marker, ring } kind;
  Color color;
  std::string label;
};
// omega_circles: the final selection draws NMS's ω circles (NMS with the endpoint distance).
std::vector<LegendEntry> legend_entries(const Style& style, bool with_nms, bool score_colours,
                                        bool lanes = false, bool omega_circles = true);
// Draws the entries in a box whose top-left corner is `at`; returns the box.
Rect draw_legend(DrawList& list, const std::vector<LegendEntry>& entries, Point at,
                 const Style& style, int clip = -1);

}  // namespace dice::render
