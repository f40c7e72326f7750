// dice-view: the interactive inspector. One View owns the state of one window; each panel is
// drawn by its own file (view_open.cpp, view_timeline.cpp, view_canvas.cpp, view_scorer.cpp,
// view_failures.cpp, view_export.cpp). The canvas is a render::DrawList drawn by the same GL
// backend as `dice render`; every number shown comes from dice::predict, dice::reselect or
// dice::evaluate, never from the UI.
#pragma once

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "app/view/predict_worker.h"
#include "app/view/view_logic.h"
#include "app/view/view_state.h"
#include "core/data/dataset.h"
#include "core/io/prediction_set.h"
#include "core/sampling/evaluate.h"
#include "render/draw_list.h"
#include "render/figure.h"
#include "render/gl_backend.h"

namespace dice::view {

class FrameTarget;

// Where the agents come from: a scene JSON, or a dataset split of a leave-one-out fold.
struct Source {
  // A trace file (docs/trace.md, either form) shown as recorded, with no model: when set, the
  // other fields describe nothing that is open.
  std::string trace_path;
  // A prediction set (docs/predictions.md: FILE, A,B or a directory), browsed window by window
  // with no model: when set, the scene and data fields describe nothing that is open (a model
  // may be open, for side B).
  std::string predictions_path;
  std::string model_path;
  std::string scene_path;
  std::string data_dir, fold = "eth", split = "test";
  int index = 0;  // window (sample) index among the source's windows
  int64_t agent = -1;  // ≥ 0: `index` counts among this agent's windows (an exported edit)
};

struct ViewOptions {
  Source source;
  std::string state_path;           // restore this view state first
  bool source_given = false;        // --model/--scene/--data given: they win over the state's
  std::string save_state_path;      // written on exit and on Ctrl+S
  std::string probe_path;           // widgets' screen rectangles + the state, for GUI tests
  std::vector<std::string> script;  // commands run after the first frames
  std::string assets_dir;
  // Wakes the event loop from another thread (glfwPostEmptyEvent) when a result is ready.
  std::function<void()> wake;
};

// Text being typed into a knob is not a value yet: M = 2, 20, 200 while typing 200 would
// re-run the sampler three times (and once clamped K to 2). A typed value is taken when the
// field is left or Enter is pressed; the step buttons take effect at once.
struct KnobDrafts {
  int M = 0, steps = 0, seed = 0;
  bool editing_M = false, editing_steps = false, editing_seed = false;
};

// A trajectory on the canvas, in window pixels, for hover and click tests.
struct CanvasHit {
  int sample = -1;
  std::vector<render::Point> pixels;
};

// Everything one canvas draw produced: the draw list and what the mouse can hit in it.
struct CanvasDrawing {
  render::DrawList list;
  render::Transform transform;
  render::Rect viewport;
  std::vector<CanvasHit> hits;
  struct NeighbourHit {
    int64_t id = 0;
    render::Point pixel;
  };
  std::vector<NeighbourHit> neighbours;
  std::vector<render::Point> history_pixels;  // the target's T_p observed points
  render::Point fitted_centre;  // the camera the auto-fit chose, so pan/zoom starts from it
  double fitted_pixels_per_metre = 1;
};

// The canvas draws the picked candidate's strongest keys, as many as the attention list shows.
constexpr int kAttentionKeysShown = 8;

// The picked candidate's scorer attention over the M candidates (one head or the mean).
struct AttentionOverlay {
  int from = -1;               // the query candidate; −1: nothing to draw
  int head = -1;               // −1: mean of heads
  std::vector<float> weights;  // M, summing to 1
};
// One head's M × M attention of a heads × M × M tensor, or the mean of all heads (head −1);
// empty when the sizes do not fit.
std::vector<float> attention_matrix(const std::vector<float>& attention, int heads, int M,
                                    int head);
// Row `from` of attention_matrix.
std::vector<float> attention_row(const std::vector<float>& attention, int heads, int M, int from,
                                 int head);

// Timeline positions: trace steps 0 … S−1, then "scored", then "selected".
int timeline_length(const Prediction& p);
int scored_position(const Prediction& p);
int selected_position(const Prediction& p);
std::string position_name(const Prediction& p, int position);

// The canvas of `p` as the state says, inside `area` of a page of `page_w` × `page_h` logical
// pixels. `replay` ≥ 0 shows NMS after that many decisions; `hover` is drawn on top. A `label`
// replaces the agent caption in the title (side-by-side comparison).
CanvasDrawing build_canvas(const Prediction& p, const ViewState& state, const render::Rect& area,
                           double page_w, double page_h, int replay, int hover,
                           const std::string& label = "",
                           const AttentionOverlay& attention = AttentionOverlay{});

// Appends `from`'s panels and items to `into` (clip indices follow the panels).
void append_draw_list(render::DrawList& into, const render::DrawList& from);

// The timeline position of B that matches A's: the same named position ("scored",
// "selected"), or the DDIM step of B whose noise level ᾱ is nearest A's step. Where either side
// is a trace of another sampler or a set's window (its steps' times are not ᾱ), the same step
// index (B's last where B has fewer; "selected" where B has only its final samples:
// position_by_index).
int matching_position(const Prediction& a, int position_a, const Prediction& b);

// The knob widgets (IDs scoped by the caller); says which kind of re-run a change needs.
// H is the model's step count: S walks the divisors of H only.
// `probe` (may be empty) names the widgets for --probe.
using ProbeFn = std::function<void(const std::string&)>;
// `no_sampling` (non-empty) disables the knobs that re-run the sampler, with that reason as
// their tooltip (a trace opened without a model).
void knob_widgets(Knobs& knobs, KnobDrafts& drafts, int H, float ui_scale, bool& resample,
                  bool& reselect_only, const ProbeFn& probe = {},
                  const std::string& no_sampling = "");
// M and S as a prediction set holds them; a set without scores moves NMS to clustering and
// weighted k-medoids to uniform (both rank by score).
void fit_knobs_to_set(Knobs& knobs, const PredictionSet& set);
// K, the selector, ω and r as a prediction (a trace read from a file) was selected with.
void set_selection_knobs(Knobs& knobs, const SelectOptions& selection);

// A script's `set KNOB VALUE`: true when the sampler must re-run, false for selection only.
bool set_knob(Knobs& knobs, const std::string& knob, const std::string& value);

// Script text → commands: split at ';' and newlines, blank lines and '#' comments dropped.
std::vector<std::string> split_script(const std::string& text);

// The `dice render` command that reproduces the view's prediction and step as a panel figure.
std::string dice_render_command(const Source& source, const Prediction& p, const ViewState& s,
                                const std::string& out, const std::string& layout = "panel");

class View {
 public:
  using Clock = std::chrono::steady_clock;
  View(render::GlContext& context, ViewOptions options);
  ~View();
  View(const View&) = delete;
  View& operator=(const View&) = delete;

  // Builds this frame's UI (between ImGui::NewFrame and ImGui::Render).
  void frame(double seconds_since_last);
  // Brings the target's canvas layer up to date (drawn again only when the canvas changed),
  // before the UI goes on top of it.
  void draw_canvas(FrameTarget& target, double device_scale, int framebuffer_width,
                   int framebuffer_height);
  // After the frame is resolved: scripted screenshots read it here.
  void after_frame(const FrameTarget& target);
  // After the frame is on screen (buffers swapped): the interaction timings end here.
  void presented();

  bool wants_quit() const { return quit_; }
  // One queued key press (or OS repeat), handled once whatever the frame rate.
  void key_event(const KeyEvent& event);
  // How long the loop may sleep waiting for input: 0 = draw the next frame now (playing, a
  // script, a screenshot pending); short while a prediction or evaluation runs; long when idle.
  double idle_wait_seconds(bool hidden) const;
  // Takes finished predictions and evaluations while the window is hidden (nothing is drawn).
  void background_tick();
  // Writes --save-state-on-exit's file (the event loop calls it once the window closes).
  void save_on_exit();
  // A script drives the window: the real pointer (wherever Xvfb left it) must not hover.
  bool scripted() const { return !script_.empty(); }
  int exit_code() const { return exit_code_; }
  double ui_scale = 1.0;

 private:
  // view.cpp
  void layout_and_draw_panels();
  void menu_bar();
  void messages_window();
  void report(const std::string& message);
  void poll_prediction();
  void request_prediction();
  void apply_selection();
  PredictOptions predict_options() const;
  SelectOptions select_options() const;
  PredictOptions predict_options_for(const Knobs& knobs, const DiceModel& model) const;
  static SelectOptions select_options_for(const Knobs& knobs);
  void apply_loaded_state(const ViewState& loaded);
  void run_script();
  bool script_command(const std::string& line);  // false: wait a frame before the next one
  void load_source_state(const SourceState& source);  // a restored state's model, data, edits
  SourceState source_state() const;
  ViewState state_for_saving() const;  // state_ with what is open recorded

  // --probe: names the last ImGui item (or a rectangle) so a GUI test can find it on screen.
  void probe(const std::string& name);
  void probe_rect(const std::string& name, double x0, double y0, double x1, double y1);
  void write_probe();
  nlohmann::json failures_json() const;  // the probe's failure table: rows, sort, first rows
  nlohmann::json compare_json() const;   // the probe's side B: its source, window, note

  // view_open.cpp
  void open_panel();
  bool load_model(const std::string& path);  // false: reported, the old model stays
  // Opens `source` (scene file or split); what was open stays open if it fails.
  void load_source(const Source& source);
  void load_source() { load_source(source_); }
  // Opens a trace file with no model: the timeline, reselection, density, metrics and exports
  // work on what it recorded; what needs the network is disabled. What was open stays open if
  // the file cannot be read.
  void open_trace(const std::string& path);
  bool trace_open() const { return !source_.trace_path.empty(); }
  // Opens a prediction set (docs/predictions.md) with no model, at window `index`: the window
  // list lists its windows, and each opens as a trace of it would (set.prediction with the
  // selection knobs). What was open stays open if the set cannot be read.
  void open_predictions(const std::string& spec, int index = 0);
  bool set_open() const { return set_ && !source_.predictions_path.empty(); }
  // A source of recorded samples (a trace or a set's window): nothing can be sampled again.
  bool recorded_source() const { return trace_open() || set_open(); }
  void open_set_window(int index);
  int window_count() const;  // the source's windows (a set's, or the split's)
  WindowFields window_fields(int index) const;
  std::string source_kind_name() const;  // "set", "trace", "scene", "dataset" or "none"
  void open_window(int index);
  std::string window_label(int index) const;
  void refilter_agents();
  void knobs_section();
  void layers_section();

  // view_timeline.cpp
  void timeline_panel();
  void advance_playback(double seconds);
  void step_by(int delta);
  int position() const;  // resolved (−1 → last)

  // view_canvas.cpp
  void canvas_panel(const render::Rect& area);
  void canvas_tooltip(const Prediction& p, int sample);
  // A's canvas in `area`, or A and B side by side with one camera; B's drawing goes to *b
  // and its items are appended to the returned list.
  CanvasDrawing compose_canvases(const render::Rect& area, double page_w, double page_h,
                                 int hover_a, int hover_b, CanvasDrawing* b) const;

  // view_edit.cpp: the target's history and the neighbours become editable; the edited window
  // lives in a scene of its own (scene_from_sample) so an export reproduces it in the CLI.
  void edit_section();
  void begin_edit();
  void rebuild_edited_sample();
  void move_history_point(int index, const Vec2& world);
  void add_neighbour(const Vec2& from, const Vec2& to);
  void remove_neighbour(int64_t id);
  void reset_edits();
  void export_scene(const std::string& path);
  Vec2 canvas_to_world(const CanvasDrawing& drawing, const render::Point& pixel) const;
  // Mouse editing on A's canvas: 0 not involved, 1 over an editable point (no other
  // tooltip), 2 dragging (no panning either).
  int edit_mouse(const CanvasDrawing& drawing, const render::Point& mouse, bool hovered);

  // view_compare.cpp
  bool comparing() const { return state_.compare.on && prediction_ && prediction_b_; }
  void compare_section();
  void load_compare_model(const std::string& path);  // "" = A's model
  void load_compare_trace(const std::string& path);  // "" = back to a model on side B
  // B from a prediction set: the set's window of A's (scene, agent, frame); "" = back to a
  // model on side B. A set that cannot be read leaves B as it was.
  void load_compare_predictions(const std::string& spec);
  bool compare_set_open() const { return set_b_ && !state_.compare.predictions.empty(); }
  void load_compare_b_recorded();  // B's trace or set as state_.compare names them
  void show_compare_set_window();  // B = B's set's window of A's identity, or the note why not
  // The window B predicts on: A's source window, or the window a trace on side A recorded.
  const AgentSample* compare_sample() const;
  void request_compare();
  void poll_compare();
  void apply_compare_selection();
  int compare_position() const;

  // view_scorer.cpp
  void scorer_panel();

  // view_attention.cpp
  const std::vector<float>* attention();  // heads × M × M for prediction_, or null
  AttentionOverlay attention_overlay();
  void attention_section();

  // view_failures.cpp
  void failures_panel();
  int failure_window(const AgentEval& row) const;  // the window a row opens (−1: none)
  void open_failure_row(const AgentEval& row);     // as a click on it: its window, its seed
  void refresh_failure_order();                    // the radio buttons' order into failure_shown_
  void start_evaluation();
  void start_set_evaluation();  // evaluate_set of the open set, with the selection knobs
  void launch_evaluation(
      int K, uint64_t seed, bool on_set, size_t known_total,
      std::function<EvalResult(const ProgressFn&, const std::atomic<bool>*)> job);
  void poll_evaluation();
  bool evaluating() const;

  // view_export.cpp
  void export_panel();
  void export_view_png(const std::string& path);
  void export_view_svg(const std::string& path);
  void export_panel_figure(const std::string& path);
  void export_trace(const std::string& path);
  void export_video(const std::string& path);  // the timeline, as `dice render --layout video`
  render::DrawList export_list() const;
  Source command_source(const std::string& panel_path) const;  // an edit reads its scene file

  render::GlContext& context_;
  render::GlRenderer renderer_;
  ViewOptions options_;
  ViewState state_;
  Source source_;

  std::shared_ptr<const DiceModel> model_;
  // The open prediction set (source_.predictions_path) and its windows by identity.
  std::shared_ptr<const PredictionSet> set_;
  WindowLookup set_lookup_;
  uint64_t source_generation_ = 0;  // changes with every source opened (evaluations belong to one)
  std::vector<Scene> scenes_;
  std::vector<SampleRef> windows_;
  WindowSpec spec_;
  std::string source_description_;
  AgentSample sample_;
  bool have_sample_ = false;

  PredictWorker worker_;
  uint64_t last_job_ = 0;
  std::shared_ptr<Prediction> prediction_;
  double last_predict_ms_ = 0;
  double select_ms_ = 0;

  // Interaction timings, reported by the probe (docs/performance.md, "The viewer"): from the
  // frame that took a knob change to the first frame on screen that shows its prediction, and
  // the intervals between frames on screen.
  Clock::time_point frame_start_{};
  std::optional<Clock::time_point> change_started_;  // a prediction asked for, not yet shown
  bool change_arrived_ = false;                      // its prediction is drawn this frame
  std::optional<Clock::time_point> last_presented_;
  std::vector<double> change_to_screen_ms_;  // the last kTimingsKept, oldest first
  std::vector<double> frame_interval_ms_;
  std::vector<double> frame_work_ms_;  // frame start → on screen, without the idle wait
  static constexpr size_t kTimingsKept = 240;
  static constexpr double kPlayingFps = 60;

  // Side-by-side comparison: B's model (null = A's), worker and prediction.
  std::shared_ptr<const DiceModel> model_b_;
  PredictWorker worker_b_;
  uint64_t last_job_b_ = 0;
  std::shared_ptr<Prediction> prediction_b_;
  double last_predict_b_ms_ = 0;
  CanvasDrawing canvas_b_;
  int mouse_hover_b_ = -1;
  char compare_field_[512] = {};
  char compare_trace_field_[512] = {};
  char compare_set_field_[512] = {};
  // B from a prediction set: the set, its identity table, the window B shows (−1: none) and,
  // when A's window is not in the set, the line that says so.
  std::shared_ptr<const PredictionSet> set_b_;
  WindowLookup set_b_lookup_;
  int set_b_window_ = -1;
  std::string set_b_spec_;  // what set_b_ was opened from
  std::string compare_note_;

  // Scene editing: the edited window's own scene (none: the sample is the source's).
  std::optional<Scene> edit_scene_;
  int drag_point_ = -1;         // history point under the mouse drag
  bool add_armed_ = false;      // the next drag draws a new neighbour's history
  bool add_dragging_ = false;
  Vec2 add_from_ = Vec2::Zero();
  render::Point add_from_pixel_;
  std::string last_scene_export_;

  CanvasDrawing canvas_;
  render::DrawList canvas_drawn_;  // what the target's canvas layer holds
  double canvas_drawn_scale_ = 0;
  render::Rect canvas_area_;
  bool canvas_ready_ = false;
  int hover_ = -1;        // set by a script: no mouse needed
  int mouse_hover_ = -1;  // under the mouse last frame
  int replay_ = -1;       // NMS replay position (−1: off, show the final selection)
  double play_clock_ = 0;

  std::vector<std::string> messages_;
  std::vector<std::pair<std::string, std::array<double, 4>>> probes_;
  std::string probe_written_;
  std::vector<std::pair<std::string, std::array<double, 4>>> probe_widgets_;  // last frame's
  KnobDrafts drafts_, drafts_b_;
  Panels shown_panels_;
  bool keep_state_knobs_ = false;  // the first model load after --state keeps the state's knobs
  float timeline_height_ = 0;  // the timeline's content height last frame
  const Prediction* attention_for_ = nullptr;
  std::vector<float> attention_;
  std::string attention_error_;
  AttentionOverlay attention_overlay_;  // this frame's, for compose_canvases (const)  // last frame's panels: a tab that just opened is brought forward

  // Failure finder: dice::evaluate on its own thread.
  struct Evaluation {
    std::thread thread;
    std::atomic<int> done{0}, total{0};
    std::atomic<bool> running{false};
    std::atomic<bool> cancel{false};
    std::chrono::steady_clock::time_point started;
    std::mutex mutex;
    std::optional<EvalResult> result;
    std::string error;
    int K = 0;
    uint64_t seed = 0;
    bool on_set = false;      // evaluate_set of set_, not evaluate of a model
    uint64_t generation = 0;  // source_generation_ when it started
  };
  Evaluation eval_;
  std::optional<EvalResult> eval_result_;
  // The failure table's widest agent id and frame, in characters: set with eval_result_ (univ
  // has 24 334 rows, too many to measure every frame).
  size_t eval_agent_chars_ = 1, eval_frame_chars_ = 1;
  std::vector<int> eval_windows_;   // evaluated window → index in windows_ (a set's: its own)
  bool eval_on_set_ = false;        // the shown result is a prediction set's
  std::vector<int> failure_shown_;  // the table's rows in the order last drawn (for the probe)
  int eval_K_ = 0;
  uint64_t eval_seed_ = 0;  // the seed knob the shown result was evaluated with
  bool eval_partial_ = false;
  int evaluations_finished_ = 0;  // for the probe: a test waits for the next one  // the shown result is a cancelled run's (no complete one before)
  // A failure row opens its window with that window's own draw (a seed of its own); the seed
  // knob's value before it is the split's, which evaluations keep using and which comes back
  // when another window opens.
  std::optional<uint64_t> split_seed_;
  int row_window_ = -1;
  int eval_limit_ = 0;
  int eval_stride_ = 1;
  int failures_sort_ = 0;  // 0 regret, 1 oracle rank, 2 minFDE (failure_sort_column)
  std::string eval_note_;  // "cancelled: …"
  bool failures_header_sort_ = false;
  bool failures_table_fresh_ = false;  // a header click overrides the radio buttons

  // Open and export panels' text fields.
  char model_field_[512] = {};
  char scene_field_[512] = {};
  char data_field_[512] = {};
  char trace_field_[512] = {};
  char set_field_[512] = {};
  int agents_scrolled_to_ = -1;
  char agent_query_[128] = {};
  std::string agent_query_applied_;
  std::vector<int> agents_shown_;  // windows_ indices the search keeps, in order
  bool agents_filter_dirty_ = true;
  int source_kind_ = 0;                 // 0 scene file, 1 dataset, 2 trace file, 3 prediction set
  std::string open_fold_, open_split_;  // what the Open button will open
  char export_field_[512] = "out/view";
  std::string last_export_;

  // Script.
  std::vector<std::string> script_;
  size_t script_next_ = 0;
  int frames_ = 0;
  int settle_frames_ = 0;
  std::string pending_screenshot_;
  int screenshot_countdown_ = 0;
  double script_wait_seconds_ = 0;
  bool quit_ = false;
  int exit_code_ = 0;
};

}  // namespace dice::view
