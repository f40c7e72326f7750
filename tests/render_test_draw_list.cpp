// Draw-list geometry, checked exactly: transforms, strokes, dashes, colours, figure layouts.
#include <catch2/catch.hpp>
#include <cmath>
#include <functional>
#include <limits>
#include <opencv2/imgproc.hpp>

#include "render/draw_list.h"
#include "render/font.h"
#include "render/style.h"
#include "render/tessellate.h"

using namespace dice::render;

TEST_CASE("Transform::fit keeps one scale for both axes and centres the box", "[render]") {
  const Rect viewport{10, 20, 400, 200};
  const Transform t = Transform::fit({-1, -1}, {3, 1}, viewport);  // 4 m × 2 m
  CHECK(t.pixels_per_metre == Approx(100));
  // Equal aspect: one metre along x and along y spans the same number of pixels.
  const Point a = t.to_pixel({0, 0}), bx = t.to_pixel({1, 0}), by = t.to_pixel({0, 1});
  CHECK(bx.x - a.x == Approx(100));
  CHECK(a.y - by.y == Approx(100));  // y up in the world, down on screen
  CHECK(t.to_pixel({1, 0}).x == Approx(10 + 200));  // box centre x = 1 m → viewport centre
  CHECK(t.to_pixel({0, 0}).y == Approx(20 + 100));
  const Point back = t.to_world(t.to_pixel({2.5, -0.75}));
  CHECK(back.x == Approx(2.5));
  CHECK(back.y == Approx(-0.75));
  // A tall box is limited by the viewport's height instead.
  const Transform tall = Transform::fit({0, 0}, {1, 10}, viewport);
  CHECK(tall.pixels_per_metre == Approx(20));
}

TEST_CASE("nice_tick_step picks 1, 2 or 5 times a power of ten", "[render]") {
  CHECK(nice_tick_step(10, 5) == Approx(2));
  CHECK(nice_tick_step(3, 3) == Approx(1));
  CHECK(nice_tick_step(0.7, 5) == Approx(0.2));
  CHECK(nice_tick_step(40, 4) == Approx(10));
  CHECK(nice_tick_step(0, 5) == Approx(1));
}

TEST_CASE("a straight stroke is two vertices per point at ± half the width", "[render]") {
  const std::vector<Point> strip = stroke_strip({{0, 0}, {10, 0}, {20, 0}}, 4, Join::miter, false);
  REQUIRE(strip.size() == 6);
  // Left of travel along +x on screen (y down) is −y.
  CHECK(strip[0] == Point{0, -2});
  CHECK(strip[1] == Point{0, 2});
  CHECK(strip[2].x == Approx(10));
  CHECK(strip[2].y == Approx(-2));
  CHECK(strip[5] == Point{20, 2});
  std::vector<Point> tris;
  strip_to_triangles(strip, tris);
  CHECK(tris.size() == 4 * 3);
}

TEST_CASE("a right-angle miter join sits on the diagonal at √2 half-widths", "[render]") {
  // Right along +x, then down the screen (+y): a right turn, outside on the left (−y, +x side).
  const std::vector<Point> strip = stroke_strip({{0, 0}, {10, 0}, {10, 10}}, 2, Join::miter, false);
  REQUIRE(strip.size() == 6);
  CHECK(strip[2].x == Approx(11));  // outer corner
  CHECK(strip[2].y == Approx(-1));
  CHECK(strip[3].x == Approx(9));   // inner corner
  CHECK(strip[3].y == Approx(1));
  CHECK(strip[5].x == Approx(9));   // end, right of travel down the screen
  CHECK(strip[5].y == Approx(10));
}

TEST_CASE("bevel joins add two vertices, sharp turns fall back to bevels", "[render]") {
  const std::vector<Point> bevel = stroke_strip({{0, 0}, {10, 0}, {10, 10}}, 2, Join::bevel, false);
  REQUIRE(bevel.size() == 8);
  // Outer side: the ends of both segments' offsets, inner side: the miter point twice.
  CHECK(bevel[2].x == Approx(10));
  CHECK(bevel[2].y == Approx(-1));
  CHECK(bevel[4].x == Approx(11));
  CHECK(bevel[4].y == Approx(0));
  CHECK(bevel[3] == bevel[5]);
  // A hairpin (170°) would need a miter ~11 half-widths long: beyond the limit, so bevelled.
  const double a = 175.0 * M_PI / 180.0;
  const auto hairpin = stroke_strip({{0, 0}, {10, 0}, {10 + 10 * std::cos(a), 10 * std::sin(a)}},
                                    2, Join::miter, false);
  CHECK(hairpin.size() == 8);
  // Closed square: four corners, the first repeated at the end, no caps.
  const auto square = stroke_strip({{0, 0}, {10, 0}, {10, 10}, {0, 10}}, 2, Join::miter, true);
  CHECK(square.size() == 10);
  CHECK(square.front().x == Approx(square[8].x));
  CHECK(square.front().y == Approx(square[8].y));
}

TEST_CASE("dashes split the arc length by the pattern", "[render]") {
  const auto pieces = dash_polyline({{0, 0}, {10, 0}, {10, 10}}, {4, 2}, false);
  // 20 px of line: on 0–4, 6–10 (ends at the corner), 12–16, 18–20.
  REQUIRE(pieces.size() == 4);
  CHECK(pieces[0].front() == Point{0, 0});
  CHECK(pieces[0].back().x == Approx(4));
  CHECK(pieces[1].front().x == Approx(6));
  CHECK(pieces[1].back().x == Approx(10));
  CHECK(pieces[2].front().y == Approx(2));
  CHECK(pieces[2].back().y == Approx(6));
  CHECK(pieces[3].front().y == Approx(8));
  CHECK(pieces[3].back().y == Approx(10));
  CHECK(dash_polyline({{0, 0}, {5, 0}}, {}, false).size() == 1);
}

TEST_CASE("dashes are made only inside the bounds, with the pattern's phase kept", "[render]") {
  // The same 20 px line, bounds covering x in [5, 9] and the vertical part from y = 11: the
  // pieces inside are those of the unbounded line, cut at the bounds.
  const Rect box{5, -1, 4, 2};
  const auto inside = dash_polyline({{0, 0}, {10, 0}, {10, 10}}, {4, 2}, false, &box);
  REQUIRE(inside.size() == 1);
  CHECK(inside[0].front().x == Approx(6));
  CHECK(inside[0].back().x == Approx(9));
  const Rect lower{9, 7, 2, 10};
  const auto below = dash_polyline({{0, 0}, {10, 0}, {10, 10}}, {4, 2}, false, &lower);
  REQUIRE(below.size() == 1);
  CHECK(below[0].front().y == Approx(8));
  CHECK(below[0].back().y == Approx(10));
  // An ω circle of a kilometre at 10 000 px/m, its top across the screen: 6·10^7 px of
  // outline, some 80 dashes on screen.
  const std::vector<Point> ring = circle_points({400, 300 + 1e7}, 1e7);
  const Rect screen{0, 0, 800, 600};
  const auto visible = dash_polyline(ring, {6, 4}, true, &screen);
  CHECK(visible.size() > 10);
  CHECK(visible.size() < 1000);
  std::vector<Point> triangles;
  tessellate_stroke(ring, 1.5, Join::miter, Cap::butt, {6, 4}, true, triangles, &screen);
  CHECK(triangles.size() < 100000);
  CHECK(circle_segments(std::numeric_limits<double>::infinity()) == 256);
}

TEST_CASE("round caps close the ends, a stroke covers its own length", "[render]") {
  std::vector<Point> butt, round;
  tessellate_stroke({{0, 0}, {10, 0}}, 4, Join::miter, Cap::butt, {}, false, butt);
  tessellate_stroke({{0, 0}, {10, 0}}, 4, Join::miter, Cap::round, {}, false, round);
  CHECK(butt.size() == 6);
  CHECK(round.size() > butt.size());
  double min_x = 1e9, max_x = -1e9;
  for (const Point& p : round) {
    min_x = std::min(min_x, p.x);
    max_x = std::max(max_x, p.x);
  }
  CHECK(min_x == Approx(-2));
  CHECK(max_x == Approx(12));
}

TEST_CASE("viridis runs dark purple to yellow and matches OpenCV's table", "[render]") {
  const Color lo = viridis(0), hi = viridis(1);
  CHECK(std::lround(lo.r * 255) == 0x44);
  CHECK(std::lround(lo.g * 255) == 0x01);
  CHECK(std::lround(lo.b * 255) == 0x54);
  CHECK(std::lround(hi.r * 255) == 0xFD);
  CHECK(std::lround(hi.g * 255) == 0xE7);
  CHECK(std::lround(hi.b * 255) == 0x25);
  CHECK(viridis(-3) == lo);
  CHECK(viridis(NAN) == lo);
  CHECK(viridis(7) == hi);
  // Lightness rises monotonically (lighter = higher score).
  double last = -1;
  for (int i = 0; i <= 50; ++i) {
    const Color c = viridis(i / 50.0);
    const double luma = 0.2126 * c.r + 0.7152 * c.g + 0.0722 * c.b;
    CHECK(luma > last);
    last = luma;
  }
  // Our anchors and quadratic stay close to OpenCV's full 256-entry viridis everywhere.
  cv::Mat ramp(1, 256, CV_8UC1), coloured;
  for (int i = 0; i < 256; ++i) ramp.at<uint8_t>(0, i) = static_cast<uint8_t>(i);
  cv::applyColorMap(ramp, coloured, cv::COLORMAP_VIRIDIS);
  int worst = 0;
  for (int i = 0; i < 256; ++i) {
    const cv::Vec3b bgr = coloured.at<cv::Vec3b>(0, i);
    const Color c = viridis(i / 255.0);
    worst = std::max({worst, std::abs(int(std::lround(c.b * 255)) - bgr[0]),
                      std::abs(int(std::lround(c.g * 255)) - bgr[1]),
                      std::abs(int(std::lround(c.r * 255)) - bgr[2])});
  }
  CHECK(worst <= 4);
}

TEST_CASE("panel furniture: ticks at multiples of the step, title above", "[render]") {
  DrawList list;
  list.width = 300;
  list.height = 200;
  Panel p;
  p.viewport = {50, 30, 200, 100};
  p.transform = Transform::fit({0, 0}, {4, 2}, p.viewport);
  p.axes.tick_step = 1;
  p.title = "panel";
  const int id = list.add_panel(p);
  draw_panel_background(list, id, {1, 1, 1, 1}, {0.9f, 0.9f, 0.9f, 1});
  // Background + 5 vertical (0..4 m) + 3 horizontal (0..2 m) grid lines, all clipped.
  CHECK(list.count<FilledRect>() == 1);
  CHECK(list.count<Polyline>() == 8);
  for (const Item& i : list.items) CHECK(std::visit([](const auto& v) { return v.clip; }, i) == id);
  draw_panel_frame(list, id, {0, 0, 0, 1}, {0, 0, 0, 1}, 10, true);
  CHECK(list.count<Text>() == 1 + 5 + 3);
  const Text& title = std::get<Text>(*std::find_if(list.items.begin(), list.items.end(), [](const Item& i) {
    return std::holds_alternative<Text>(i) && std::get<Text>(i).text == "panel";
  }));
  CHECK(title.position.y < p.viewport.y);
  CHECK(title.anchor == Anchor::bottom);
}

TEST_CASE("the bundled font measures text and decodes UTF-8", "[render]") {
  const Font& f = default_font();
  CHECK(f.text_width("", 12) == 0);
  CHECK(f.text_width("ab", 12) == Approx(f.text_width("a", 12) + f.text_width("b", 12)));
  CHECK(f.text_width("m", 24) == Approx(2 * f.text_width("m", 12)));
  CHECK(f.cap_height(10) > 6);
  CHECK(f.cap_height(10) < 8);
  CHECK(decode_utf8("η′") == std::vector<uint32_t>{0x3B7, 0x2032});
  CHECK(decode_utf8("a\xff") == std::vector<uint32_t>{'a', 0xFFFD});
  Text t{"Hi", {100, 50}, 10, Anchor::center, {}, -1};
  const Point o = f.baseline_origin(t);
  CHECK(o.x == Approx(100 - 0.5 * f.text_width("Hi", 10)));
  CHECK(o.y == Approx(50 + 0.5 * f.cap_height(10)));
  const GlyphAtlas atlas = f.build_atlas(20);
  REQUIRE(atlas.find('A') != nullptr);
  REQUIRE(atlas.find(0x3B7) != nullptr);  // η
  CHECK(atlas.find(0x4E00) == nullptr);
}

TEST_CASE("draw lists compare equal only when every item and field is the same", "[render]") {
  // The viewer redraws its canvas only when this comparison says the list changed: a field it
  // missed would leave a stale canvas on screen.
  DrawList a;
  a.width = 200;
  a.height = 100;
  const int panel = a.add_panel(Panel{{0, 0, 200, 100}, {}, "title", {}});
  a.add(
      Polyline{{{0, 0}, {10, 5}}, 2, Color{1, 0, 0, 1}, {}, Cap::round, Join::miter, false, panel});
  a.add(Marker{{5, 5}, MarkerShape::circle, 6, Color{0, 1, 0, 1}, Color{}, 0, panel});
  a.add(Arrow{{0, 0}, {5, 5}, 1, 8, 6, Color{}, panel});
  a.add(Circle{{5, 5}, 3, Color{}, Color{}, 1, {2, 2}, panel});
  a.add(FilledRect{{1, 1, 2, 2}, Color{}, Color{}, 0, panel});
  a.add(Text{"label", {3, 3}, 12, Anchor::center, Color{}, panel});
  a.add(ColorBar{{0, 0, 5, 50}, {Color{}, Color{1, 1, 1, 1}}, 0, 1, "Ŝ", 11, Color{}, -1});
  const DrawList same = a;
  CHECK(a == same);
  CHECK_FALSE(a != same);
  const std::vector<std::function<void(DrawList&)>> changes = {
      [](DrawList& l) { l.width = 201; },
      [](DrawList& l) { l.background.g = 0.5f; },
      [](DrawList& l) { l.panels[0].title = "other"; },
      [](DrawList& l) { l.panels[0].transform.origin_x = 1; },
      [](DrawList& l) { l.panels[0].axes.tick_step = 2; },
      [](DrawList& l) { std::get<Polyline>(l.items[0]).points[1].y = 6; },
      [](DrawList& l) {
        std::get<Polyline>(l.items[0]).dash = {1, 1};
      },
      [](DrawList& l) { std::get<Marker>(l.items[1]).size = 7; },
      [](DrawList& l) { std::get<Arrow>(l.items[2]).head_width = 5; },
      [](DrawList& l) { std::get<Circle>(l.items[3]).dash = {}; },
      [](DrawList& l) { std::get<FilledRect>(l.items[4]).rect.w = 3; },
      [](DrawList& l) { std::get<Text>(l.items[5]).text = "Label"; },
      [](DrawList& l) { std::get<ColorBar>(l.items[6]).high = 2; },
      [](DrawList& l) { l.items.pop_back(); },
      [](DrawList& l) { std::swap(l.items[4], l.items[5]); },
  };
  for (size_t i = 0; i < changes.size(); ++i) {
    DrawList b = a;
    changes[i](b);
    INFO("change " << i);
    CHECK(a != b);
  }
}
