#include <unistd.h>

#include <algorithm>
#include <catch2/catch.hpp>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <string>

#include "core/data/dataset.h"
#include "core/data/synthetic.h"

namespace fs = std::filesystem;
using Catch::Matchers::Contains;
using dice::Vec2;

namespace {

// A fresh folder per test case, removed at the end, so parallel ctest runs never collide.
struct TempDir {
  fs::path path;
  TempDir() {
    static int counter = 0;
    path = fs::temp_directory_path() /
           ("dice_test_dataset_" + std::to_string(::getpid()) + "_" + std::to_string(++counter));
    fs::create_directories(path);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
  std::string write(const std::string& name, const std::string& text) const {
    const fs::path file = path / name;
    fs::create_directories(file.parent_path());
    dice::write_file_atomic(file.string(), text);
    return file.string();
  }
};

template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const dice::Error& e) {
    return e.what();
  }
  return "(no error)";
}

std::string find_data_dir() {
  if (const char* env = std::getenv("DICE_DATA"); env && *env) return env;
  return DICE_TEST_DATA_DIR;
}

bool data_present(const std::string& dir) {
  std::error_code ec;
  return fs::is_directory(fs::path(dir) / "all_data", ec) &&
         fs::is_directory(fs::path(dir) / "train", ec) &&
         fs::is_directory(fs::path(dir) / "val", ec);
}

// Rows `frame agent x y` for an agent walking along x from `x0`, one step per frame.
std::string walk(int agent, int first_frame, int steps, double x0, double y, int frame_step = 10) {
  std::string text;
  for (int k = 0; k < steps; ++k)
    text += std::to_string(first_frame + k * frame_step) + "\t" + std::to_string(agent) + ".0\t" +
            std::to_string(x0 + 0.5 * k) + "\t" + std::to_string(y) + "\n";
  return text;
}

}  // namespace

TEST_CASE("ETH/UCY per-agent sample counts match the standard protocol") {
  const std::string dir = find_data_dir();
  if (!data_present(dir)) {
    WARN("ETH/UCY data not found at " << dir << "; skipping (set DICE_DATA to run this test)");
    return;
  }
  // peers.md §3.3: equal to the LED/MID per-agent sets
  const std::map<std::string, std::map<dice::Split, size_t>> expected = {
      {"eth", {{dice::Split::test, 364}, {dice::Split::train, 30307}, {dice::Split::val, 5422}}},
      {"hotel", {{dice::Split::test, 1197}, {dice::Split::train, 29676}, {dice::Split::val, 5203}}},
      {"univ", {{dice::Split::test, 24334}, {dice::Split::train, 9874}, {dice::Split::val, 2800}}},
      {"zara1", {{dice::Split::test, 2356}, {dice::Split::train, 28577}, {dice::Split::val, 5184}}},
      {"zara2", {{dice::Split::test, 5910}, {dice::Split::train, 26076}, {dice::Split::val, 4262}}},
  };
  const dice::WindowSpec spec;
  for (const auto& [fold, per_split] : expected) {
    for (const auto& [split, count] : per_split) {
      INFO("fold " << fold << ", split " << dice::split_name(split));
      const std::vector<dice::Scene> scenes = dice::load_split(dir, fold, split);
      for (const dice::Scene& scene : scenes) {
        REQUIRE(scene.frame_step == 10);
        REQUIRE(scene.dt == 0.4);
      }
      const std::vector<dice::SampleRef> refs = dice::enumerate_windows(scenes, spec);
      REQUIRE(refs.size() == count);
      // every window builds, and its future is the full T_f
      const dice::AgentSample first = dice::build_sample(scenes, refs.front(), spec);
      const dice::AgentSample last = dice::build_sample(scenes, refs.back(), spec);
      REQUIRE(first.history.size() == 8);
      REQUIRE(last.future.size() == 12);
    }
  }
}

TEST_CASE("ETH/UCY whole recordings: known rows and agents, every neighbour consistent") {
  const std::string dir = find_data_dir();
  if (!data_present(dir)) {
    WARN("ETH/UCY data not found at " << dir << "; skipping (set DICE_DATA to run this test)");
    return;
  }
  const dice::Scene eth = dice::read_eth_ucy(dir + "/all_data/biwi_eth.txt");
  REQUIRE(eth.name == "biwi_eth");
  REQUIRE(eth.agents.size() == 360);
  size_t rows = 0;
  for (const auto& agent : eth.agents) rows += agent.points.size();
  REQUIRE(rows == 5492);
  const std::vector<dice::Scene> scenes = {eth};
  const dice::WindowSpec spec;
  const auto refs = dice::enumerate_windows(scenes, spec);
  for (const dice::SampleRef& ref : refs) {
    const dice::AgentSample sample = dice::build_sample(scenes, ref, spec);
    for (const dice::Neighbour& nb : sample.neighbours) {
      REQUIRE(nb.id != sample.agent_id);
      REQUIRE(nb.valid.back() == 1);  // present at the current frame by definition
      REQUIRE((nb.history.back() - sample.history.back()).norm() <= spec.neighbour_radius);
    }
  }
}

TEST_CASE("folds hold out the right recordings") {
  const dice::Fold eth = dice::fold_by_name("eth");
  REQUIRE(eth.test_files == std::vector<std::string>{"all_data/biwi_eth.txt"});
  REQUIRE(eth.train_files.size() == 7);
  REQUIRE(eth.val_files.size() == 7);
  for (const auto& f : eth.train_files) REQUIRE(f.find("biwi_eth") == std::string::npos);
  REQUIRE(std::count(eth.train_files.begin(), eth.train_files.end(),
                     "train/uni_examples_train.txt") == 1);
  REQUIRE(std::count(eth.val_files.begin(), eth.val_files.end(), "val/crowds_zara03_val.txt") == 1);

  const dice::Fold univ = dice::fold_by_name("univ");
  REQUIRE(univ.test_files ==
          std::vector<std::string>{"all_data/students001.txt", "all_data/students003.txt"});
  REQUIRE(univ.train_files.size() == 6);
  REQUIRE(std::count(univ.train_files.begin(), univ.train_files.end(),
                     "train/uni_examples_train.txt") == 1);
  for (const auto& f : univ.val_files) REQUIRE(f.find("students") == std::string::npos);

  REQUIRE(dice::fold_by_name("zara1").test_files ==
          std::vector<std::string>{"all_data/crowds_zara01.txt"});
  REQUIRE(dice::fold_by_name("zara2").test_files ==
          std::vector<std::string>{"all_data/crowds_zara02.txt"});
  REQUIRE(dice::fold_by_name("hotel").test_files ==
          std::vector<std::string>{"all_data/biwi_hotel.txt"});
  REQUIRE(dice::fold_names() == std::vector<std::string>{"eth", "hotel", "univ", "zara1", "zara2"});

  const std::string message = error_of([] { dice::fold_by_name("zara3"); });
  REQUIRE_THAT(message, Contains("zara3") && Contains("eth, hotel, univ, zara1, zara2"));
}

TEST_CASE("splits parse by name") {
  REQUIRE(dice::parse_split("train") == dice::Split::train);
  REQUIRE(dice::parse_split("val") == dice::Split::val);
  REQUIRE(dice::parse_split("test") == dice::Split::test);
  REQUIRE(std::string(dice::split_name(dice::Split::val)) == "val");
  REQUIRE_THAT(error_of([] { dice::parse_split("Test"); }),
               Contains("'Test'") && Contains("train, val or test"));
}

TEST_CASE("load_split names the missing directory or file") {
  REQUIRE_THAT(error_of([] { dice::load_split("", "eth", dice::Split::test); }),
               Contains("DICE_DATA"));
  REQUIRE_THAT(error_of([] { dice::load_split("/nonexistent/eth_ucy", "eth", dice::Split::test); }),
               Contains("/nonexistent/eth_ucy"));
  TempDir dir;
  dir.write("all_data/biwi_eth.txt", walk(1, 0, 3, 0, 0));
  const auto scenes = dice::load_split(dir.path.string(), "eth", dice::Split::test);
  REQUIRE(scenes.size() == 1);
  REQUIRE(scenes[0].name == "biwi_eth");
  REQUIRE_THAT(error_of([&] { dice::load_split(dir.path.string(), "eth", dice::Split::train); }),
               Contains((dir.path / "train").string()) && Contains("_train.txt"));
  REQUIRE_THAT(error_of([&] { dice::load_split(dir.path.string(), "bogus", dice::Split::train); }),
               Contains("bogus"));
}

TEST_CASE("resolve_data_dir: flag, then DICE_DATA, then empty") {
  const char* saved = std::getenv("DICE_DATA");
  const std::string saved_value = saved ? saved : "";
  ::setenv("DICE_DATA", "/from/env", 1);
  REQUIRE(dice::resolve_data_dir("/from/flag") == "/from/flag");
  REQUIRE(dice::resolve_data_dir("") == "/from/env");
  ::unsetenv("DICE_DATA");
  REQUIRE(dice::resolve_data_dir("") == "");
  if (saved) ::setenv("DICE_DATA", saved_value.c_str(), 1);
}

TEST_CASE("read_eth_ucy accepts the usual layouts") {
  TempDir dir;
  // float ids, spaces and tabs, CRLF, blank lines, rows out of frame order, agents out of id order
  const std::string path = dir.write("scene_a.txt",
                                     "20\t7.0\t1.5\t2\r\n"
                                     "\n"
                                     "0 7.0 0.5 2\n"
                                     "  10   7   1.0  2.0  \n"
                                     "\t\n"
                                     "10.0\t3.0\t-4e-1\t+5\n"
                                     "20\t3\t-0.8\t5.25");
  const dice::Scene scene = dice::read_eth_ucy(path);
  REQUIRE(scene.name == "scene_a");
  REQUIRE(scene.source == path);
  REQUIRE(scene.frame_step == 10);
  REQUIRE(scene.dt == 0.4);
  REQUIRE(scene.agents.size() == 2);
  REQUIRE(scene.agents[0].id == 3);
  REQUIRE(scene.agents[1].id == 7);
  REQUIRE(scene.agents[0].points.size() == 2);
  REQUIRE(scene.agents[0].points[0].x == -0.4);
  REQUIRE(scene.agents[0].points[0].y == 5.0);
  const auto& seven = scene.agents[1].points;
  REQUIRE(seven.size() == 3);
  REQUIRE(seven[0].frame == 0);
  REQUIRE(seven[1].frame == 10);
  REQUIRE(seven[2].frame == 20);
  REQUIRE(seven[2].x == 1.5);
  REQUIRE(scene.find_agent(7) == &scene.agents[1]);
  REQUIRE(scene.find_agent(4) == nullptr);

  // frame step from the gcd of within-track differences, even with gaps
  const dice::Scene gapped =
      dice::read_eth_ucy(dir.write("gapped.txt", "0 1 0 0\n6 1 0 0\n18 1 0 0\n30 2 0 0\n"));
  REQUIRE(gapped.frame_step == 6);
  // no agent seen twice: fall back to the spacing of the frames
  REQUIRE(dice::read_eth_ucy(dir.write("single.txt", "0 1 0 0\n4 2 0 0\n12 3 0 0\n")).frame_step ==
          4);
  REQUIRE(dice::read_eth_ucy(dir.write("one.txt", "5 1 0 0\n")).frame_step == 10);
}

TEST_CASE("read_eth_ucy rejects bad input with file:line") {
  TempDir dir;
  struct Case {
    const char* what;
    std::string text;
    std::string line;      // the "path:N" suffix expected in the message
    const char* expected;  // a phrase of the explanation
  };
  const std::vector<Case> cases = {
      {"non-numeric x", "0 1 0 0\n10 1 abc 0\n", ":2:", "x: expected a number, found 'abc'"},
      {"non-numeric frame", "0 1 0 0\nten 1 0 0\n", ":2:", "frame id: expected an integer"},
      {"fractional agent id", "0 1 0 0\n10 1.5 0 0\n",
       ":2:", "agent id: expected an integer, found '1.5'"},
      {"fractional frame id", "0 1 0 0\n10.5 1 0 0\n", ":2:", "frame id: expected an integer"},
      {"too few fields", "0 1 0 0\n\n10 1 0\n",
       ":3:", "expected 4 fields `frame agent x y`, found 3"},
      {"too many fields", "0 1 0 0 9\n", ":1:", "expected 4 fields `frame agent x y`, found 5"},
      {"NaN coordinate", "0 1 0 0\n10 1 nan 0\n",
       ":2:", "x: expected a finite number, found 'nan'"},
      {"Inf coordinate", "0 1 0 0\n10 1 0 -inf\n",
       ":2:", "y: expected a finite number, found '-inf'"},
      {"huge coordinate", "0 1 0 1e999\n", ":1:", "y: expected a"},
      {"duplicate row", "0 1 0 0\n10 1 0 0\n20 2 0 0\n10 1 5 5\n",
       ":4:", "duplicate row for agent 1 at frame 10 (first at line 2)"},
      {"frame off the grid", "0 1 0 0\n10 1 0 0\n5 2 0 0\n15 2 0 0\n",
       ":3:", "frame id 5 is off the frame grid 0 + k*10"},
      {"empty file", "", "", "no observations"},
      {"blank file", "\n  \n\t\n", "", "no observations"},
  };
  for (const Case& c : cases) {
    INFO(c.what);
    const std::string path = dir.write("bad.txt", c.text);
    const std::string message = error_of([&] { dice::read_eth_ucy(path); });
    REQUIRE_THAT(message, Contains(path + c.line) && Contains(c.expected));
    REQUIRE(message.find('\n') == std::string::npos);
  }
  REQUIRE_THAT(error_of([&] { dice::read_eth_ucy(dir.path.string()); }),
               Contains(dir.path.string() + ": is a directory"));
  const std::string missing = (dir.path / "missing.txt").string();
  REQUIRE_THAT(error_of([&] { dice::read_eth_ucy(missing); }), Contains(missing));
}

TEST_CASE("windows: consecutive steps only, stride one, deterministic order") {
  dice::Scene scene;
  scene.name = "hand";
  scene.frame_step = 10;
  dice::AgentTrack a;  // 25 consecutive points: 25 - 20 + 1 = 6 windows
  a.id = 4;
  for (int k = 0; k < 25; ++k) a.points.push_back({100 + 10 * k, 0.1 * k, 0});
  dice::AgentTrack b;  // 22 points with a gap after the 10th: no full window
  b.id = 2;
  for (int k = 0; k < 22; ++k) b.points.push_back({10 * k + (k >= 10 ? 10 : 0), 0, 0.2 * k});
  scene.agents = {a, b};
  const std::vector<dice::Scene> scenes = {scene, scene};

  dice::WindowSpec spec;
  auto refs = dice::enumerate_windows(scenes, spec);
  REQUIRE(refs.size() == 12);
  for (int i = 0; i < 6; ++i) {
    REQUIRE(refs[i].scene == 0);
    REQUIRE(refs[i].agent == 0);
    REQUIRE(refs[i].current == 7 + i);
    REQUIRE(refs[i].frame == 100 + 10 * (7 + i));
    REQUIRE(refs[6 + i].scene == 1);
  }

  // history-only windows: every complete 8-step history, future where complete
  spec.require_future = false;
  refs = dice::enumerate_windows({scene}, spec);
  // a: currents 7..24 (18); b: run 0..9 gives currents 7..9 (3), run 10..21 gives 17..21 (5)
  REQUIRE(refs.size() == 18 + 3 + 5);
  size_t with_future = 0;
  for (const auto& ref : refs) {
    const dice::AgentSample sample = dice::build_sample({scene}, ref, spec);
    REQUIRE(sample.history.size() == 8);
    REQUIRE((sample.future.empty() || sample.future.size() == 12));
    with_future += !sample.future.empty();
  }
  REQUIRE(with_future == 6);

  spec.require_future = true;
  const std::string message = error_of([&] { dice::build_sample({scene}, {0, 1, 9, 90}, spec); });
  REQUIRE_THAT(message, Contains("agent 2") && Contains("future"));
  REQUIRE_THAT(error_of([&] {
                 dice::build_sample({scene}, {0, 0, 3, 130}, spec);
               }),
               Contains("history"));
  REQUIRE_THAT(error_of([&] {
                 dice::build_sample({scene}, {1, 0, 7, 0}, spec);
               }),
               Contains("out of range"));
  spec.T_p = 0;
  REQUIRE_THAT(error_of([&] { dice::enumerate_windows({scene}, spec); }), Contains("T_p"));
}

TEST_CASE("neighbours: present at the current frame, within the radius, sorted by id") {
  dice::Scene scene;
  scene.name = "crowd";
  scene.frame_step = 10;
  scene.lanes.push_back({3, {Vec2(0, 0), Vec2(1, 0)}});
  const auto track = [](int64_t id, int first_frame, int count, double x, double y) {
    dice::AgentTrack t;
    t.id = id;
    for (int k = 0; k < count; ++k) t.points.push_back({first_frame + 10 * k, x + k, y});
    return t;
  };
  // target 5: frames 0..190, x = k, y = 0; current step at frame 70 is p = (7, 0)
  scene.agents.push_back(track(5, 0, 20, 0, 0));
  scene.agents.push_back(track(9, 0, 20, 0, 3));    // always 3 m away
  scene.agents.push_back(track(1, 40, 10, 4, -2));  // appears at frame 40: valid for t >= 4
  scene.agents.push_back(track(7, 0, 5, 0, 1));     // gone by frame 50: not present at t
  scene.agents.push_back(track(2, 0, 20, 0, 20));   // 20 m away: outside 10 m
  dice::AgentTrack gappy = track(4, 0, 8, -1, 1);   // frames 0..70 but frame 30 missing
  gappy.points.erase(gappy.points.begin() + 3);
  scene.agents.push_back(gappy);
  const std::vector<dice::Scene> scenes = {scene};

  const dice::WindowSpec spec;
  const dice::AgentSample sample = dice::build_sample(scenes, {0, 0, 7, 70}, spec);
  REQUIRE(sample.scene_name == "crowd");
  REQUIRE(sample.agent_id == 5);
  REQUIRE(sample.frame == 70);
  REQUIRE(sample.history.front() == Vec2(0, 0));
  REQUIRE(sample.history.back() == Vec2(7, 0));
  REQUIRE(sample.future.size() == 12);
  REQUIRE(sample.future.back() == Vec2(19, 0));
  REQUIRE(sample.lanes.size() == 1);
  REQUIRE(sample.lanes[0].id == 3);

  REQUIRE(sample.neighbours.size() == 3);
  const dice::Neighbour& one = sample.neighbours[0];
  const dice::Neighbour& four = sample.neighbours[1];
  const dice::Neighbour& nine = sample.neighbours[2];
  REQUIRE(one.id == 1);
  REQUIRE(four.id == 4);
  REQUIRE(nine.id == 9);
  REQUIRE(one.valid == std::vector<uint8_t>{0, 0, 0, 0, 1, 1, 1, 1});
  REQUIRE(one.history[0] == Vec2(0, 0));
  REQUIRE(one.history[4] == Vec2(4, -2));
  REQUIRE(one.history[7] == Vec2(7, -2));
  REQUIRE(four.valid == std::vector<uint8_t>{1, 1, 1, 0, 1, 1, 1, 1});
  REQUIRE(four.history[3] == Vec2(0, 0));
  REQUIRE(four.history[4] == Vec2(3, 1));
  REQUIRE(nine.valid == std::vector<uint8_t>(8, 1));
  for (int t = 0; t < 8; ++t) REQUIRE(nine.history[t] == Vec2(t, 3));

  dice::WindowSpec tight = spec;
  tight.neighbour_radius = 2.5;  // keeps agent 1 (2 m) and agent 4 (1.41 m), drops 9 (3 m)
  const dice::AgentSample near = dice::build_sample(scenes, {0, 0, 7, 70}, tight);
  REQUIRE(near.neighbours.size() == 2);
  REQUIRE(near.neighbours[0].id == 1);
  REQUIRE(near.neighbours[1].id == 4);
}

TEST_CASE("scene_from_sample: the sample's own scene builds the same sample, also through JSON") {
  dice::PedestrianSceneOptions so;
  so.seed = 9;
  so.groups = 10;
  so.steps = 80;
  const std::vector<dice::Scene> scenes = {dice::make_pedestrian_scene(so)};
  dice::WindowSpec spec;
  spec.require_future = false;
  const std::vector<dice::SampleRef> windows = dice::enumerate_windows(scenes, spec);
  REQUIRE(windows.size() > 50);
  int with_neighbours = 0, partial = 0, without_future = 0;
  for (size_t w = 0; w < windows.size(); w += 7) {
    const dice::AgentSample a = dice::build_sample(scenes, windows[w], spec);
    const dice::Scene own = dice::scene_from_sample(a);
    const dice::AgentSample b = dice::agent_sample(own, a.agent_id, spec);
    const dice::AgentSample c = dice::agent_sample(
        dice::parse_scene_json(dice::scene_to_json_text(own), "own.json"), a.agent_id, spec);
    for (const dice::AgentSample* back : {&b, &c}) {
      INFO("window " << w);
      CHECK(back->agent_id == a.agent_id);
      CHECK(back->frame == a.frame);
      CHECK(back->dt == a.dt);
      REQUIRE(back->history.size() == a.history.size());
      for (size_t k = 0; k < a.history.size(); ++k) CHECK(back->history[k] == a.history[k]);
      REQUIRE(back->future.size() == a.future.size());
      for (size_t k = 0; k < a.future.size(); ++k) CHECK(back->future[k] == a.future[k]);
      REQUIRE(back->neighbours.size() == a.neighbours.size());
      for (size_t n = 0; n < a.neighbours.size(); ++n) {
        CHECK(back->neighbours[n].id == a.neighbours[n].id);
        CHECK(back->neighbours[n].valid == a.neighbours[n].valid);
        for (size_t k = 0; k < a.neighbours[n].history.size(); ++k)
          if (a.neighbours[n].valid[k]) CHECK(back->neighbours[n].history[k] == a.neighbours[n].history[k]);
      }
    }
    with_neighbours += !a.neighbours.empty();
    without_future += a.future.empty();
    for (const dice::Neighbour& n : a.neighbours)
      partial += std::count(n.valid.begin(), n.valid.end(), 0) > 0;
  }
  // The cases the round trip must survive all occurred.
  CHECK(with_neighbours > 5);
  CHECK(partial > 0);
  CHECK(without_future > 0);
  CHECK_THROWS_WITH(dice::agent_sample(scenes[0], 987654, spec), Contains("agent 987654"));
}
