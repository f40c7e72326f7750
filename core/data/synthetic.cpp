#include "core/data/synthetic.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "core/base/common.h"
#include "core/base/rng.h"

namespace dice {

AgentSample make_bench_agent(int T_p, int T_f, double dt, int neighbours) {
  AgentSample s;
  s.scene_name = "bench";
  s.agent_id = 0;
  s.dt = dt;
  for (int t = 0; t < T_p; ++t) s.history.emplace_back(0.45 * t, 0.05 * t);
  for (int t = 1; t <= T_f; ++t) s.future.emplace_back(0.45 * (T_p - 1 + t), 0.1 * t);
  for (int n = 0; n < neighbours; ++n) {
    Neighbour nb;
    nb.id = n + 1;
    const double a = 0.7 * n;
    for (int t = 0; t < T_p; ++t) {
      nb.history.emplace_back(2.0 * std::cos(a) + 0.3 * t, 2.0 * std::sin(a) - 0.1 * t);
      nb.valid.push_back(t >= n % 3 ? 1 : 0);
    }
    s.neighbours.push_back(nb);
  }
  return s;
}

namespace {

constexpr double kPi = 3.14159265358979323846;

// Separate generator streams per purpose and per group or vehicle, so adding a group or a
// vehicle leaves the plans of the others unchanged.
enum Stream : uint64_t { kPlanStream = 1, kNoiseStream = 2, kVehicleStream = 3 };

Rng stream_rng(uint64_t seed, Stream stream, uint64_t index) {
  return Rng(hash_key(seed, stream, index));
}

double uniform_in(Rng& rng, double lo, double hi) { return lo + (hi - lo) * rng.uniform(); }

Vec2 unit_or_zero(const Vec2& v) {
  const double n = v.norm();
  return n > 1e-12 ? Vec2(v / n) : Vec2(0, 0);
}

void check_common_options(int steps, double dt, int64_t frame_step, const char* what) {
  const std::string prefix = std::string(what) + ": ";
  if (steps < 1) fail(prefix + "steps must be at least 1 (got " + std::to_string(steps) + ")");
  if (!(dt > 0) || !std::isfinite(dt)) fail(prefix + "dt must be positive");
  if (frame_step < 1) fail(prefix + "frame_step must be at least 1");
}

// ---------------------------------------------------------------------------------------------
// Pedestrians

struct Walker {
  int64_t id = 0;
  int group = 0;
  int entry_step = 0;
  double preferred_speed = 1.2;
  Vec2 spawn{0, 0};
  std::vector<Vec2> targets;    // waypoints, the last one just outside the area
  std::vector<int> wait_steps;  // steps to stand at each waypoint after reaching it
  size_t target_index = 0;
  int wait_left = 0;
  bool waiting = false;
  bool active = false;
  bool done = false;
  Vec2 position{0, 0}, velocity{0, 0};
  Rng noise;
  AgentTrack track;
};

// Edge 0 bottom, 1 right, 2 top, 3 left; `fraction` runs along the edge, `outward` moves off it.
Vec2 edge_point(int edge, double fraction, double size, double outward) {
  const double along = fraction * size;
  switch (edge) {
    case 0:
      return {along, -outward};
    case 1:
      return {size + outward, along};
    case 2:
      return {along, size + outward};
    default:
      return {-outward, along};
  }
}

Vec2 edge_tangent(int edge) { return edge % 2 == 0 ? Vec2(1, 0) : Vec2(0, 1); }

std::vector<Walker> plan_walkers(const PedestrianSceneOptions& o) {
  std::vector<Walker> walkers;
  const double size = o.area_size;
  const int latest_entry = std::max(1, static_cast<int>(o.steps * 0.7));
  int64_t next_id = 1;
  for (int g = 0; g < o.groups; ++g) {
    Rng rng = stream_rng(o.seed, kPlanStream, static_cast<uint64_t>(g));
    const double u = rng.uniform();
    const int members = u < 0.5 ? 1 : u < 0.8 ? 2 : u < 0.95 ? 3 : 4;
    const int entry_step = static_cast<int>(rng.below(static_cast<uint64_t>(latest_entry)));
    const int entry_edge = static_cast<int>(rng.below(4));
    const int exit_edge = (entry_edge + 1 + static_cast<int>(rng.below(3))) % 4;
    const Vec2 entry = edge_point(entry_edge, uniform_in(rng, 0.15, 0.85), size, -0.3);
    std::vector<Vec2> waypoints;
    std::vector<int> waits;
    const int interior = 1 + static_cast<int>(rng.below(2));
    for (int k = 0; k < interior; ++k) {
      waypoints.emplace_back(uniform_in(rng, 0.2, 0.8) * size, uniform_in(rng, 0.2, 0.8) * size);
      waits.push_back(rng.uniform() < 0.4 ? 5 + static_cast<int>(rng.below(16)) : 0);
    }
    waypoints.push_back(edge_point(exit_edge, uniform_in(rng, 0.15, 0.85), size, 1.5));
    waits.push_back(0);
    const double group_speed = uniform_in(rng, 1.0, 1.45);

    for (int m = 0; m < members; ++m) {
      Walker w;
      w.id = next_id++;
      w.group = g;
      w.entry_step = entry_step;
      w.preferred_speed = group_speed + uniform_in(rng, -0.05, 0.05);
      w.spawn = entry + edge_tangent(entry_edge) * (0.8 * (m - 0.5 * (members - 1)));
      // Each member aims a little beside the shared waypoint, so a group walks abreast.
      for (const Vec2& p : waypoints)
        w.targets.push_back(p + Vec2(uniform_in(rng, -0.4, 0.4), uniform_in(rng, -0.4, 0.4)));
      w.wait_steps = waits;
      w.noise = stream_rng(o.seed, kNoiseStream, static_cast<uint64_t>(w.id));
      w.track.id = w.id;
      w.track.type = "pedestrian";
      walkers.push_back(std::move(w));
    }
  }
  return walkers;
}

// Social force with an anticipatory term: besides pushing away from where others are, each
// walker is pushed away from where the other will be at the moment of closest approach, which
// makes walkers sidestep early instead of bouncing off each other at contact.
Vec2 social_force(const Walker& self, const std::vector<Walker>& walkers) {
  constexpr double kRelaxation = 0.5;    // s to reach the desired velocity
  constexpr double kBodyDiameter = 0.5;  // m, sum of two body radii
  constexpr double kContactStrength = 1.5, kContactRange = 0.3;
  constexpr double kAvoidStrength = 2.0, kAvoidRange = 0.5, kHorizon = 2.5;
  constexpr double kGroupmateWeight = 0.3;  // groups walk close; they only avoid bumping

  Vec2 desired(0, 0);
  if (!self.waiting)
    desired = self.preferred_speed * unit_or_zero(self.targets[self.target_index] - self.position);
  Vec2 force = (desired - self.velocity) / kRelaxation;

  Vec2 mates_sum(0, 0);
  int mates = 0;
  for (const Walker& other : walkers) {
    if (&other == &self || !other.active) continue;
    const Vec2 r = self.position - other.position;
    const double d = r.norm();
    if (d > 6.0) continue;
    const bool mate = other.group == self.group;
    if (mate) {
      mates_sum += other.position;
      ++mates;
    }
    const double weight = mate ? kGroupmateWeight : 1.0;
    const Vec2 away = d > 1e-9 ? Vec2(r / d) : Vec2(1, 0);
    force += kContactStrength * std::exp((kBodyDiameter - d) / kContactRange) * away;

    const Vec2 u = self.velocity - other.velocity;
    const double uu = u.squaredNorm();
    if (uu < 1e-9) continue;
    const double t_closest = std::clamp(-r.dot(u) / uu, 0.0, kHorizon);
    if (t_closest <= 0) continue;
    const Vec2 r_closest = r + u * t_closest;
    const double d_closest = r_closest.norm();
    // A perfectly head-on encounter has no sideways direction: pass on the right, as people do.
    const Vec2 side =
        d_closest > 1e-6 ? Vec2(r_closest / d_closest) : unit_or_zero(Vec2(u.y(), -u.x()));
    force += weight * kAvoidStrength * std::exp((kBodyDiameter - d_closest) / kAvoidRange) * side;
  }
  if (mates > 0) {
    const Vec2 to_centre = mates_sum / mates - self.position;
    const double gap = to_centre.norm();
    if (gap > 1.2) force += 0.6 * (gap - 1.2) * unit_or_zero(to_centre);
  }
  return force;
}

bool spawn_is_clear(const Vec2& spawn, const std::vector<Walker>& walkers) {
  for (const Walker& w : walkers)
    if (w.active && (w.position - spawn).norm() < 0.9) return false;
  return true;
}

}  // namespace

Scene make_pedestrian_scene(const PedestrianSceneOptions& o) {
  check_common_options(o.steps, o.dt, o.frame_step, "pedestrian scene");
  if (o.groups < 0) fail("pedestrian scene: groups must not be negative");
  if (!(o.area_size >= 5.0)) fail("pedestrian scene: area_size must be at least 5 m");

  std::vector<Walker> walkers = plan_walkers(o);
  constexpr int kSubsteps = 4;
  constexpr double kMaxForce = 5.0, kNoiseForce = 0.15, kArrival = 0.7;
  const double h = o.dt / kSubsteps;

  for (int step = 0; step < o.steps; ++step) {
    for (Walker& w : walkers) {
      if (w.active || w.done || step < w.entry_step || !spawn_is_clear(w.spawn, walkers)) continue;
      w.active = true;
      w.position = w.spawn;
      w.velocity = w.preferred_speed * unit_or_zero(w.targets[0] - w.spawn);
    }
    for (Walker& w : walkers)
      if (w.active) w.track.points.push_back({step * o.frame_step, w.position.x(), w.position.y()});

    std::vector<Vec2> forces(walkers.size());
    for (int sub = 0; sub < kSubsteps; ++sub) {
      for (size_t i = 0; i < walkers.size(); ++i) {
        if (!walkers[i].active) continue;
        Vec2 f = social_force(walkers[i], walkers);
        f += kNoiseForce * Vec2(walkers[i].noise.normal(), walkers[i].noise.normal());
        const double n = f.norm();
        forces[i] = n > kMaxForce ? Vec2(f * (kMaxForce / n)) : f;
      }
      for (size_t i = 0; i < walkers.size(); ++i) {
        Walker& w = walkers[i];
        if (!w.active) continue;
        w.velocity += forces[i] * h;
        const double speed = w.velocity.norm(), limit = 1.3 * w.preferred_speed;
        if (speed > limit) w.velocity *= limit / speed;
        w.position += w.velocity * h;
      }
    }

    for (Walker& w : walkers) {
      if (!w.active) continue;
      if (w.waiting) {
        if (--w.wait_left > 0) continue;
        w.waiting = false;
        ++w.target_index;
      } else if ((w.targets[w.target_index] - w.position).norm() < kArrival) {
        if (w.wait_steps[w.target_index] > 0) {
          w.waiting = true;
          w.wait_left = w.wait_steps[w.target_index];
        } else {
          ++w.target_index;
        }
      }
      const Vec2& p = w.position;
      const bool outside =
          p.x() < -1 || p.y() < -1 || p.x() > o.area_size + 1 || p.y() > o.area_size + 1;
      if (w.target_index >= w.targets.size() || outside) {
        w.active = false;
        w.done = true;
      }
    }
  }

  Scene scene;
  scene.name = "synthetic_pedestrians_seed" + std::to_string(o.seed);
  scene.source = "synthetic";
  scene.dt = o.dt;
  scene.frame_step = o.frame_step;
  for (Walker& w : walkers)
    if (w.track.points.size() >= 2) scene.agents.push_back(std::move(w.track));
  return scene;
}

// ---------------------------------------------------------------------------------------------
// Road

namespace {

struct RoadLane {
  int64_t id = 0;
  std::vector<Vec2> points;
  std::vector<double> arc;  // cumulative arc length at each point
  std::vector<int> successors;
  double curve_end = 0;  // [0, curve_end) is a tight curve with a lower speed
  double length() const { return arc.back(); }
};

struct StopLine {
  int lane = 0;       // index into the lane list
  double s = 0;       // arc length of the line on that lane
  int direction = 0;  // 0 eastbound, 1 westbound: the signal it obeys
};

struct Vehicle {
  int64_t id = 0;
  int entry_step = 0;
  std::vector<int> route;  // lane indices
  size_t route_index = 0;
  double s = 0, speed = 0;
  double desired_speed = 10, headway = 1.4;
  double wobble_amplitude = 0, wobble_period = 8, wobble_phase = 0;
  bool active = false, done = false;
  AgentTrack track;
  int lane() const { return route[route_index]; }
};

constexpr double kLaneWidth = 3.5;
constexpr double kVehicleLength = 4.5;
constexpr double kTurnRadius = 12.0;
constexpr double kTurnSpeed = 6.0;

void append_straight(std::vector<Vec2>& pts, const Vec2& to) {
  const Vec2 from = pts.back();
  const int n = std::max(1, static_cast<int>(std::ceil((to - from).norm() / 1.0 - 1e-9)));
  for (int k = 1; k <= n; ++k) pts.push_back(from + (to - from) * (double(k) / n));
}

// Appends a circular arc from the last point around `centre` through `sweep` radians (negative
// is clockwise), with points about a metre apart.
void append_arc(std::vector<Vec2>& pts, const Vec2& centre, double sweep) {
  const Vec2 start = pts.back() - centre;
  const double radius = start.norm(), angle0 = std::atan2(start.y(), start.x());
  const int n = std::max(1, static_cast<int>(std::ceil(radius * std::abs(sweep) / 1.0)));
  for (int k = 1; k <= n; ++k) {
    const double a = angle0 + sweep * (double(k) / n);
    pts.push_back(centre + radius * Vec2(std::cos(a), std::sin(a)));
  }
}

RoadLane make_lane(int64_t id, std::vector<Vec2> points) {
  RoadLane lane;
  lane.id = id;
  lane.points = std::move(points);
  lane.arc.assign(1, 0.0);
  for (size_t i = 1; i < lane.points.size(); ++i)
    lane.arc.push_back(lane.arc.back() + (lane.points[i] - lane.points[i - 1]).norm());
  return lane;
}

// Lane indices 0..7 are the ids 1..8; the comments give the driving direction.
std::vector<RoadLane> build_road() {
  const double outer = 1.5 * kLaneWidth, inner = 0.5 * kLaneWidth;
  const double quarter_arc = 0.5 * kPi * kTurnRadius;
  std::vector<RoadLane> lanes;
  auto straight = [](Vec2 a, Vec2 b) {
    std::vector<Vec2> pts{a};
    append_straight(pts, b);
    return pts;
  };
  lanes.push_back(make_lane(1, straight({0, -outer}, {90, -outer})));    // east, outer
  lanes.push_back(make_lane(2, straight({90, -outer}, {200, -outer})));  // east, outer
  lanes.push_back(make_lane(3, straight({0, -inner}, {200, -inner})));   // east, inner
  lanes.push_back(make_lane(4, straight({200, inner}, {0, inner})));     // west, inner
  lanes.push_back(make_lane(5, straight({200, outer}, {110, outer})));   // west, outer
  lanes.push_back(make_lane(6, straight({110, outer}, {0, outer})));     // west, outer
  std::vector<Vec2> south{{90, -outer}};                                 // east → south turn
  append_arc(south, {90, -outer - kTurnRadius}, -0.5 * kPi);
  append_straight(south, {90 + kTurnRadius, -outer - kTurnRadius - 40});
  lanes.push_back(make_lane(7, south));
  std::vector<Vec2> north{{110, outer}};  // west → north turn
  append_arc(north, {110, outer + kTurnRadius}, -0.5 * kPi);
  append_straight(north, {110 - kTurnRadius, outer + kTurnRadius + 40});
  lanes.push_back(make_lane(8, north));
  lanes[0].successors = {1, 6};
  lanes[4].successors = {5, 7};
  lanes[6].curve_end = lanes[7].curve_end = quarter_arc;
  return lanes;
}

// Position and unit tangent at arc length s (clamped to the lane).
void lane_pose(const RoadLane& lane, double s, Vec2& point, Vec2& tangent) {
  s = std::clamp(s, 0.0, lane.length());
  size_t i =
      static_cast<size_t>(std::upper_bound(lane.arc.begin(), lane.arc.end(), s) - lane.arc.begin());
  i = std::clamp<size_t>(i, 1, lane.points.size() - 1);
  const double seg = lane.arc[i] - lane.arc[i - 1];
  const double t = seg > 0 ? (s - lane.arc[i - 1]) / seg : 0.0;
  point = lane.points[i - 1] + t * (lane.points[i] - lane.points[i - 1]);
  tangent = unit_or_zero(lane.points[i] - lane.points[i - 1]);
}

bool signal_is_red(int direction, double time) {
  constexpr double kCycle = 30.0, kGreen = 20.0;
  const double phase = std::fmod(time + direction * 0.5 * kCycle, kCycle);
  return phase >= kGreen;
}

struct Obstacle {
  double gap = std::numeric_limits<double>::infinity();  // bumper to bumper, metres
  double speed = 0;
};

// The nearest thing ahead along the vehicle's lane and the lanes it may enter next: a vehicle,
// or a red stop line it can still stop for. Every successor counts, not only the one on the
// route, because a car that is about to turn off still blocks the car behind it.
Obstacle obstacle_ahead(const Vehicle& self, const std::vector<Vehicle>& vehicles,
                        const std::vector<RoadLane>& lanes, const std::vector<StopLine>& stops,
                        bool signals, double time) {
  Obstacle nearest;
  const int lane = self.lane();
  const double remaining = lanes[lane].length() - self.s;
  for (const Vehicle& other : vehicles) {
    if (&other == &self || !other.active) continue;
    double distance = std::numeric_limits<double>::infinity();
    if (other.lane() == lane && other.s > self.s) {
      distance = other.s - self.s;
    } else {
      for (int next : lanes[lane].successors)
        if (other.lane() == next) distance = remaining + other.s;
    }
    const double gap = distance - kVehicleLength;
    if (gap < nearest.gap) nearest = {gap, other.speed};
  }
  if (!signals) return nearest;
  constexpr double kHardBraking = 4.0;
  for (const StopLine& stop : stops) {
    if (!signal_is_red(stop.direction, time)) continue;
    double distance = -1;
    if (stop.lane == lane && stop.s > self.s) distance = stop.s - self.s;
    if (self.route_index + 1 < self.route.size() && stop.lane == self.route[self.route_index + 1])
      distance = remaining + stop.s;
    // Too close to stop: drive through on amber rather than brake beyond what tyres allow.
    if (distance < 0 || self.speed * self.speed / (2 * kHardBraking) > distance) continue;
    const double gap = distance - 0.5 * kVehicleLength;
    if (gap < nearest.gap) nearest = {gap, 0.0};
  }
  return nearest;
}

// The speed the driver wants here: slow inside the turn, and already braking gently before it.
double target_speed(const Vehicle& v, const std::vector<RoadLane>& lanes) {
  constexpr double kComfortDecel = 1.5;
  const RoadLane& lane = lanes[v.lane()];
  double target = v.desired_speed;
  if (v.s < lane.curve_end) target = std::min(target, kTurnSpeed);
  if (v.route_index + 1 < v.route.size() && lanes[v.route[v.route_index + 1]].curve_end > 0) {
    const double remaining = std::max(0.0, lane.length() - v.s);
    target = std::min(target, std::sqrt(kTurnSpeed * kTurnSpeed + 2 * kComfortDecel * remaining));
  }
  return target;
}

// The intelligent driver model (Treiber et al.): free-road acceleration towards the target
// speed, minus a term that keeps the dynamic safe gap to the obstacle ahead.
double idm_acceleration(const Vehicle& v, double target, const Obstacle& ahead) {
  constexpr double kMaxAccel = 1.5, kComfortBrake = 2.0, kMinGap = 2.0, kEmergencyBrake = 8.0;
  double accel = kMaxAccel * (1 - std::pow(v.speed / std::max(target, 0.1), 4));
  if (std::isfinite(ahead.gap)) {
    const double safe_gap =
        kMinGap +
        std::max(0.0, v.speed * v.headway + v.speed * (v.speed - ahead.speed) /
                                                (2 * std::sqrt(kMaxAccel * kComfortBrake)));
    const double ratio = safe_gap / std::max(ahead.gap, 0.1);
    accel -= kMaxAccel * ratio * ratio;
  }
  return std::max(accel, -kEmergencyBrake);
}

}  // namespace

Scene make_road_scene(const RoadSceneOptions& o) {
  check_common_options(o.steps, o.dt, o.frame_step, "road scene");
  if (o.vehicles < 0) fail("road scene: vehicles must not be negative");

  const std::vector<RoadLane> lanes = build_road();
  const std::vector<StopLine> stops = {{1, 60, 0}, {2, 150, 0}, {5, 60, 1}, {3, 150, 1}};
  const int entry_lanes[4] = {0, 2, 3, 4};

  std::vector<Vehicle> vehicles;
  const int latest_entry = std::max(1, static_cast<int>(o.steps * 0.8));
  for (int k = 0; k < o.vehicles; ++k) {
    Rng rng = stream_rng(o.seed, kVehicleStream, static_cast<uint64_t>(k));
    Vehicle v;
    v.id = k + 1;
    v.entry_step = static_cast<int>(rng.below(static_cast<uint64_t>(latest_entry)));
    const int entry = entry_lanes[rng.below(4)];
    v.route = {entry};
    const bool turns = rng.uniform() < 0.3;
    if (entry == 0) v.route.push_back(turns ? 6 : 1);
    if (entry == 4) v.route.push_back(turns ? 7 : 5);
    v.desired_speed = uniform_in(rng, 7.0, 12.0);
    v.headway = uniform_in(rng, 1.2, 1.8);
    v.wobble_amplitude = uniform_in(rng, 0.05, 0.2);
    v.wobble_period = uniform_in(rng, 5.0, 10.0);
    v.wobble_phase = uniform_in(rng, 0.0, 2 * kPi);
    v.track.id = v.id;
    v.track.type = "vehicle";
    vehicles.push_back(std::move(v));
  }

  constexpr int kSubsteps = 5;
  const double h = o.dt / kSubsteps;
  for (int step = 0; step < o.steps; ++step) {
    const double time = step * o.dt;
    for (Vehicle& v : vehicles) {
      if (v.active || v.done || step < v.entry_step) continue;
      // Enter only with room to merge in at the speed of whoever is just ahead.
      double leader_s = std::numeric_limits<double>::infinity(), leader_speed = v.desired_speed;
      for (const Vehicle& other : vehicles)
        if (other.active && other.lane() == v.route[0] && other.s < leader_s) {
          leader_s = other.s;
          leader_speed = other.speed;
        }
      if (leader_s < 20.0) continue;
      v.active = true;
      v.s = 0;
      v.speed = leader_s < 60.0 ? std::min(v.desired_speed, leader_speed) : v.desired_speed;
    }

    for (Vehicle& v : vehicles) {
      if (!v.active) continue;
      Vec2 point, tangent;
      lane_pose(lanes[v.lane()], v.s, point, tangent);
      const double wobble =
          v.wobble_amplitude * std::sin(2 * kPi * time / v.wobble_period + v.wobble_phase);
      point += wobble * Vec2(-tangent.y(), tangent.x());
      v.track.points.push_back({step * o.frame_step, point.x(), point.y()});
    }

    std::vector<double> accel(vehicles.size());
    for (int sub = 0; sub < kSubsteps; ++sub) {
      const double t = time + sub * h;
      for (size_t i = 0; i < vehicles.size(); ++i) {
        const Vehicle& v = vehicles[i];
        if (!v.active) continue;
        accel[i] = idm_acceleration(v, target_speed(v, lanes),
                                    obstacle_ahead(v, vehicles, lanes, stops, o.signals, t));
      }
      for (size_t i = 0; i < vehicles.size(); ++i) {
        Vehicle& v = vehicles[i];
        if (!v.active) continue;
        v.speed = std::max(0.0, v.speed + accel[i] * h);
        v.s += v.speed * h;
        while (v.active && v.s >= lanes[v.lane()].length()) {
          if (v.route_index + 1 < v.route.size()) {
            v.s -= lanes[v.lane()].length();
            ++v.route_index;
          } else {
            v.active = false;
            v.done = true;
          }
        }
      }
    }
  }

  Scene scene;
  scene.name = "synthetic_road_seed" + std::to_string(o.seed);
  scene.source = "synthetic";
  scene.dt = o.dt;
  scene.frame_step = o.frame_step;
  for (const RoadLane& lane : lanes) scene.lanes.push_back({lane.id, lane.points});
  for (Vehicle& v : vehicles)
    if (v.track.points.size() >= 2) scene.agents.push_back(std::move(v.track));
  return scene;
}

}  // namespace dice
