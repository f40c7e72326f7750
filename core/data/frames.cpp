#include "core/data/frames.h"

#include <cmath>

namespace dice {

AgentFrame make_agent_frame(const std::vector<Vec2>& history, double min_step) {
  if (history.empty()) fail("agent frame: the history is empty");
  AgentFrame frame;
  frame.origin = history.back();
  frame.theta = 0;
  // A standing pedestrian has no heading of its own; the last real step is the best guess of
  // where it faces, and θ = 0 (identity) when it never moved at all.
  for (size_t k = history.size() - 1; k >= 1; --k) {
    const Vec2 step = history[k] - history[k - 1];
    if (step.norm() >= min_step) {
      frame.theta = std::atan2(step.y(), step.x());
      break;
    }
  }
  const double c = std::cos(frame.theta), s = std::sin(frame.theta);
  frame.R << c, -s, s, c;
  return frame;
}

ModelInput make_model_input(const AgentSample& sample, const AgentFrame& frame,
                            double lane_radius) {
  ModelInput in;
  const int T_p = int(sample.history.size());
  if (T_p == 0) fail("model input: sample " + sample.scene_name + " has an empty history");
  in.T_p = T_p;
  in.T_f = int(sample.future.size());
  in.N = int(sample.neighbours.size());

  in.x = Mat::Zero(T_p, 2);
  for (int t = 1; t < T_p; ++t)
    in.x.row(t) =
        frame.rotate_to_local(sample.history[t] - sample.history[t - 1]).transpose().cast<float>();

  in.y = Mat::Zero(in.T_f, 2);
  Vec2 previous = sample.history.back();
  for (int k = 0; k < in.T_f; ++k) {
    in.y.row(k) = frame.rotate_to_local(sample.future[k] - previous).transpose().cast<float>();
    previous = sample.future[k];
  }

  in.nbr_disp = Mat::Zero(in.N * T_p, 2);
  in.nbr_rel = Mat::Zero(in.N * T_p, 2);
  in.nbr_valid.assign(size_t(in.N) * T_p, 0);
  for (int n = 0; n < in.N; ++n) {
    const Neighbour& nb = sample.neighbours[n];
    if (int(nb.history.size()) != T_p || int(nb.valid.size()) != T_p)
      fail("model input: neighbour " + std::to_string(nb.id) + " has " +
           std::to_string(nb.history.size()) + " history steps, expected " + std::to_string(T_p));
    for (int t = 0; t < T_p; ++t) {
      if (!nb.valid[t]) continue;
      const int row = n * T_p + t;
      in.nbr_valid[row] = 1;
      in.nbr_rel.row(row) =
          frame.rotate_to_local(nb.history[t] - sample.history[t]).transpose().cast<float>();
      if (t > 0 && nb.valid[t - 1])
        in.nbr_disp.row(row) =
            frame.rotate_to_local(nb.history[t] - nb.history[t - 1]).transpose().cast<float>();
    }
  }

  // A segment counts when either end is near: a long segment passing by still matters.
  const Vec2& here = frame.origin;
  std::vector<std::pair<Vec2, Vec2>> segments;
  for (const Lane& lane : sample.lanes)
    for (size_t k = 0; k + 1 < lane.points.size(); ++k) {
      const Vec2& start = lane.points[k];
      const Vec2& end = lane.points[k + 1];
      if ((start - here).norm() <= lane_radius || (end - here).norm() <= lane_radius)
        segments.emplace_back(start, end);
    }
  in.L = int(segments.size());
  in.lane_vec = Mat::Zero(in.L, 2);
  in.lane_rel = Mat::Zero(in.L, 2);
  for (int l = 0; l < in.L; ++l) {
    in.lane_vec.row(l) =
        frame.rotate_to_local(segments[l].second - segments[l].first).transpose().cast<float>();
    in.lane_rel.row(l) = frame.rotate_to_local(segments[l].first - here).transpose().cast<float>();
  }
  return in;
}

std::vector<Vec2> displacements_to_local_positions(const std::vector<Vec2>& y) {
  std::vector<Vec2> positions;
  positions.reserve(y.size());
  Vec2 sum = Vec2::Zero();
  for (const Vec2& step : y) {
    sum += step;
    positions.push_back(sum);
  }
  return positions;
}

std::vector<Vec2> displacements_to_world(const AgentFrame& frame, const std::vector<Vec2>& y) {
  std::vector<Vec2> positions = displacements_to_local_positions(y);
  for (Vec2& p : positions) p = frame.to_world(p);
  return positions;
}

std::vector<Vec2> displacements_to_local_positions(const float* y, int T) {
  std::vector<Vec2> steps(size_t(std::max(T, 0)));
  for (int k = 0; k < T; ++k) steps[k] = Vec2(y[2 * k], y[2 * k + 1]);
  return displacements_to_local_positions(steps);
}

std::vector<Vec2> displacements_to_world(const AgentFrame& frame, const float* y, int T) {
  std::vector<Vec2> positions = displacements_to_local_positions(y, T);
  for (Vec2& p : positions) p = frame.to_world(p);
  return positions;
}

}  // namespace dice
