// The agent frame of paper §III-C and the model inputs built in it. Positions return to the
// world by eq. 16–17. Heading rule (docs/model.md): θ = atan2 of the last history displacement;
// if it is shorter than `min_step`, the last one that is not; if none is, θ = 0.
#pragma once

#include <vector>

#include "core/base/common.h"
#include "core/data/dataset.h"

namespace dice {

struct AgentFrame {
  Vec2 origin = Vec2::Zero();  // p_t
  double theta = 0;            // heading θ_i
  Eigen::Matrix2d R = Eigen::Matrix2d::Identity();  // [[cos, −sin], [sin, cos]]

  Vec2 to_local(const Vec2& world) const { return R.transpose() * (world - origin); }
  Vec2 to_world(const Vec2& local) const { return R * local + origin; }
  Vec2 rotate_to_local(const Vec2& v) const { return R.transpose() * v; }
  Vec2 rotate_to_world(const Vec2& v) const { return R * v; }
};

AgentFrame make_agent_frame(const std::vector<Vec2>& history, double min_step = 1e-3);

// Everything the network reads, in the agent frame, metres (the model applies its data scale).
struct ModelInput {
  int T_p = 0, T_f = 0, N = 0, L = 0;  // history steps, future steps, neighbours, lane segments
  Mat x;          // T_p×2 target displacements, row 0 = 0 (paper x^i)
  Mat nbr_disp;   // (N·T_p)×2 neighbour displacements, row n·T_p + t (0 if t or t−1 missing)
  Mat nbr_rel;    // (N·T_p)×2 neighbour position − target position at step t
  std::vector<uint8_t> nbr_valid;  // N·T_p, 1 where neighbour n is observed at step t
  Mat lane_vec;   // L×2 lane segment vectors
  Mat lane_rel;   // L×2 segment start − p_t
  Mat y;          // T_f×2 future displacements (paper y^i); 0 rows when the future is unknown
};
// T_p = history length, T_f = future length (0 when the sample has no future), N = neighbours,
// L = lane segments with an end within lane_radius of p_t.

ModelInput make_model_input(const AgentSample& sample, const AgentFrame& frame,
                            double lane_radius = 50.0);

// Eq. 16–17: T agent-frame displacements (row-major T×2, metres) → positions.
std::vector<Vec2> displacements_to_local_positions(const float* y, int T);
std::vector<Vec2> displacements_to_world(const AgentFrame& frame, const float* y, int T);
// The same in double precision, for callers that keep displacements as Vec2 (and for tests
// that need more than float accuracy).
std::vector<Vec2> displacements_to_local_positions(const std::vector<Vec2>& y);
std::vector<Vec2> displacements_to_world(const AgentFrame& frame, const std::vector<Vec2>& y);

}  // namespace dice
