// dice-view's window-free decisions (app/view/view_logic): each test is one of the bugs that
// driving the viewer with real input found (issue 11) or a rule the viewer relies on.
#include <catch2/catch.hpp>
#include <cmath>
#include <string>
#include <vector>

#include "app/view/view_logic.h"
#include "core/base/common.h"
#include "core/sampling/evaluate.h"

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

TEST_CASE("a set's windows are found by scene, agent and frame, and the first of equal ones wins") {
  const std::vector<WindowFields> windows = {
      {0, "biwi_eth", 2, 870},   {1, "biwi_eth", 2, 880}, {2, "hotel", 2, 870},
      {3, "biwi_eth", 51, 2930}, {4, "biwi_eth", 2, 870}, {5, "zara01", -3, -1000000000000}};
  WindowLookup lookup;
  lookup.build(static_cast<int>(windows.size()), [&](int i) { return windows[i]; });
  CHECK(lookup.size() == 6);
  CHECK(lookup.find("biwi_eth", 2, 870) == 0);  // window 4 repeats it: the first is kept
  CHECK(lookup.find("biwi_eth", 2, 880) == 1);
  CHECK(lookup.find("hotel", 2, 870) == 2);  // the same agent and frame in another scene
  CHECK(lookup.find("biwi_eth", 51, 2930) == 3);
  CHECK(lookup.find("zara01", -3, -1000000000000) == 5);
  CHECK(lookup.find("biwi_eth", 2, 890) == -1);
  CHECK(lookup.find("biwi_eth", 3, 870) == -1);
  CHECK(lookup.find("univ", 2, 870) == -1);  // a scene the set does not have
  CHECK(lookup.find("", 0, 0) == -1);
  WindowLookup empty;
  CHECK(empty.find("biwi_eth", 2, 870) == -1);
  empty.build(0, [&](int i) { return windows[i]; });
  CHECK(empty.size() == 0);
}

TEST_CASE("a prediction set given as A,B is made absolute part by part") {
  CHECK(absolute_path_list("/data/a.safetensors,/data/b.safetensors") ==
        "/data/a.safetensors,/data/b.safetensors");
  const std::string one = absolute_path_list("out/set.safetensors");
  CHECK(one.front() == '/');
  CHECK(one.size() > std::string("/out/set.safetensors").size() - 1);
  CHECK(one.substr(one.size() - 20) == "/out/set.safetensors");
  const std::string two = absolute_path_list("out/a.safetensors,/x/./b.safetensors");
  CHECK(two.find(',') != std::string::npos);
  CHECK(two.front() == '/');
  CHECK(two.substr(two.find(',')) == ",/x/b.safetensors");
  CHECK(absolute_path_list("") == "");
}

TEST_CASE(
    "a recorded side B follows A's timeline by index, and one without steps shows its selection") {
  // Positions: steps 0 … S−1, then scored (S), then selected (S + 1); −1 is the last.
  CHECK(position_by_index(10, 3, 5) == 3);
  CHECK(position_by_index(10, 8, 5) == 4);   // B's last step where B has fewer
  CHECK(position_by_index(10, 10, 5) == 5);  // scored
  CHECK(position_by_index(10, 11, 5) == 6);  // selected
  CHECK(position_by_index(10, -1, 5) == 6);
  CHECK(position_by_index(10, 40, 5) == 6);  // past the end: selected
  // A set without per-step states has only its final samples: selected while A is at a step.
  CHECK(position_by_index(10, 0, 0) == 1);
  CHECK(position_by_index(10, 7, 0) == 1);
  CHECK(position_by_index(10, 10, 0) == 0);  // scored stays scored
  CHECK(position_by_index(10, 11, 0) == 1);
  CHECK(position_by_index(0, 0, 10) == 10);  // A without steps, at scored
  CHECK(position_by_index(0, 1, 10) == 11);
}

TEST_CASE("the failure table sorts worst first by regret, oracle rank or minFDE") {
  auto row = [](int index, double min_fde, double oracle_fde, int oracle_rank, double rho) {
    dice::AgentEval a;
    a.index = index;
    a.agent = 100 + index;
    a.frame = 10 * index;
    a.min_fde = {min_fde};
    a.oracle_fde = oracle_fde;
    a.oracle_rank = oracle_rank;
    a.rank_corr = rho;
    return a;
  };
  // regrets: 0.5, 0.1, 1.0, 0.0; minFDE: 0.9, 2.0, 1.5, 0.3
  const std::vector<dice::AgentEval> rows = {row(0, 0.9, 0.4, 3, 0.2), row(1, 2.0, 1.9, 40, NAN),
                                             row(2, 1.5, 0.5, 7, -0.1), row(3, 0.3, 0.3, 0, 0.5)};
  CHECK(failure_sort_column(0) == 5);
  CHECK(failure_sort_column(1) == 6);
  CHECK(failure_sort_column(2) == 3);
  CHECK(std::string(failure_sort_name(2)) == "minFDE");
  CHECK(failure_value(rows[2], 5) == Approx(1.0));
  CHECK(failure_value(rows[1], 7) == -2);  // an undefined ρ sorts below every defined one
  CHECK(failure_order(rows, failure_sort_column(0), false) == std::vector<int>{2, 0, 1, 3});
  CHECK(failure_order(rows, failure_sort_column(1), false) == std::vector<int>{1, 2, 0, 3});
  CHECK(failure_order(rows, failure_sort_column(2), false) == std::vector<int>{1, 2, 0, 3});
  CHECK(failure_order(rows, 3, true) == std::vector<int>{3, 0, 2, 1});
  CHECK(failure_order(rows, 7, false) == std::vector<int>{3, 0, 2, 1});
  // Ties keep the rows' order (window order), whatever the direction.
  const std::vector<dice::AgentEval> tied = {row(0, 1, 1, 0, 0), row(1, 1, 1, 0, 0),
                                             row(2, 1, 1, 0, 0)};
  CHECK(failure_order(tied, 5, false) == std::vector<int>{0, 1, 2});
  CHECK(failure_order(tied, 5, true) == std::vector<int>{0, 1, 2});
  // A row without a K (a cancelled window's empty numbers) reads 0, not garbage.
  dice::AgentEval blank;
  CHECK(failure_value(blank, 3) == 0);
  CHECK(failure_value(blank, 5) == 0);
}
