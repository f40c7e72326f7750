#include "render/gallery.h"

#include <cmath>

#include "render/style.h"

namespace dice::render {

DrawList gallery_draw_list() {
  const Style& s = default_style();
  DrawList list;
  list.width = 640;
  list.height = 480;
  list.background = s.background;
  auto label = [&](const std::string& text, double x, double y) {
    list.add(Text{text, {x, y}, 11, Anchor::top_left, s.text, -1});
  };

  // Row 1: strokes. Joins (miter, bevel, the automatic bevel of a hairpin), caps, dashes, widths.
  label("joins: miter · bevel · hairpin", 16, 10);
  const std::vector<Point> zigzag{{20, 70}, {50, 35}, {80, 70}, {110, 35}};
  list.add(Polyline{zigzag, 8, s.kept, {}, Cap::butt, Join::miter, false, -1});
  std::vector<Point> bevelled = zigzag;
  for (Point& p : bevelled) p.x += 110;
  list.add(Polyline{bevelled, 8, s.ground_truth, {}, Cap::butt, Join::bevel, false, -1});
  list.add(Polyline{{{250, 40}, {320, 52}, {250, 64}}, 6, s.target, {}, Cap::round, Join::miter,
                    false, -1});
  label("caps: butt · round, dashes, widths 0.5–6 px", 340, 10);
  list.add(Polyline{{{350, 40}, {420, 40}}, 10, s.history, {}, Cap::butt, Join::miter, false, -1});
  list.add(Polyline{{{350, 62}, {420, 62}}, 10, s.history, {}, Cap::round, Join::miter, false, -1});
  list.add(Polyline{{{440, 36}, {620, 36}}, 2.2, s.ground_truth, {7, 4}, Cap::butt, Join::miter,
                    false, -1});
  for (int i = 0; i < 5; ++i) {
    const double w = 0.5 + 1.375 * i, y = 48 + 6 * i;
    list.add(Polyline{{{440, y}, {620, y}}, w, s.kept, {}, Cap::butt, Join::miter, false, -1});
  }

  // Row 2: markers, arrows, circles, rectangles.
  label("markers · arrows · discs and rings · rectangles", 16, 100);
  const MarkerShape shapes[] = {MarkerShape::circle, MarkerShape::cross, MarkerShape::square,
                                MarkerShape::triangle};
  for (int i = 0; i < 4; ++i)
    list.add(Marker{{30.0 + 34 * i, 140}, shapes[i], 16, s.target, s.history, 1.5, -1});
  for (int i = 0; i < 3; ++i) {
    const double a = -0.6 + 0.6 * i;
    list.add(Arrow{{170, 140}, {170 + 60 * std::cos(a), 140 + 60 * std::sin(a)}, 1.5 + i, 10, 8,
                   s.history, -1});
  }
  list.add(Circle{{290, 140}, 22, s.neighbours, {}, 0, {}, -1});
  list.add(Circle{{350, 140}, 22, Color{0, 0, 0, 0}, s.omega_circle, 1.5, s.omega_dash, -1});
  list.add(Circle{{410, 140}, 22, s.samples, s.kept, 2, {}, -1});
  list.add(FilledRect{{450, 118, 60, 44}, s.lanes, s.frame, 1, -1});
  list.add(FilledRect{{530, 118, 60, 44}, s.target.with_alpha(0.5f), {}, 0, -1});
  list.add(FilledRect{{560, 128, 60, 44}, s.kept.with_alpha(0.5f), {}, 0, -1});  // blending

  // Row 3 left: a panel with axes in metres, clipped data, score-coloured samples.
  Panel panel;
  panel.viewport = {48, 214, 300, 200};
  panel.transform = Transform::fit({-1, -1}, {5, 3}, panel.viewport);
  panel.axes.tick_step = 1;
  panel.title = "panel: η′ = 3 · x̂₀ · ω";
  const int id = list.add_panel(panel);
  draw_panel_background(list, id, s.panel_background, s.grid);
  const Transform& t = list.panels[id].transform;
  for (int j = 0; j < 12; ++j) {
    std::vector<Point> path;
    for (int k = 0; k <= 12; ++k) {
      const double u = k / 12.0, bend = (j - 5.5) * 0.12;
      path.push_back(t.to_pixel({u * 6.5, bend * u * u * 9}));  // runs past the clip on purpose
    }
    list.add(Polyline{path, 1.4, viridis(j / 11.0), {}, Cap::round, Join::miter, false, id});
  }
  std::vector<Point> truth;
  for (int k = 0; k <= 12; ++k) truth.push_back(t.to_pixel({k * 0.4, 0.02 * k * k}));
  list.add(Polyline{truth, s.truth_width, s.ground_truth, s.truth_dash, Cap::butt, Join::miter,
                    false, id});
  list.add(Circle{t.to_pixel({4.8, 2.9}), t.pixels_per_metre * 1.0, Color{0, 0, 0, 0},
                  s.omega_circle, s.omega_width, s.omega_dash, id});
  list.add(Marker{t.to_pixel({0, 0}), MarkerShape::circle, s.marker_size, s.target, s.history, 1, id});
  draw_panel_frame(list, id, s.frame, s.text, 10, true);
  list.add(Text{"x (m)", {198, 436}, 10.5, Anchor::top, s.text, -1});

  // Row 3 right: text anchors around one point, a colour bar, the legend.
  const Point anchor_at{455, 262};
  list.add(Marker{anchor_at, MarkerShape::cross, 8, {}, s.ground_truth, 1, -1});
  const Anchor anchors[] = {Anchor::top_left, Anchor::top, Anchor::top_right,
                            Anchor::left, Anchor::center, Anchor::right,
                            Anchor::bottom_left, Anchor::bottom, Anchor::bottom_right};
  const char* names[] = {"tl", "t", "tr", "l", "c", "r", "bl", "b", "br"};
  for (int i = 0; i < 9; ++i) {
    const Point at{anchor_at.x + 34 * (i % 3 - 1), anchor_at.y + 26 * (i / 3 - 1)};
    list.add(Marker{at, MarkerShape::circle, 3, s.ground_truth, {}, 0, -1});
    list.add(Text{names[i], at, 12, anchors[i], s.text, -1});
  }
  list.add(Text{"ηωψÂ minADE₂₀ 0.41 m", {380, 302}, 13, Anchor::top_left, s.text, -1});
  ColorBar bar;
  bar.rect = {580, 226, 14, 110};
  bar.colors = viridis_ramp(64);
  bar.low = -2.5;
  bar.high = 3.1;
  bar.label = "score Ŝ";
  bar.text_size = 10.5;
  bar.text_color = s.text;
  list.add(bar);
  draw_legend(list, legend_entries(s, true, true), {380, 330}, s);
  return list;
}

}  // namespace dice::render
