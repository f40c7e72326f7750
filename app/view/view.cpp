// The View: state, layout of the panels, the prediction worker's results, the keyboard and
// the script runner. Panels live in their own files.
#define GLFW_INCLUDE_NONE
#include "app/view/view.h"

#include <cmath>
#include <thread>
#include <GLFW/glfw3.h>
#include <imgui.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <sstream>

#include "app/view/frame_target.h"
#include "core/base/precision.h"
#include "render/image_io.h"

#include <nlohmann/json.hpp>

namespace dice::view {

namespace {

constexpr ImGuiWindowFlags kPanelFlags =
    ImGuiWindowFlags_NoMove | ImGuiWindowFlags_NoResize | ImGuiWindowFlags_NoCollapse |
    ImGuiWindowFlags_NoSavedSettings | ImGuiWindowFlags_NoBringToFrontOnFocus;

std::vector<std::string> words(const std::string& line) {
  std::istringstream in(line);
  std::vector<std::string> out;
  for (std::string w; in >> w;) out.push_back(w);
  return out;
}

bool* layer_flag(Layers& l, const std::string& name) {
  if (name == "lanes" || name == "map") return &l.lanes;
  if (name == "neighbours" || name == "neighbors") return &l.neighbours;
  if (name == "history") return &l.history;
  if (name == "truth" || name == "gt") return &l.truth;
  if (name == "samples") return &l.samples;
  if (name == "kept") return &l.kept;
  if (name == "suppressed") return &l.suppressed;
  if (name == "omega") return &l.omega;
  if (name == "colourbar" || name == "colour_bar" || name == "colorbar") return &l.colour_bar;
  if (name == "legend") return &l.legend;
  if (name == "density") return &l.density;
  if (name == "attention") return &l.attention;
  return nullptr;
}

bool* panel_flag(Panels& p, const std::string& name) {
  if (name == "open") return &p.open;
  if (name == "timeline") return &p.timeline;
  if (name == "scorer") return &p.scorer;
  if (name == "failures") return &p.failures;
  if (name == "export") return &p.export_panel;
  return nullptr;
}

double number(const std::string& text, const std::string& what) {
  try {
    size_t used = 0;
    const double v = std::stod(text, &used);
    if (used == text.size()) return v;
  } catch (const std::exception&) {
  }
  fail(what + ": '" + text + "' is not a number");
}

// The probe's account of a prediction's window and of a set.
nlohmann::json identity(const Prediction* p) {
  if (!p) return nullptr;
  return {
      {"scene", p->sample.scene_name}, {"agent", p->sample.agent_id}, {"frame", p->sample.frame}};
}

nlohmann::json set_json(const PredictionSet* set, const std::string& spec) {
  if (!set) return nullptr;
  return {{"path", spec},
          {"windows", set->windows()},
          {"samples", set->samples()},
          {"steps", set->steps()},
          {"scores", set->has_scores()},
          {"future", set->has_future()},
          {"model", set->model_name()}};
}

}  // namespace

std::vector<std::string> split_script(const std::string& text) {
  std::vector<std::string> out;
  std::string current;
  auto flush = [&] {
    const size_t a = current.find_first_not_of(" \t\r");
    const size_t b = current.find_last_not_of(" \t\r");
    if (a != std::string::npos && current[a] != '#') out.push_back(current.substr(a, b - a + 1));
    current.clear();
  };
  for (char c : text) {
    if (c == ';' || c == '\n')
      flush();
    else
      current += c;
  }
  flush();
  return out;
}

View::View(render::GlContext& context, ViewOptions options)
    : context_(context), renderer_(context), options_(std::move(options)) {
  source_ = options_.source;
  std::snprintf(model_field_, sizeof model_field_, "%s", source_.model_path.c_str());
  std::snprintf(scene_field_, sizeof scene_field_, "%s", source_.scene_path.c_str());
  std::snprintf(data_field_, sizeof data_field_, "%s", source_.data_dir.c_str());
  source_kind_ = source_.scene_path.empty() && !source_.data_dir.empty() ? 1 : 0;
  script_ = options_.script;
  worker_.set_on_done(options_.wake);
  worker_b_.set_on_done(options_.wake);
  if (!options_.state_path.empty()) {
    try {
      state_ = load_state(options_.state_path);
    } catch (const std::exception& e) {
      report(e.what());
    }
  }
  const SourceState restored = state_.source;
  state_.source = SourceState{};
  keep_state_knobs_ = !options_.state_path.empty();
  if (!source_.trace_path.empty()) {
    const std::string trace = source_.trace_path;
    source_.trace_path.clear();
    if (!source_.model_path.empty()) load_model(source_.model_path);  // for a model on side B
    open_trace(trace);
  } else if (!source_.predictions_path.empty()) {
    const std::string set = source_.predictions_path;
    source_.predictions_path.clear();
    if (!source_.model_path.empty()) load_model(source_.model_path);  // for a model on side B
    open_predictions(set, source_.index);
  } else if (restored.recorded && !options_.source_given) {
    load_source_state(restored);
  } else {
    if (!source_.model_path.empty()) load_model(source_.model_path);
    if (model_ && (!source_.scene_path.empty() || !source_.data_dir.empty())) load_source();
  }
  if (!state_.compare.model.empty()) load_compare_model(state_.compare.model);
  if (!state_.compare.trace.empty())
    load_compare_trace(state_.compare.trace);
  else if (!state_.compare.predictions.empty())
    load_compare_predictions(state_.compare.predictions);
  if (state_.compare.on && compare_set_open()) request_compare();  // B: the set's window of A's
}

namespace {
std::string absolute_path(const std::string& path) {
  if (path.empty()) return path;
  std::error_code ec;
  const std::filesystem::path p = std::filesystem::absolute(path, ec);
  return ec ? path : p.lexically_normal().string();
}
}  // namespace

SourceState View::source_state() const {
  SourceState s;
  s.recorded = true;
  // Absolute, so the state reopens the same files from any directory.
  s.trace = absolute_path(source_.trace_path);
  s.predictions = absolute_path_list(source_.predictions_path);
  s.model = absolute_path(source_.model_path);
  s.scene = absolute_path(source_.scene_path);
  s.data_dir = absolute_path(source_.data_dir);
  s.fold = source_.fold;
  s.split = source_.split;
  s.index = source_.index;
  s.agent = source_.agent;
  if (edit_scene_) s.edited_scene = scene_to_json_text(*edit_scene_);
  return s;
}

ViewState View::state_for_saving() const {
  ViewState s = state_;
  s.source = source_state();
  s.compare.predictions = absolute_path_list(s.compare.predictions);
  return s;
}

void View::load_source_state(const SourceState& src) {
  if (!src.recorded) return;
  if (!src.trace.empty()) {
    open_trace(src.trace);
    return;
  }
  if (!src.predictions.empty()) {
    // A model recorded beside a set is side B's (or the next Open's): it comes back too.
    const bool keep_knobs = keep_state_knobs_;  // the state's knobs and step, not the model's
    if (!src.model.empty() && (src.model != absolute_path(source_.model_path) || !model_))
      load_model(src.model);
    keep_state_knobs_ = keep_knobs;
    open_predictions(src.predictions, src.index);
    return;
  }
  if (src.model != absolute_path(source_.model_path) || !model_) load_model(src.model);
  if (!model_) return;
  Source wanted = source_;
  wanted.scene_path = src.scene;
  wanted.data_dir = src.scene.empty() ? src.data_dir : "";
  wanted.fold = src.fold;
  wanted.split = src.split;
  wanted.index = src.index;
  load_source(wanted);
  if (src.edited_scene.empty() || !have_sample_) return;
  try {
    edit_scene_ = parse_scene_json(src.edited_scene, "the view state's edited scene");
    rebuild_edited_sample();
  } catch (const std::exception& e) {
    edit_scene_.reset();
    report(e.what());
    open_window(source_.index);
  }
}

View::~View() {
  eval_.cancel = true;  // quitting must not wait for the rest of a split
  if (eval_.thread.joinable()) eval_.thread.join();
}

void View::report(const std::string& raw) {
  const std::string message = gui_wording(raw);
  std::fprintf(stderr, "dice-view: %s\n", message.c_str());
  // The same problem again (a knob dragged through bad values) is one line, not a stack.
  messages_.erase(std::remove(messages_.begin(), messages_.end(), message), messages_.end());
  messages_.push_back(message);
  if (messages_.size() > 8) messages_.erase(messages_.begin());
}

SelectOptions View::select_options_for(const Knobs& k) {
  SelectOptions so;
  so.selector = parse_selector(k.selector);
  so.K = k.K;
  so.omega = k.omega;
  so.cluster_radius = k.radius;
  so.medoid_temperature = k.medoid_temperature;
  so.distance = TrajDistance::endpoint;
  so.seed = k.seed;
  return so;
}

SelectOptions View::select_options() const { return select_options_for(state_.knobs); }

PredictOptions View::predict_options_for(const Knobs& k, const DiceModel& model) const {
  PredictOptions o;
  o.M = k.M;
  o.sampler = parse_sampler(k.sampler);
  // DDPM walks every step of the schedule; S is only a DDIM knob.
  o.steps = o.sampler == SamplerKind::ddpm ? model.config().H : k.steps;
  o.seed = k.seed;
  o.precision = effective_precision(parse_precision(k.precision, "precision"));
  // Every core: a sample's draw is the same on any thread (the panel export still equals a
  // one-thread `dice render`, byte for byte).
  o.threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  o.record_trace = true;
  o.select = select_options_for(k);
  // K larger than M keeps all M: the knob keeps the user's K for when M grows again.
  o.select.K = std::min(o.select.K, o.M);
  return o;
}

PredictOptions View::predict_options() const {
  if (!model_) fail("no model open");
  return predict_options_for(state_.knobs, *model_);
}

bool set_knob(Knobs& knobs, const std::string& knob, const std::string& value) {
  // A whole number within int's range first: casting a larger double is undefined.
  const auto count = [&](const char* what) {
    const double v = number(value, what);
    if (!(v >= 0 && v <= 1e9) || v != std::floor(v))
      fail(std::string(what) + ": '" + value + "' is not a whole number in range");
    return static_cast<int>(v);
  };
  Knobs k = knobs;
  if (knob == "M")
    k.M = count("M");
  else if (knob == "steps")
    k.steps = count("steps");
  else if (knob == "seed") {
    const double v = number(value, "seed");
    if (!(v >= 0 && v <= 9007199254740992.0) || v != std::floor(v))
      fail("seed: '" + value + "' is not a non-negative whole number");
    k.seed = static_cast<uint64_t>(v);
  } else if (knob == "sampler")
    k.sampler = value;
  else if (knob == "precision")
    k.precision = precision_name(parse_precision(value, "precision"));
  else if (knob == "K")
    k.K = count("K");
  else if (knob == "omega")
    k.omega = number(value, "omega");
  else if (knob == "selector")
    k.selector = value;
  else if (knob == "radius")
    k.radius = number(value, "radius");
  else if (knob == "medoid-temperature")  // 0 = uniform weights
    k.medoid_temperature = number(value, "medoid-temperature");
  else
    fail("no knob '" + knob +
         "' (M, steps, seed, sampler, precision, K, omega, radius, selector, "
         "medoid-temperature)");
  check_knobs(k, "knob");
  knobs = k;
  return knob == "M" || knob == "steps" || knob == "seed" || knob == "sampler" ||
         knob == "precision";
}

void View::apply_loaded_state(const ViewState& with_source) {
  ViewState loaded = with_source;
  loaded.source = SourceState{};
  if (with_source.source.recorded) {
    const SourceState now = source_state();
    const SourceState& want = with_source.source;
    const bool same = now.trace == want.trace && now.predictions == want.predictions &&
                      now.model == want.model && now.scene == want.scene &&
                      (want.scene.empty() ? now.data_dir == want.data_dir &&
                                                now.fold == want.fold && now.split == want.split
                                          : true) &&
                      now.index == want.index && now.edited_scene == want.edited_scene;
    if (!same) {
      state_ = loaded;  // the knobs of the state, for the prediction the new source starts
      load_source_state(want);
      load_compare_model(state_.compare.model);
      load_compare_b_recorded();
      if (state_.compare.on) request_compare();
      return;
    }
  }
  const ViewState before = state_;
  state_ = loaded;
  auto sampler_knobs_differ = [](const Knobs& a, const Knobs& b) {
    return a.M != b.M || a.steps != b.steps || a.seed != b.seed || a.sampler != b.sampler ||
           a.precision != b.precision;
  };
  if (state_.compare.model != before.compare.model) load_compare_model(state_.compare.model);
  const bool b_recorded_changed = state_.compare.trace != before.compare.trace ||
                                  state_.compare.predictions != before.compare.predictions;
  if (b_recorded_changed) load_compare_b_recorded();
  if (sampler_knobs_differ(before.knobs, state_.knobs))
    request_prediction();  // B follows when comparing
  else {
    apply_selection();
    if (state_.compare.on && (!before.compare.on || !prediction_b_ || b_recorded_changed ||
                              state_.compare.model != before.compare.model ||
                              sampler_knobs_differ(before.compare.knobs, state_.compare.knobs)))
      request_compare();
    else
      apply_compare_selection();
  }
}

void View::request_prediction() {
  if (recorded_source()) {  // nothing is sampled again: the recorded samples are selected anew
    apply_selection();
    return;
  }
  if (!model_ || !have_sample_) return;
  PredictJob job;
  try {
    job.options = predict_options();
    validate_options(job.options, model_->config());
  } catch (const std::exception& e) {
    report(e.what());
    return;
  }
  job.model = model_;
  job.sample = sample_;
  job.model_source = source_.model_path;
  job.id = ++last_job_;
  // The input that asked for it was taken at the start of this frame; a later change restarts
  // the clock, as the earlier job's prediction is never shown.
  change_started_ = frame_start_ == Clock::time_point{} ? Clock::now() : frame_start_;
  change_arrived_ = false;
  worker_.submit(std::move(job));
  if (state_.compare.on) request_compare();
}

void View::poll_prediction() {
  std::optional<PredictOutcome> outcome = worker_.take();
  if (!outcome || outcome->id != last_job_) return;  // an older job: its knobs are stale
  if (!outcome->prediction) {
    report(outcome->error);
    return;
  }
  prediction_ = outcome->prediction;
  last_predict_ms_ = outcome->milliseconds;
  change_arrived_ = true;
  const int M = prediction_->options.M;
  if (state_.highlight >= M) state_.highlight = -1;
  if (state_.follow >= M) state_.follow = -1;
  if (replay_ > M) replay_ = M;
  hover_ = -1;
  // K, ω or the selector may have moved while the sampler ran.
  SelectOptions want = select_options();
  want.K = std::min(want.K, M);
  const SelectOptions& got = prediction_->options.select;
  if (want.K != got.K || want.omega != got.omega || want.selector != got.selector ||
      want.cluster_radius != got.cluster_radius ||
      want.medoid_temperature != got.medoid_temperature)
    apply_selection();
}

void View::apply_selection() {
  if (!prediction_) return;
  const auto start = std::chrono::steady_clock::now();
  try {
    SelectOptions so = select_options();
    so.K = std::min(so.K, prediction_->options.M);
    reselect(*prediction_, so);
  } catch (const std::exception& e) {
    report(e.what());
  }
  select_ms_ =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
}

void View::frame(double seconds_since_last) {
  frame_start_ = Clock::now();
  ++frames_;
  poll_prediction();
  poll_compare();
  poll_evaluation();
  advance_playback(seconds_since_last);
  menu_bar();
  layout_and_draw_panels();
  messages_window();
  run_script();
}

void View::key_event(const KeyEvent& e) {
  // Typing into a field is not a shortcut.
  if (ImGui::GetCurrentContext() && ImGui::GetIO().WantTextInput) return;
  if (e.mods & GLFW_MOD_CONTROL) {
    if (e.key == GLFW_KEY_Q) quit_ = true;
    if (e.key == GLFW_KEY_S && !e.repeat) {
      const std::string path = options_.save_state_path.empty()
                                   ? std::string(export_field_) + ".state.json"
                                   : options_.save_state_path;
      try {
        save_state(state_for_saving(), path);
        last_export_ = "wrote " + path;
      } catch (const std::exception& ex) {
        report(ex.what());
      }
    }
    return;
  }
  if (e.mods & (GLFW_MOD_ALT | GLFW_MOD_SUPER)) return;
  // Toggles ignore the OS's auto-repeat: holding X must not flicker x̂0 on and off.
  const bool first = !e.repeat;
  switch (e.key) {
    case GLFW_KEY_SPACE:
      if (first) state_.playing = !state_.playing;
      break;
    case GLFW_KEY_LEFT:
      step_by(-1);
      break;
    case GLFW_KEY_RIGHT:
      step_by(+1);
      break;
    case GLFW_KEY_HOME:
      state_.position = 0;
      break;
    case GLFW_KEY_END:
      state_.position = -1;
      break;
    case GLFW_KEY_UP:
    case GLFW_KEY_DOWN: {
      // ↑/↓ walk the agent list as shown (the search may hide windows).
      refilter_agents();
      const std::vector<int>& shown = agents_shown_;
      if (shown.empty()) break;
      const auto at = std::find(shown.begin(), shown.end(), source_.index);
      int i = at == shown.end() ? -1 : static_cast<int>(at - shown.begin());
      i = e.key == GLFW_KEY_UP ? (i < 0 ? 0 : i - 1) : i + 1;
      if (i >= 0 && i < static_cast<int>(shown.size()) && shown[i] != source_.index)
        open_window(shown[i]);
      break;
    }
    case GLFW_KEY_X:
      if (first) state_.x0 = !state_.x0;
      break;
    case GLFW_KEY_G:
      if (first) state_.ghost = !state_.ghost;
      break;
    case GLFW_KEY_D:
      if (first) state_.layers.density = !state_.layers.density;
      break;
    case GLFW_KEY_F:
      state_.camera.fit = true;
      break;
    case GLFW_KEY_E:
      if (first) state_.edit = !state_.edit;
      break;
    case GLFW_KEY_ESCAPE:
      add_armed_ = add_dragging_ = false;
      if (state_.highlight >= 0 && first) state_.highlight = -1;
      break;
    default:
      break;
  }
}

double View::idle_wait_seconds(bool hidden) const {
  const bool script_left = script_next_ < script_.size() || !pending_screenshot_.empty();
  if (quit_) return 0;
  // A script waiting for a prediction or evaluation needs no frames meanwhile: drawn at full
  // speed on a software rasteriser they took the cores from the work it waits for.
  if (script_left && pending_screenshot_.empty() && settle_frames_ == 0 &&
      (worker_.busy() || worker_b_.busy() || evaluating()))
    return 0.05;
  if (script_left) return 0;
  if (!hidden && settle_frames_ > 0) return 0;
  if (!hidden && state_.playing) {
    // 60 frames a second is smooth; faster only burns the cores the sampler needs.
    const double since = std::chrono::duration<double>(Clock::now() - frame_start_).count();
    return std::max(0.0, 1.0 / kPlayingFps - since);
  }
  // The workers wake the loop when they finish; the short wait keeps the evaluation's progress
  // bar moving. A prediction shows no progress, and frames drawn meanwhile take the cores it
  // runs on.
  if (evaluating()) return hidden ? 0.5 : 0.1;
  if (worker_.busy() || worker_b_.busy()) return 1.0;
  // A text cursor blinks at ImGui's 0.4 s period.
  if (!hidden && ImGui::GetCurrentContext() && ImGui::GetIO().WantTextInput) return 0.4;
  return 5.0;
}

void View::save_on_exit() {
  if (options_.save_state_path.empty()) return;
  try {
    save_state(state_for_saving(), options_.save_state_path);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "dice-view: %s\n", e.what());
    exit_code_ = 1;
  }
}

void View::probe(const std::string& name) {
  if (options_.probe_path.empty()) return;
  const ImVec2 a = ImGui::GetItemRectMin(), b = ImGui::GetItemRectMax();
  probe_rect(name, a.x, a.y, b.x, b.y);
}

void View::probe_rect(const std::string& name, double x0, double y0, double x1, double y1) {
  if (options_.probe_path.empty()) return;
  probes_.push_back({name, {x0, y0, x1, y1}});
}

void View::write_probe() {
  if (options_.probe_path.empty()) return;
  nlohmann::json j;
  // Called again once the frame is on screen, with no widgets of its own: keep the frame's.
  if (!probes_.empty()) probe_widgets_.swap(probes_);
  probes_.clear();
  nlohmann::json widgets = nlohmann::json::object();
  for (const auto& [name, r] : probe_widgets_) widgets[name] = {r[0], r[1], r[2], r[3]};
  j["widgets"] = widgets;
  j["state"] = state_to_json(state_for_saving());
  j["status"] = {
      {"prediction", prediction_ != nullptr},
      {"predicting", worker_.busy() || worker_b_.busy()},
      {"evaluating", evaluating()},
      {"evaluated_agents", eval_result_ ? eval_result_->agents : 0},
      {"evaluation_done", eval_.done.load()},
      {"eval_limit", eval_limit_},
      {"eval_seed", eval_seed_},
      {"eval_partial", eval_partial_},
      {"evaluations_finished", evaluations_finished_},
      {"frame", frames_},
      {"windows", window_count()},
      {"source_kind", source_kind_name()},
      {"window", prediction_ ? source_.index : -1},
      {"window_identity", identity(prediction_.get())},
      {"set", set_json(set_.get(), source_.predictions_path)},
      {"failures", failures_json()},
      {"compare", compare_json()},
      {"M", prediction_ ? prediction_->options.M : 0},
      {"K", prediction_ ? static_cast<int>(prediction_->selection.kept.size()) : 0},
      {"precision", prediction_ ? precision_name(prediction_->options.precision) : ""},
      {"selector", prediction_ ? selector_name(prediction_->options.select.selector) : ""},
      {"medoid_temperature", prediction_ ? prediction_->options.select.medoid_temperature : 0.0},
      {"bf16_available", bf16_available()},
      {"text_input", ImGui::GetIO().WantTextInput},
      {"trace", trace_open()},
      {"fields",
       {{"model", model_field_},
        {"scene", scene_field_},
        {"data", data_field_},
        {"trace", trace_field_},
        {"set", set_field_},
        {"kind", source_kind_}}},
      {"steps", prediction_ ? prediction_->sampling.steps.size() : 0},
      {"model_free", prediction_ && prediction_->model_free},
      {"messages", messages_}};
  j["timing"] = {{"predict_ms", last_predict_ms_},
                 {"select_ms", select_ms_},
                 {"change_to_screen_ms", change_to_screen_ms_},
                 {"frame_interval_ms", frame_interval_ms_},
                 {"frame_work_ms", frame_work_ms_}};
  const std::string text = j.dump(1, ' ', false, nlohmann::json::error_handler_t::replace) + "\n";
  if (text == probe_written_) return;
  try {
    write_file_atomic(options_.probe_path, text);
    probe_written_ = text;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "dice-view: --probe: %s\n", e.what());
  }
}

nlohmann::json View::failures_json() const {
  nlohmann::json rows = nlohmann::json::array();
  if (eval_result_) {
    // The first rows as the table shows them (its sort), enough for a test to check the order.
    const std::vector<AgentEval>& all = eval_result_->per_agent;
    for (size_t r = 0; r < failure_shown_.size() && r < 20; ++r) {
      const int i = failure_shown_[r];
      if (i < 0 || i >= static_cast<int>(all.size())) continue;
      const AgentEval& a = all[i];
      rows.push_back({{"window", failure_window(a)},
                      {"scene", a.scene},
                      {"agent", a.agent},
                      {"frame", a.frame},
                      {"min_fde", failure_value(a, 3)},
                      {"regret", failure_value(a, 5)},
                      {"oracle_rank", a.oracle_rank}});
    }
  }
  return {{"rows", eval_result_ ? eval_result_->per_agent.size() : 0},
          {"source", !eval_result_  ? ""
                     : eval_on_set_ ? "set"
                                    : "model"},
          {"sort", failures_header_sort_ ? "header" : failure_sort_name(failures_sort_)},
          {"shown", rows}};
}

nlohmann::json View::compare_json() const {
  const Compare& c = state_.compare;
  const char* b = !c.trace.empty()         ? "trace"
                  : !c.predictions.empty() ? "set"
                  : !c.model.empty()       ? "model"
                                           : "A's model";
  return {{"on", c.on},
          {"comparing", comparing()},
          {"b_source", b},
          {"b_window", compare_set_open() ? set_b_window_ : -1},
          {"b_identity", identity(prediction_b_.get())},
          {"b_note", compare_note_},
          {"b_model_free", prediction_b_ && prediction_b_->model_free},
          {"b_steps", prediction_b_ ? prediction_b_->sampling.steps.size() : 0},
          {"b_position", comparing() ? compare_position() : -1},
          {"b_set", set_json(set_b_.get(), c.predictions)}};
}

void View::background_tick() {
  poll_prediction();
  poll_compare();
  poll_evaluation();
}

void View::menu_bar() {
  if (!ImGui::BeginMainMenuBar()) return;
  const bool panels_menu = ImGui::BeginMenu("Panels");
  probe("menu.Panels");
  if (panels_menu) {
    ImGui::MenuItem("Open, knobs, layers", nullptr, &state_.panels.open);
    ImGui::MenuItem("Timeline", nullptr, &state_.panels.timeline);
    ImGui::MenuItem("Scorer", nullptr, &state_.panels.scorer);
    probe("menu.Panels.Scorer");
    ImGui::MenuItem("Failure finder", nullptr, &state_.panels.failures);
    probe("menu.Panels.Failure finder");
    ImGui::MenuItem("Export", nullptr, &state_.panels.export_panel);
    probe("menu.Panels.Export");
    ImGui::EndMenu();
  }
  if (ImGui::BeginMenu("View")) {
    if (ImGui::MenuItem("World frame", nullptr, state_.camera.frame == "world")) {
      state_.camera.frame = "world";
      state_.camera.fit = true;
    }
    if (ImGui::MenuItem("Agent frame", nullptr, state_.camera.frame == "agent")) {
      state_.camera.frame = "agent";
      state_.camera.fit = true;
    }
    ImGui::MenuItem("Fit to prediction", "F", &state_.camera.fit);
    ImGui::MenuItem("Colour by score", nullptr, &state_.colour_by_score);
    ImGui::EndMenu();
  }
  ImGui::Separator();
  if (prediction_) {
    ImGui::TextUnformatted(render::prediction_caption(*prediction_).c_str());
    ImGui::Separator();
    ImGui::TextUnformatted(render::metrics_caption(*prediction_).c_str());
    ImGui::Separator();
    if (trace_open())
      ImGui::Text("trace, no model · select %.2f ms", select_ms_);
    else if (set_open())
      ImGui::Text("prediction set, no model · select %.2f ms", select_ms_);
    else
      ImGui::Text("predict %.0f ms · select %.2f ms", last_predict_ms_, select_ms_);
  } else if (!model_) {
    ImGui::TextUnformatted("no model: open one in the left panel");
  }
  if (comparing()) {
    ImGui::Separator();
    ImGui::TextUnformatted(("B: " + render::metrics_caption(*prediction_b_)).c_str());
  } else if (state_.compare.on && !compare_note_.empty()) {
    ImGui::Separator();
    ImGui::TextColored(ImVec4(0.85f, 0.37f, 0.0f, 1), "B: %s", compare_note_.c_str());
  }
  if (worker_.busy() || worker_b_.busy()) {
    ImGui::Separator();
    ImGui::TextColored(ImVec4(0.85f, 0.37f, 0.0f, 1), "predicting…");
  }
  ImGui::EndMainMenuBar();
}

void View::layout_and_draw_panels() {
  const ImGuiIO& io = ImGui::GetIO();
  const float W = io.DisplaySize.x, H = io.DisplaySize.y;
  const float top = ImGui::GetFrameHeight();
  const Panels& p = state_.panels;
  const float left_w = p.open ? std::min(340.f * static_cast<float>(ui_scale), 0.3f * W) : 0;
  const int right_count = p.scorer + p.failures + p.export_panel;
  const float right_w = right_count ? std::min(460.f * static_cast<float>(ui_scale), 0.34f * W) : 0;
  // The timeline is as tall as its rows (they wrap in a narrow window), measured last frame.
  const float bottom_h =
      p.timeline ? std::clamp(timeline_height_, 122.f * static_cast<float>(ui_scale), 0.4f * H) : 0;
  const float middle_w = std::max(64.f, W - left_w - right_w);

  auto place = [&](float x, float y, float w, float h) {
    ImGui::SetNextWindowPos(ImVec2(x, y), ImGuiCond_Always);
    ImGui::SetNextWindowSize(ImVec2(w, h), ImGuiCond_Always);
  };
  if (p.open) {
    place(0, top, left_w, H - top);
    if (ImGui::Begin("Open", nullptr, kPanelFlags)) open_panel();
    ImGui::End();
  }
  if (p.timeline) {
    place(left_w, H - bottom_h, middle_w, bottom_h);
    if (ImGui::Begin("Timeline", nullptr, kPanelFlags)) timeline_panel();
    ImGui::End();
  }
  if (right_count) {
    // One column of tabs: each panel gets the whole height, so the scorer's scatter and table
    // stay usable with the failure finder and export open. A panel just opened comes forward.
    place(W - right_w, top, right_w, H - top);
    if (ImGui::Begin("Inspect", nullptr, kPanelFlags | ImGuiWindowFlags_NoTitleBar)) {
      if (ImGui::BeginTabBar("##inspect tabs")) {
        auto tab = [&](const char* name, bool open, bool was_open, auto&& draw) {
          if (!open) return;
          const ImGuiTabItemFlags f = was_open ? 0 : ImGuiTabItemFlags_SetSelected;
          const bool selected = ImGui::BeginTabItem(name, nullptr, f);
          probe(std::string("tab.") + name);
          if (selected) {
            draw();
            ImGui::EndTabItem();
          }
        };
        tab("Scorer", p.scorer, shown_panels_.scorer, [&] { scorer_panel(); });
        tab("Failure finder", p.failures, shown_panels_.failures, [&] { failures_panel(); });
        tab("Export", p.export_panel, shown_panels_.export_panel, [&] { export_panel(); });
        ImGui::EndTabBar();
      }
    }
    ImGui::End();
  }
  shown_panels_ = p;
  canvas_panel({left_w, top, middle_w, std::max(64.f, H - top - bottom_h)});
}

void View::messages_window() {
  if (messages_.empty()) return;
  const ImGuiIO& io = ImGui::GetIO();
  ImGui::SetNextWindowPos(ImVec2(io.DisplaySize.x * 0.5f, io.DisplaySize.y * 0.35f),
                          ImGuiCond_Always, ImVec2(0.5f, 0.5f));
  ImGui::SetNextWindowSizeConstraints(ImVec2(360 * static_cast<float>(ui_scale), 0),
                                      ImVec2(io.DisplaySize.x * 0.8f, io.DisplaySize.y * 0.6f));
  ImGui::Begin("Problem", nullptr,
               ImGuiWindowFlags_AlwaysAutoResize | ImGuiWindowFlags_NoCollapse |
                   ImGuiWindowFlags_NoSavedSettings);
  ImGui::PushTextWrapPos(io.DisplaySize.x * 0.75f);
  // The newest first: it is the one the user just caused.
  for (auto it = messages_.rbegin(); it != messages_.rend(); ++it) {
    ImGui::TextColored(ImVec4(0.75f, 0.15f, 0.1f, 1), "•");
    ImGui::SameLine();
    ImGui::TextUnformatted(it->c_str());
  }
  ImGui::PopTextWrapPos();
  if (ImGui::Button("Dismiss")) messages_.clear();
  ImGui::End();
}

void View::draw_canvas(FrameTarget& target, double device_scale, int framebuffer_width,
                       int framebuffer_height) {
  if (!canvas_ready_) {
    target.clear_canvas();
    return;
  }
  if (target.canvas_valid() && canvas_drawn_scale_ == device_scale && canvas_.list == canvas_drawn_)
    return;
  try {
    target.begin_canvas();
    renderer_.draw(canvas_.list, device_scale, framebuffer_width, framebuffer_height);
    target.end_canvas();
    canvas_drawn_ = canvas_.list;
    canvas_drawn_scale_ = device_scale;
  } catch (const std::exception& e) {
    canvas_ready_ = false;
    target.clear_canvas();
    report(std::string("drawing the canvas: ") + e.what());
  }
}

namespace {

void keep_last(std::vector<double>& values, double value, size_t kept) {
  if (values.size() >= kept)
    values.erase(values.begin(), values.begin() + (values.size() - kept + 1));
  values.push_back(value);
}

double milliseconds_between(View::Clock::time_point a, View::Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

}  // namespace

void View::presented() {
  const Clock::time_point now = Clock::now();
  if (last_presented_)
    keep_last(frame_interval_ms_, milliseconds_between(*last_presented_, now), kTimingsKept);
  keep_last(frame_work_ms_, milliseconds_between(frame_start_, now), kTimingsKept);
  last_presented_ = now;
  const bool arrived = change_arrived_ && change_started_;
  if (arrived) {
    keep_last(change_to_screen_ms_, milliseconds_between(*change_started_, now), kTimingsKept);
    change_started_.reset();
    change_arrived_ = false;
    write_probe();  // the loop may now sleep: the figure must not wait for the next frame
  }
}

void View::after_frame(const FrameTarget& target) {
  write_probe();
  if (pending_screenshot_.empty()) return;
  // Tables and auto-sized windows that appeared with the last command settle over a few
  // frames; capture once they have.
  if (screenshot_countdown_-- > 0) return;
  const std::string path = pending_screenshot_;
  pending_screenshot_.clear();
  try {
    render::write_png(target.read(), path);
    std::printf("dice-view: wrote %s\n", path.c_str());
    std::fflush(stdout);
  } catch (const std::exception& e) {
    report(e.what());
    exit_code_ = 1;
    quit_ = true;
  }
}

void View::run_script() {
  if (script_next_ >= script_.size()) return;
  // ImGui windows measure themselves on their first frame: start once the layout is settled.
  if (frames_ < 3) return;
  if (settle_frames_ > 0) {
    --settle_frames_;
    return;
  }
  if (!pending_screenshot_.empty()) return;
  if (worker_.busy() || worker_b_.busy() || evaluating()) {
    script_wait_seconds_ += ImGui::GetIO().DeltaTime;
    if (script_wait_seconds_ > 600) {
      report("script: gave up waiting for the prediction or evaluation after 600 s");
      exit_code_ = 3;
      quit_ = true;
    }
    return;
  }
  script_wait_seconds_ = 0;
  const std::string line = script_[script_next_++];
  std::printf("dice-view: script: %s\n", line.c_str());
  std::fflush(stdout);
  try {
    script_command(line);
  } catch (const std::exception& e) {
    report("script: '" + line + "': " + e.what());
    exit_code_ = 2;
    quit_ = true;
  }
  // Two frames after every command, so what it changed has been laid out before the next.
  settle_frames_ = std::max(settle_frames_, 2);
}

bool View::script_command(const std::string& line) {
  const std::vector<std::string> w = words(line);
  if (w.empty()) return true;
  const std::string& cmd = w[0];
  auto arg = [&](size_t i) -> const std::string& {
    if (i >= w.size()) fail("missing argument " + std::to_string(i));
    return w[i];
  };
  if (cmd == "quit" || cmd == "exit") {
    quit_ = true;
  } else if (cmd == "screenshot") {
    pending_screenshot_ = arg(1);
    screenshot_countdown_ = 3;
  } else if (cmd == "step") {
    const std::string& s = arg(1);
    if (!prediction_) fail("no prediction yet");
    if (s == "scored")
      state_.position = scored_position(*prediction_);
    else if (s == "selected" || s == "end")
      state_.position = selected_position(*prediction_);
    else if (s == "home")
      state_.position = 0;
    else if (s[0] == '+' || s[0] == '-')
      step_by(static_cast<int>(number(s, "step")));
    else {
      const int v = static_cast<int>(number(s, "step"));
      if (v < 0 || v >= timeline_length(*prediction_))
        fail("step " + s + " is outside 0 … " + std::to_string(timeline_length(*prediction_) - 1));
      state_.position = v;
    }
    state_.playing = false;
  } else if (cmd == "toggle") {
    const std::string& what = arg(1);
    if (what == "x0")
      state_.x0 = !state_.x0;
    else if (what == "ghost")
      state_.ghost = !state_.ghost;
    else if (what == "play")
      state_.playing = !state_.playing;
    else if (what == "loop")
      state_.loop = !state_.loop;
    else if (what == "edit")
      state_.edit = !state_.edit;
    else if (what == "colour" || what == "color")
      state_.colour_by_score = !state_.colour_by_score;
    else if (bool* layer = layer_flag(state_.layers, what))
      *layer = !*layer;
    else if (bool* panel = panel_flag(state_.panels, what))
      *panel = !*panel;
    else
      fail("nothing called '" + what + "' to toggle");
  } else if (cmd == "layer") {
    bool* layer = layer_flag(state_.layers, arg(1));
    if (!layer) fail("no layer '" + arg(1) + "'");
    *layer = arg(2) == "on";
  } else if (cmd == "panel" || cmd == "hide") {
    bool* panel = panel_flag(state_.panels, arg(1));
    if (!panel) fail("no panel '" + arg(1) + "' (open, timeline, scorer, failures, export)");
    *panel = cmd == "panel";
  } else if (cmd == "view") {
    if (arg(1) != "world" && arg(1) != "agent") fail("view world | agent");
    state_.camera.frame = arg(1);
    state_.camera.fit = true;
  } else if (cmd == "fit") {
    state_.camera.fit = true;
  } else if (cmd == "zoom") {
    state_.camera.centre_x = canvas_.fitted_centre.x;
    state_.camera.centre_y = canvas_.fitted_centre.y;
    if (state_.camera.fit) state_.camera.pixels_per_metre = canvas_.fitted_pixels_per_metre;
    state_.camera.fit = false;
    state_.camera.pixels_per_metre *= number(arg(1), "zoom");
  } else if (cmd == "set") {
    if (set_knob(state_.knobs, arg(1), arg(2)))
      request_prediction();
    else
      apply_selection();
  } else if (cmd == "edit-point") {
    move_history_point(static_cast<int>(number(arg(1), "edit-point")),
                       Vec2(number(arg(2), "x"), number(arg(3), "y")));
  } else if (cmd == "add-neighbour" || cmd == "add-neighbor") {
    add_neighbour(Vec2(number(arg(1), "x0"), number(arg(2), "y0")),
                  Vec2(number(arg(3), "x1"), number(arg(4), "y1")));
  } else if (cmd == "remove-neighbour" || cmd == "remove-neighbor") {
    remove_neighbour(static_cast<int64_t>(number(arg(1), "remove-neighbour")));
  } else if (cmd == "reset-scene") {
    reset_edits();
  } else if (cmd == "compare") {
    if (arg(1) != "on" && arg(1) != "off") fail("compare on | off");
    state_.compare.on = arg(1) == "on";
    if (state_.compare.on) request_compare();
  } else if (cmd == "compare-model") {
    state_.compare.model = arg(1) == "same" ? "" : arg(1);
    load_compare_model(state_.compare.model);
    if (state_.compare.on) request_compare();
  } else if (cmd == "compare-trace") {
    load_compare_trace(arg(1) == "off" ? "" : arg(1));
    if (state_.compare.on) request_compare();
  } else if (cmd == "compare-predictions") {
    load_compare_predictions(arg(1) == "off" ? "" : arg(1));
    if (state_.compare.on) request_compare();
  } else if (cmd == "compare-set") {
    if (set_knob(state_.compare.knobs, arg(1), arg(2)))
      request_compare();
    else
      apply_compare_selection();
  } else if (cmd == "follow" || cmd == "highlight" || cmd == "hover") {
    const int j = w.size() > 1 && w[1] != "off" ? static_cast<int>(number(w[1], cmd)) : -1;
    if (prediction_ && j >= prediction_->options.M) fail("no sample " + w[1]);
    if (cmd == "follow")
      state_.follow = j;
    else if (cmd == "highlight")
      state_.highlight = j;
    else
      hover_ = j;
  } else if (cmd == "replay") {
    replay_ = arg(1) == "off" ? -1 : static_cast<int>(number(arg(1), "replay"));
    if (prediction_) {
      replay_ = std::min(replay_, prediction_->options.M);
      state_.position = selected_position(*prediction_);
    }
  } else if (cmd == "agent") {
    const int i = static_cast<int>(number(arg(1), "agent"));
    if (i < 0 || i >= window_count())
      fail("no sample " + arg(1) + " (" + std::to_string(window_count()) + " windows)");
    open_window(i);
  } else if (cmd == "evaluate") {
    for (size_t i = 1; i + 1 < w.size(); i += 2) {
      if (w[i] == "limit")
        eval_limit_ = static_cast<int>(number(w[i + 1], "limit"));
      else if (w[i] == "stride")
        eval_stride_ = static_cast<int>(number(w[i + 1], "stride"));
      else if (w[i] == "sort") {
        const std::string& by = w[i + 1];
        failures_sort_ = by == "regret" ? 0 : by == "oracle-rank" ? 1 : by == "minfde" ? 2 : -1;
        if (failures_sort_ < 0) {
          failures_sort_ = 0;
          fail("evaluate sort regret | oracle-rank | minfde");
        }
        failures_header_sort_ = false;
      } else
        fail("evaluate [limit N] [stride S] [sort regret|oracle-rank|minfde]");
    }
    refresh_failure_order();
    state_.panels.failures = true;
    start_evaluation();
  } else if (cmd == "export") {
    const std::string& kind = arg(1);
    const std::string& path = arg(2);
    if (kind == "png")
      export_view_png(path);
    else if (kind == "svg")
      export_view_svg(path);
    else if (kind == "panel")
      export_panel_figure(path);
    else if (kind == "trace")
      export_trace(path);
    else if (kind == "video")
      export_video(path);
    else if (kind == "state")
      save_state(state_for_saving(), path);
    else if (kind == "scene")
      export_scene(path);
    else
      fail("export png | svg | panel | trace | video | state | scene FILE");
  } else if (cmd == "save-state") {
    save_state(state_for_saving(), arg(1));
  } else if (cmd == "load-state") {
    apply_loaded_state(load_state(arg(1)));
  } else if (cmd == "open-trace") {
    open_trace(arg(1));
  } else if (cmd == "open-predictions") {
    open_predictions(arg(1));
  } else if (cmd == "failure-row") {
    // The table's row N as shown (0 = the worst by the current sort) opens, as its click does.
    const int n = static_cast<int>(number(arg(1), "failure-row"));
    if (!eval_result_ || n < 0 || n >= static_cast<int>(failure_shown_.size()))
      fail("no failure row " + arg(1) + " (evaluate first; " +
           std::to_string(failure_shown_.size()) + " rows)");
    open_failure_row(eval_result_->per_agent[failure_shown_[n]]);
  } else if (cmd == "open-model") {
    // A trace or a set stays the source: the model is then side B's (or the next Open's).
    if (load_model(arg(1)) && !recorded_source()) load_source();
  } else if (cmd == "open-scene") {
    Source wanted = source_;
    wanted.scene_path = arg(1);
    wanted.data_dir.clear();
    wanted.index = 0;
    load_source(wanted);
  } else if (cmd == "open-data") {
    Source wanted = source_;
    wanted.scene_path.clear();
    wanted.data_dir = arg(1);
    wanted.fold = arg(2);
    wanted.split = w.size() > 3 ? w[3] : "test";
    wanted.index = 0;
    load_source(wanted);
  } else if (cmd == "colour-scale" || cmd == "color-scale") {
    state_.colour_scale = colour_scale_name(parse_colour_scale(arg(1)));  // refuses unknown names
  } else if (cmd == "density") {
    if (arg(1) == "off") {
      state_.layers.density = false;
    } else if (arg(1) == "endpoints" || arg(1) == "samples") {
      state_.layers.density = true;
      state_.density_of = arg(1);
    } else {
      fail("density endpoints | samples | off");
    }
  } else if (cmd == "wait") {
    settle_frames_ = static_cast<int>(number(arg(1), "wait"));
    return false;
  } else {
    fail(
        "unknown command (quit, screenshot, step, toggle, layer, panel, hide, view, fit, zoom, "
        "set, edit-point, add-neighbour, remove-neighbour, reset-scene, compare, compare-model, "
        "compare-trace, compare-predictions, "
        "compare-set, follow, highlight, hover, replay, agent, colour-scale, density, "
        "evaluate, failure-row, export, save-state, load-state, open-model, open-scene, open-data, "
        "open-trace, open-predictions, wait)");
  }
  return true;
}

}  // namespace dice::view
