// Synthetic scenes with known, controllable behaviour: for tests, demos and smoke-training when
// no recorded data set is at hand. Output depends only on the options (dice::Rng, no std::
// distributions), so a seed gives the same scene on every platform.
#pragma once

#include <cstdint>
#include <string>

#include "core/data/dataset.h"
#include "core/data/scene.h"

namespace dice {

// Pedestrians in groups of 1–4 enter at the border of a square area, walk through one or two
// waypoints (turning there, sometimes stopping to wait) and leave over another edge. A social
// force (goal attraction, anticipatory repulsion from others, group cohesion) steers them.
struct PedestrianSceneOptions {
  uint64_t seed = 1;
  int groups = 12;
  int steps = 200;          // recorded time steps; tracks are cut at the end
  double dt = 0.4;          // seconds per step, as ETH/UCY
  int64_t frame_step = 1;   // frame-id difference of one step
  double area_size = 20.0;  // side of the square area in metres, origin at a corner
};

// A straight two-way road (two lanes each way, along x) with one right-turn lane branching off
// each direction into a side street, and a signal per direction. Vehicles enter at the lane
// starts and follow their lane with the intelligent driver model (desired speeds 5–12 m/s, a
// gap kept to the vehicle ahead, slowing for the turn and stopping at red).
struct RoadSceneOptions {
  uint64_t seed = 1;
  int vehicles = 40;  // vehicles that try to enter; a blocked entry waits its turn
  int steps = 120;    // recorded time steps
  double dt = 0.5;
  int64_t frame_step = 1;
  bool signals = true;  // red phases make queues and stop-and-go
};

// The agent `dice bench` and bench/bench_denoiser time: a walking pedestrian (T_p history and
// T_f future steps, dt apart) with `neighbours` others around it, some missing early steps.
// Latency depends only on the counts; realistic values keep the softmaxes and gates honest.
AgentSample make_bench_agent(int T_p, int T_f, double dt, int neighbours);

Scene make_pedestrian_scene(const PedestrianSceneOptions& options);
Scene make_road_scene(const RoadSceneOptions& options);

}  // namespace dice
