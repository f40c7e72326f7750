// Open: the model file, a scene JSON or a dataset fold + split, a trace or a prediction set, the
// list of agent windows (↑/↓ browse, click to open), the knobs of dice::predict and
// dice::reselect, the layers.
#include <imgui.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <functional>

#include "app/view/imgui_flow.h"
#include "app/view/view.h"
#include "core/base/precision.h"
#include "core/io/trace_io.h"

namespace dice::view {

bool View::load_model(const std::string& path) {
  try {
    auto model = std::make_shared<const DiceModel>(DiceModel::load(path));
    model_ = std::move(model);
    source_.model_path = path;
    // The selection chosen on validation and recorded in the file is where the knobs start
    // (a restored view state keeps its own knobs).
    if (const auto& chosen = model_->selection_defaults(); chosen && !keep_state_knobs_) {
      state_.knobs.selector = selector_name(chosen->selector);
      state_.knobs.omega = chosen->omega;
      state_.knobs.radius = chosen->cluster_radius;
      state_.knobs.medoid_temperature = chosen->medoid_temperature;
      if (chosen->distance != TrajDistance::endpoint)
        report(
            "the model's recorded selection was chosen with the ADE distance; the viewer's "
            "NMS and k-medoids use endpoint distance, so ω may need adjusting");
    }
    keep_state_knobs_ = false;
    std::snprintf(model_field_, sizeof model_field_, "%s", path.c_str());
    return true;
  } catch (const std::exception& e) {
    // The old model (if any) stays: a typo should not throw away a working view.
    report(e.what());
    return false;
  }
}

void View::load_source(const Source& wanted) {
  if (!model_) {
    report("open a model first: the window length (T_p, T_f) comes from its config");
    return;
  }
  try {
    WindowSpec spec;
    spec.T_p = model_->config().T_p;
    spec.T_f = model_->config().T_f;
    spec.neighbour_radius = model_->config().neighbour_radius;
    std::vector<Scene> scenes;
    std::string where;
    if (!wanted.scene_path.empty()) {
      scenes.push_back(read_scene_json(wanted.scene_path));
      spec.require_future = false;  // a scene may end before its last windows' futures
      where = scenes[0].name;
    } else {
      const std::string dir = resolve_data_dir(wanted.data_dir);
      if (dir.empty()) fail("no data directory: type one, or set DICE_DATA");
      scenes = load_split(dir, wanted.fold, parse_split(wanted.split));
      where = wanted.fold + " " + wanted.split;
    }
    std::vector<SampleRef> windows = enumerate_windows(scenes, spec);
    if (windows.empty())
      fail(where + " has no window of " + std::to_string(spec.T_p) + " observed steps");
    // Only now does the new source replace what is open: a failed Open leaves the view, the
    // export command and the saved state describing what is still shown.
    const std::string model_path = source_.model_path;
    source_ = wanted;
    source_.model_path = model_path;
    source_.trace_path.clear();
    source_.predictions_path.clear();
    source_.agent = -1;
    set_.reset();
    set_lookup_ = WindowLookup{};
    ++source_generation_;
    scenes_ = std::move(scenes);
    windows_ = std::move(windows);
    spec_ = spec;
    source_description_ = where;
    agents_filter_dirty_ = true;
    eval_result_.reset();
    eval_partial_ = false;
    const int index = std::clamp(wanted.index, 0, static_cast<int>(windows_.size()) - 1);
    open_window(index);
  } catch (const std::exception& e) {
    // A failed Open changes nothing shown, and the typed path stays to be corrected.
    report(e.what());
    return;
  }
  // The fields show what is open (a script or the failure finder may have opened it).
  std::snprintf(scene_field_, sizeof scene_field_, "%s", source_.scene_path.c_str());
  std::snprintf(data_field_, sizeof data_field_, "%s", source_.data_dir.c_str());
  source_kind_ = source_.scene_path.empty() && !source_.data_dir.empty() ? 1 : 0;
}

void set_selection_knobs(Knobs& k, const SelectOptions& selection) {
  k.K = selection.K;
  k.selector = selector_name(selection.selector);
  k.omega = selection.omega;
  k.radius = selection.cluster_radius;
  k.medoid_temperature = selection.medoid_temperature;
}

void View::open_trace(const std::string& path) {
  std::shared_ptr<Prediction> p;
  try {
    p = std::make_shared<Prediction>(read_trace(path));
  } catch (const std::exception& e) {
    report(e.what());  // what is open stays open
    std::snprintf(trace_field_, sizeof trace_field_, "%s", path.c_str());
    return;
  }
  ++last_job_;  // a prediction still running for what was open must not replace the trace
  ++source_generation_;
  source_ = Source{};
  source_.trace_path = path;
  set_.reset();
  set_lookup_ = WindowLookup{};
  prediction_ = std::move(p);
  scenes_.clear();
  windows_.clear();
  have_sample_ = false;
  edit_scene_.reset();
  state_.edit = false;
  eval_result_.reset();
  eval_partial_ = false;
  agents_filter_dirty_ = true;
  source_description_ = path;
  // The knobs show what the trace recorded; K, the selector, ω and r stay changeable.
  const PredictOptions& o = prediction_->options;
  state_.knobs.M = o.M;
  state_.knobs.steps = std::max(1, o.steps);
  state_.knobs.sampler = sampler_name(o.sampler);
  state_.knobs.seed = o.seed;
  state_.knobs.precision = precision_name(o.precision);
  if (keep_state_knobs_) {
    // A restored view state brings its own selection knobs: select the recorded samples so.
    keep_state_knobs_ = false;
    apply_selection();
  } else {
    set_selection_knobs(state_.knobs, o.select);
    replay_ = -1;
    state_.highlight = state_.follow = -1;
    state_.position = -1;
    state_.camera.fit = true;
  }
  hover_ = mouse_hover_ = -1;
  source_kind_ = 2;
  std::snprintf(trace_field_, sizeof trace_field_, "%s", path.c_str());
  if (state_.compare.on) request_compare();  // B (a model) predicts on the recorded window
}

// The selection knobs a set can use: NMS and weighted k-medoids rank by score, so a set without
// scores starts from clustering (as dice::PredictionSet does) and uniform k-medoids.
void fit_knobs_to_set(Knobs& k, const PredictionSet& set) {
  k.M = set.samples();
  k.steps = std::max(1, set.steps());
  if (set.has_scores()) return;
  if (k.selector == "nms") k.selector = "clustering";
  if (k.selector == "kmedoids") k.medoid_temperature = 0;
}

namespace {

std::string set_description(const std::string& spec, const PredictionSet& set) {
  const std::vector<std::string>& paths = set.paths();
  std::string name = paths.size() == 1 ? std::filesystem::path(paths[0]).filename().string()
                     : spec.find(',') == std::string::npos
                         ? std::filesystem::path(spec).filename().string()
                         : std::to_string(paths.size()) + " files";
  if (name.empty()) name = spec;
  return "set " + name + (set.model_name().empty() ? "" : " (" + set.model_name() + ")");
}

}  // namespace

void View::open_predictions(const std::string& spec, int index) {
  std::shared_ptr<const PredictionSet> set;
  Knobs knobs = state_.knobs;
  std::shared_ptr<Prediction> p;
  int at = 0;
  try {
    set = std::make_shared<const PredictionSet>(PredictionSet::open(prediction_set_paths(spec)));
    // The first window is read before anything shown is replaced: a failed Open changes nothing.
    fit_knobs_to_set(knobs, *set);
    at = static_cast<int>(std::clamp<int64_t>(index, 0, set->windows() - 1));
    SelectOptions so = select_options_for(knobs);
    so.K = std::min(so.K, set->samples());
    p = std::make_shared<Prediction>(set->prediction(at, so));
  } catch (const std::exception& e) {
    report(e.what());  // what is open stays open
    std::snprintf(set_field_, sizeof set_field_, "%s", spec.c_str());
    return;
  }
  ++last_job_;  // a prediction still running for what was open must not replace the window
  ++source_generation_;
  const std::string model_path = source_.model_path;  // a model stays open, for side B
  source_ = Source{};
  source_.model_path = model_path;
  source_.predictions_path = spec;
  source_.index = at;
  set_ = std::move(set);
  {
    const PredictionSet& s = *set_;
    set_lookup_.build(static_cast<int>(s.windows()), [&s](int i) {
      return WindowFields{i, s.scene(i), s.agent(i), s.frame(i)};
    });
  }
  prediction_ = std::move(p);
  scenes_.clear();
  windows_.clear();
  have_sample_ = false;
  edit_scene_.reset();
  state_.edit = false;
  eval_result_.reset();
  eval_partial_ = false;
  failure_shown_.clear();
  split_seed_.reset();
  agents_filter_dirty_ = true;
  source_description_ = set_description(spec, *set_);
  // M and S show what the set holds; K, the selector, ω and r stay the user's (a restored view
  // state's, or what was set before).
  state_.knobs = knobs;
  if (keep_state_knobs_) {
    keep_state_knobs_ = false;
  } else {
    replay_ = -1;
    state_.highlight = state_.follow = -1;
    state_.position = -1;
    state_.camera.fit = true;
  }
  hover_ = mouse_hover_ = -1;
  source_kind_ = 3;
  std::snprintf(set_field_, sizeof set_field_, "%s", spec.c_str());
  if (state_.compare.on) request_compare();  // B (a model or a set) on this window
}

void View::open_set_window(int index) {
  if (!set_open() || index < 0 || index >= window_count()) return;
  const auto start = std::chrono::steady_clock::now();
  std::shared_ptr<Prediction> p;
  try {
    SelectOptions so = select_options();
    so.K = std::min(so.K, set_->samples());
    p = std::make_shared<Prediction>(set_->prediction(index, so));
  } catch (const std::exception& e) {
    report(e.what());
    return;
  }
  select_ms_ =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  ++last_job_;
  prediction_ = std::move(p);
  source_.index = index;
  replay_ = -1;
  state_.highlight = -1;
  if (state_.follow >= prediction_->options.M) state_.follow = -1;
  hover_ = mouse_hover_ = -1;
  if (state_.camera.frame == "world" && frames_ > 0) state_.camera.fit = true;
  if (state_.compare.on) request_compare();
}

int View::window_count() const {
  return set_open() ? static_cast<int>(set_->windows()) : static_cast<int>(windows_.size());
}

WindowFields View::window_fields(int index) const {
  if (set_open()) return {index, set_->scene(index), set_->agent(index), set_->frame(index)};
  const SampleRef& r = windows_[index];
  const Scene& scene = scenes_[r.scene];
  return {index, scene.name, scene.agents[r.agent].id, r.frame};
}

std::string View::source_kind_name() const {
  if (set_open()) return "set";
  if (trace_open()) return "trace";
  if (windows_.empty()) return "none";
  return source_.scene_path.empty() ? "dataset" : "scene";
}

void View::open_window(int index) {
  if (index < 0 || index >= window_count()) return;
  if (split_seed_ && index != row_window_) {  // a row's own seed was for its window only
    state_.knobs.seed = *split_seed_;
    split_seed_.reset();
  }
  if (set_open()) {
    open_set_window(index);
    return;
  }
  try {
    sample_ = build_sample(scenes_, windows_[index], spec_);
    have_sample_ = true;
    edit_scene_.reset();  // edits belong to the window they were made in
    drag_point_ = -1;
    add_armed_ = add_dragging_ = false;
    source_.index = index;
    replay_ = -1;
    state_.highlight = -1;
    hover_ = mouse_hover_ = -1;
    // In the world frame a new agent is elsewhere; in the agent frame the camera still fits.
    if (state_.camera.frame == "world" && frames_ > 0) state_.camera.fit = true;
    request_prediction();
  } catch (const std::exception& e) {
    report(e.what());
  }
}

std::string View::window_label(int index) const {
  const WindowFields w = window_fields(index);
  char text[160];
  // The numbers first: in a narrow panel the scene's name is what gets cut.
  std::snprintf(text, sizeof text, "%4d  agent %lld  frame %lld  %s", index,
                static_cast<long long>(w.agent), static_cast<long long>(w.frame), w.scene.c_str());
  return text;
}

namespace {

// An integer field whose typed text becomes the value only when the field is left or Enter is
// pressed; the −/+ buttons (custom, so they can walk any sequence) apply at once.
// Returns true when `value` changed.
bool drafted_int(const char* label, int& value, int& draft, bool& editing, int lo, int hi,
                 const std::function<int(int, int)>& step, float ui_scale, const ProbeFn& probe) {
  if (!editing) draft = value;
  const float button = ImGui::GetFrameHeight();
  const float spacing = ImGui::GetStyle().ItemInnerSpacing.x;
  ImGui::PushID(label);
  ImGui::SetNextItemWidth(std::max(40.f * ui_scale, ImGui::CalcItemWidth() - 2 * (button + spacing)));
  ImGui::InputInt("##value", &draft, 0, 0);
  if (probe) probe(std::string("knob.") + label);
  editing = ImGui::IsItemActive();
  // Enter in a one-line field also deactivates it.
  const bool typed = ImGui::IsItemDeactivated();
  bool changed = false;
  auto commit = [&](int v) {
    v = std::clamp(v, lo, hi);
    if (v != value) {
      value = v;
      changed = true;
    }
    draft = value;
  };
  if (typed) commit(step(draft, 0));
  ImGui::SameLine(0, spacing);
  if (ImGui::Button("-", ImVec2(button, button))) commit(step(value, -1));
  if (probe) probe(std::string("knob.") + label + ".-");
  ImGui::SameLine(0, spacing);
  if (ImGui::Button("+", ImVec2(button, button))) commit(step(value, +1));
  if (probe) probe(std::string("knob.") + label + ".+");
  ImGui::SameLine(0, spacing);
  ImGui::TextUnformatted(label);
  ImGui::PopID();
  return changed;
}

}  // namespace

void knob_widgets(Knobs& k, KnobDrafts& drafts, int H, float ui_scale, bool& resample,
                  bool& reselect_only, const ProbeFn& probe, const std::string& no_sampling) {
  ImGui::TextDisabled(no_sampling.empty() ? "re-run the sampler" : "the sampler (recorded: fixed)");
  const bool fixed = !no_sampling.empty();
  // One group, so hovering any of its disabled widgets says why.
  ImGui::BeginGroup();
  if (fixed) ImGui::BeginDisabled();
  // M steps by 10 (by 1 below 10), like the usual counts 1, 5, 10, 20, 100.
  auto m_step = [](int v, int direction) {
    if (direction == 0) return v;
    const int by = (direction > 0 ? v : v - 1) < 10 ? 1 : 10;
    return v + direction * by;
  };
  resample |= drafted_int("M samples", k.M, drafts.M, drafts.editing_M, 1, 5000, m_step, ui_scale,
                          probe);
  const bool ddpm = k.sampler == "ddpm";
  if (ddpm) ImGui::BeginDisabled();
  // S must divide H: the buttons walk the divisors, a typed value snaps to the nearest one.
  auto s_step = [H](int v, int direction) {
    return direction == 0 ? nearest_divisor(H, v) : step_divisor(H, v, direction);
  };
  resample |= drafted_int("DDIM steps S", k.steps, drafts.steps, drafts.editing_steps, 1,
                          std::max(1, H), s_step, ui_scale, probe);
  if (ImGui::IsItemHovered() || drafts.editing_steps)
    ImGui::SetTooltip("S must divide H = %d: the steps are every (H/S)-th of the schedule", H);
  if (ddpm) ImGui::EndDisabled();
  int sampler = ddpm ? 1 : 0;
  if (ImGui::Combo("sampler", &sampler, "DDIM\0DDPM (all H steps)\0")) {
    k.sampler = sampler ? "ddpm" : "ddim";
    resample = true;
  }
  // BF16 only where the CPU runs it; elsewhere the combo stays at fp32 and says why.
  const bool have_bf16 = bf16_available();
  int precision = have_bf16 && k.precision == "bf16" ? 1 : 0;
  if (!have_bf16) ImGui::BeginDisabled();
  // BeginCombo rather than Combo, so each line of the open list has a probe name (the real-input
  // test picks "bf16" by clicking it).
  static const char* const precision_names[] = {"fp32", "bf16 (denoiser GEMMs)"};
  if (ImGui::BeginCombo("precision", precision_names[precision])) {
    for (int i = 0; i < 2; ++i) {
      if (ImGui::Selectable(precision_names[i], precision == i) && i != precision) {
        k.precision = i ? "bf16" : "fp32";
        resample = true;
      }
      if (probe) probe(std::string("knob.precision.") + (i ? "bf16" : "fp32"));
    }
    ImGui::EndCombo();
  } else if (probe) {
    probe("knob.precision");  // the closed combo (once open, the last item is its list)
  }
  if (!have_bf16) ImGui::EndDisabled();
  if (ImGui::IsItemHovered(ImGuiHoveredFlags_AllowWhenDisabled))
    ImGui::SetTooltip(have_bf16 ? "bf16: the denoiser's matrix products in bfloat16 with float "
                                  "accumulation, about 1.7x faster (docs/performance.md)"
                                : "this CPU has no AVX512-BF16 (or DICE_DISABLE_BF16 is set): "
                                  "fp32 only");
  int seed = static_cast<int>(std::min<uint64_t>(k.seed, 2147483647));
  auto seed_step = [](int v, int direction) { return v + direction; };
  if (drafted_int("seed", seed, drafts.seed, drafts.editing_seed, 0, 2147483647, seed_step,
                  ui_scale, probe)) {
    k.seed = static_cast<uint64_t>(seed);
    resample = true;
  }
  if (fixed) ImGui::EndDisabled();
  ImGui::EndGroup();
  if (fixed) {
    if (probe) probe("knob.sampler group");
    if (ImGui::IsItemHovered(ImGuiHoveredFlags_AllowWhenDisabled)) {
      ImGui::SetTooltip("%s", no_sampling.c_str());
      if (probe) probe("tooltip: " + no_sampling);  // the real-input test reads what it says
    }
  }
  ImGui::TextDisabled("re-run the selection only (instant)");
  // K is the user's choice and is never clamped to M: with K > M all M are kept (shown below),
  // and K comes back into force when M grows again.
  reselect_only |= ImGui::SliderInt("K kept", &k.K, 1, std::max({20, k.M, k.K}));
  if (probe) probe("knob.K");
  k.K = std::max(1, k.K);
  if (k.K > k.M) ImGui::TextColored(ImVec4(0.85f, 0.37f, 0.0f, 1), "K = %d > M = %d: all M kept", k.K, k.M);
  static const char* const selectors[] = {"nms", "random", "clustering", "kmedoids"};
  int selector = 0;
  for (int i = 0; i < 4; ++i)
    if (k.selector == selectors[i]) selector = i;
  // BeginCombo, so each line of the open list has a probe name (as the precision combo).
  static const char* const selector_labels[] = {"NMS", "random", "clustering", "k-medoids"};
  if (ImGui::BeginCombo("selector", selector_labels[selector])) {
    for (int i = 0; i < 4; ++i) {
      if (ImGui::Selectable(selector_labels[i], selector == i) && i != selector) {
        k.selector = selectors[i];
        reselect_only = true;
      }
      if (probe) probe(std::string("knob.selector.") + selectors[i]);
    }
    ImGui::EndCombo();
  } else if (probe) {
    probe("knob.selector");
  }
  float omega = static_cast<float>(k.omega);
  if (ImGui::SliderFloat("ω (m)", &omega, 0.0f, 5.0f, "%.2f")) {
    k.omega = omega;
    reselect_only = true;
  }
  if (probe) probe("knob.omega");
  if (k.selector == "clustering") {
    float radius = static_cast<float>(k.radius);
    if (ImGui::SliderFloat("cluster r (m)", &radius, 0.05f, 5.0f, "%.2f")) {
      k.radius = radius;
      reselect_only = true;
    }
  }
  if (k.selector == "kmedoids") {
    // Uniform weights, or the scorer's softmax(Ŝ/T): a log slider, as T spans 0.1 to 100.
    bool weighted = k.medoid_temperature != 0;
    if (ImGui::Checkbox("weight by score", &weighted)) {
      k.medoid_temperature = weighted ? 4.0 : 0.0;
      reselect_only = true;
    }
    if (probe) probe("knob.medoid weighted");
    if (weighted) {
      float temperature = static_cast<float>(k.medoid_temperature);
      if (ImGui::SliderFloat("temperature T", &temperature, 0.1f, 100.0f, "%.2f",
                             ImGuiSliderFlags_Logarithmic)) {
        k.medoid_temperature = std::clamp(static_cast<double>(temperature), 0.1, 100.0);
        reselect_only = true;
      }
      if (probe) probe("knob.medoid temperature");
    }
  }
}

void View::knobs_section() {
  bool resample = false, reselect_only = false;
  const uint64_t seed_before = state_.knobs.seed;
  knob_widgets(
      state_.knobs, drafts_, model_ ? model_->config().H : 0, static_cast<float>(ui_scale),
      resample, reselect_only, [this](const std::string& name) { probe(name); },
      trace_open() ? "a trace opened without a model: its samples are recorded, so M, "
                     "steps, sampler, precision and seed cannot change (open a model "
                     "and a scene to sample again)"
      : set_open() ? "a prediction set opened without a model: its samples are "
                     "recorded, so M, steps, sampler, precision and seed cannot change "
                     "(open a model and a scene to sample again)"
                   : "");
  if (state_.knobs.seed != seed_before) split_seed_.reset();  // the user's own seed from here on
  if (resample)
    request_prediction();
  else if (reselect_only)
    apply_selection();
}

void View::layers_section() {
  Layers& l = state_.layers;
  ImGui::Checkbox("lanes", &l.lanes);
  ImGui::SameLine(140 * static_cast<float>(ui_scale));
  ImGui::Checkbox("neighbours", &l.neighbours);
  ImGui::Checkbox("history", &l.history);
  ImGui::SameLine(140 * static_cast<float>(ui_scale));
  ImGui::Checkbox("ground truth", &l.truth);
  ImGui::Checkbox("samples", &l.samples);
  ImGui::SameLine(140 * static_cast<float>(ui_scale));
  ImGui::Checkbox("kept", &l.kept);
  ImGui::Checkbox("suppressed", &l.suppressed);
  ImGui::SameLine(140 * static_cast<float>(ui_scale));
  ImGui::Checkbox("ω circles", &l.omega);
  ImGui::Checkbox("colour bar", &l.colour_bar);
  ImGui::SameLine(140 * static_cast<float>(ui_scale));
  ImGui::Checkbox("by score", &state_.colour_by_score);
  ImGui::Checkbox("legend", &l.legend);
  ImGui::SameLine(140 * static_cast<float>(ui_scale));
  ImGui::Checkbox("density (D)", &l.density);
  probe("layers.density");
  {
    static const char* kScales[] = {"rank", "probability", "robust", "range"};
    static const char* kScaleNames[] = {"rank (even spread)", "softmax probability",
                                        "robust (5–95 %)", "min–max"};
    int scale = 0;
    for (int i = 0; i < 4; ++i)
      if (state_.colour_scale == kScales[i]) scale = i;
    if (ImGui::Combo("colour scale", &scale, kScaleNames, 4)) state_.colour_scale = kScales[scale];
    probe("layers.colour scale");
    if (l.density) {
      int of = state_.density_of == "samples" ? 1 : 0;
      if (ImGui::Combo("density of", &of, "endpoints\0every sample point\0"))
        state_.density_of = of ? "samples" : "endpoints";
    }
  }
  int frame = state_.camera.frame == "agent" ? 1 : 0;
  bool frame_changed = ImGui::RadioButton("world", &frame, 0);
  ImGui::SameLine();
  frame_changed |= ImGui::RadioButton("agent frame", &frame, 1);
  if (frame_changed) {
    state_.camera.frame = frame ? "agent" : "world";
    state_.camera.fit = true;
  }
  ImGui::SameLine();
  if (ImGui::Button("fit")) state_.camera.fit = true;
}

void View::refilter_agents() {
  if (!agents_filter_dirty_) return;
  agent_query_applied_ = agent_query_;
  agents_filter_dirty_ = false;
  agents_shown_.clear();
  const int n = window_count();
  for (int i = 0; i < n; ++i)
    if (agent_query_applied_.empty() || matches_query(window_fields(i), agent_query_applied_))
      agents_shown_.push_back(i);
}

void View::open_panel() {
  // Labels keep their room whatever the panel's width: fields take what is left.
  ImGui::PushItemWidth(-ImGui::GetFontSize() * 7.5f);
  if (ImGui::CollapsingHeader("Source", ImGuiTreeNodeFlags_DefaultOpen)) {
    ImGui::InputText("model", model_field_, sizeof model_field_);
    probe("open.model");
    ImGui::RadioButton("scene file", &source_kind_, 0);
    probe("open.scene file");
    ImGui::SameLine();
    ImGui::RadioButton("dataset", &source_kind_, 1);
    probe("open.dataset");
    ImGui::SameLine();
    ImGui::RadioButton("trace file", &source_kind_, 2);
    probe("open.trace file");
    flow(checkbox_width("prediction set"));
    ImGui::RadioButton("prediction set", &source_kind_, 3);
    probe("open.prediction set");
    static const char* kSplits[] = {"train", "val", "test"};
    if (source_kind_ == 2) {
      ImGui::InputText("trace", trace_field_, sizeof trace_field_);
      probe("open.trace");
    } else if (source_kind_ == 3) {
      ImGui::InputTextWithHint("set", "FILE, A,B or a directory", set_field_, sizeof set_field_);
      probe("open.set");
      if (ImGui::IsItemHovered())
        ImGui::SetTooltip(
            "a prediction set (docs/predictions.md): one .safetensors file, a "
            "comma-separated list of them, or a directory of them");
    } else if (source_kind_ == 0) {
      ImGui::InputText("scene", scene_field_, sizeof scene_field_);
      probe("open.scene");
    } else {
      ImGui::InputText("data dir", data_field_, sizeof data_field_);
      probe("open.data dir");
      const auto& folds = fold_names();
      // The combos choose what Open will open; what is open stays in source_ until then.
      if (open_fold_.empty()) open_fold_ = source_.fold;
      if (open_split_.empty()) open_split_ = source_.split;
      if (ImGui::BeginCombo("fold", open_fold_.c_str())) {
        for (const std::string& f : folds)
          if (ImGui::Selectable(f.c_str(), f == open_fold_)) open_fold_ = f;
        ImGui::EndCombo();
      }
      if (ImGui::BeginCombo("split", open_split_.c_str())) {
        for (const char* s : kSplits)
          if (ImGui::Selectable(s, open_split_ == s)) open_split_ = s;
        ImGui::EndCombo();
      }
    }
    const bool open_clicked = ImGui::Button(source_kind_ == 2   ? "Open trace"
                                            : source_kind_ == 3 ? "Open set"
                                                                : "Open");
    probe("open.Open");
    if (open_clicked && source_kind_ == 2) {
      open_trace(trace_field_);
    } else if (open_clicked && source_kind_ == 3) {
      open_predictions(set_field_);
    } else if (open_clicked &&
               // A model that fails to load leaves everything as it was: window, pick, text.
               ((source_.model_path == model_field_ && model_) || load_model(model_field_))) {
      Source wanted = source_;
      if (source_kind_ == 0) {
        wanted.scene_path = scene_field_;
        wanted.data_dir.clear();
      } else {
        wanted.scene_path.clear();
        wanted.data_dir = data_field_;
        wanted.fold = open_fold_;
        wanted.split = open_split_;
      }
      wanted.index = 0;
      wanted.trace_path.clear();
      wanted.predictions_path.clear();
      if (model_) load_source(wanted);
    }
    if (set_open()) {
      const PredictionSet& set = *set_;
      ImGui::PushStyleColor(ImGuiCol_Text, ImGui::GetStyleColorVec4(ImGuiCol_TextDisabled));
      text_wrapped_at_spaces("set: %s · %lld windows · M %d · T_p %d · T_f %d · %d steps%s%s",
                             set.model_name().empty() ? "no model name" : set.model_name().c_str(),
                             static_cast<long long>(set.windows()), set.samples(),
                             set.history_steps(), set.future_steps(), set.steps(),
                             set.has_scores() ? "" : " · no scores",
                             set.has_future() ? "" : " · no truth");
      ImGui::PopStyleColor();
    } else if (trace_open() && prediction_) {
      const Prediction& t = *prediction_;
      ImGui::TextDisabled("trace: %s · M %d · T_p %d · T_f %d · %zu steps%s",
                          t.model_free ? (t.model_name.empty() ? "open form" : t.model_name.c_str())
                                       : "dice",
                          t.options.M, t.config.T_p, t.config.T_f, t.sampling.steps.size(),
                          t.scores.empty() ? " · no scores" : "");
    } else if (model_) {
      const ModelConfig& c = model_->config();
      ImGui::TextDisabled("T_p %d · T_f %d · H %d · d_c %d", c.T_p, c.T_f, c.H, c.d_context);
    }
  }
  if (window_count() > 0 && ImGui::CollapsingHeader("Agents", ImGuiTreeNodeFlags_DefaultOpen)) {
    ImGui::PushStyleColor(ImGuiCol_Text, ImGui::GetStyleColorVec4(ImGuiCol_TextDisabled));
    text_wrapped_at_spaces("%s: %d windows (↑/↓ or click; click a neighbour on the canvas)",
                           source_description_.c_str(), window_count());
    ImGui::PopStyleColor();
    ImGui::InputTextWithHint("##agent search", "search: agent 12, frame 340, scene name…",
                             agent_query_, sizeof agent_query_);
    probe("agents.search");
    if (agent_query_applied_ != agent_query_) agents_filter_dirty_ = true;
    refilter_agents();
    if (static_cast<int>(agents_shown_.size()) != window_count())
      ImGui::TextDisabled("%zu of %d windows match", agents_shown_.size(), window_count());
    ImGui::BeginChild("##agents", ImVec2(0, 150 * static_cast<float>(ui_scale)), true);
    const float row = ImGui::GetTextLineHeightWithSpacing();
    const int n = static_cast<int>(agents_shown_.size());
    ImGuiListClipper clipper;
    clipper.Begin(n);
    while (clipper.Step()) {
      for (int r = clipper.DisplayStart; r < clipper.DisplayEnd; ++r) {
        const int i = agents_shown_[r];
        const bool current = i == source_.index;
        if (ImGui::Selectable(window_label(i).c_str(), current) && !current) {
          open_window(i);
          agents_scrolled_to_ = i;  // clicked where it is: the list must not move under the cursor
        }
        if (ImGui::IsItemVisible()) probe("agents.row." + std::to_string(i));
      }
    }
    // Keep the open window in sight when the keyboard (or the failure finder) moves it, and
    // scroll only as far as needed.
    if (agents_scrolled_to_ != source_.index) {
      const auto at = std::find(agents_shown_.begin(), agents_shown_.end(), source_.index);
      if (at != agents_shown_.end()) {
        const float y = static_cast<float>(at - agents_shown_.begin()) * row;
        const float top = ImGui::GetScrollY(), height = ImGui::GetWindowHeight();
        if (y < top + row)
          ImGui::SetScrollY(std::max(0.f, y - row));
        else if (y > top + height - 2 * row)
          ImGui::SetScrollY(y - height + 2 * row);
      }
      agents_scrolled_to_ = source_.index;
    }
    ImGui::EndChild();
  }
  if (ImGui::CollapsingHeader("Knobs", ImGuiTreeNodeFlags_DefaultOpen)) knobs_section();
  if (ImGui::CollapsingHeader("Layers", ImGuiTreeNodeFlags_DefaultOpen)) layers_section();
  // Opened the first time their mode is switched on (by a key, a script or a restored state).
  if (state_.edit) ImGui::SetNextItemOpen(true, ImGuiCond_Once);
  if (ImGui::CollapsingHeader("Edit scene")) edit_section();
  if (state_.compare.on) ImGui::SetNextItemOpen(true, ImGuiCond_Once);
  if (ImGui::CollapsingHeader("Compare side by side")) compare_section();
  ImGui::PopItemWidth();
}

}  // namespace dice::view
