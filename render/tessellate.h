// Thick lines and shapes as triangles, in device pixels. glLineWidth > 1 is not available in a
// core context, so every stroke becomes geometry here; this is plain arithmetic, so tests can
// check vertex counts and join positions without a GL context.
#pragma once

#include <vector>

#include "render/draw_list.h"

namespace dice::render {

// Joins whose miter would reach further than this many half-widths become bevels.
constexpr double kMiterLimit = 4.0;

// A triangle strip along `points` (consecutive duplicates dropped). Two vertices per point,
// left then right of the direction of travel, offset along the miter; a bevel join emits four
// (outer, inner, outer, inner on the turn's outside). Closed strips end where they began.
std::vector<Point> stroke_strip(const std::vector<Point>& points, double width, Join join,
                                bool closed);

// Appends a strip as a triangle list (n − 2 triangles, degenerate ones dropped).
void strip_to_triangles(const std::vector<Point>& strip, std::vector<Point>& triangles);

// Splits a polyline into its "on" pieces; the pattern repeats along the arc length. With
// `bounds`, only pieces inside it are made (the phase carries on across what is left out), so
// the work is bounded by what can be seen, not by the length of the line.
std::vector<std::vector<Point>> dash_polyline(const std::vector<Point>& points,
                                              const std::vector<double>& pattern, bool closed,
                                              const Rect* bounds = nullptr);

// A whole stroke (dashes, joins, caps) as a triangle list. Points and width are device pixels;
// dashes are made only within `bounds` (grown by the width) when it is given.
void tessellate_stroke(const std::vector<Point>& points, double width, Join join, Cap cap,
                       const std::vector<double>& dash, bool closed,
                       std::vector<Point>& triangles, const Rect* bounds = nullptr);

// Segments for a circle of this pixel radius: smooth at any size, bounded for huge ones.
int circle_segments(double radius);
void tessellate_disc(Point center, double radius, std::vector<Point>& triangles);
std::vector<Point> circle_points(Point center, double radius);  // closed outline, not repeated

}  // namespace dice::render

namespace dice::render {

// Shared marker and arrow geometry, so the GL and SVG backends draw the same shapes.
std::vector<Point> marker_outline(const Marker& marker);  // square / triangle corners
std::vector<std::vector<Point>> cross_strokes(const Marker& marker);  // two diagonals
struct ArrowGeometry {
  Point shaft_end;   // where the shaft meets the head
  Point head[3];     // tip first
};
ArrowGeometry arrow_geometry(const Arrow& arrow);

// A colour bar as rectangles (bottom = low) and labels, items any backend already draws.
std::vector<Item> expand_color_bar(const ColorBar& bar);

}  // namespace dice::render
