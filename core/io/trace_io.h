// Reading a trace (docs/trace.md) back into a Prediction: the inverse of
// prediction_to_trace_json, so figures and the viewer can work from a saved file without the
// model. Strict: every field is required with its documented type and shape, and an error names
// the file and the field ("out/trace.json: steps[3].x0[7][11]: expected 2 numbers").
#pragma once

#include <string>

#include "core/sampling/predict.h"

namespace dice {

Prediction prediction_from_trace_json(const std::string& text, const std::string& source);
Prediction read_trace(const std::string& path);

}  // namespace dice
