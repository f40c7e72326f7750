#pragma once

#include "app/dice/args.h"
#include "core/sampling/predict.h"

namespace dice::cli {

// The sampling and selection flags shared by predict, render and eval.
extern const std::vector<FlagSpec> kPredictFlags;
// Selector, ω, distance and r default to the model's recorded selection (default_select_options);
// each flag overrides its own field only.
PredictOptions predict_options_from(const Args& args, const DiceModel& model);
// --precision (default fp32) as it will run: bf16 falls back to fp32 where the CPU cannot run it,
// with the note printed once, before any work, so what a command records is what ran.
Precision precision_from(const Args& args);
// One line naming the recorded selection and where it was chosen, or "" for a file without one.
std::string recorded_selection_note(const DiceModel& model);

}  // namespace dice::cli
