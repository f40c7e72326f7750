// Timeline: the DDIM steps of the trace, then "scored" and "selected". Slider, play/pause,
// loop, speed; Space, ←/→, Home/End (in view.cpp's keyboard()). Per-step toggles: y_η or x̂0,
// a ghost of the previous step, one sample followed across steps.
#include <imgui.h>

#include <algorithm>
#include <cmath>

#include "app/view/imgui_flow.h"
#include "app/view/view.h"

namespace dice::view {

int timeline_length(const Prediction& p) { return static_cast<int>(p.sampling.steps.size()) + 2; }
int scored_position(const Prediction& p) { return static_cast<int>(p.sampling.steps.size()); }
int selected_position(const Prediction& p) { return scored_position(p) + 1; }

std::string position_name(const Prediction& p, int position) {
  const int S = static_cast<int>(p.sampling.steps.size());
  if (position == S) return "scored";
  if (position >= S + 1) return "selected";
  const TraceStep& st = p.sampling.steps[position];
  if (p.model_free)  // another sampler's step: its own label, or its place in the order
    return st.label.empty() ? "step " + std::to_string(position) + " of " + std::to_string(S)
                            : st.label;
  return "step η′ = " + std::to_string(S - position) + " (η = " + std::to_string(st.eta) + ")";
}

int View::position() const {
  if (!prediction_) return 0;
  const int last = selected_position(*prediction_);
  return state_.position < 0 ? last : std::min(state_.position, last);
}

void View::step_by(int delta) {
  if (!prediction_) return;
  const int n = timeline_length(*prediction_);
  int p = position() + delta;
  if (state_.loop)
    p = ((p % n) + n) % n;
  else
    p = std::clamp(p, 0, n - 1);
  state_.position = p;
}

void View::advance_playback(double seconds) {
  if (!state_.playing || !prediction_) {
    play_clock_ = 0;
    return;
  }
  play_clock_ += seconds * std::max(0.05, state_.speed);
  while (play_clock_ >= 1.0) {
    play_clock_ -= 1.0;
    if (!state_.loop && position() + 1 >= timeline_length(*prediction_)) {
      state_.playing = false;
      return;
    }
    step_by(+1);
  }
}

void View::timeline_panel() {
  if (!prediction_) {
    ImGui::TextDisabled("no prediction yet");
    return;
  }
  const Prediction& p = *prediction_;
  const int n = timeline_length(p);
  const int S = static_cast<int>(p.sampling.steps.size());
  int pos = position();

  const float scale = static_cast<float>(ui_scale);
  if (ImGui::Button(state_.playing ? "Pause" : "Play")) state_.playing = !state_.playing;
  ImGui::SameLine();
  if (ImGui::ArrowButton("##back", ImGuiDir_Left)) step_by(-1);
  ImGui::SameLine();
  if (ImGui::ArrowButton("##forward", ImGuiDir_Right)) step_by(+1);
  flow(checkbox_width("loop"));
  ImGui::Checkbox("loop", &state_.loop);
  flow(120 * scale + ImGui::CalcTextSize(" steps/s").x);
  ImGui::SetNextItemWidth(120 * scale);
  float speed = static_cast<float>(state_.speed);
  if (ImGui::SliderFloat("steps/s", &speed, 0.25f, 20.f, "%.2f", ImGuiSliderFlags_Logarithmic))
    state_.speed = speed;
  flow(checkbox_width("x̂0 (else y_η)"));
  ImGui::Checkbox("x̂0 (else y_η)", &state_.x0);
  flow(checkbox_width("ghost"));
  ImGui::Checkbox("ghost", &state_.ghost);
  flow(90 * scale + ImGui::CalcTextSize(" follow").x);
  ImGui::SetNextItemWidth(90 * scale);
  int follow = state_.follow;
  if (ImGui::InputInt("follow", &follow)) state_.follow = std::clamp(follow, -1, p.options.M - 1);

  // The slider spans the steps and the two final positions; tick labels under it name them.
  ImGui::SetNextItemWidth(-1);
  const std::string label = position_name(p, pos);
  if (ImGui::SliderInt("##position", &pos, 0, n - 1, label.c_str())) {
    state_.position = pos;
    state_.playing = false;
  }
  const ImVec2 lo = ImGui::GetItemRectMin(), hi = ImGui::GetItemRectMax();
  ImDrawList* dl = ImGui::GetWindowDrawList();
  const float grab = ImGui::GetStyle().GrabMinSize;
  const float usable = hi.x - lo.x - grab - 2 * ImGui::GetStyle().FramePadding.x;
  const float y = hi.y + 2;
  for (int i = 0; i < n; ++i) {
    const float x = lo.x + ImGui::GetStyle().FramePadding.x + 0.5f * grab +
                    usable * (n > 1 ? static_cast<float>(i) / (n - 1) : 0.f);
    const bool current = i == pos;
    const ImU32 colour = current ? IM_COL32(230, 159, 0, 255) : IM_COL32(150, 150, 150, 255);
    dl->AddLine(ImVec2(x, y), ImVec2(x, y + 5), colour, current ? 2.f : 1.f);
    // The two final positions get short names when the ticks are too close for the long ones.
    const bool tight = n > 1 && usable / (n - 1) < ImGui::CalcTextSize("selected ").x;
    std::string tick = i < S    ? std::to_string(S - i)
                       : i == S ? (tight ? "sc" : "scored")
                                : (tight ? "sel" : "selected");
    // Label every step when they fit; otherwise the first, the last and the two finals.
    if (i < S && S > 12 && i != 0 && i != S - 1 && i % std::max(1, S / 10) != 0) continue;
    const ImVec2 size = ImGui::CalcTextSize(tick.c_str());
    const float left = std::clamp(x - 0.5f * size.x, lo.x, hi.x - size.x);
    dl->AddText(ImVec2(left, y + 6), colour, tick.c_str());
  }
  ImGui::Dummy(ImVec2(0, ImGui::GetTextLineHeight() + 8));
  ImGui::PushStyleColor(ImGuiCol_Text, ImGui::GetStyle().Colors[ImGuiCol_TextDisabled]);
  ImGui::TextWrapped(
      "Space play/pause · ←/→ step · Home/End · ↑/↓ agent · X x̂0 · G ghost · D density · "
      "F fit · Esc unpick · Ctrl+S save state");
  ImGui::PopStyleColor();
  timeline_height_ = ImGui::GetCursorPosY() + ImGui::GetStyle().WindowPadding.y;
}

}  // namespace dice::view
