// dice-view's window-free decisions (app/view/view_logic): each test is one of the bugs that
// driving the viewer with real input found (issue 11) or a rule the viewer relies on.
#include <catch2/catch.hpp>

#include "app/view/view_logic.h"
#include "core/base/common.h"

using namespace dice::view;

TEST_CASE("the key queue keeps a press and release that fall between two frames") {
  KeyQueue q;
  q.push(262, 1, 0);  // → pressed …
  q.push(262, 0, 0);  // … and released before the frame: ImGui 1.86 would never see it
  q.push(262, 1, 0);
  q.push(262, 2, 0);  // the OS's auto-repeat
  q.push(262, 0, 0);
  const auto events = q.drain();
  REQUIRE(events.size() == 3);
  CHECK(!events[0].repeat);
  CHECK(!events[1].repeat);
  CHECK(events[2].repeat);
  CHECK(q.empty());
}

TEST_CASE("the input trickle shows a tap for one frame and keeps the order of keys and text") {
  const int ctrl = 341, a = 65, enter = 257;
  InputTrickle t;
  // Ctrl+A, then "20", then Enter, all between two frames.
  t.key(ctrl, true);
  t.key(a, true);
  t.key(a, false);
  t.key(ctrl, false);
  t.character('2');
  t.character('0');
  t.key(enter, true);
  t.key(enter, false);
  // Frame 1: Ctrl and A are down together (select all), no text yet.
  InputTrickle::Frame f = t.next_frame();
  CHECK(f.characters.empty());
  CHECK(t.is_down(ctrl));
  CHECK(t.is_down(a));
  CHECK(t.pending());
  // Frame 2: A and Ctrl are released, the text arrives, Enter is down.
  f = t.next_frame();
  CHECK(!t.is_down(a));
  CHECK(!t.is_down(ctrl));
  CHECK(f.characters == std::vector<unsigned>{'2', '0'});
  CHECK(t.is_down(enter));
  // Frame 3: Enter is released; nothing left.
  f = t.next_frame();
  CHECK(!t.is_down(enter));
  CHECK(!t.pending());
  // A key held across frames is down until its release arrives.
  t.key(a, true);
  t.next_frame();
  CHECK(t.is_down(a));
  t.next_frame();
  CHECK(t.is_down(a));
  t.key(a, false);
  t.next_frame();
  CHECK(!t.is_down(a));
  // Typing text is not slowed to a character a frame: "a_b" with Shift arrives in one frame.
  const int shift = 340, minus = 45, b = 66;
  t.key(a, true);
  t.character('a');
  t.key(a, false);
  t.key(shift, true);
  t.key(minus, true);
  t.character('_');
  t.key(minus, false);
  t.key(shift, false);
  t.key(b, true);
  t.character('b');
  t.key(b, false);
  f = t.next_frame();
  CHECK(f.characters == std::vector<unsigned>{'a', '_', 'b'});
  CHECK(!t.pending());
}

TEST_CASE("DDIM steps walk the divisors of H and a typed value snaps to the nearest") {
  CHECK(divisors(12) == std::vector<int>{1, 2, 3, 4, 6, 12});
  // H = 100: after 10 comes 20, not 11 … 19 (which do not divide H and were an error each).
  CHECK(step_divisor(100, 10, +1) == 20);
  CHECK(step_divisor(100, 20, -1) == 10);
  CHECK(step_divisor(100, 100, +1) == 100);
  CHECK(step_divisor(100, 1, -1) == 1);
  CHECK(step_divisor(100, 13, +1) == 20);  // from a value that is not a divisor
  CHECK(nearest_divisor(100, 13) == 10);
  CHECK(nearest_divisor(100, 17) == 20);
  CHECK(nearest_divisor(100, 15) == 10);  // a tie takes the cheaper
  CHECK(nearest_divisor(100, 1000) == 100);
  CHECK(nearest_divisor(200, 0) == 1);
}

TEST_CASE("score colour scales: rank spreads evenly, robust ignores outliers") {
  // 99 scores in a narrow band (hotel: 0.814–0.823) and one outlier: min–max squeezes the 99
  // into one colour.
  std::vector<float> s;
  for (int j = 0; j < 99; ++j) s.push_back(0.814f + 0.0001f * j);
  s.push_back(5.0f);
  std::vector<float> p(s.size(), 0.01f);
  const ColourMapping range = colour_mapping(s, p, ColourScale::range);
  CHECK(range.unit[98] - range.unit[0] < 0.01);
  const ColourMapping rank = colour_mapping(s, p, ColourScale::rank);
  CHECK(rank.unit[0] == Approx(0.0));
  CHECK(rank.unit[33] == Approx(33.0 / 99));
  CHECK(rank.unit[99] == Approx(1.0));
  const ColourMapping robust = colour_mapping(s, p, ColourScale::robust);
  CHECK(robust.unit[98] - robust.unit[0] > 0.9);
  CHECK(robust.unit[99] == Approx(1.0));  // clamped
  // Ties share a colour under rank.
  const ColourMapping ties = colour_mapping({1, 1, 2}, {0.3f, 0.3f, 0.4f}, ColourScale::rank);
  CHECK(ties.unit[0] == ties.unit[1]);
  // Probability: p over the largest p.
  const ColourMapping prob = colour_mapping({1, 2}, {0.25f, 0.75f}, ColourScale::probability);
  CHECK(prob.unit[0] == Approx(1.0 / 3));
  CHECK(prob.unit[1] == Approx(1.0));
  // Unusable scores give no mapping (the canvas then draws one colour).
  CHECK(colour_mapping({1, NAN}, {0.5f, 0.5f}, ColourScale::rank).unit.empty());
  CHECK(colour_mapping({}, {}, ColourScale::rank).unit.empty());
  CHECK(parse_colour_scale("robust") == ColourScale::robust);
  CHECK_THROWS_WITH(parse_colour_scale("log"), Catch::Contains("rank, probability, robust or range"));
}

TEST_CASE("core errors shown in the window name the knob, not the CLI flag") {
  CHECK(gui_wording("--steps: S = 13 gives γ = H/S = 7.69") == "DDIM steps S: S = 13 gives γ = H/S = 7.69");
  CHECK(gui_wording("--k: K = 30 exceeds M = 20") == "K kept: K = 30 exceeds M = 20");
  CHECK(gui_wording("scene.json: line 3: bad") == "scene.json: line 3: bad");
}

TEST_CASE("the agent search: named fields, whole numbers, every term, case-insensitive") {
  const WindowFields w{12, "biwi_eth", 305, 8770};
  CHECK(matches_query(w, ""));
  CHECK(matches_query(w, "agent 305"));
  CHECK(matches_query(w, "BIWI 8770"));
  CHECK(matches_query(w, "frame 8770 scene eth"));
  CHECK(matches_query(w, "#12"));
  CHECK(matches_query(w, "window 12"));
  CHECK(matches_query(w, "12"));  // a bare number: window, agent or frame
  CHECK(!matches_query(w, "agent 306"));
  CHECK(!matches_query(w, "hotel"));
  // Named fields mean that field: "agent 12" is not window 12, and no substring matches.
  CHECK(!matches_query(w, "agent 12"));
  CHECK(!matches_query(w, "agent 30"));
  CHECK(!matches_query(w, "30"));
  CHECK(!matches_query(WindowFields{171, "x", 216, 40}, "agent 171"));
  CHECK(matches_query(WindowFields{171, "x", 216, 40}, "171"));
}

TEST_CASE("the failure finder's ETA") {
  CHECK(eta_seconds(0, 100, 5) < 0);
  CHECK(eta_seconds(25, 100, 10) == Approx(30));
  CHECK(eta_seconds(100, 100, 10) == Approx(0));
  CHECK(format_duration(42) == "42 s");
  CHECK(format_duration(185) == "3 min 05 s");
  CHECK(format_duration(3720) == "1 h 02 min");
}
