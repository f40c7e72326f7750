#pragma once

#include <string>
#include <vector>

#include "app/dice/args.h"
#include "core/data/dataset.h"
#include "core/model/model.h"

namespace dice::cli {

using Tokens = std::vector<std::string>;

int cmd_data(const Tokens& tokens);
int cmd_predict(const Tokens& tokens);
int cmd_bench(const Tokens& tokens);
int cmd_model(const Tokens& tokens);
int cmd_synth(const Tokens& tokens);
int cmd_render(const Tokens& tokens);
int cmd_eval(const Tokens& tokens);
int cmd_train(const Tokens& tokens);

// --scene FILE | --data DIR --fold F --split S, then --index I [--agent ID].
extern const std::vector<FlagSpec> kSampleFlags;
struct ChosenSample {
  AgentSample sample;
  std::string description;  // "biwi_eth agent 12 frame 780 (test sample 41 of 364)"
};
ChosenSample choose_sample(const Args& args, const ModelConfig& config);

// Appends b to a.
std::vector<FlagSpec> operator+(std::vector<FlagSpec> a, const std::vector<FlagSpec>& b);

}  // namespace dice::cli
