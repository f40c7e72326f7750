// Figure layouts and the SVG backend, on a hand-made Prediction (tests/render_prediction_fixture.h).
#include <catch2/catch.hpp>
#include <algorithm>
#include <regex>
#include <string>
#include <vector>

#include "render/figure.h"
#include "render/svg_backend.h"
#include "render_prediction_fixture.h"

using namespace dice::render;

namespace {

std::vector<std::string> texts(const DrawList& list) {
  std::vector<std::string> out;
  for (const Item& i : list.items)
    if (const Text* t = std::get_if<Text>(&i)) out.push_back(t->text);
  return out;
}

bool has_text(const DrawList& list, const std::string& needle) {
  for (const std::string& t : texts(list))
    if (t.find(needle) != std::string::npos) return true;
  return false;
}

}  // namespace

TEST_CASE("trace steps become positions through core's conversions", "[render][figure]") {
  const dice::Prediction p = hand_made_prediction();
  // Step 0, sample 0: displacements (0.5, 0), (0.5, 0), (0, 0.5) × data_scale 2 → local
  // (1, 0), (2, 0), (2, 1); heading +y at (2, 1) maps local (x, y) to (2 − y, 1 + x).
  const std::vector<float> local = step_positions(p, 0, false, View::agent);
  CHECK(local[2] == Approx(2));
  CHECK(local[5] == Approx(1));
  const std::vector<float> world = step_positions(p, 0, false, View::world);
  CHECK(world[4] == Approx(1));
  CHECK(world[5] == Approx(3));
  CHECK_THROWS_WITH(step_positions(p, 2, false, View::world),
                    Catch::Contains("--step: 2 is not a trace step"));
}

TEST_CASE("step_columns keeps short traces whole and samples long ones evenly", "[render]") {
  CHECK(step_columns(10, 10) == std::vector<int>{0, 1, 2, 3, 4, 5, 6, 7, 8, 9});
  CHECK(step_columns(200, 5) == std::vector<int>{0, 50, 100, 149, 199});
  CHECK(step_columns(0, 10).empty());
}

TEST_CASE("steps layout: one column per step, then scored and selected", "[render][figure]") {
  const dice::Prediction p = hand_made_prediction();
  FigureOptions o;
  o.width = 900;
  const DrawList list = steps_figure({&p, &p}, o);
  CHECK(list.panels.size() == 2 * 4);
  CHECK(has_text(list, "η′ = 2"));
  CHECK(has_text(list, "η′ = 1"));
  CHECK(has_text(list, "scored"));
  CHECK(has_text(list, "selected"));
  CHECK(has_text(list, "fixture · agent 12 · frame 780"));
  CHECK(has_text(list, "minADE₂ 0.41 m"));
  // Every cell in a row shares one equal-aspect transform, so steps compare by eye.
  CHECK(list.panels[0].transform.pixels_per_metre == Approx(list.panels[3].transform.pixels_per_metre));
  CHECK(list.panels[0].viewport.w == Approx(list.panels[0].viewport.h));
  CHECK(list.height > 0);
  CHECK(list.count<ColorBar>() == 1);
  FigureOptions fixed = o;
  fixed.height = 500;
  CHECK(steps_figure({&p}, fixed).height == 500);
  fixed.width = 60;
  CHECK_THROWS_WITH(steps_figure({&p}, fixed), Catch::Contains("--width"));
}

TEST_CASE("steps layout wraps its columns onto more lines when the page has room",
          "[render][figure]") {
  const dice::Prediction p = hand_made_prediction();  // 2 steps: 4 columns
  FigureOptions o;
  o.width = 1920;
  o.height = 1080;
  const DrawList wrapped = steps_figure({&p}, o);
  REQUIRE(wrapped.panels.size() == 4);
  const Rect a = wrapped.panels[0].viewport, b = wrapped.panels[1].viewport;
  const Rect c = wrapped.panels[2].viewport, d = wrapped.panels[3].viewport;
  // Two lines of two: "scored" and "selected" start the second line under the steps.
  CHECK(b.y == a.y);
  CHECK(b.x > a.x + a.w);
  CHECK(c.x == a.x);
  CHECK(d.x == b.x);
  CHECK(c.y > a.y + a.h);
  CHECK(c.w == a.w);
  CHECK(c.h == a.h);
  int scored_titles = 0;
  for (const Item& i : wrapped.items)
    if (const Text* t = std::get_if<Text>(&i))
      if (t->text == "scored") {
        ++scored_titles;
        CHECK(t->position.x == Approx(c.x + 0.5 * c.w));
        CHECK(t->position.y < c.y);
        CHECK(t->position.y > a.y + a.h);
      }
  CHECK(scored_titles == 1);
  // Each line repeats the row caption for its share of the columns.
  int captions = 0;
  for (const std::string& t : texts(wrapped)) captions += t.find("fixture · agent 12") == 0;
  CHECK(captions == 2);
  CHECK(std::min(a.w, a.h) > (1920 - 24 - 180 - 3 * 6) / 4.0);  // larger than one line gives

  FigureOptions one = o;
  one.lines = 1;  // the old single line: every cell at one height, square, narrower
  const DrawList single = steps_figure({&p}, one);
  for (const Panel& panel : single.panels) CHECK(panel.viewport.y == single.panels[0].viewport.y);
  CHECK(single.panels[0].viewport.w == Approx((1920 - 24 - 180 - 3 * 6) / 4.0));
  CHECK(single.panels[0].viewport.h == Approx(single.panels[0].viewport.w));

  // Many rows already fill the height: no wrapping.
  const DrawList tall = steps_figure({&p, &p, &p, &p, &p, &p}, o);
  CHECK(tall.panels[3].viewport.y == tall.panels[0].viewport.y);

  // Lines asked for with an automatic height: square cells, the page as tall as they need.
  FigureOptions asked;
  asked.width = 900;
  asked.lines = 2;
  const DrawList two = steps_figure({&p}, asked);
  CHECK(two.panels[2].viewport.y > two.panels[0].viewport.y + two.panels[0].viewport.h);
  CHECK(two.panels[0].viewport.w == Approx(two.panels[0].viewport.h));
  CHECK(two.height > two.panels[3].viewport.y + two.panels[3].viewport.h);
  asked.lines = 5;
  CHECK_THROWS_WITH(steps_figure({&p}, asked), Catch::Contains("--lines"));
}

TEST_CASE("panel layout of the final selection draws NMS", "[render][figure]") {
  const dice::Prediction p = hand_made_prediction();
  FigureOptions o;
  o.width = 800;
  o.height = 600;
  const DrawList list = panel_figure(p, o);
  REQUIRE(list.panels.size() == 1);
  const Style& s = o.style;
  int links = 0, omega_rings = 0, kept_lines = 0;
  for (const Item& i : list.items) {
    if (const Polyline* l = std::get_if<Polyline>(&i)) {
      if (l->color == s.suppression_link) ++links;
      if (l->width == s.kept_width) ++kept_lines;
    }
    if (const Circle* c = std::get_if<Circle>(&i))
      if (c->stroke == s.omega_circle && c->clip == 0) ++omega_rings;
  }
  CHECK(links == 4);        // every suppressed candidate points at its suppressor
  CHECK(omega_rings == 2);  // one ω circle per kept endpoint
  CHECK(kept_lines == 2);
  // The ω circle radius is ω in metres through the panel's scale.
  for (const Item& i : list.items)
    if (const Circle* c = std::get_if<Circle>(&i))
      if (c->stroke == s.omega_circle && c->clip == 0)
        CHECK(c->radius == Approx(0.75 * list.panels[0].transform.pixels_per_metre));
  CHECK(has_text(list, "selected K = 2 of M = 6 by nms (ω = 0.75 m)"));
  CHECK(has_text(list, "NMS radius ω"));

  // A step panel in the agent frame: p_t sits at the agent-frame origin.
  o.step = 1;
  o.view = View::agent;
  o.show_x0 = true;
  const DrawList step = panel_figure(p, o);
  CHECK(has_text(step, "step η′ = 1 (η = 10)  x̂₀"));
  const Point origin = step.panels[0].transform.to_pixel({0, 0});
  bool target_at_origin = false;
  for (const Item& i : step.items)
    if (const Marker* m = std::get_if<Marker>(&i))
      if (m->fill == s.target && m->center.x == Approx(origin.x) && m->center.y == Approx(origin.y))
        target_at_origin = true;
  CHECK(target_at_origin);
  o.step = 5;
  CHECK_THROWS_WITH(panel_figure(p, o), Catch::Contains("--step"));
}

TEST_CASE("a narrow panel moves the scene caption off the panel title", "[render][figure]") {
  const dice::Prediction p = hand_made_prediction();
  FigureOptions o;
  o.width = 1600;
  o.height = 900;
  const DrawList wide = panel_figure(p, o);
  CHECK(wide.panels[0].title == "fixture · agent 12 · frame 780 — selected K = 2 of M = 6 by nms "
                                "(ω = 0.75 m)");
  o.width = 640;
  o.height = 360;
  const DrawList narrow = panel_figure(p, o);
  CHECK(narrow.panels[0].title == "selected K = 2 of M = 6 by nms (ω = 0.75 m)");
  bool caption_top_left = false;
  for (const Item& i : narrow.items)
    if (const Text* t = std::get_if<Text>(&i))
      if (t->text == "fixture · agent 12 · frame 780" && t->anchor == Anchor::top_left &&
          t->position.y < narrow.panels[0].viewport.y)
        caption_top_left = true;
  CHECK(caption_top_left);
}

TEST_CASE("SVG output is well-formed and keeps dashes, clips and text", "[render][svg]") {
  const dice::Prediction p = hand_made_prediction();
  FigureOptions o;
  o.width = 800;
  o.height = 600;
  const std::string svg = draw_list_to_svg(panel_figure(p, o), 2.0);
  CHECK(svg.rfind("<?xml", 0) == 0);
  CHECK(svg.find("width=\"1600\" height=\"1200\" viewBox=\"0 0 800 600\"") != std::string::npos);
  CHECK(svg.find("<clipPath id=\"panel0\">") != std::string::npos);
  CHECK(svg.find("clip-path=\"url(#panel0)\"") != std::string::npos);
  CHECK(svg.find("stroke-dasharray=\"7,4\"") != std::string::npos);  // ground truth
  CHECK(svg.find("<polyline") != std::string::npos);
  CHECK(svg.find("<circle") != std::string::npos);
  CHECK(svg.find(">Ŝ rank</text>") != std::string::npos);  // the default scale, as the viewer's
  o.colour_scale = ColourScale::range;
  CHECK(draw_list_to_svg(panel_figure(p, o), 2.0).find(">score Ŝ</text>") != std::string::npos);
  // Balanced tags: every opening element closes, in order.
  std::vector<std::string> stack;
  const std::regex tag("<(/?)([a-zA-Z]+)[^>]*?(/?)>");
  for (auto it = std::sregex_iterator(svg.begin(), svg.end(), tag); it != std::sregex_iterator(); ++it) {
    const std::smatch& m = *it;
    if (m[3] == "/") continue;
    if (m[1] == "/") {
      REQUIRE_FALSE(stack.empty());
      CHECK(stack.back() == m[2].str());
      stack.pop_back();
    } else {
      stack.push_back(m[2]);
    }
  }
  CHECK(stack.empty());
  // Text is escaped.
  DrawList list;
  list.width = list.height = 10;
  list.add(Text{"a<b & \"c\"", {1, 1}, 5, Anchor::top_left, {}, -1});
  CHECK(draw_list_to_svg(list).find("a&lt;b &amp; &quot;c&quot;") != std::string::npos);
}
