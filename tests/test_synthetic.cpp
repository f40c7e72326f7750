#include <algorithm>
#include <catch2/catch.hpp>
#include <cmath>
#include <map>
#include <set>
#include <vector>

#include "core/base/common.h"
#include "core/data/scene.h"
#include "core/data/synthetic.h"

namespace {

constexpr double kPi = 3.14159265358979323846;

void require_identical(const dice::Scene& a, const dice::Scene& b) {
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
      REQUIRE(a.agents[i].points[k].x == b.agents[i].points[k].x);
      REQUIRE(a.agents[i].points[k].y == b.agents[i].points[k].y);
    }
  }
  REQUIRE(a.lanes.size() == b.lanes.size());
  for (size_t i = 0; i < a.lanes.size(); ++i) REQUIRE(a.lanes[i].points == b.lanes[i].points);
}

void require_gap_free_and_finite(const dice::Scene& scene) {
  std::set<int64_t> ids;
  for (const dice::AgentTrack& track : scene.agents) {
    INFO("agent " << track.id);
    REQUIRE(ids.insert(track.id).second);
    REQUIRE(track.points.size() >= 2);
    for (size_t k = 0; k < track.points.size(); ++k) {
      REQUIRE(std::isfinite(track.points[k].x));
      REQUIRE(std::isfinite(track.points[k].y));
      REQUIRE(track.points[k].frame % scene.frame_step == 0);
      if (k > 0) REQUIRE(track.points[k].frame - track.points[k - 1].frame == scene.frame_step);
    }
  }
}

std::vector<double> step_speeds(const dice::Scene& scene) {
  std::vector<double> speeds;
  for (const dice::AgentTrack& track : scene.agents)
    for (size_t k = 1; k < track.points.size(); ++k)
      speeds.push_back(std::hypot(track.points[k].x - track.points[k - 1].x,
                                  track.points[k].y - track.points[k - 1].y) /
                       scene.dt);
  return speeds;
}

// Positions of all agents present at each frame.
std::map<int64_t, std::vector<dice::Vec2>> positions_by_frame(const dice::Scene& scene) {
  std::map<int64_t, std::vector<dice::Vec2>> frames;
  for (const dice::AgentTrack& track : scene.agents)
    for (const dice::TrackPoint& p : track.points) frames[p.frame].emplace_back(p.x, p.y);
  return frames;
}

double distance_to_segment(const dice::Vec2& p, const dice::Vec2& a, const dice::Vec2& b) {
  const dice::Vec2 ab = b - a;
  const double t = std::clamp((p - a).dot(ab) / std::max(ab.squaredNorm(), 1e-12), 0.0, 1.0);
  return (p - (a + t * ab)).norm();
}

double distance_to_lanes(const dice::Vec2& p, const std::vector<dice::Lane>& lanes) {
  double best = INFINITY;
  for (const dice::Lane& lane : lanes)
    for (size_t i = 1; i < lane.points.size(); ++i)
      best = std::min(best, distance_to_segment(p, lane.points[i - 1], lane.points[i]));
  return best;
}

size_t windows_of(const dice::Scene& scene, size_t length) {
  size_t windows = 0;
  for (const dice::AgentTrack& track : scene.agents)
    if (track.points.size() >= length) windows += track.points.size() - length + 1;
  return windows;
}

}  // namespace

TEST_CASE("pedestrian scene is deterministic in its seed") {
  dice::PedestrianSceneOptions options;
  options.seed = 11;
  const dice::Scene a = dice::make_pedestrian_scene(options);
  require_identical(a, dice::make_pedestrian_scene(options));
  options.seed = 12;
  const dice::Scene c = dice::make_pedestrian_scene(options);
  REQUIRE(
      (c.agents.size() != a.agents.size() || c.agents[0].points[0].x != a.agents[0].points[0].x));
}

TEST_CASE("pedestrian scene tracks are gap-free, varied and long enough for windows") {
  dice::PedestrianSceneOptions options;
  options.seed = 3;
  options.frame_step = 10;
  const dice::Scene scene = dice::make_pedestrian_scene(options);
  REQUIRE(scene.dt == 0.4);
  REQUIRE(scene.frame_step == 10);
  REQUIRE(scene.lanes.empty());
  REQUIRE(scene.agents.size() >= 12);
  require_gap_free_and_finite(scene);

  std::set<size_t> lengths;
  std::set<int64_t> first_frames;
  for (const auto& track : scene.agents) {
    REQUIRE(track.type == "pedestrian");
    lengths.insert(track.points.size());
    first_frames.insert(track.points.front().frame);
  }
  REQUIRE(lengths.size() >= 5);  // agents enter and leave at different times
  REQUIRE(first_frames.size() >= 5);
  REQUIRE(windows_of(scene, 20) >= 300);  // 8 observed + 12 future steps
}

TEST_CASE("pedestrians walk at human speeds, turn and sometimes stop") {
  dice::PedestrianSceneOptions options;
  options.seed = 5;
  const dice::Scene scene = dice::make_pedestrian_scene(options);
  const std::vector<double> speeds = step_speeds(scene);
  double mean = 0;
  for (double s : speeds) mean += s;
  mean /= speeds.size();
  REQUIRE(mean > 0.8);
  REQUIRE(mean < 1.6);
  REQUIRE(*std::max_element(speeds.begin(), speeds.end()) < 2.5);
  const auto standing =
      std::count_if(speeds.begin(), speeds.end(), [](double s) { return s < 0.2; });
  REQUIRE(standing >= 10);

  int turning_tracks = 0;
  for (const auto& track : scene.agents) {
    const auto& p = track.points;
    if (p.size() < 10) continue;
    const double first = std::atan2(p[3].y - p[0].y, p[3].x - p[0].x);
    const double last = std::atan2(p.back().y - p[p.size() - 4].y, p.back().x - p[p.size() - 4].x);
    const double turn = std::abs(std::remainder(last - first, 2 * kPi));
    if (turn > kPi / 6) ++turning_tracks;
  }
  REQUIRE(turning_tracks >= 3);
}

TEST_CASE("pedestrians avoid each other") {
  size_t pairs = 0, too_close = 0;
  double closest = INFINITY;
  for (uint64_t seed : {1, 2, 3, 4}) {
    dice::PedestrianSceneOptions options;
    options.seed = seed;
    options.groups = 20;
    options.area_size = 15;  // crowded, so encounters happen
    for (const auto& [frame, points] : positions_by_frame(dice::make_pedestrian_scene(options)))
      for (size_t i = 0; i < points.size(); ++i)
        for (size_t j = i + 1; j < points.size(); ++j) {
          const double d = (points[i] - points[j]).norm();
          ++pairs;
          if (d < 0.3) ++too_close;
          closest = std::min(closest, d);
        }
  }
  INFO("pairs " << pairs << ", closer than 0.3 m: " << too_close << ", closest " << closest);
  REQUIRE(pairs > 10000);
  REQUIRE(double(too_close) / pairs < 0.002);
}

TEST_CASE("road scene is deterministic and has lanes sampled every 1-2 m") {
  dice::RoadSceneOptions options;
  options.seed = 4;
  const dice::Scene a = dice::make_road_scene(options);
  require_identical(a, dice::make_road_scene(options));
  REQUIRE(a.dt == 0.5);
  REQUIRE(a.frame_step == 1);
  REQUIRE(a.lanes.size() >= 5);
  for (const dice::Lane& lane : a.lanes)
    for (size_t i = 1; i < lane.points.size(); ++i) {
      const double spacing = (lane.points[i] - lane.points[i - 1]).norm();
      REQUIRE(spacing > 0.5);
      REQUIRE(spacing <= 2.0);
    }
}

TEST_CASE("road scene vehicles follow their lanes at road speeds with gaps") {
  dice::RoadSceneOptions options;
  options.seed = 9;
  const dice::Scene scene = dice::make_road_scene(options);
  REQUIRE(scene.agents.size() >= 25);
  require_gap_free_and_finite(scene);
  REQUIRE(windows_of(scene, 20) >= 300);

  int turned = 0;
  for (const auto& track : scene.agents) {
    REQUIRE(track.type == "vehicle");
    for (const auto& p : track.points) REQUIRE(distance_to_lanes({p.x, p.y}, scene.lanes) < 1.0);
    if (std::abs(track.points.back().y) > 15) ++turned;
  }
  REQUIRE(turned >= 2);

  std::vector<double> speeds = step_speeds(scene);
  REQUIRE(*std::max_element(speeds.begin(), speeds.end()) < 13.0);
  std::sort(speeds.begin(), speeds.end());
  const double median = speeds[speeds.size() / 2];
  REQUIRE(median > 5.0);
  REQUIRE(median < 12.0);
  REQUIRE(speeds.front() < 0.5);  // queues at red signals

  double closest = INFINITY;
  for (const auto& [frame, points] : positions_by_frame(scene))
    for (size_t i = 0; i < points.size(); ++i)
      for (size_t j = i + 1; j < points.size(); ++j)
        closest = std::min(closest, (points[i] - points[j]).norm());
  REQUIRE(closest > 3.0);  // adjacent lanes are 3.5 m apart; same-lane gaps are larger
}

TEST_CASE("synthetic scenes reject meaningless options") {
  dice::PedestrianSceneOptions pedestrians;
  pedestrians.steps = 0;
  REQUIRE_THROWS_AS(dice::make_pedestrian_scene(pedestrians), dice::Error);
  pedestrians.steps = 10;
  pedestrians.dt = -1;
  REQUIRE_THROWS_AS(dice::make_pedestrian_scene(pedestrians), dice::Error);
  dice::RoadSceneOptions road;
  road.frame_step = 0;
  REQUIRE_THROWS_AS(dice::make_road_scene(road), dice::Error);
}
