// Open: the model file, a scene JSON or a dataset fold + split, the list of agent windows
// (↑/↓ browse, click to open), the knobs of dice::predict and dice::reselect, the layers.
#include <imgui.h>

#include <algorithm>
#include <cstdio>

#include "app/view/view.h"

namespace dice::view {

void View::load_model(const std::string& path) {
  try {
    auto model = std::make_shared<const DiceModel>(DiceModel::load(path));
    model_ = std::move(model);
    source_.model_path = path;
    std::snprintf(model_field_, sizeof model_field_, "%s", path.c_str());
  } catch (const std::exception& e) {
    // The old model (if any) stays: a typo should not throw away a working view.
    report(e.what());
  }
}

void View::load_source() {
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
    if (!source_.scene_path.empty()) {
      scenes.push_back(read_scene_json(source_.scene_path));
      spec.require_future = false;  // a scene may end before its last windows' futures
      where = scenes[0].name;
    } else {
      const std::string dir = resolve_data_dir(source_.data_dir);
      if (dir.empty()) fail("no data directory: type one, or set DICE_DATA");
      scenes = load_split(dir, source_.fold, parse_split(source_.split));
      where = source_.fold + " " + source_.split;
    }
    std::vector<SampleRef> windows = enumerate_windows(scenes, spec);
    if (windows.empty())
      fail(where + " has no window of " + std::to_string(spec.T_p) + " observed steps");
    scenes_ = std::move(scenes);
    windows_ = std::move(windows);
    spec_ = spec;
    source_description_ = where;
    // A script or the failure finder may have opened it: the fields show what is open.
    std::snprintf(scene_field_, sizeof scene_field_, "%s", source_.scene_path.c_str());
    std::snprintf(data_field_, sizeof data_field_, "%s", source_.data_dir.c_str());
    source_kind_ = source_.scene_path.empty() ? 1 : 0;
    eval_result_.reset();
    const int index = std::clamp(source_.index, 0, static_cast<int>(windows_.size()) - 1);
    open_window(index);
  } catch (const std::exception& e) {
    report(e.what());
  }
}

void View::open_window(int index) {
  if (index < 0 || index >= static_cast<int>(windows_.size())) return;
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
  const SampleRef& r = windows_[index];
  const Scene& scene = scenes_[r.scene];
  char text[160];
  std::snprintf(text, sizeof text, "%4d  %s  agent %lld  frame %lld", index, scene.name.c_str(),
                static_cast<long long>(scene.agents[r.agent].id), static_cast<long long>(r.frame));
  return text;
}

void knob_widgets(Knobs& k, bool& resample, bool& reselect_only) {
  ImGui::TextDisabled("re-run the sampler");
  resample |= ImGui::InputInt("M samples", &k.M, 10, 100);
  k.M = std::clamp(k.M, 1, 5000);
  const bool ddpm = k.sampler == "ddpm";
  if (ddpm) ImGui::BeginDisabled();
  resample |= ImGui::InputInt("DDIM steps S", &k.steps, 1, 5);
  k.steps = std::max(1, k.steps);
  if (ddpm) ImGui::EndDisabled();
  int sampler = ddpm ? 1 : 0;
  if (ImGui::Combo("sampler", &sampler, "DDIM\0DDPM (all H steps)\0")) {
    k.sampler = sampler ? "ddpm" : "ddim";
    resample = true;
  }
  int seed = static_cast<int>(k.seed);
  if (ImGui::InputInt("seed", &seed)) {
    k.seed = static_cast<uint64_t>(std::max(0, seed));
    resample = true;
  }
  ImGui::TextDisabled("re-run the selection only (instant)");
  reselect_only |= ImGui::SliderInt("K kept", &k.K, 1, std::max(1, k.M));
  k.K = std::clamp(k.K, 1, std::max(1, k.M));
  int selector = k.selector == "random" ? 1 : k.selector == "clustering" ? 2 : 0;
  if (ImGui::Combo("selector", &selector, "NMS\0random\0clustering\0")) {
    k.selector = selector == 1 ? "random" : selector == 2 ? "clustering" : "nms";
    reselect_only = true;
  }
  float omega = static_cast<float>(k.omega);
  if (ImGui::SliderFloat("ω (m)", &omega, 0.0f, 5.0f, "%.2f")) {
    k.omega = omega;
    reselect_only = true;
  }
}

void View::knobs_section() {
  bool resample = false, reselect_only = false;
  knob_widgets(state_.knobs, resample, reselect_only);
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

void View::open_panel() {
  if (ImGui::CollapsingHeader("Source", ImGuiTreeNodeFlags_DefaultOpen)) {
    ImGui::InputText("model", model_field_, sizeof model_field_);
    ImGui::RadioButton("scene file", &source_kind_, 0);
    ImGui::SameLine();
    ImGui::RadioButton("dataset", &source_kind_, 1);
    static const char* kSplits[] = {"train", "val", "test"};
    if (source_kind_ == 0) {
      ImGui::InputText("scene", scene_field_, sizeof scene_field_);
    } else {
      ImGui::InputText("data dir", data_field_, sizeof data_field_);
      const auto& folds = fold_names();
      int fold =
          static_cast<int>(std::find(folds.begin(), folds.end(), source_.fold) - folds.begin());
      if (fold >= static_cast<int>(folds.size())) fold = 0;
      if (ImGui::BeginCombo("fold", folds[fold].c_str())) {
        for (const std::string& f : folds)
          if (ImGui::Selectable(f.c_str(), f == source_.fold)) source_.fold = f;
        ImGui::EndCombo();
      }
      if (ImGui::BeginCombo("split", source_.split.c_str())) {
        for (const char* s : kSplits)
          if (ImGui::Selectable(s, source_.split == s)) source_.split = s;
        ImGui::EndCombo();
      }
    }
    if (ImGui::Button("Open")) {
      if (source_.model_path != model_field_ || !model_) load_model(model_field_);
      if (source_kind_ == 0) {
        source_.scene_path = scene_field_;
        source_.data_dir.clear();
      } else {
        source_.scene_path.clear();
        source_.data_dir = data_field_;
      }
      source_.index = 0;
      if (model_) load_source();
    }
    if (model_) {
      const ModelConfig& c = model_->config();
      ImGui::TextDisabled("T_p %d · T_f %d · H %d · d_c %d", c.T_p, c.T_f, c.H, c.d_context);
    }
  }
  if (!windows_.empty() && ImGui::CollapsingHeader("Agents", ImGuiTreeNodeFlags_DefaultOpen)) {
    ImGui::TextDisabled("%s: %zu windows (↑/↓ or click; click a neighbour on the canvas)",
                        source_description_.c_str(), windows_.size());
    ImGui::BeginChild("##agents", ImVec2(0, 150 * static_cast<float>(ui_scale)), true);
    ImGuiListClipper clipper;
    clipper.Begin(static_cast<int>(windows_.size()));
    while (clipper.Step()) {
      for (int i = clipper.DisplayStart; i < clipper.DisplayEnd; ++i) {
        const bool current = i == source_.index;
        if (ImGui::Selectable(window_label(i).c_str(), current) && !current) open_window(i);
      }
    }
    // Keep the open window in sight when the keyboard moves it.
    if (agents_scrolled_to_ != source_.index) {
      ImGui::SetScrollY(std::max(0.f, (source_.index - 3) * ImGui::GetTextLineHeightWithSpacing()));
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
}

}  // namespace dice::view
