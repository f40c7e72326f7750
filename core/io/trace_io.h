// Reading a trace (docs/trace.md) back into a Prediction: the inverse of
// prediction_to_trace_json, so figures and the viewer can work from a saved file without the
// model. Strict: every field is required with its documented type and shape, and an error names
// the file and the field ("out/trace.json: steps[3].x0[7][11]: expected 2 numbers").
#pragma once

#include <string>

#include "core/sampling/predict.h"

namespace dice {

// The open form's states: [M][T][2] in `frame` (world | agent) and `kind` (positions |
// displacements | velocities), `scale` units per metre → world positions, M×T×2.
std::vector<float> states_to_world(const std::vector<float>& values, int M, int T,
                                   const std::string& frame, const std::string& kind, double scale,
                                   double dt, const AgentFrame& agent);
// World positions M×T×2 → the model units of a model with data_scale 1: agent-frame
// displacements (what a Prediction's sampling steps hold).
std::vector<float> world_to_model_units(const std::vector<float>& world, int M, int T,
                                        const AgentFrame& agent);

Prediction prediction_from_trace_json(const std::string& text, const std::string& source);
Prediction read_trace(const std::string& path);

}  // namespace dice
