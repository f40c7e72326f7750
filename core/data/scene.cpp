#include "core/data/scene.h"

#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>

#include "core/io/json_strict.h"

namespace dice {

const AgentTrack* Scene::find_agent(int64_t id) const {
  for (const AgentTrack& agent : agents)
    if (agent.id == id) return &agent;
  return nullptr;
}

namespace {

using nlohmann::json;

constexpr const char* kFormat = "dice-scene";
constexpr int kVersion = 1;
constexpr uint64_t kMaxSceneBytes = uint64_t(256) << 20;

// Reads one JSON document; every complaint names the file and the JSON path of the field.
class SceneJsonReader {
 public:
  explicit SceneJsonReader(std::string source) : source_(std::move(source)) {}

  [[noreturn]] void fail_at(const std::string& where, const std::string& what) const {
    fail(source_ + ": " + (where.empty() ? std::string() : where + ": ") + what);
  }

  static std::string type_of(const json& value) {
    if (value.is_number_float() && !std::isfinite(value.get<double>()))
      return "a non-finite number";
    return std::string(value.type_name());
  }

  const json& member(const json& object, const std::string& object_path, const char* key) const {
    auto it = object.find(key);
    if (it == object.end()) fail_at(object_path, std::string("missing field \"") + key + "\"");
    return *it;
  }

  void reject_unknown_keys(const json& object, const std::string& object_path,
                           const std::set<std::string>& known) const {
    for (auto it = object.begin(); it != object.end(); ++it)
      if (!known.count(it.key()))
        fail_at(object_path, "unknown field \"" + printable(it.key(), 40) +
                                 "\" (this reader knows format " +
                                 kFormat + " version " + std::to_string(kVersion) + ")");
  }

  double finite_number(const json& value, const std::string& where) const {
    if (!value.is_number()) fail_at(where, "expected a finite number, found " + type_of(value));
    const double number = value.get<double>();
    if (!std::isfinite(number)) fail_at(where, "expected a finite number, found " + type_of(value));
    return number;
  }

  // Integers may come written as 3.0 by writers that only know doubles; 3.5 is an error.
  int64_t integer(const json& value, const std::string& where) const {
    if (value.is_number_integer()) return value.get<int64_t>();
    if (value.is_number_unsigned()) {
      const uint64_t u = value.get<uint64_t>();
      if (u > uint64_t(INT64_MAX)) fail_at(where, "integer out of range");
      return int64_t(u);
    }
    if (value.is_number_float()) {
      const double number = value.get<double>();
      if (std::isfinite(number) && number == std::floor(number) && std::abs(number) < 9.0e15)
        return int64_t(number);
    }
    fail_at(where,
            "expected an integer, found " + (value.is_number() ? json_snippet(value) : type_of(value)));
  }

  const json& array(const json& value, const std::string& where, const char* what) const {
    if (!value.is_array())
      fail_at(where, std::string("expected ") + what + ", found " + type_of(value));
    return value;
  }

  Vec2 point(const json& value, const std::string& where) const {
    if (!value.is_array() || value.size() != 2 || !value[0].is_number() || !value[1].is_number())
      fail_at(where, "expected [x, y] numbers");
    return Vec2(finite_number(value[0], where + "[0]"), finite_number(value[1], where + "[1]"));
  }

  Scene read(const std::string& text) const {
    const json root = parse_json_strict(text, source_);
    if (!root.is_object()) fail_at("", "expected a JSON object at the top, found " + type_of(root));
    reject_unknown_keys(root, "",
                        {"format", "version", "name", "dt", "frame_step", "agents", "lanes"});

    const json& format = member(root, "", "format");
    if (!format.is_string() || format.get<std::string>() != kFormat)
      fail_at("format", std::string("expected \"") + kFormat + "\", found " + json_snippet(format));
    const json& version = member(root, "", "version");
    if (!version.is_number() || integer(version, "version") != kVersion)
      fail_at("version", "unsupported version " + json_snippet(version) + " (this reader reads version " +
                             std::to_string(kVersion) + ")");

    Scene scene;
    scene.source = source_;
    if (auto it = root.find("name"); it != root.end()) {
      if (!it->is_string()) fail_at("name", "expected a string, found " + type_of(*it));
      scene.name = it->get<std::string>();
    } else {
      scene.name = std::filesystem::path(source_).stem().string();
    }
    scene.dt = finite_number(member(root, "", "dt"), "dt");
    if (scene.dt <= 0)
      fail_at("dt", "expected a positive time step in seconds, found " + json_snippet(root["dt"]));
    scene.frame_step = 1;
    if (auto it = root.find("frame_step"); it != root.end()) {
      scene.frame_step = integer(*it, "frame_step");
      if (scene.frame_step <= 0 || scene.frame_step > kMaxFrameId)
        fail_at("frame_step", "expected a positive integer ≤ " + std::to_string(kMaxFrameId) +
                                  ", found " + json_snippet(*it));
    }

    read_agents(array(member(root, "", "agents"), "agents", "an array of agents"), scene);
    if (auto it = root.find("lanes"); it != root.end())
      read_lanes(array(*it, "lanes", "an array of lanes"), scene);
    return scene;
  }

 private:
  void read_agents(const json& agents, Scene& scene) const {
    std::set<int64_t> seen_ids;
    bool have_grid_origin = false;
    int64_t grid_origin = 0;
    for (size_t a = 0; a < agents.size(); ++a) {
      const std::string at = "agents[" + std::to_string(a) + "]";
      const json& agent_json = agents[a];
      if (!agent_json.is_object())
        fail_at(at, "expected an agent object, found " + type_of(agent_json));
      reject_unknown_keys(agent_json, at, {"id", "type", "track"});
      AgentTrack agent;
      agent.id = integer(member(agent_json, at, "id"), at + ".id");
      if (!seen_ids.insert(agent.id).second)
        fail_at(at + ".id", "duplicate agent id " + std::to_string(agent.id));
      if (auto it = agent_json.find("type"); it != agent_json.end()) {
        if (!it->is_string()) fail_at(at + ".type", "expected a string, found " + type_of(*it));
        agent.type = it->get<std::string>();
      }
      const json& track =
          array(member(agent_json, at, "track"), at + ".track", "an array of [frame, x, y]");
      if (track.empty()) fail_at(at + ".track", "expected at least one [frame, x, y] point");
      agent.points.reserve(track.size());
      for (size_t k = 0; k < track.size(); ++k) {
        const std::string pt = at + ".track[" + std::to_string(k) + "]";
        const json& row = track[k];
        if (!row.is_array() || row.size() != 3 || !row[0].is_number() || !row[1].is_number() ||
            !row[2].is_number())
          fail_at(pt, "expected [frame, x, y] numbers");
        TrackPoint p;
        p.frame = integer(row[0], pt + "[0]");
        if (p.frame < -kMaxFrameId || p.frame > kMaxFrameId)
          fail_at(pt + "[0]", "frame " + std::to_string(p.frame) + " is outside ±" +
                                  std::to_string(kMaxFrameId) + " (docs/limits.md)");
        p.x = finite_number(row[1], pt + "[1]");
        p.y = finite_number(row[2], pt + "[2]");
        if (!agent.points.empty()) {
          const int64_t previous = agent.points.back().frame;
          if (p.frame == previous)
            fail_at(pt, "duplicate frame " + std::to_string(p.frame) + " in this track");
          if (p.frame < previous)
            fail_at(pt, "frame " + std::to_string(p.frame) + " comes after frame " +
                            std::to_string(previous) + " (tracks must be sorted by frame)");
        }
        // Neighbour lookups match agents frame by frame, so every track must sit on one grid.
        if (!have_grid_origin) {
          grid_origin = p.frame;
          have_grid_origin = true;
        } else if ((p.frame - grid_origin) % scene.frame_step != 0) {
          fail_at(pt, "frame " + std::to_string(p.frame) + " is not on the frame grid " +
                          std::to_string(grid_origin) + " + k*" + std::to_string(scene.frame_step));
        }
        agent.points.push_back(p);
      }
      scene.agents.push_back(std::move(agent));
    }
  }

  void read_lanes(const json& lanes, Scene& scene) const {
    std::set<int64_t> seen_ids;
    for (size_t l = 0; l < lanes.size(); ++l) {
      const std::string at = "lanes[" + std::to_string(l) + "]";
      const json& lane_json = lanes[l];
      if (!lane_json.is_object())
        fail_at(at, "expected a lane object, found " + type_of(lane_json));
      reject_unknown_keys(lane_json, at, {"id", "points"});
      Lane lane;
      lane.id = integer(member(lane_json, at, "id"), at + ".id");
      if (!seen_ids.insert(lane.id).second)
        fail_at(at + ".id", "duplicate lane id " + std::to_string(lane.id));
      const json& points =
          array(member(lane_json, at, "points"), at + ".points", "an array of [x, y]");
      if (points.size() < 2)
        fail_at(at + ".points",
                "a lane needs at least 2 points, found " + std::to_string(points.size()));
      for (size_t k = 0; k < points.size(); ++k)
        lane.points.push_back(point(points[k], at + ".points[" + std::to_string(k) + "]"));
      scene.lanes.push_back(std::move(lane));
    }
  }

  std::string source_;
};

void require_finite(const Scene& scene, double value, const std::string& what) {
  if (!std::isfinite(value))
    fail("scene " + scene.name + ": " + what + " is not finite; a scene file cannot hold it");
}

}  // namespace

Scene parse_scene_json(const std::string& text, const std::string& source_name) {
  return SceneJsonReader(source_name).read(text);
}

Scene read_scene_json(const std::string& path) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec))
    fail(path + ": is a directory, expected a scene JSON file");
  return parse_scene_json(read_file(path, kMaxSceneBytes), path);
}

// One agent or lane per line: diffable, and far smaller than nlohmann's indented dump.
std::string scene_to_json_text(const Scene& scene) {
  require_finite(scene, scene.dt, "dt");
  if (scene.dt <= 0) fail("scene " + scene.name + ": dt must be positive to be written");
  if (scene.frame_step <= 0) fail("scene " + scene.name + ": frame_step must be positive");
  std::ostringstream out;
  out << "{\n"
      << "  \"format\": " << json(kFormat).dump() << ",\n"
      << "  \"version\": " << kVersion << ",\n"
      << "  \"name\": " << json(scene.name).dump() << ",\n"
      << "  \"dt\": " << json(scene.dt).dump() << ",\n"
      << "  \"frame_step\": " << scene.frame_step << ",\n"
      << "  \"agents\": [";
  for (size_t a = 0; a < scene.agents.size(); ++a) {
    const AgentTrack& agent = scene.agents[a];
    json track = json::array();
    for (size_t k = 0; k < agent.points.size(); ++k) {
      const TrackPoint& p = agent.points[k];
      const std::string what = "agent " + std::to_string(agent.id) + " point " + std::to_string(k);
      require_finite(scene, p.x, what + " x");
      require_finite(scene, p.y, what + " y");
      track.push_back(json::array({p.frame, p.x, p.y}));
    }
    json agent_json = {{"id", agent.id}, {"type", agent.type}, {"track", std::move(track)}};
    out << (a ? ",\n    " : "\n    ") << agent_json.dump();
  }
  out << (scene.agents.empty() ? "],\n" : "\n  ],\n") << "  \"lanes\": [";
  for (size_t l = 0; l < scene.lanes.size(); ++l) {
    const Lane& lane = scene.lanes[l];
    json points = json::array();
    for (size_t k = 0; k < lane.points.size(); ++k) {
      const std::string what = "lane " + std::to_string(lane.id) + " point " + std::to_string(k);
      require_finite(scene, lane.points[k].x(), what + " x");
      require_finite(scene, lane.points[k].y(), what + " y");
      points.push_back(json::array({lane.points[k].x(), lane.points[k].y()}));
    }
    json lane_json = {{"id", lane.id}, {"points", std::move(points)}};
    out << (l ? ",\n    " : "\n    ") << lane_json.dump();
  }
  out << (scene.lanes.empty() ? "]\n" : "\n  ]\n") << "}\n";
  return out.str();
}

void write_scene_json(const Scene& scene, const std::string& path) {
  const std::string text = scene_to_json_text(scene);
  // A scene the reader would refuse (duplicate ids, unsorted tracks, short lanes) must not
  // reach the disk: the user would only find out when loading it later.
  try {
    parse_scene_json(text, path);
  } catch (const Error& e) {
    fail(std::string("refusing to write an unreadable scene: ") + e.what());
  }
  write_file_atomic(path, text);
}

}  // namespace dice
