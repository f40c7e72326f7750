#include <catch2/catch.hpp>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <string>

#include "core/data/dataset.h"
#include "core/data/frames.h"

using Catch::Matchers::Contains;
using dice::Vec2;

namespace {

constexpr double kPi = 3.14159265358979323846;

dice::Mat rows(std::initializer_list<std::pair<float, float>> values) {
  dice::Mat m(int(values.size()), 2);
  int r = 0;
  for (const auto& [a, b] : values) {
    m(r, 0) = a;
    m(r, 1) = b;
    ++r;
  }
  return m;
}

// Matrices equal up to float rounding of values computed from world coordinates of `scale`.
void require_close(const dice::Mat& a, const dice::Mat& b, double scale, const char* what) {
  INFO(what);
  REQUIRE(a.rows() == b.rows());
  REQUIRE(a.cols() == b.cols());
  for (int r = 0; r < a.rows(); ++r)
    for (int c = 0; c < a.cols(); ++c) {
      INFO("row " << r << " col " << c << ": " << a(r, c) << " vs " << b(r, c));
      REQUIRE(std::abs(double(a(r, c)) - b(r, c)) <=
              1e-5 * std::max(scale, std::abs(double(a(r, c)))));
    }
}

// θ = 0 for an agent that never moved is a convention, not a property of the scene: such a
// frame turns with the world, so the invariance checks leave those windows out.
bool never_moved(const std::vector<Vec2>& history, double min_step = 1e-3) {
  for (size_t k = 1; k < history.size(); ++k)
    if ((history[k] - history[k - 1]).norm() >= min_step) return false;
  return true;
}

// A scene with curving walkers, a stander, late arrivals and a lane, far from the origin so
// that rotation and translation change every coordinate a lot.
dice::Scene busy_scene() {
  dice::Scene scene;
  scene.name = "busy";
  scene.frame_step = 10;
  for (int a = 0; a < 6; ++a) {
    dice::AgentTrack track;
    track.id = 10 + a;
    const int start = (a % 3) * 20;
    for (int k = 0; k < 30 - a; ++k) {
      const double s = 0.4 * k;
      Vec2 p(3.0 + 1.7 * a + s * std::cos(0.3 * a + 0.05 * k),
             -2.0 + 0.9 * a + s * std::sin(0.3 * a));
      if (a == 4 && k >= 10) p = Vec2(3.0 + 1.7 * a + 4.0, -2.0 + 0.9 * a);  // stops and stands
      track.points.push_back({start + 10 * k, p.x(), p.y()});
    }
    scene.agents.push_back(track);
  }
  scene.lanes.push_back(
      {1, {Vec2(-5, -5), Vec2(5, -4), Vec2(15, 0), Vec2(40, 30), Vec2(200, 200)}});
  scene.lanes.push_back({2, {Vec2(10, 10), Vec2(9, 20)}});
  return scene;
}

dice::Scene rigidly_moved(const dice::Scene& scene, double angle, const Vec2& shift) {
  Eigen::Matrix2d Q;
  Q << std::cos(angle), -std::sin(angle), std::sin(angle), std::cos(angle);
  dice::Scene moved = scene;
  for (auto& agent : moved.agents)
    for (auto& p : agent.points) {
      const Vec2 q = Q * Vec2(p.x, p.y) + shift;
      p.x = q.x();
      p.y = q.y();
    }
  for (auto& lane : moved.lanes)
    for (auto& p : lane.points) p = Q * p + shift;
  return moved;
}

}  // namespace

TEST_CASE("agent frame: origin p_t, heading of the last displacement") {
  const dice::AgentFrame frame = dice::make_agent_frame({Vec2(1, 1), Vec2(2, 1), Vec2(2, 3)});
  REQUIRE(frame.origin == Vec2(2, 3));
  REQUIRE(frame.theta == Approx(kPi / 2));
  REQUIRE(frame.R(0, 0) == Approx(0).margin(1e-15));
  REQUIRE(frame.R(0, 1) == Approx(-1));
  REQUIRE(frame.R(1, 0) == Approx(1));
  // the heading direction becomes the local +x axis
  const Vec2 ahead = frame.to_local(Vec2(2, 5));
  REQUIRE(ahead.x() == Approx(2));
  REQUIRE(ahead.y() == Approx(0).margin(1e-12));
  REQUIRE((frame.to_world(frame.to_local(Vec2(-7, 0.25))) - Vec2(-7, 0.25)).norm() < 1e-12);
}

TEST_CASE("agent frame: a stationary agent keeps the heading of its last real step") {
  // moved along −x, then stood still (exactly, then with sub-millimetre jitter)
  const std::vector<Vec2> history = {Vec2(5, 0), Vec2(4, 0),           Vec2(3, 0),
                                     Vec2(3, 0), Vec2(3.0002, 0.0001), Vec2(3.0002, 0.0001)};
  const dice::AgentFrame frame = dice::make_agent_frame(history);
  REQUIRE(std::abs(frame.theta) == Approx(kPi));
  REQUIRE(frame.origin == history.back());
  // a looser threshold than the jitter makes no difference; a tighter one takes the jitter
  const dice::AgentFrame jitter = dice::make_agent_frame(history, 1e-5);
  REQUIRE(jitter.theta == Approx(std::atan2(0.0001, 0.0002)));
}

TEST_CASE("agent frame: θ = 0 when the agent never moved") {
  const std::vector<Vec2> still(8, Vec2(4.5, -1.25));
  const dice::AgentFrame frame = dice::make_agent_frame(still);
  REQUIRE(frame.theta == 0);
  REQUIRE(frame.R == Eigen::Matrix2d::Identity());
  REQUIRE(dice::make_agent_frame({Vec2(1, 2)}).theta == 0);
  REQUIRE_THAT(
      [] {
        try {
          dice::make_agent_frame({});
        } catch (const dice::Error& e) {
          return std::string(e.what());
        }
        return std::string();
      }(),
      Contains("empty"));
}

TEST_CASE("model input layout on a hand-made sample") {
  dice::AgentSample sample;
  sample.scene_name = "hand";
  sample.history = {Vec2(0, 0), Vec2(1, 0), Vec2(1, 1)};
  sample.future = {Vec2(1, 2), Vec2(0, 2)};
  dice::Neighbour nb;
  nb.id = 3;
  nb.history = {Vec2(0, 0), Vec2(2, 0), Vec2(2, 2)};
  nb.valid = {0, 1, 1};
  dice::Neighbour ghost;  // never observed: every row zero
  ghost.id = 5;
  ghost.history.assign(3, Vec2::Zero());
  ghost.valid.assign(3, 0);
  sample.neighbours = {nb, ghost};
  sample.lanes.push_back({1, {Vec2(1, 1), Vec2(1, 5), Vec2(1, 200), Vec2(1, 300)}});

  const dice::AgentFrame frame = dice::make_agent_frame(sample.history);  // θ = π/2
  const dice::ModelInput in = dice::make_model_input(sample, frame, 50.0);
  REQUIRE(in.T_p == 3);
  REQUIRE(in.T_f == 2);
  REQUIRE(in.N == 2);
  REQUIRE(in.L == 2);  // the segment from y = 200 to 300 is more than 50 m away at both ends
  require_close(in.x, rows({{0, 0}, {0, -1}, {1, 0}}), 1, "x");
  require_close(in.y, rows({{1, 0}, {0, 1}}), 1, "y");
  require_close(in.nbr_rel, rows({{0, 0}, {0, -1}, {1, -1}, {0, 0}, {0, 0}, {0, 0}}), 1, "nbr_rel");
  require_close(in.nbr_disp, rows({{0, 0}, {0, 0}, {2, 0}, {0, 0}, {0, 0}, {0, 0}}), 1, "nbr_disp");
  REQUIRE(in.nbr_valid == std::vector<uint8_t>{0, 1, 1, 0, 0, 0});
  require_close(in.lane_vec, rows({{4, 0}, {195, 0}}), 1, "lane_vec");
  require_close(in.lane_rel, rows({{0, 0}, {4, 0}}), 1, "lane_rel");

  sample.future.clear();
  const dice::ModelInput unknown = dice::make_model_input(sample, frame);
  REQUIRE(unknown.T_f == 0);
  REQUIRE(unknown.y.rows() == 0);
}

TEST_CASE("eq. 16-17: future displacements return to the world positions") {
  const dice::Scene scene = rigidly_moved(busy_scene(), 0.7, Vec2(250, -480));
  const std::vector<dice::Scene> scenes = {scene};
  const dice::WindowSpec spec;
  const auto refs = dice::enumerate_windows(scenes, spec);
  REQUIRE(refs.size() > 10);
  for (const auto& ref : refs) {
    const dice::AgentSample sample = dice::build_sample(scenes, ref, spec);
    const dice::AgentFrame frame = dice::make_agent_frame(sample.history);
    const double scale = sample.history.back().norm();

    // double precision: the inverse itself is exact up to rounding
    std::vector<Vec2> steps;
    Vec2 previous = sample.history.back();
    for (const Vec2& p : sample.future) {
      steps.push_back(frame.rotate_to_local(p - previous));
      previous = p;
    }
    const std::vector<Vec2> world = dice::displacements_to_world(frame, steps);
    REQUIRE(world.size() == sample.future.size());
    for (size_t k = 0; k < world.size(); ++k)
      REQUIRE((world[k] - sample.future[k]).norm() <= 1e-9 * scale);

    // through the float model input: float rounding of 12 displacements, nothing more
    const dice::ModelInput in = dice::make_model_input(sample, frame);
    const std::vector<Vec2> back = dice::displacements_to_world(frame, in.y.data(), in.T_f);
    const std::vector<Vec2> local = dice::displacements_to_local_positions(in.y.data(), in.T_f);
    for (size_t k = 0; k < back.size(); ++k) {
      const double travelled = (sample.future[k] - sample.history.back()).norm();
      REQUIRE((back[k] - sample.future[k]).norm() <= 1e-6 * std::max(1.0, travelled));
      REQUIRE((frame.to_world(local[k]) - back[k]).norm() <= 1e-9 * scale);
    }
  }
}

TEST_CASE("model inputs do not change when the whole scene is rotated and moved") {
  const dice::Scene original = busy_scene();
  const std::vector<dice::Scene> a = {original};
  const std::vector<dice::Scene> b = {rigidly_moved(original, 2.3, Vec2(-123.4, 56.7))};
  dice::WindowSpec spec;
  spec.neighbour_radius = 6.5;
  spec.require_future = false;
  const auto refs = dice::enumerate_windows(a, spec);
  REQUIRE(refs.size() == dice::enumerate_windows(b, spec).size());
  int with_neighbours = 0, with_lanes = 0, stationary = 0, never_moving = 0;
  for (const auto& ref : refs) {
    const dice::AgentSample sa = dice::build_sample(a, ref, spec);
    const dice::AgentSample sb = dice::build_sample(b, ref, spec);
    const dice::AgentFrame fa = dice::make_agent_frame(sa.history);
    const dice::AgentFrame fb = dice::make_agent_frame(sb.history);
    const dice::ModelInput ia = dice::make_model_input(sa, fa, 12.0);
    const dice::ModelInput ib = dice::make_model_input(sb, fb, 12.0);
    INFO("agent " << sa.agent_id << " frame " << sa.frame);
    stationary += (sa.history.back() - sa.history[sa.history.size() - 2]).norm() < 1e-3;
    if (never_moved(sa.history)) {
      ++never_moving;
      continue;
    }
    REQUIRE(ia.N == ib.N);
    REQUIRE(ia.L == ib.L);
    REQUIRE(ia.T_f == ib.T_f);
    REQUIRE(ia.nbr_valid == ib.nbr_valid);
    require_close(ia.x, ib.x, 1, "x");
    require_close(ia.y, ib.y, 1, "y");
    require_close(ia.nbr_rel, ib.nbr_rel, 1, "nbr_rel");
    require_close(ia.nbr_disp, ib.nbr_disp, 1, "nbr_disp");
    require_close(ia.lane_vec, ib.lane_vec, 1, "lane_vec");
    require_close(ia.lane_rel, ib.lane_rel, 1, "lane_rel");
    with_neighbours += ia.N > 0;
    with_lanes += ia.L > 0;
  }
  // the scene exercises what it is meant to
  REQUIRE(with_neighbours > 0);
  REQUIRE(with_lanes > 0);
  REQUIRE(stationary > never_moving);  // some stand now but moved earlier in the history
}

TEST_CASE("ETH round trip and invariance on real windows") {
  const char* env = std::getenv("DICE_DATA");
  const std::string dir = (env && *env) ? env : DICE_TEST_DATA_DIR;
  const std::string path = dir + "/all_data/biwi_hotel.txt";
  if (!std::filesystem::exists(path)) {
    WARN("ETH/UCY data not found at " << dir << "; skipping");
    return;
  }
  const std::vector<dice::Scene> scenes = {dice::read_eth_ucy(path)};
  const std::vector<dice::Scene> moved = {rigidly_moved(scenes[0], -0.9, Vec2(31, 17))};
  const dice::WindowSpec spec;
  for (const auto& ref : dice::enumerate_windows(scenes, spec)) {
    const dice::AgentSample s = dice::build_sample(scenes, ref, spec);
    const dice::AgentFrame f = dice::make_agent_frame(s.history);
    const dice::ModelInput in = dice::make_model_input(s, f);
    const std::vector<Vec2> back = dice::displacements_to_world(f, in.y.data(), in.T_f);
    for (size_t k = 0; k < back.size(); ++k) REQUIRE((back[k] - s.future[k]).norm() < 1e-5);
    if (never_moved(s.history)) continue;
    const dice::AgentSample sm = dice::build_sample(moved, ref, spec);
    const dice::ModelInput im = dice::make_model_input(sm, dice::make_agent_frame(sm.history));
    REQUIRE(im.N == in.N);
    require_close(in.x, im.x, 1, "x");
    require_close(in.y, im.y, 1, "y");
    require_close(in.nbr_rel, im.nbr_rel, 1, "nbr_rel");
    require_close(in.nbr_disp, im.nbr_disp, 1, "nbr_disp");
  }
}
