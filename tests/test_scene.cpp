#include <unistd.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <filesystem>
#include <limits>
#include <string>

#include "core/data/dataset.h"
#include "core/io/json_strict.h"
#include "core/data/scene.h"

namespace fs = std::filesystem;
using Catch::Matchers::Contains;
using dice::Vec2;

namespace {

template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const dice::Error& e) {
    return e.what();
  }
  return "(no error)";
}

std::string temp_path(const std::string& name) {
  return (fs::temp_directory_path() /
          ("dice_test_scene_" + std::to_string(::getpid()) + "_" + name))
      .string();
}

dice::Scene example_scene() {
  dice::Scene scene;
  scene.name = "crossing \"A\"";
  scene.dt = 0.1;
  scene.frame_step = 10;
  dice::AgentTrack walker;
  walker.id = 12;
  walker.points = {{100, 1.0 / 3.0, -2.5}, {110, 0.1 + 0.2, 1e-300}, {130, -1e10, 7.25}};
  dice::AgentTrack car;
  car.id = -3;
  car.type = "vehicle";
  car.points = {{120, 5, 6}};
  scene.agents = {walker, car};
  scene.lanes.push_back({7, {Vec2(0, 0), Vec2(10, 0.5), Vec2(20, std::sqrt(2.0))}});
  scene.lanes.push_back({8, {Vec2(-1, -1), Vec2(-2, -2)}});
  return scene;
}

void require_same(const dice::Scene& a, const dice::Scene& b) {
  REQUIRE(a.name == b.name);
  REQUIRE(a.dt == b.dt);
  REQUIRE(a.frame_step == b.frame_step);
  REQUIRE(a.agents.size() == b.agents.size());
  for (size_t i = 0; i < a.agents.size(); ++i) {
    REQUIRE(a.agents[i].id == b.agents[i].id);
    REQUIRE(a.agents[i].type == b.agents[i].type);
    REQUIRE(a.agents[i].points.size() == b.agents[i].points.size());
    for (size_t k = 0; k < a.agents[i].points.size(); ++k) {
      REQUIRE(a.agents[i].points[k].frame == b.agents[i].points[k].frame);
      REQUIRE(a.agents[i].points[k].x == b.agents[i].points[k].x);  // exact: shortest round-trip
      REQUIRE(a.agents[i].points[k].y == b.agents[i].points[k].y);
    }
  }
  REQUIRE(a.lanes.size() == b.lanes.size());
  for (size_t l = 0; l < a.lanes.size(); ++l) {
    REQUIRE(a.lanes[l].id == b.lanes[l].id);
    REQUIRE(a.lanes[l].points == b.lanes[l].points);
  }
}

// A minimal valid document with one part replaced, to test one rejection at a time.
std::string doc(const std::string& agents, const std::string& extra = "",
                const std::string& head = R"("format": "dice-scene", "version": 1, "dt": 0.4)") {
  return "{" + head + ", \"agents\": " + agents + extra + "}";
}

}  // namespace

TEST_CASE("scene JSON round trip is exact") {
  const dice::Scene scene = example_scene();
  const std::string path = temp_path("roundtrip.json");
  dice::write_scene_json(scene, path);
  const dice::Scene back = dice::read_scene_json(path);
  require_same(scene, back);
  REQUIRE(back.source == path);
  REQUIRE(dice::scene_to_json_text(back) == dice::scene_to_json_text(scene));
  std::remove(path.c_str());

  dice::Scene empty;
  empty.name = "empty";
  require_same(empty, dice::parse_scene_json(dice::scene_to_json_text(empty), "empty.json"));
}

TEST_CASE("scene JSON defaults: name from the file stem, frame_step 1, type pedestrian") {
  const dice::Scene scene = dice::parse_scene_json(
      doc(R"([{"id": 4, "track": [[0, 1, 2], [1.0, 2, 3], [3, 4, 5]]}])"), "/tmp/plaza.json");
  REQUIRE(scene.name == "plaza");
  REQUIRE(scene.frame_step == 1);
  REQUIRE(scene.lanes.empty());
  REQUIRE(scene.agents.size() == 1);
  REQUIRE(scene.agents[0].type == "pedestrian");
  REQUIRE(scene.agents[0].points[1].frame == 1);
  REQUIRE(scene.agents[0].points[2].frame == 3);  // gaps are allowed
}

TEST_CASE("scene JSON rejections name the file and the field") {
  struct Case {
    const char* what;
    std::string text;
    std::string expected;
  };
  const std::string track_ok = R"([[0, 1, 2], [1, 2, 3]])";
  const std::string agent_ok = R"({"id": 1, "track": )" + track_ok + "}";
  const std::vector<Case> cases = {
      {"bad JSON", R"({"format": "dice-scene", "version": )", "scene.json: invalid JSON at byte "},
      {"not an object", "[1, 2]", "scene.json: expected a JSON object at the top, found array"},
      {"wrong format", doc("[]", "", R"("format": "csv", "version": 1, "dt": 0.4)"),
       "scene.json: format: expected \"dice-scene\""},
      {"wrong version", doc("[]", "", R"("format": "dice-scene", "version": 2, "dt": 0.4)"),
       "scene.json: version: unsupported version 2"},
      {"missing version", doc("[]", "", R"("format": "dice-scene", "dt": 0.4)"),
       "scene.json: missing field \"version\""},
      {"missing dt", doc("[]", "", R"("format": "dice-scene", "version": 1)"),
       "scene.json: missing field \"dt\""},
      {"missing agents", R"({"format": "dice-scene", "version": 1, "dt": 0.4})",
       "scene.json: missing field \"agents\""},
      {"zero dt", doc("[]", "", R"("format": "dice-scene", "version": 1, "dt": 0)"),
       "scene.json: dt: expected a positive time step"},
      {"negative dt", doc("[]", "", R"("format": "dice-scene", "version": 1, "dt": -0.4)"),
       "scene.json: dt: expected a positive time step"},
      {"string dt", doc("[]", "", R"("format": "dice-scene", "version": 1, "dt": "NaN")"),
       "scene.json: dt: expected a finite number, found string"},
      {"null dt", doc("[]", "", R"("format": "dice-scene", "version": 1, "dt": null)"),
       "scene.json: dt: expected a finite number, found null"},
      {"bad frame_step", doc("[]", R"(, "frame_step": 0)"),
       "scene.json: frame_step: expected a positive integer"},
      {"unknown field", doc("[]", R"(, "lane": [])"), "scene.json: unknown field \"lane\""},
      {"agents not an array", doc("{}"), "scene.json: agents: expected an array of agents"},
      {"agent not an object", doc("[" + agent_ok + ", 5]"),
       "scene.json: agents[1]: expected an agent object"},
      {"missing id", doc(R"([{"track": [[0, 1, 2]]}])"),
       "scene.json: agents[0]: missing field \"id\""},
      {"fractional id", doc(R"([{"id": 1.5, "track": [[0, 1, 2]]}])"),
       "scene.json: agents[0].id: expected an integer, found 1.5"},
      {"duplicate agent id", doc("[" + agent_ok + ", " + agent_ok + "]"),
       "scene.json: agents[1].id: duplicate agent id 1"},
      {"type not a string", doc(R"([{"id": 1, "type": 3, "track": [[0, 1, 2]]}])"),
       "scene.json: agents[0].type: expected a string"},
      {"missing track", doc(R"([{"id": 1}])"), "scene.json: agents[0]: missing field \"track\""},
      {"empty track", doc(R"([{"id": 1, "track": []}])"),
       "scene.json: agents[0].track: expected at least one [frame, x, y] point"},
      {"string coordinate",
       doc("[" + agent_ok + R"(, {"id": 2, "track": [[0, 1, 2], [1, "NaN", 2]]}])"),
       "scene.json: agents[1].track[1]: expected [frame, x, y] numbers"},
      {"null coordinate", doc(R"([{"id": 1, "track": [[0, 1, null]]}])"),
       "scene.json: agents[0].track[0]: expected [frame, x, y] numbers"},
      {"short point", doc(R"([{"id": 1, "track": [[0, 1]]}])"),
       "scene.json: agents[0].track[0]: expected [frame, x, y] numbers"},
      {"overflowing coordinate", doc(R"([{"id": 1, "track": [[0, 1e999, 2]]}])"), "scene.json: "},
      {"fractional frame", doc(R"([{"id": 1, "track": [[0.5, 1, 2]]}])"),
       "scene.json: agents[0].track[0][0]: expected an integer"},
      {"duplicate frame", doc(R"([{"id": 1, "track": [[0, 1, 2], [1, 1, 2], [1, 3, 4]]}])"),
       "scene.json: agents[0].track[2]: duplicate frame 1"},
      {"unsorted frames", doc(R"([{"id": 1, "track": [[5, 1, 2], [3, 1, 2]]}])"),
       "scene.json: agents[0].track[1]: frame 3 comes after frame 5"},
      {"frame off the grid",
       doc(R"([{"id": 1, "track": [[0, 1, 2]]}, {"id": 2, "track": [[10, 1, 2], [25, 1, 2]]}])",
           R"(, "frame_step": 10)"),
       "scene.json: agents[1].track[1]: frame 25 is not on the frame grid 0 + k*10"},
      {"lane too short", doc("[]", R"(, "lanes": [{"id": 1, "points": [[0, 0]]}])"),
       "scene.json: lanes[0].points: a lane needs at least 2 points, found 1"},
      {"lane point not numbers",
       doc("[]", R"(, "lanes": [{"id": 1, "points": [[0, 0], ["x", 1]]}])"),
       "scene.json: lanes[0].points[1]: expected [x, y] numbers"},
      {"lane without id", doc("[]", R"(, "lanes": [{"points": [[0, 0], [1, 1]]}])"),
       "scene.json: lanes[0]: missing field \"id\""},
      {"duplicate lane id",
       doc("[]", R"(, "lanes": [{"id": 1, "points": [[0, 0], [1, 1]]}, )"
                 R"({"id": 1, "points": [[0, 0], [1, 1]]}])"),
       "scene.json: lanes[1].id: duplicate lane id 1"},
  };
  for (const Case& c : cases) {
    INFO(c.what << ": " << c.text);
    const std::string message = error_of([&] { dice::parse_scene_json(c.text, "scene.json"); });
    REQUIRE_THAT(message, Contains(c.expected));
    REQUIRE(message.find('\n') == std::string::npos);
  }
}

TEST_CASE("scene JSON writing refuses what could not be read back") {
  dice::Scene scene = example_scene();
  scene.agents[0].points[1].x = std::numeric_limits<double>::quiet_NaN();
  REQUIRE_THAT(error_of([&] { dice::scene_to_json_text(scene); }),
               Contains("agent 12 point 1 x is not finite"));

  scene = example_scene();
  scene.agents[1].id = 12;
  const std::string path = temp_path("never_written.json");
  REQUIRE_THAT(error_of([&] { dice::write_scene_json(scene, path); }),
               Contains("duplicate agent id 12"));
  REQUIRE(!fs::exists(path));

  REQUIRE_THAT(error_of([] { dice::read_scene_json("/nonexistent/scene.json"); }),
               Contains("/nonexistent/scene.json"));
  const std::string folder = fs::temp_directory_path().string();
  REQUIRE_THAT(error_of([&] { dice::read_scene_json(folder); }),
               Contains(folder + ": is a directory"));
}

TEST_CASE("strict JSON: nesting limit and repeated keys at any level, with the path") {
  CHECK_THROWS_WITH(dice::parse_scene_json(std::string(65, '[') + std::string(65, ']'), "s.json"),
                    Catch::Contains("s.json: [0][0]"));
  CHECK_NOTHROW(dice::parse_json_strict(std::string(64, '[') + std::string(64, ']'), "ok"));
  CHECK_THROWS_WITH(dice::parse_json_strict(std::string(65, '[') + std::string(65, ']'), "s"),
                    Catch::Contains("nesting deeper than 64 levels"));
  CHECK_THROWS_WITH(dice::parse_json_strict(R"({"a": [1, {"b": 1, "c": 2, "b": 3}]})", "s"),
                    Catch::Contains("s: a[1]: key \"b\" appears twice in one object"));
  // The same key in sibling objects is fine.
  CHECK_NOTHROW(dice::parse_json_strict(R"([{"b": 1}, {"b": 2}])", "s"));
}
