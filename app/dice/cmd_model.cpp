#include <cstdio>

#include "app/dice/commands.h"

namespace dice::cli {

int cmd_model(const Tokens& tokens) {
  if (tokens.empty() || (tokens[0] != "init" && tokens[0] != "info"))
    fail("usage: dice model init --config tiny|paper --seed N --out FILE | dice model info --model FILE");
  const std::string verb = tokens[0];
  const Tokens rest(tokens.begin() + 1, tokens.end());
  if (verb == "init") {
    const std::vector<FlagSpec> flags = {
        {"config", true, "tiny | paper, or a JSON config file"},
        {"seed", true, "initialisation seed (default 0)"},
        {"data-scale", true, "divide displacements by this (default from the config)"},
        {"out", true, "weights file to write"}};
    Args args("model init", rest, flags);
    const std::string which = args.required("config");
    ModelConfig config;
    if (which == "tiny") {
      config = ModelConfig::tiny();
    } else if (which == "paper") {
      config = ModelConfig::paper();
    } else {
      config = ModelConfig::from_json_text(read_file(which), which);
    }
    if (args.has("data-scale")) {
      config.data_scale = args.number("data-scale", config.data_scale);
      if (!(config.data_scale > 0)) fail("--data-scale: must be > 0");
    }
    const std::string out = args.required("out");
    DiceModel::random(config, args.seed("seed", 0)).save(out);
    std::printf("wrote %s: config %s, random weights\n", out.c_str(), config.name.c_str());
    return 0;
  }
  const std::vector<FlagSpec> flags = {{"model", true, "weights file"}};
  Args args("model info", rest, flags);
  const std::string path = args.required("model");
  const DiceModel model = DiceModel::load(path);
  int64_t params = 0;
  for (const auto& [name, t] : model.weights().tensors) params += t.numel();
  std::printf("%s: %zu tensors, %lld parameters\n%s\n", path.c_str(),
              model.weights().tensors.size(), static_cast<long long>(params),
              model.config().to_json_text().c_str());
  return 0;
}

}  // namespace dice::cli
