// Rows of widgets that wrap instead of running off a narrow panel: call flow(width) before
// each widget after the first of a row, with the width that widget will take.
#pragma once

#include <imgui.h>

namespace dice::view {

inline float button_width(const char* label) {
  return ImGui::CalcTextSize(label, nullptr, true).x + 2 * ImGui::GetStyle().FramePadding.x;
}

inline float checkbox_width(const char* label) {
  return ImGui::GetFrameHeight() + ImGui::GetStyle().ItemInnerSpacing.x +
         ImGui::CalcTextSize(label, nullptr, true).x;
}

// On the same line when `width` still fits there, else on a new one.
inline void flow(float width) {
  ImGui::SameLine();
  if (ImGui::GetContentRegionAvail().x < width) ImGui::NewLine();
}

}  // namespace dice::view
