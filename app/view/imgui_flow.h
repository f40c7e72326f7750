// Rows of widgets that wrap instead of running off a narrow panel: call flow(width) before
// each widget after the first of a row, with the width that widget will take.
#pragma once

#include <imgui.h>

#include <cstdarg>
#include <cstdio>
#include <string>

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

// printf-style text wrapped only at spaces, so a number stays whole (ImGui's TextWrapped also
// breaks after a '.', which turned "0.7090" into "0." and "7090").
inline void text_wrapped_at_spaces(const char* format, ...) {
  char text[512];
  va_list args;
  va_start(args, format);
  std::vsnprintf(text, sizeof text, format, args);
  va_end(args);
  const float space = ImGui::CalcTextSize(" ").x;
  bool first = true;
  for (const char* at = text; *at;) {
    const char* end = at;
    while (*end && *end != ' ') ++end;
    if (end > at) {
      const float width = ImGui::CalcTextSize(at, end).x;
      if (!first) {
        ImGui::SameLine(0, space);
        if (ImGui::GetContentRegionAvail().x < width) ImGui::NewLine();
      }
      ImGui::TextUnformatted(at, end);
      first = false;
    }
    at = *end ? end + 1 : end;
  }
}

}  // namespace dice::view
