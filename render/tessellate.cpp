#include "render/tessellate.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <optional>

namespace dice::render {
namespace {

constexpr double kPi = 3.14159265358979323846;

Point add(Point a, Point b) { return {a.x + b.x, a.y + b.y}; }
Point sub(Point a, Point b) { return {a.x - b.x, a.y - b.y}; }
Point mul(Point a, double k) { return {a.x * k, a.y * k}; }
double dot(Point a, Point b) { return a.x * b.x + a.y * b.y; }
double cross(Point a, Point b) { return a.x * b.y - a.y * b.x; }
double length(Point a) { return std::sqrt(dot(a, a)); }
Point unit(Point a) {
  const double l = length(a);
  return l > 0 ? mul(a, 1 / l) : Point{1, 0};
}
// Left of the direction of travel on screen (y down): rotate by −90°.
Point left_normal(Point d) { return {d.y, -d.x}; }

std::vector<Point> without_duplicates(const std::vector<Point>& points, bool closed) {
  std::vector<Point> out;
  for (const Point& p : points)
    if (out.empty() || length(sub(p, out.back())) > 1e-9) out.push_back(p);
  if (closed) {
    while (out.size() > 1 && length(sub(out.front(), out.back())) <= 1e-9) out.pop_back();
  }
  return out;
}

void append_cap(Point end, Point outward, double half, Cap cap, std::vector<Point>& tris) {
  if (cap != Cap::round) return;
  const int n = std::max(4, circle_segments(half) / 2);
  const Point nrm = left_normal(outward);
  // Half a disc from one side of the end to the other, through the outward direction.
  for (int i = 0; i < n; ++i) {
    const double a0 = kPi * i / n, a1 = kPi * (i + 1) / n;
    const Point p0 = add(end, add(mul(nrm, half * std::cos(a0)), mul(outward, half * std::sin(a0))));
    const Point p1 = add(end, add(mul(nrm, half * std::cos(a1)), mul(outward, half * std::sin(a1))));
    tris.insert(tris.end(), {end, p0, p1});
  }
}

}  // namespace

std::vector<Point> stroke_strip(const std::vector<Point>& input, double width, Join join,
                                bool closed) {
  const std::vector<Point> pts = without_duplicates(input, closed);
  const size_t n = pts.size();
  std::vector<Point> strip;
  if (n < 2) return strip;
  const double half = 0.5 * width;
  const size_t count = closed ? n + 1 : n;  // a closed strip revisits point 0 at the end
  for (size_t k = 0; k < count; ++k) {
    const size_t i = k % n;
    const bool has_prev = closed || k > 0, has_next = closed || k + 1 < n;
    const Point p = pts[i];
    const Point d_in = has_prev ? unit(sub(p, pts[(i + n - 1) % n])) : Point{};
    const Point d_out = has_next ? unit(sub(pts[(i + 1) % n], p)) : Point{};
    if (!has_prev || !has_next) {
      const Point nrm = left_normal(has_prev ? d_in : d_out);
      strip.push_back(add(p, mul(nrm, half)));
      strip.push_back(sub(p, mul(nrm, half)));
      continue;
    }
    const Point n_in = left_normal(d_in), n_out = left_normal(d_out);
    const Point normal_sum = add(n_in, n_out);
    const bool reversal = length(normal_sum) < 1e-9;  // the line doubles back on itself
    const Point miter_dir = reversal ? n_in : unit(normal_sum);
    const double cos_half = reversal ? 0 : dot(miter_dir, n_in);  // cos of half the turn angle
    const double miter_len = cos_half > 1e-9 ? half / cos_half : 1e300;
    const bool straight = std::abs(cross(d_in, d_out)) < 1e-12 && dot(d_in, d_out) > 0;
    const bool bevel = !straight && (join == Join::bevel || miter_len > kMiterLimit * half);
    if (!bevel) {
      strip.push_back(add(p, mul(miter_dir, miter_len)));
      strip.push_back(sub(p, mul(miter_dir, miter_len)));
      continue;
    }
    // The inner side keeps its miter point unless the turn is so sharp it would run away.
    const Point inner_offset = miter_len <= kMiterLimit * half ? mul(miter_dir, miter_len)
                                                               : Point{0, 0};
    // On screen (y down) a positive cross product turns right, so the outside is on the left.
    if (cross(d_in, d_out) > 0) {
      const Point inner = sub(p, inner_offset);
      strip.insert(strip.end(), {add(p, mul(n_in, half)), inner, add(p, mul(n_out, half)), inner});
    } else {
      const Point inner = add(p, inner_offset);
      strip.insert(strip.end(), {inner, sub(p, mul(n_in, half)), inner, sub(p, mul(n_out, half))});
    }
  }
  return strip;
}

void strip_to_triangles(const std::vector<Point>& strip, std::vector<Point>& tris) {
  for (size_t i = 2; i < strip.size(); ++i) {
    const Point a = strip[i - 2], b = strip[i - 1], c = strip[i];
    if (std::abs(cross(sub(b, a), sub(c, a))) < 1e-12) continue;
    tris.insert(tris.end(), {a, b, c});
  }
}

namespace {

// The part [t0, t1] of the segment a→b inside `box` (Liang–Barsky); false when none is.
bool clip_segment(Point a, Point b, const Rect& box, double& t0, double& t1) {
  t0 = 0, t1 = 1;
  const double dx = b.x - a.x, dy = b.y - a.y;
  const double p[4] = {-dx, dx, -dy, dy};
  const double q[4] = {a.x - box.x, box.x + box.w - a.x, a.y - box.y, box.y + box.h - a.y};
  for (int i = 0; i < 4; ++i) {
    if (p[i] == 0) {
      if (q[i] < 0) return false;
      continue;
    }
    const double t = q[i] / p[i];
    if (p[i] < 0) t0 = std::max(t0, t);
    else t1 = std::min(t1, t);
    if (t0 > t1) return false;
  }
  return true;
}

}  // namespace

std::vector<std::vector<Point>> dash_polyline(const std::vector<Point>& input,
                                              const std::vector<double>& pattern, bool closed,
                                              const Rect* bounds) {
  std::vector<Point> pts = without_duplicates(input, closed);
  if (closed && pts.size() > 2) pts.push_back(pts.front());
  double period = 0;
  for (double v : pattern) period += std::max(v, 0.0);
  if (pattern.empty() || !(period > 1e-6)) return {pts};
  std::vector<std::vector<Point>> pieces;
  size_t phase = 0;
  double left = std::max(pattern[0], 0.0);  // what remains of the current on/off interval
  bool on = true;
  std::vector<Point> current;
  // Walks `distance` along the pattern without drawing: whole periods at once, so a segment of
  // any length costs at most one period's steps.
  // An odd number of entries flips on/off each period, so the state repeats every two.
  const double cycle = pattern.size() % 2 ? 2 * period : period;
  const auto skip = [&](double distance) {
    if (!(distance > 0)) return;
    if (distance > left + cycle) distance = left + std::fmod(distance - left, cycle) + cycle;
    while (distance > left) {
      distance -= left;
      on = !on;
      phase = (phase + 1) % pattern.size();
      left = std::max(pattern[phase], 0.0);
    }
    left -= distance;
  };
  // Dashes the straight run a → b (the current piece goes on from a; it ends at b).
  const auto dash_run = [&](Point a, const Point& b) {
    double seg = length(sub(b, a));
    const Point dir = unit(sub(b, a));
    while (seg > left) {
      a = add(a, mul(dir, left));
      seg -= left;
      if (on) {
        current.push_back(a);
        if (current.size() > 1) pieces.push_back(current);
        current.clear();
      } else {
        current = {a};
      }
      on = !on;
      phase = (phase + 1) % pattern.size();
      left = std::max(pattern[phase], 0.0);
    }
    left -= seg;
    if (on) current.push_back(b);
  };
  // Ends the current piece and walks `distance` undrawn; the next piece starts at `resume`.
  const auto jump = [&](double distance, const Point& resume) {
    if (on && current.size() > 1) pieces.push_back(current);
    current.clear();
    skip(distance);
    if (on) current = {resume};
  };
  if (!pts.empty()) current.push_back(pts[0]);
  for (size_t i = 1; i < pts.size(); ++i) {
    const Point a = pts[i - 1], b = pts[i];
    if (!bounds) {
      dash_run(a, b);
      continue;
    }
    // Only the part inside the bounds is dashed (a circle of a kilometre at a close zoom would
    // otherwise make millions of dashes); the pattern keeps its phase across the rest.
    double t0 = 0, t1 = 1;
    const double full = length(sub(b, a));
    if (!clip_segment(a, b, *bounds, t0, t1)) {
      jump(full, b);
      continue;
    }
    const Point start = t0 > 0 ? add(a, mul(sub(b, a), t0)) : a;
    const Point end = t1 < 1 ? add(a, mul(sub(b, a), t1)) : b;
    if (t0 > 0) jump(full * t0, start);
    dash_run(start, end);
    if (t1 < 1) jump(full * (1 - t1), b);
  }
  if (on && current.size() > 1) pieces.push_back(current);
  return pieces;
}

void tessellate_stroke(const std::vector<Point>& points, double width, Join join, Cap cap,
                       const std::vector<double>& dash, bool closed, std::vector<Point>& tris,
                       const Rect* bounds) {
  if (!(width > 0)) return;
  const double half = 0.5 * width;
  auto one_piece = [&](const std::vector<Point>& piece, bool piece_closed) {
    const std::vector<Point> pts = without_duplicates(piece, piece_closed);
    if (pts.size() < 2) {
      if (!pts.empty() && cap == Cap::round) tessellate_disc(pts[0], half, tris);
      return;
    }
    strip_to_triangles(stroke_strip(pts, width, join, piece_closed), tris);
    if (piece_closed) return;
    append_cap(pts.front(), unit(sub(pts[0], pts[1])), half, cap, tris);
    append_cap(pts.back(), unit(sub(pts.back(), pts[pts.size() - 2])), half, cap, tris);
  };
  if (dash.empty()) {
    one_piece(points, closed);
    return;
  }
  std::optional<Rect> grown;
  if (bounds) grown = Rect{bounds->x - width, bounds->y - width, bounds->w + 2 * width,
                           bounds->h + 2 * width};
  for (const auto& piece : dash_polyline(points, dash, closed, grown ? &*grown : nullptr))
    one_piece(piece, false);
}

int circle_segments(double radius) {
  if (!(radius < 1e4)) return 256;  // also inf and NaN, which must not reach the int cast
  return std::clamp(static_cast<int>(std::ceil(2 * kPi * radius / 2.0)), 12, 256);
}

std::vector<Point> circle_points(Point c, double r) {
  const int n = circle_segments(r);
  std::vector<Point> out;
  for (int i = 0; i < n; ++i)
    out.push_back({c.x + r * std::cos(2 * kPi * i / n), c.y + r * std::sin(2 * kPi * i / n)});
  return out;
}

void tessellate_disc(Point c, double r, std::vector<Point>& tris) {
  const std::vector<Point> ring = circle_points(c, r);
  for (size_t i = 0; i < ring.size(); ++i) tris.insert(tris.end(), {c, ring[i], ring[(i + 1) % ring.size()]});
}

}  // namespace dice::render

namespace dice::render {

std::vector<Point> marker_outline(const Marker& m) {
  const double h = 0.5 * m.size;
  const Point c = m.center;
  if (m.shape == MarkerShape::square)
    return {{c.x - h, c.y - h}, {c.x + h, c.y - h}, {c.x + h, c.y + h}, {c.x - h, c.y + h}};
  if (m.shape == MarkerShape::triangle) {
    // Pointing up, centred on its circumcentre, as tall as a square marker of the same size.
    const double r = 1.15 * h;
    return {{c.x, c.y - r}, {c.x + r * 0.8660254037844386, c.y + 0.5 * r},
            {c.x - r * 0.8660254037844386, c.y + 0.5 * r}};
  }
  return {};
}

std::vector<std::vector<Point>> cross_strokes(const Marker& m) {
  const double h = 0.5 * m.size * 0.85;
  const Point c = m.center;
  return {{{c.x - h, c.y - h}, {c.x + h, c.y + h}}, {{c.x - h, c.y + h}, {c.x + h, c.y - h}}};
}

ArrowGeometry arrow_geometry(const Arrow& a) {
  const double dx = a.to.x - a.from.x, dy = a.to.y - a.from.y;
  const double len = std::sqrt(dx * dx + dy * dy);
  const double ux = len > 0 ? dx / len : 1, uy = len > 0 ? dy / len : 0;
  const double head = std::min(a.head_length, len);  // a short arrow is all head
  const Point base{a.to.x - ux * head, a.to.y - uy * head};
  const double hw = 0.5 * a.head_width;
  ArrowGeometry g;
  g.shaft_end = base;
  g.head[0] = a.to;
  g.head[1] = {base.x - uy * hw, base.y + ux * hw};
  g.head[2] = {base.x + uy * hw, base.y - ux * hw};
  return g;
}

std::vector<Item> expand_color_bar(const ColorBar& bar) {
  std::vector<Item> out;
  const size_t n = bar.colors.size();
  const Rect& r = bar.rect;
  for (size_t i = 0; i < n; ++i) {
    // Slight overlap so anti-aliased edges between bands leave no hairline gaps.
    const double y1 = r.y + r.h * (1.0 - double(i) / n), y0 = r.y + r.h * (1.0 - double(i + 1) / n);
    out.emplace_back(FilledRect{{r.x, y0, r.w, y1 - y0 + (i > 0 ? 0.5 : 0)}, bar.colors[i], {}, 0,
                                bar.clip});
  }
  out.emplace_back(FilledRect{r, Color{0, 0, 0, 0}, bar.text_color, 1.0, bar.clip});
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3g", bar.high);
  out.emplace_back(Text{buf, {r.x + r.w + 4, r.y}, bar.text_size, Anchor::top_left,
                        bar.text_color, bar.clip});
  std::snprintf(buf, sizeof buf, "%.3g", bar.low);
  out.emplace_back(Text{buf, {r.x + r.w + 4, r.y + r.h}, bar.text_size, Anchor::bottom_left,
                        bar.text_color, bar.clip});
  if (!bar.label.empty())
    out.emplace_back(Text{bar.label, {r.x + 0.5 * r.w, r.y - 5}, bar.text_size, Anchor::bottom,
                          bar.text_color, bar.clip});
  return out;
}

}  // namespace dice::render
