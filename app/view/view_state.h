// What the viewer shows and how, as plain data: saved and restored as JSON so a view can be
// shared, scripted or reopened. Nothing here is a model quantity; knobs are the inputs of
// dice::predict and dice::reselect.
#pragma once

#include <cstdint>
#include <nlohmann/json_fwd.hpp>
#include <string>

namespace dice::view {

struct Layers {
  bool lanes = true;
  bool neighbours = true;
  bool history = true;
  bool truth = true;
  bool samples = true;     // all M at a DDIM step or at "scored"
  bool kept = true;        // at "selected"
  bool suppressed = true;  // at "selected", with the link to the suppressor
  bool omega = true;       // ω circles round kept endpoints (NMS, endpoint distance)
  bool colour_bar = true;
  bool legend = true;      // what each mark means, in the canvas corner
  bool density = false;    // kernel density contours of the samples at the shown step
  bool attention = true;   // the picked candidate's scorer attention, when one is picked
};

struct Knobs;
// The ranges of the knobs, the same as the CLI's (M and K up to kMaxSamples, ω and r through
// checked_omega / checked_cluster_radius); fails naming `where` and the knob.
void check_knobs(const Knobs& k, const std::string& where);

struct Knobs {
  // Re-run the sampler when changed.
  int M = 100;
  int steps = 10;
  std::string sampler = "ddim";
  uint64_t seed = 0;
  std::string precision = "fp32";  // fp32 | bf16: the denoiser's GEMMs (falls back to fp32)
  // Re-run only the selection when changed.
  int K = 20;
  std::string selector = "nms";
  double omega = 1.0;
  double radius = 1.0;  // clustering's ADE radius r
  double medoid_temperature = 0;  // k-medoids weights softmax(Ŝ/T); 0 = uniform
};

// A second prediction B of the same agent beside A, locked to A's step and camera: another
// model, or the same model with other knobs.
struct Compare {
  bool on = false;
  std::string model;  // B's weights file; empty = A's model
  std::string trace;  // B from a trace file instead (no model on side B); wins over `model`
  // B from a prediction set (FILE, A,B or a directory): its window of A's (scene, agent,
  // frame); wins over `model` (a state has a trace or a set here, not both)
  std::string predictions;
  Knobs knobs;        // B's knobs
};

struct Camera {
  std::string frame = "world";        // "world" | "agent" (render::View)
  bool fit = true;                    // follow the prediction's extent; pan/zoom turns it off
  double centre_x = 0, centre_y = 0;  // metres, in the chosen frame
  double pixels_per_metre = 40;
};

struct Panels {
  bool open = true;  // source, agents, knobs, layers
  bool timeline = true;
  bool scorer = false;
  bool failures = false;
  bool export_panel = false;
};

// What is open, so a saved state reopens it alone: the model, the scene file or dataset split,
// the window, and an edited window's scene (the JSON text of dice::Scene; empty = unedited).
struct SourceState {
  bool recorded = false;  // false: the state predates this field; keep whatever is open
  std::string trace;      // a trace opened without a model (then model and scene may be empty)
  std::string predictions;  // a prediction set browsed without a model (likewise; `index` is
                            // its window)
  std::string model;
  std::string scene;
  std::string data_dir, fold = "eth", split = "test";
  int index = 0;
  int64_t agent = -1;
  std::string edited_scene;
};

struct ViewState {
  Camera camera;
  int position = -1;   // timeline: trace step s, then "scored", then "selected"; −1 = last
  bool x0 = false;     // per step: predicted x̂0 instead of the noisy y_η
  bool ghost = false;  // the previous step, faint, behind the current one
  int follow = -1;     // one sample traced across steps (−1: none)
  int highlight = -1;  // sample picked in the scorer table or by clicking
  bool edit = false;   // mouse edits the scene: drag history points, draw neighbours
  bool colour_by_score = true;
  std::string colour_scale = "rank";  // rank | probability | robust | range (view_logic.h)
  std::string density_of = "endpoints";  // endpoints | samples (every point of every sample)
  int attention_head = -1;               // −1: averaged over the scorer's heads
  bool playing = false;
  bool loop = true;
  double speed = 2.0;  // timeline positions per second
  Layers layers;
  Knobs knobs;
  Compare compare;
  Panels panels;
  SourceState source;
};

nlohmann::json state_to_json(const ViewState& state);
// Missing fields keep their defaults (older files stay readable); a wrong type throws
// dice::Error naming the field.
ViewState state_from_json(const nlohmann::json& json);
void save_state(const ViewState& state, const std::string& path);  // atomic
ViewState load_state(const std::string& path);                     // throws dice::Error

}  // namespace dice::view
