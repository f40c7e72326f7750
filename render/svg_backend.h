// The draw list as an SVG document (vector output for papers): strokes keep their dash
// patterns (stroke-dasharray), each panel clips through its own clipPath, text stays text.
#pragma once

#include <string>

#include "render/draw_list.h"

namespace dice::render {

// `scale` multiplies the output size; coordinates stay in logical pixels through viewBox.
std::string draw_list_to_svg(const DrawList& list, double scale = 1.0);
void write_svg(const DrawList& list, const std::string& path, double scale = 1.0);  // atomic

}  // namespace dice::render
