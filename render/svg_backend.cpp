#include "render/svg_backend.h"

#include <cmath>
#include <cstdio>
#include <sstream>

#include "core/base/common.h"
#include "render/font.h"
#include "render/tessellate.h"

namespace dice::render {
namespace {

std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.2f", std::abs(v) < 0.005 ? 0.0 : v);
  std::string s = buf;
  while (s.size() > 1 && s.back() == '0') s.pop_back();
  if (s.back() == '.') s.pop_back();
  return s;
}

std::string escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      default: out += c;
    }
  }
  return out;
}

std::string rgb(const Color& c) {
  auto byte = [](float v) { return static_cast<int>(std::lround(std::fmin(std::fmax(v, 0.f), 1.f) * 255)); };
  return "rgb(" + std::to_string(byte(c.r)) + "," + std::to_string(byte(c.g)) + "," +
         std::to_string(byte(c.b)) + ")";
}

std::string fill_attr(const Color& c) {
  if (c.a <= 0) return " fill=\"none\"";
  std::string s = " fill=\"" + rgb(c) + "\"";
  if (c.a < 1) s += " fill-opacity=\"" + num(c.a) + "\"";
  return s;
}

std::string stroke_attr(const Color& c, double width, const std::vector<double>& dash) {
  if (c.a <= 0 || width <= 0) return "";
  std::string s = " stroke=\"" + rgb(c) + "\" stroke-width=\"" + num(width) + "\"";
  if (c.a < 1) s += " stroke-opacity=\"" + num(c.a) + "\"";
  if (!dash.empty()) {
    s += " stroke-dasharray=\"";
    for (size_t i = 0; i < dash.size(); ++i) s += (i ? "," : "") + num(dash[i]);
    s += "\"";
  }
  return s;
}

std::string points_attr(const std::vector<Point>& pts) {
  std::string s;
  for (size_t i = 0; i < pts.size(); ++i) s += (i ? " " : "") + num(pts[i].x) + "," + num(pts[i].y);
  return s;
}

int clip_of(const Item& item) {
  return std::visit([](const auto& v) { return v.clip; }, item);
}

void emit(std::ostream& out, const Item& item);

void emit_one(std::ostream& out, const Polyline& l) {
  if (l.points.size() < 2) return;
  out << (l.closed ? "<polygon" : "<polyline") << " points=\"" << points_attr(l.points) << "\""
      << " fill=\"none\"" << stroke_attr(l.color, l.width, l.dash)
      << " stroke-linecap=\"" << (l.cap == Cap::round ? "round" : "butt") << "\""
      << " stroke-linejoin=\"" << (l.join == Join::miter ? "miter" : "bevel") << "\""
      << " stroke-miterlimit=\"" << num(kMiterLimit) << "\"/>\n";
}

void emit_one(std::ostream& out, const Marker& m) {
  const std::string stroke = stroke_attr(m.stroke, m.stroke_width, {});
  switch (m.shape) {
    case MarkerShape::circle:
      out << "<circle cx=\"" << num(m.center.x) << "\" cy=\"" << num(m.center.y) << "\" r=\""
          << num(0.5 * m.size) << "\"" << fill_attr(m.fill) << stroke << "/>\n";
      break;
    case MarkerShape::square:
    case MarkerShape::triangle:
      out << "<polygon points=\"" << points_attr(marker_outline(m)) << "\"" << fill_attr(m.fill)
          << stroke << " stroke-linejoin=\"miter\"/>\n";
      break;
    case MarkerShape::cross: {
      const auto strokes = cross_strokes(m);
      out << "<path d=\"";
      for (const auto& s : strokes)
        out << "M" << num(s[0].x) << "," << num(s[0].y) << " L" << num(s[1].x) << "," << num(s[1].y) << " ";
      out << "\" fill=\"none\"" << stroke_attr(m.stroke, std::fmax(m.stroke_width, 1.0), {})
          << " stroke-linecap=\"butt\"/>\n";
      break;
    }
  }
}

void emit_one(std::ostream& out, const Arrow& a) {
  const ArrowGeometry g = arrow_geometry(a);
  out << "<line x1=\"" << num(a.from.x) << "\" y1=\"" << num(a.from.y) << "\" x2=\""
      << num(g.shaft_end.x) << "\" y2=\"" << num(g.shaft_end.y) << "\""
      << stroke_attr(a.color, a.width, {}) << " stroke-linecap=\"butt\"/>\n";
  out << "<polygon points=\"" << points_attr({g.head[0], g.head[1], g.head[2]}) << "\""
      << fill_attr(a.color) << "/>\n";
}

void emit_one(std::ostream& out, const Circle& c) {
  out << "<circle cx=\"" << num(c.center.x) << "\" cy=\"" << num(c.center.y) << "\" r=\""
      << num(c.radius) << "\"" << fill_attr(c.fill) << stroke_attr(c.stroke, c.stroke_width, c.dash)
      << "/>\n";
}

void emit_one(std::ostream& out, const FilledRect& r) {
  out << "<rect x=\"" << num(r.rect.x) << "\" y=\"" << num(r.rect.y) << "\" width=\""
      << num(r.rect.w) << "\" height=\"" << num(r.rect.h) << "\"" << fill_attr(r.fill)
      << stroke_attr(r.stroke, r.stroke_width, {}) << "/>\n";
}

void emit_one(std::ostream& out, const Text& t) {
  if (t.text.empty()) return;
  // The baseline comes from the bundled font's metrics, as in the GL backend; the horizontal
  // anchor is left to the viewer (its font may be a different width).
  const Point base = default_font().baseline_origin(t);
  const char* anchor = "start";
  switch (t.anchor) {
    case Anchor::top: case Anchor::center: case Anchor::bottom: anchor = "middle"; break;
    case Anchor::top_right: case Anchor::right: case Anchor::bottom_right: anchor = "end"; break;
    default: break;
  }
  out << "<text x=\"" << num(t.position.x) << "\" y=\"" << num(base.y) << "\" font-size=\""
      << num(t.size) << "\" text-anchor=\"" << anchor << "\"" << fill_attr(t.color) << ">"
      << escape(t.text) << "</text>\n";
}

void emit_one(std::ostream& out, const ColorBar& bar) {
  for (const Item& i : expand_color_bar(bar)) emit(out, i);
}

void emit(std::ostream& out, const Item& item) {
  std::visit([&](const auto& v) { emit_one(out, v); }, item);
}

}  // namespace

std::string draw_list_to_svg(const DrawList& list, double scale) {
  std::ostringstream out;
  out << "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
      << "<svg xmlns=\"http://www.w3.org/2000/svg\" version=\"1.1\" width=\""
      << num(list.width * scale) << "\" height=\"" << num(list.height * scale)
      << "\" viewBox=\"0 0 " << num(list.width) << " " << num(list.height)
      << "\" font-family=\"DejaVu Sans, Verdana, sans-serif\">\n";
  out << "<defs>\n";
  for (size_t i = 0; i < list.panels.size(); ++i) {
    const Rect& v = list.panels[i].viewport;
    out << "<clipPath id=\"panel" << i << "\"><rect x=\"" << num(v.x) << "\" y=\"" << num(v.y)
        << "\" width=\"" << num(v.w) << "\" height=\"" << num(v.h) << "\"/></clipPath>\n";
  }
  out << "</defs>\n";
  out << "<rect width=\"100%\" height=\"100%\"" << fill_attr(list.background) << "/>\n";
  int open_clip = -1;
  for (const Item& item : list.items) {
    const int clip = clip_of(item);
    if (clip != open_clip) {
      if (open_clip >= 0) out << "</g>\n";
      if (clip >= 0) out << "<g clip-path=\"url(#panel" << clip << ")\">\n";
      open_clip = clip;
    }
    emit(out, item);
  }
  if (open_clip >= 0) out << "</g>\n";
  out << "</svg>\n";
  return out.str();
}

void write_svg(const DrawList& list, const std::string& path, double scale) {
  write_file_atomic(path, draw_list_to_svg(list, scale));
}

}  // namespace dice::render
