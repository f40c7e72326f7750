// A figure as plain data: what to draw, in logical pixels (origin top-left, y down), in order.
// Layouts build it, backends (GL, SVG) consume it, tests inspect it; building one needs no GL.
// World coordinates (metres, y up) become pixels through each panel's Transform, so the
// geometry a test checks is the geometry a backend draws.
#pragma once

#include <string>
#include <variant>
#include <vector>

namespace dice::render {

struct Color {
  float r = 0, g = 0, b = 0, a = 1;  // straight (not premultiplied) alpha, sRGB, 0..1
  Color with_alpha(float alpha) const { return {r, g, b, alpha}; }
  bool operator==(const Color& o) const { return r == o.r && g == o.g && b == o.b && a == o.a; }
};
Color rgb_hex(unsigned rgb, float alpha = 1.f);  // 0xRRGGBB

struct Point {
  double x = 0, y = 0;
  bool operator==(const Point& o) const { return x == o.x && y == o.y; }
};

struct Rect {
  double x = 0, y = 0, w = 0, h = 0;  // top-left corner, size
  bool contains(Point p) const { return p.x >= x && p.x <= x + w && p.y >= y && p.y <= y + h; }
  bool operator==(const Rect& o) const { return x == o.x && y == o.y && w == o.w && h == o.h; }
};

// World metres → pixels with one scale for both axes (equal aspect) and y flipped.
struct Transform {
  double pixels_per_metre = 1;
  double origin_x = 0, origin_y = 0;  // pixel position of world (0, 0)
  Point to_pixel(Point world) const {
    return {origin_x + pixels_per_metre * world.x, origin_y - pixels_per_metre * world.y};
  }
  Point to_world(Point pixel) const {
    return {(pixel.x - origin_x) / pixels_per_metre, (origin_y - pixel.y) / pixels_per_metre};
  }
  // The largest equal-aspect view of the world box [lo, hi] that fits `viewport`, centred.
  static Transform fit(Point world_lo, Point world_hi, const Rect& viewport);
  bool operator==(const Transform& o) const {
    return pixels_per_metre == o.pixels_per_metre && origin_x == o.origin_x &&
           origin_y == o.origin_y;
  }
};

enum class Cap { butt, round };
enum class Join { miter, bevel };

// Everything below carries `clip`: the index of the panel whose clip rect bounds it, −1 = none.
struct Polyline {
  std::vector<Point> points;
  double width = 1;                 // pixels
  Color color;
  std::vector<double> dash;         // on, off, on, … lengths in pixels; empty = solid
  Cap cap = Cap::round;
  Join join = Join::miter;
  bool closed = false;
  int clip = -1;
  bool operator==(const Polyline& o) const {
    return points == o.points && width == o.width && color == o.color && dash == o.dash &&
           cap == o.cap && join == o.join && closed == o.closed && clip == o.clip;
  }
};

enum class MarkerShape { circle, cross, square, triangle };
struct Marker {
  Point center;
  MarkerShape shape = MarkerShape::circle;
  double size = 6;                  // pixels across
  Color fill;                       // unused for crosses
  Color stroke;
  double stroke_width = 0;          // 0 = no outline (crosses use it as their line width)
  int clip = -1;
  bool operator==(const Marker& o) const {
    return center == o.center && shape == o.shape && size == o.size && fill == o.fill &&
           stroke == o.stroke && stroke_width == o.stroke_width && clip == o.clip;
  }
};

struct Arrow {
  Point from, to;
  double width = 1;
  double head_length = 8, head_width = 6;
  Color color;
  int clip = -1;
  bool operator==(const Arrow& o) const {
    return from == o.from && to == o.to && width == o.width && head_length == o.head_length &&
           head_width == o.head_width && color == o.color && clip == o.clip;
  }
};

// A disc, a ring or both (fill alpha 0 gives a ring only).
struct Circle {
  Point center;
  double radius = 1;                // pixels
  Color fill;
  Color stroke;
  double stroke_width = 0;
  std::vector<double> dash;         // of the outline
  int clip = -1;
  bool operator==(const Circle& o) const {
    return center == o.center && radius == o.radius && fill == o.fill && stroke == o.stroke &&
           stroke_width == o.stroke_width && dash == o.dash && clip == o.clip;
  }
};

struct FilledRect {
  Rect rect;
  Color fill;
  Color stroke;
  double stroke_width = 0;
  int clip = -1;
  bool operator==(const FilledRect& o) const {
    return rect == o.rect && fill == o.fill && stroke == o.stroke &&
           stroke_width == o.stroke_width && clip == o.clip;
  }
};

enum class Anchor {
  top_left, top, top_right, left, center, right, bottom_left, bottom, bottom_right
};
struct Text {
  std::string text;                 // UTF-8
  Point position;
  double size = 12;                 // pixel height of the em square
  Anchor anchor = Anchor::top_left;
  Color color;
  int clip = -1;
  bool operator==(const Text& o) const {
    return text == o.text && position == o.position && size == o.size && anchor == o.anchor &&
           color == o.color && clip == o.clip;
  }
};

// A vertical colour ramp with labelled ends: `colors` run bottom (low) to top (high).
struct ColorBar {
  Rect rect;
  std::vector<Color> colors;
  double low = 0, high = 1;
  std::string label;
  double text_size = 11;
  Color text_color;
  int clip = -1;
  bool operator==(const ColorBar& o) const {
    return rect == o.rect && colors == o.colors && low == o.low && high == o.high &&
           label == o.label && text_size == o.text_size && text_color == o.text_color &&
           clip == o.clip;
  }
};

using Item = std::variant<Polyline, Marker, Arrow, Circle, FilledRect, Text, ColorBar>;

struct Axes {
  bool show = true;
  double tick_step = 1;             // metres between ticks (chosen by nice_tick_step)
  std::string x_label = "x (m)", y_label = "y (m)";
  bool operator==(const Axes& o) const {
    return show == o.show && tick_step == o.tick_step && x_label == o.x_label &&
           y_label == o.y_label;
  }
};

struct Panel {
  Rect viewport;                    // where the panel is drawn; also its clip rect
  Transform transform;
  std::string title;
  Axes axes;
  bool operator==(const Panel& o) const {
    return viewport == o.viewport && transform == o.transform && title == o.title && axes == o.axes;
  }
};

struct DrawList {
  double width = 0, height = 0;     // logical pixels
  Color background{1, 1, 1, 1};
  std::vector<Panel> panels;
  std::vector<Item> items;

  // Exactly the same drawing (the viewer redraws its canvas only when this is false).
  bool operator==(const DrawList& o) const {
    return width == o.width && height == o.height && background == o.background &&
           panels == o.panels && items == o.items;
  }
  bool operator!=(const DrawList& o) const { return !(*this == o); }

  template <class T>
  T& add(T item) {
    items.emplace_back(std::move(item));
    return std::get<T>(items.back());
  }
  int add_panel(Panel panel);       // returns its index (for `clip`)
  template <class T>
  size_t count() const {
    size_t n = 0;
    for (const Item& i : items) n += std::holds_alternative<T>(i);
    return n;
  }
};

// 1, 2 or 5 × 10^k, giving about `target_ticks` ticks over `span` metres.
double nice_tick_step(double span, int target_ticks = 5);

// Panel furniture: background, grid and clip happen before the data; frame, ticks, labels and
// title after it, so data never hides the frame and tick labels sit outside the clip.
void draw_panel_background(DrawList& list, int panel, const Color& background,
                           const Color& grid);
void draw_panel_frame(DrawList& list, int panel, const Color& frame, const Color& text,
                      double text_size, bool tick_labels);

}  // namespace dice::render
