// A small Prediction filled by hand (no model run): M = 6 samples, T = 3 steps, S = 2 trace
// steps, agent at (2, 1) heading along +y, two kept by NMS, the rest suppressed.
#pragma once

#include <cmath>

#include "core/sampling/predict.h"

inline dice::Prediction hand_made_prediction() {
  using dice::Vec2;
  dice::Prediction p;
  p.config.T_p = 3;
  p.config.T_f = 3;
  p.config.data_scale = 2.0;
  p.config.H = 20;
  p.config.d_context = 4;  // the config check wants enc_heads (4) to divide it
  p.model_source = "hand-made";
  p.options.M = 6;
  p.options.steps = 2;
  p.options.seed = 7;
  p.options.select.K = 2;
  p.options.select.omega = 0.75;
  p.sample.scene_name = "fixture";
  p.sample.agent_id = 12;
  p.sample.frame = 780;
  p.sample.history = {Vec2(2, -1), Vec2(2, 0), Vec2(2, 1)};
  p.sample.future = {Vec2(2, 2), Vec2(2.1, 3), Vec2(2.3, 4)};
  dice::Neighbour n;
  n.id = 3;
  n.history = {Vec2(0, 0), Vec2(0, 0), Vec2(0.5, 1.5)};
  n.valid = {1, 0, 1};
  p.sample.neighbours = {n};
  p.sample.lanes = {dice::Lane{1, {Vec2(1, -2), Vec2(1, 5)}}};
  p.frame.origin = Vec2(2, 1);
  p.frame.theta = M_PI / 2;
  p.frame.R << 0, -1, 1, 0;
  const int M = 6, T = 3;
  auto units = [&](double forward, double side) {
    std::vector<float> y;
    for (int m = 0; m < M; ++m)
      for (int t = 0; t < T; ++t) {
        y.push_back(static_cast<float>(forward * (t + 1 == T ? 0 : 1) + 0.05 * m));
        y.push_back(static_cast<float>(side * (t + 1 == T ? 1 : 0) - 0.1 * m));
      }
    return y;
  };
  for (int s = 0; s < 2; ++s) {
    dice::TraceStep st;
    st.eta = 20 - 10 * s;
    st.eta_next = 10 - 10 * s;
    st.alpha_bar = 0.1 + 0.4 * s;
    st.alpha_bar_next = 0.5 + 0.5 * s;
    st.y = units(0.5 + 0.25 * s, 0.5);
    st.eps = std::vector<float>(M * T * 2, 0.25f);
    st.x0 = units(0.5, 0.5);
    p.sampling.steps.push_back(st);
  }
  p.sampling.y0 = units(0.5, 0.5);
  p.traj_local = dice::model_units_to_local(p.sampling.y0, M, T, p.config.data_scale);
  p.traj_world = dice::local_to_world(p.traj_local, p.frame);
  p.scores = {2.0f, 1.5f, 1.0f, 0.5f, 0.0f, -1.0f};
  p.probs = std::vector<float>(M, 1.f / M);
  p.selection.kept = {0, 3};
  p.selection.decisions.resize(M);
  for (int j = 0; j < M; ++j) {
    dice::Decision& d = p.selection.decisions[j];
    d.rank = j;
    d.kept = j == 0 || j == 3;
    d.kept_order = j == 0 ? 0 : j == 3 ? 1 : -1;
    d.suppressed_by = d.kept ? -1 : (j < 3 ? 0 : 3);
    d.distance = d.kept ? -1 : 0.1 * j;
  }
  p.has_truth = true;
  p.truth_world = {2, 2, 2.1f, 3, 2.3f, 4};
  p.truth_local = {1, 0, 2, -0.1f, 3, -0.3f};
  p.metrics.min_ade = 0.4123;
  p.metrics.min_fde = 0.8;
  p.metrics.ade_all = std::vector<double>(M, 1.0);
  p.metrics.fde_all = std::vector<double>(M, 2.0);
  p.metrics.psi_all = std::vector<double>(M, 4.0);
  p.metrics.oracle_index = 0;
  p.context = {0.5f, -0.25f, 1.0f, 0.125f};
  return p;
}
