// A scene: agents with timed tracks in world metres, optional lane polylines, the time step.
// Both the ETH/UCY text files and our JSON scene files load into this (format: docs/scene.md).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/base/common.h"

namespace dice {

// Frame ids (and a scene's frame_step) are bounded by ±kMaxFrameId when read, so differences
// and window arithmetic on them can never overflow 64 bits. A trillion frames is over 300 years
// at 100 Hz; ETH/UCY ids stay below 20 000.
constexpr int64_t kMaxFrameId = 1'000'000'000'000;

struct TrackPoint {
  int64_t frame = 0;  // frame id as in the source; consecutive observations differ by frame_step
  double x = 0, y = 0;
};

struct AgentTrack {
  int64_t id = 0;
  std::string type = "pedestrian";  // "pedestrian" | "vehicle" | free text
  std::vector<TrackPoint> points;   // sorted by frame, no duplicate frames; gaps allowed
};

struct Lane {
  int64_t id = 0;
  std::vector<Vec2> points;  // a centre-line polyline, world metres, in driving direction
};

struct Scene {
  std::string name;          // recording or scene name (file stem for ETH/UCY)
  std::string source;        // path it was read from, for messages
  double dt = 0.4;           // seconds per time step
  int64_t frame_step = 10;   // frame-id difference of one time step
  std::vector<AgentTrack> agents;
  std::vector<Lane> lanes;

  const AgentTrack* find_agent(int64_t id) const;
};

// Scene JSON (versioned; docs/scene.md). Throws Error naming the file and field on bad input.
Scene read_scene_json(const std::string& path);
Scene parse_scene_json(const std::string& text, const std::string& source_name);
std::string scene_to_json_text(const Scene& scene);
void write_scene_json(const Scene& scene, const std::string& path);  // atomic

}  // namespace dice
