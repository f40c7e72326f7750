#pragma once

#include "app/dice/args.h"
#include "core/sampling/predict.h"

namespace dice::cli {

// The sampling and selection flags shared by predict, render and eval.
extern const std::vector<FlagSpec> kPredictFlags;
PredictOptions predict_options_from(const Args& args, const ModelConfig& config);

}  // namespace dice::cli
