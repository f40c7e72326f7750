// The viewer's decisions that need no window: the key-event queue, the DDIM-step walk over the
// divisors of H, the score colour scales, GUI wording of core errors, the agent-list filter,
// the failure finder's ETA and order, a set's window lookup and the timeline lock of a recorded
// side. Plain C++ (no GL, no ImGui), so tests/ links it directly.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "render/colour_scale.h"

namespace dice {
struct AgentEval;
}

namespace dice::view {

// Key presses as GLFW delivers them, one entry per press or repeat, queued by the callback and
// drained once per frame. ImGui 1.86 samples key state once a frame, so a press and release
// inside one slow frame would vanish and a long press would repeat at the frame rate; the
// queue keeps exactly the presses and the OS's repeats.
struct KeyEvent {
  int key = 0;
  int mods = 0;
  bool repeat = false;
};

class KeyQueue {
 public:
  // GLFW's action codes: 0 release, 1 press, 2 repeat. Releases carry no command.
  void push(int key, int action, int mods);
  std::vector<KeyEvent> drain();
  bool empty() const { return events_.empty(); }

 private:
  std::vector<KeyEvent> events_;
};

// The key and character events GLFW delivered between two frames, handed to ImGui 1.86 (which
// reads key state and characters once a frame) in order: a key's release is shown no earlier
// than the frame after its press, and whatever came after that release waits for the next
// frame. Without it a quick tap (Enter at 10 frames/s) vanishes, and "Ctrl+A, type 200"
// arriving in one frame would type before selecting (ImGui takes characters before keys).
class InputTrickle {
 public:
  void key(int key, bool down);
  void character(unsigned codepoint);

  struct Frame {
    std::vector<unsigned> characters;
  };
  // Consumes the events this frame can show; afterwards is_down() is the key state to show.
  Frame next_frame();
  bool is_down(int key) const;
  const std::vector<int>& touched_keys() const { return touched_; }  // every key seen so far
  bool pending() const { return !events_.empty(); }

 private:
  struct Event {
    bool is_key = false;
    int key = 0;
    bool down = false;
    unsigned codepoint = 0;
  };
  std::vector<Event> events_;
  std::vector<int> down_, touched_;
};

// DDIM steps S must divide H (the sub-sequence is every (H/S)-th step). The next divisor of H
// above (direction > 0) or below S, clamped to [1, H]; the divisor nearest a typed value.
int step_divisor(int H, int S, int direction);
int nearest_divisor(int H, int S);
std::vector<int> divisors(int H);

// The score colour scales live in render/ (render/colour_scale.h), shared with `dice render`.
using render::ColourMapping;
using render::ColourScale;
using render::colour_mapping;
using render::colour_scale_label;
using render::colour_scale_name;
using render::parse_colour_scale;

// Core messages name CLI flags ("--steps: …"); in the window they name the knob the user sees.
std::string gui_wording(const std::string& message);

// One row of the agent list, as the search sees it.
struct WindowFields {
  int index = 0;
  std::string scene;
  int64_t agent = 0, frame = 0;
};
// A window's identity (docs/predictions.md, eval JSON): its scene, agent and frame. Compare finds
// the window A shows in B's prediction set by it, and a click on a neighbour finds that
// neighbour's window of a set by it. Built once per set (a sorted table, 32 bytes a window).
class WindowLookup {
 public:
  // Windows 0 … count−1, each's identity from `fields(i)`; of equal identities the first is kept.
  void build(int count, const std::function<WindowFields(int)>& fields);
  int find(const std::string& scene, int64_t agent, int64_t frame) const;  // −1: none
  int size() const { return static_cast<int>(entries_.size()); }

 private:
  struct Entry {
    int32_t scene = 0;
    int32_t index = 0;
    int64_t agent = 0, frame = 0;
  };
  std::vector<std::string> scenes_;  // distinct names, sorted: an entry holds the name's place
  std::vector<Entry> entries_;       // sorted by (scene, agent, frame, index)
};

// Every path of a comma-separated list (a prediction set given as A,B) made absolute, so a saved
// view state reopens it from any directory; a single path (or a directory) likewise.
std::string absolute_path_list(const std::string& spec);

// The timeline of a recorded side (a trace of another sampler, a prediction set's window) locked
// to A's: positions are trace steps 0 … S−1, then "scored" (S), then "selected" (S + 1). A's
// position `position_a` of `steps_a` steps (−1: the last) → B's of `steps_b` steps: the same named
// position, else the same step index (B's last where B has fewer); B without steps (only its
// final samples, as a set without states) shows "selected" while A is at a step.
int position_by_index(int steps_a, int position_a, int steps_b);

// The failure table's columns, in order: window, agent, frame, minFDE_K, oracle FDE, regret,
// oracle rank, ρ. The value a row sorts by in each (regret = minFDE_K − oracle FDE; an undefined
// ρ sorts below every defined one).
constexpr int kFailureColumns = 8;
double failure_value(const AgentEval& row, int column);
// The orderings the radio buttons offer, each worst first: 0 regret, 1 oracle rank, 2 minFDE_K.
int failure_sort_column(int sort);
const char* failure_sort_name(int sort);  // "regret", "oracle rank", "minFDE"
// The rows in table order: by `column`, descending unless `ascending`; ties keep row order.
std::vector<int> failure_order(const std::vector<AgentEval>& rows, int column, bool ascending);

// The agent list's search: every term must hold (case-insensitive). `agent N`, `frame N`,
// `window N` (or `#N`) and `scene TEXT` name one field; a bare number is that field's whole
// value for any of window, agent or frame (171 finds agent 171, not agent 1712 or frame 8171);
// other words must occur in the scene name.
bool matches_query(const WindowFields& window, const std::string& query);

// Seconds left at the current rate; negative when there is nothing to go on yet.
double eta_seconds(int done, int total, double elapsed_seconds);
std::string format_duration(double seconds);  // "42 s", "3 min 05 s", "1 h 02 min"

}  // namespace dice::view
