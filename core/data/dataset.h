// ETH/UCY reading, the leave-one-out folds, and agent samples: one agent with T_p observed and
// T_f future consecutive steps (stride one step), plus its neighbours at the current step.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/base/common.h"
#include "core/data/scene.h"

namespace dice {

struct WindowSpec {
  int T_p = 8;                    // observed steps, the last one is the current step t
  int T_f = 12;                   // future steps
  double neighbour_radius = 10.0; // metres, measured at the current step
  bool require_future = true;     // a window needs all T_f future points
};

// Where a sample comes from: scene index in the list, agent index in scene.agents, index of
// the current step (p_t) in that agent's points.
struct SampleRef {
  int scene = 0;
  int agent = 0;
  int current = 0;
  int64_t frame = 0;  // frame id of the current step
};

struct Neighbour {
  int64_t id = 0;
  std::vector<Vec2> history;     // T_p positions at the target's history frames (0 where missing)
  std::vector<uint8_t> valid;    // T_p flags: 1 where the neighbour was observed at that frame
};

struct AgentSample {
  std::string scene_name;
  int64_t agent_id = 0;
  int64_t frame = 0;   // frame id of the current step t
  double dt = 0.4;
  std::vector<Vec2> history;  // T_p world positions, history.back() = p_t
  std::vector<Vec2> future;   // T_f world positions; empty when not known
  std::vector<Neighbour> neighbours;  // present at frame t, within the radius, sorted by id
  std::vector<Lane> lanes;            // the scene's lanes (world frame)
};

// The sample as a scene of its own (frame_step 1, the sample's frame ids): the target's history
// and its future when known, each neighbour's observed history points, the lanes. The target's
// first window in that scene builds the same sample again (agent_sample): the viewer edits this
// scene and exports it, so `dice predict --scene` reproduces an edited view.
Scene scene_from_sample(const AgentSample& sample);
// The first window of agent `agent_id` in `scene` with a full history (future when present).
AgentSample agent_sample(const Scene& scene, int64_t agent_id, const WindowSpec& spec);

// Windows in a deterministic order: scene, then agent (in scene.agents order), then time.
// A window needs T_p (+ T_f when require_future) points whose frames step by frame_step.
// With require_future = false every complete history counts; build_sample then fills
// `future` only when all T_f steps exist. build_sample throws on a ref that does not fit.
std::vector<SampleRef> enumerate_windows(const std::vector<Scene>& scenes, const WindowSpec& spec);
AgentSample build_sample(const std::vector<Scene>& scenes, const SampleRef& ref,
                         const WindowSpec& spec);

// ETH/UCY text: `frame agent x y` per line, whitespace separated (rules: docs/scene.md).
// Agents come sorted by id; frame_step = gcd of frame differences within tracks; dt = 0.4 s.
Scene read_eth_ucy(const std::string& path);
// The same reader on text already in memory; `source` names it in errors (fuzzing, tests).
Scene parse_eth_ucy(const std::string& text, const std::string& source);

enum class Split { train, val, test };
Split parse_split(const std::string& name);  // throws on anything but train|val|test
const char* split_name(Split split);

struct Fold {
  std::string name;
  std::vector<std::string> test_files;   // relative to the data dir, e.g. all_data/biwi_eth.txt
  std::vector<std::string> train_files;  // train/*_train.txt of the other recordings
  std::vector<std::string> val_files;    // val/*_val.txt of the other recordings
};
const std::vector<std::string>& fold_names();  // eth, hotel, univ, zara1, zara2
Fold fold_by_name(const std::string& name);    // throws on an unknown fold
std::vector<Scene> load_split(const std::string& data_dir, const std::string& fold, Split split);

// A scene set: DIR/train, DIR/val and DIR/test, each a folder of scene JSON files (docs/scene.md;
// `dice synth --count N --out-dir DIR` writes one). The split's files are read in name order;
// a missing or empty split folder is an error naming it.
std::vector<Scene> load_scene_set(const std::string& dir, Split split);

// The data directory: the flag if given, else $DICE_DATA, else "" (callers report it missing).
std::string resolve_data_dir(const std::string& flag_value);

}  // namespace dice
