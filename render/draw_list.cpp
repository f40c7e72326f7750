#include "render/draw_list.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

namespace dice::render {

Color rgb_hex(unsigned rgb, float alpha) {
  return {((rgb >> 16) & 0xFF) / 255.f, ((rgb >> 8) & 0xFF) / 255.f, (rgb & 0xFF) / 255.f, alpha};
}

Transform Transform::fit(Point lo, Point hi, const Rect& viewport) {
  // A degenerate box (one point, a straight line along an axis) still needs a finite scale.
  const double span_x = std::max(hi.x - lo.x, 1e-6), span_y = std::max(hi.y - lo.y, 1e-6);
  Transform t;
  t.pixels_per_metre = std::min(viewport.w / span_x, viewport.h / span_y);
  const double cx = 0.5 * (lo.x + hi.x), cy = 0.5 * (lo.y + hi.y);
  t.origin_x = viewport.x + 0.5 * viewport.w - t.pixels_per_metre * cx;
  t.origin_y = viewport.y + 0.5 * viewport.h + t.pixels_per_metre * cy;
  return t;
}

int DrawList::add_panel(Panel panel) {
  panels.push_back(std::move(panel));
  return static_cast<int>(panels.size()) - 1;
}

double nice_tick_step(double span, int target_ticks) {
  if (!(span > 0) || !std::isfinite(span)) return 1;
  const double raw = span / std::max(target_ticks, 1);
  const double decade = std::pow(10.0, std::floor(std::log10(raw)));
  for (double m : {1.0, 2.0, 5.0})
    if (m * decade >= raw) return m * decade;
  return 10 * decade;
}

namespace {

struct VisibleWorld {
  double x_lo, x_hi, y_lo, y_hi;
};

VisibleWorld visible_world(const Panel& p) {
  const Point a = p.transform.to_world({p.viewport.x, p.viewport.y + p.viewport.h});
  const Point b = p.transform.to_world({p.viewport.x + p.viewport.w, p.viewport.y});
  return {a.x, b.x, a.y, b.y};
}

template <class Fn>
void for_each_tick(double lo, double hi, double step, Fn fn) {
  if (!(step > 0)) return;
  const long first = static_cast<long>(std::ceil(lo / step - 1e-9));
  const long last = static_cast<long>(std::floor(hi / step + 1e-9));
  if (last - first > 1000) return;  // a wrong step must not flood the list
  for (long i = first; i <= last; ++i) fn(i * step);
}

std::string tick_label(double v, double step) {
  char buf[32];
  const int decimals = step >= 1 ? 0 : static_cast<int>(std::ceil(-std::log10(step) - 1e-9));
  std::snprintf(buf, sizeof buf, "%.*f", decimals, std::abs(v) < 1e-9 ? 0.0 : v);
  return buf;
}

}  // namespace

void draw_panel_background(DrawList& list, int panel, const Color& background, const Color& grid) {
  const Panel& p = list.panels.at(panel);
  FilledRect bg;
  bg.rect = p.viewport;
  bg.fill = background;
  bg.clip = panel;
  list.add(bg);
  if (!p.axes.show) return;
  const VisibleWorld w = visible_world(p);
  const Rect& v = p.viewport;
  const Transform& t = p.transform;
  for_each_tick(w.x_lo, w.x_hi, p.axes.tick_step, [&](double x) {
    const double px = t.to_pixel({x, 0}).x;
    list.add(Polyline{{{px, v.y}, {px, v.y + v.h}}, 1.0, grid, {}, Cap::butt, Join::miter, false,
                      panel});
  });
  for_each_tick(w.y_lo, w.y_hi, p.axes.tick_step, [&](double y) {
    const double py = t.to_pixel({0, y}).y;
    list.add(Polyline{{{v.x, py}, {v.x + v.w, py}}, 1.0, grid, {}, Cap::butt, Join::miter, false,
                      panel});
  });
}

void draw_panel_frame(DrawList& list, int panel, const Color& frame, const Color& text,
                      double text_size, bool tick_labels) {
  const Panel p = list.panels.at(panel);  // copy: adding items may not move panels, but be safe
  const Rect& v = p.viewport;
  FilledRect border;
  border.rect = v;
  border.fill = Color{0, 0, 0, 0};
  border.stroke = frame;
  border.stroke_width = 1.0;
  list.add(border);
  if (!p.title.empty()) {
    Text title;
    title.text = p.title;
    title.position = {v.x + 0.5 * v.w, v.y - 0.35 * text_size};
    title.size = text_size * 1.15;
    title.anchor = Anchor::bottom;
    title.color = text;
    list.add(title);
  }
  if (!p.axes.show) return;
  const VisibleWorld w = visible_world(p);
  const double tick = 4;
  for_each_tick(w.x_lo, w.x_hi, p.axes.tick_step, [&](double x) {
    const double px = p.transform.to_pixel({x, 0}).x;
    list.add(Polyline{{{px, v.y + v.h}, {px, v.y + v.h - tick}}, 1.0, frame, {}, Cap::butt,
                      Join::miter, false, -1});
    if (tick_labels)
      list.add(Text{tick_label(x, p.axes.tick_step), {px, v.y + v.h + 2}, text_size, Anchor::top,
                    text, -1});
  });
  for_each_tick(w.y_lo, w.y_hi, p.axes.tick_step, [&](double y) {
    const double py = p.transform.to_pixel({0, y}).y;
    list.add(Polyline{{{v.x, py}, {v.x + tick, py}}, 1.0, frame, {}, Cap::butt, Join::miter,
                      false, -1});
    if (tick_labels)
      list.add(Text{tick_label(y, p.axes.tick_step), {v.x - 3, py}, text_size, Anchor::right,
                    text, -1});
  });
}

}  // namespace dice::render
