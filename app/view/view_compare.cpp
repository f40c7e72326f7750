// Compare: a second prediction B of the same agent — another model, the same model with other
// knobs, a trace, or a prediction set's window of the same (scene, agent, frame) — drawn beside
// A, locked to A's timeline position and camera. B has its own worker so A's knobs stay
// responsive; the scorer panel, failure finder and NMS replay stay A's.
#include <imgui.h>

#include <algorithm>

#include <cmath>
#include <cstdio>
#include <filesystem>

#include "app/view/view.h"
#include "core/io/trace_io.h"

namespace dice::view {

int matching_position(const Prediction& a, int position_a, const Prediction& b) {
  const int Sa = static_cast<int>(a.sampling.steps.size());
  const int Sb = static_cast<int>(b.sampling.steps.size());
  const int pos = position_a < 0 ? Sa + 1 : std::min(position_a, Sa + 1);
  // Named positions, recorded steps (by index) and a side with no steps.
  if (pos >= Sa || Sb == 0 || a.model_free || b.model_free)
    return position_by_index(Sa, position_a, Sb);
  // Different step counts (or schedules) meet at the same noise level.
  const double level = a.sampling.steps[pos].alpha_bar;
  int best = 0;
  for (int k = 1; k < Sb; ++k)
    if (std::abs(b.sampling.steps[k].alpha_bar - level) <
        std::abs(b.sampling.steps[best].alpha_bar - level))
      best = k;
  return best;
}

int View::compare_position() const {
  if (!prediction_ || !prediction_b_) return -1;
  return matching_position(*prediction_, state_.position, *prediction_b_);
}

void View::load_compare_model(const std::string& path) {
  if (path.empty()) {
    model_b_.reset();
    compare_field_[0] = '\0';
    return;
  }
  try {
    model_b_ = std::make_shared<const DiceModel>(DiceModel::load(path));
    std::snprintf(compare_field_, sizeof compare_field_, "%s", path.c_str());
  } catch (const std::exception& e) {
    report("compare: " + std::string(e.what()));
    model_b_.reset();
    state_.compare.model.clear();
  }
}

const AgentSample* View::compare_sample() const {
  if (recorded_source()) return prediction_ ? &prediction_->sample : nullptr;
  return have_sample_ ? &sample_ : nullptr;
}

void View::load_compare_trace(const std::string& path) {
  if (path.empty()) {
    state_.compare.trace.clear();
    compare_trace_field_[0] = '\0';
    prediction_b_.reset();
    return;
  }
  try {
    prediction_b_ = std::make_shared<Prediction>(read_trace(path));
    ++last_job_b_;  // a prediction of B still running must not replace the trace
    state_.compare.trace = path;
    // A trace replaces a set on side B.
    state_.compare.predictions.clear();
    compare_set_field_[0] = '\0';
    set_b_.reset();
    set_b_spec_.clear();
    set_b_lookup_ = WindowLookup{};
    set_b_window_ = -1;
    compare_note_.clear();
    std::snprintf(compare_trace_field_, sizeof compare_trace_field_, "%s", path.c_str());
    mouse_hover_b_ = -1;
    state_.compare.knobs.M = prediction_b_->options.M;
    set_selection_knobs(state_.compare.knobs, prediction_b_->options.select);
  } catch (const std::exception& e) {
    report("compare: " + std::string(e.what()));  // B stays what it was
  }
}

void View::load_compare_predictions(const std::string& spec) {
  if (spec.empty()) {
    state_.compare.predictions.clear();
    compare_set_field_[0] = '\0';
    set_b_spec_.clear();
    set_b_lookup_ = WindowLookup{};
    set_b_window_ = -1;
    compare_note_.clear();
    if (set_b_) prediction_b_.reset();  // B was the set's window (a trace on B stays)
    set_b_.reset();
    return;
  }
  std::shared_ptr<const PredictionSet> set;
  try {
    set = std::make_shared<const PredictionSet>(PredictionSet::open(prediction_set_paths(spec)));
  } catch (const std::exception& e) {
    report("compare: " + std::string(e.what()));  // B stays what it was
    std::snprintf(compare_set_field_, sizeof compare_set_field_, "%s", spec.c_str());
    if (state_.compare.predictions == spec) state_.compare.predictions = set_b_spec_;
    return;
  }
  ++last_job_b_;  // a prediction of B still running must not replace the set's window
  set_b_ = std::move(set);
  set_b_spec_ = spec;
  {
    const PredictionSet& s = *set_b_;
    set_b_lookup_.build(static_cast<int>(s.windows()), [&s](int i) {
      return WindowFields{i, s.scene(i), s.agent(i), s.frame(i)};
    });
  }
  set_b_window_ = -1;
  compare_note_.clear();
  prediction_b_.reset();
  mouse_hover_b_ = -1;
  state_.compare.predictions = spec;
  state_.compare.trace.clear();  // a set replaces a trace on side B
  compare_trace_field_[0] = '\0';
  std::snprintf(compare_set_field_, sizeof compare_set_field_, "%s", spec.c_str());
  fit_knobs_to_set(state_.compare.knobs, *set_b_);
}

void View::load_compare_b_recorded() {
  const Compare& c = state_.compare;
  if (!c.trace.empty()) {
    load_compare_trace(c.trace);
  } else if (!c.predictions.empty()) {
    if (!set_b_ || c.predictions != set_b_spec_) load_compare_predictions(c.predictions);
  } else if (set_b_) {
    load_compare_predictions("");
  }
}

void View::show_compare_set_window() {
  ++last_job_b_;  // B is the set's: a model's prediction of B still running must not replace it
  const AgentSample* a = compare_sample();
  const auto none = [&](const std::string& note) {
    prediction_b_.reset();
    set_b_window_ = -1;
    compare_note_ = note;
    mouse_hover_b_ = -1;
  };
  if (!a) {
    none("A shows no window yet");
    return;
  }
  const int i = set_b_lookup_.find(a->scene_name, a->agent_id, a->frame);
  if (i < 0) {
    none("the set has no window of scene " + a->scene_name + ", agent " +
         std::to_string(a->agent_id) + ", frame " + std::to_string(a->frame));
    return;
  }
  if (i == set_b_window_ && prediction_b_) {  // the same window: only the selection may differ
    apply_compare_selection();
    return;
  }
  try {
    SelectOptions so = select_options_for(state_.compare.knobs);
    so.K = std::min(so.K, set_b_->samples());
    prediction_b_ = std::make_shared<Prediction>(set_b_->prediction(i, so));
    set_b_window_ = i;
    compare_note_.clear();
    mouse_hover_b_ = -1;
  } catch (const std::exception& e) {
    report("compare: " + std::string(e.what()));
    none("the set's window " + std::to_string(i) + " could not be selected");
  }
}

void View::request_compare() {
  if (!state_.compare.trace.empty()) {  // B is recorded: select again, sample nothing
    apply_compare_selection();
    return;
  }
  if (compare_set_open()) {  // B is the set's window of A's (scene, agent, frame)
    show_compare_set_window();
    return;
  }
  const std::shared_ptr<const DiceModel> model = model_b_ ? model_b_ : model_;
  const AgentSample* sample = compare_sample();
  if (!model || !sample) return;
  if (model->config().T_p != static_cast<int>(sample->history.size())) {
    report("compare: model B expects T_p = " + std::to_string(model->config().T_p) +
           " observed steps, this window has " + std::to_string(sample->history.size()));
    return;
  }
  PredictJob job;
  try {
    job.options = predict_options_for(state_.compare.knobs, *model);
    validate_options(job.options, model->config());
  } catch (const std::exception& e) {
    report("compare: " + std::string(e.what()));
    return;
  }
  job.model = model;
  job.sample = *sample;
  job.model_source = state_.compare.model.empty() ? source_.model_path : state_.compare.model;
  job.id = ++last_job_b_;
  worker_b_.submit(std::move(job));
}

void View::poll_compare() {
  std::optional<PredictOutcome> outcome = worker_b_.take();
  if (!outcome || outcome->id != last_job_b_) return;
  if (!outcome->prediction) {
    report("compare: " + outcome->error);
    return;
  }
  prediction_b_ = outcome->prediction;
  last_predict_b_ms_ = outcome->milliseconds;
  mouse_hover_b_ = -1;
  apply_compare_selection();
}

void View::apply_compare_selection() {
  if (!prediction_b_) return;
  try {
    SelectOptions so = select_options_for(state_.compare.knobs);
    so.K = std::min(so.K, prediction_b_->options.M);  // as for A: K > M keeps all M
    reselect(*prediction_b_, so);
  } catch (const std::exception& e) {
    report("compare: " + std::string(e.what()));
  }
}

void View::compare_section() {
  Compare& c = state_.compare;
  if (ImGui::Checkbox("show B beside A", &c.on) && c.on) request_compare();
  ImGui::TextDisabled("same agent, step and camera; B's own model, trace or set and knobs");
  ImGui::InputText("B model", compare_field_, sizeof compare_field_);
  if (ImGui::Button("open B's model")) {
    c.model = compare_field_;
    load_compare_model(c.model);
    if (c.on) request_compare();
  }
  ImGui::SameLine();
  if (ImGui::Button("use A's model")) {
    c.model.clear();
    load_compare_model("");
    if (c.on) request_compare();
  }
  ImGui::InputText("B trace", compare_trace_field_, sizeof compare_trace_field_);
  probe("compare.B trace");
  if (ImGui::Button("open B's trace")) {
    load_compare_trace(compare_trace_field_);
    if (c.on) request_compare();
  }
  if (!c.trace.empty()) {
    ImGui::SameLine();
    if (ImGui::Button("B from a model")) {
      load_compare_trace("");
      if (c.on) request_compare();
    }
  }
  ImGui::InputTextWithHint("B set", "FILE, A,B or a directory", compare_set_field_,
                           sizeof compare_set_field_);
  probe("compare.B set");
  if (ImGui::Button("open B's set")) {
    load_compare_predictions(compare_set_field_);
    if (c.on) request_compare();
  }
  probe("compare.open B's set");
  if (compare_set_open()) {
    ImGui::SameLine();
    if (ImGui::Button("B from a model##set")) {
      load_compare_predictions("");
      if (c.on) request_compare();
    }
  }
  std::string b_text;
  if (!c.trace.empty()) {
    b_text = "trace " + std::filesystem::path(c.trace).filename().string();
  } else if (compare_set_open()) {
    const std::string& model = set_b_->model_name();
    b_text = "set " + std::filesystem::path(set_b_->paths().front()).filename().string() +
             (model.empty() ? "" : " (" + model + ")") +
             (set_b_window_ >= 0 ? " · its window " + std::to_string(set_b_window_) : "");
  } else {
    b_text = c.model.empty() ? "A's model" : std::filesystem::path(c.model).filename().string();
  }
  ImGui::TextDisabled("B: %s", b_text.c_str());
  if (compare_set_open() && !compare_note_.empty()) {
    ImGui::TextColored(ImVec4(0.85f, 0.37f, 0.0f, 1), "B: %s", compare_note_.c_str());
    probe("compare.note");
  }
  if (ImGui::Button("copy A's knobs to B")) {
    c.knobs = state_.knobs;
    if (c.on) request_compare();
  }
  ImGui::PushID("compare B");
  bool resample = false, reselect_only = false;
  const DiceModel* model_b = model_b_ ? model_b_.get() : model_.get();
  knob_widgets(c.knobs, drafts_b_, model_b ? model_b->config().H : 0, static_cast<float>(ui_scale),
               resample, reselect_only, {},
               !c.trace.empty()     ? "B is a trace: its samples are recorded, so M, steps, "
                                      "sampler, precision and seed cannot change"
               : compare_set_open() ? "B is a prediction set's window: its samples are recorded, "
                                      "so M, steps, sampler, precision and seed cannot change"
                                    : "");
  ImGui::PopID();
  if (resample && c.on)
    request_compare();
  else if (reselect_only)
    apply_compare_selection();
  if (comparing()) {
    ImGui::Text("A: %s", render::metrics_caption(*prediction_).c_str());
    ImGui::Text("B: %s", render::metrics_caption(*prediction_b_).c_str());
    if (prediction_->has_truth && prediction_b_->has_truth)
      ImGui::Text("oracle of M: A %.2f / %.2f m, B %.2f / %.2f m", prediction_->metrics.oracle_ade,
                  prediction_->metrics.oracle_fde, prediction_b_->metrics.oracle_ade,
                  prediction_b_->metrics.oracle_fde);
    if (c.trace.empty() && !compare_set_open())
      ImGui::TextDisabled("B predicted in %.0f ms", last_predict_b_ms_);
  }
}

}  // namespace dice::view
