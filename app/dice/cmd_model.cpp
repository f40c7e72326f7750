#include <cstdio>

#include "app/dice/commands.h"

namespace dice::cli {

namespace {

const char* kModelUsage =
    "usage: dice model init --config tiny|paper|FILE.json --seed N --out FILE\n"
    "       dice model info --model FILE\n"
    "       dice model rewrite --model FILE --out FILE   (same tensors, with a content hash)\n"
    "  (dice model VERB --help lists the flags of VERB)";

const std::vector<FlagSpec> kInitFlags = {
    {"config", true, "tiny | paper, or a JSON model config file (docs/model.md lists the fields)",
     PathRole::input},
    {"seed", true, "initialisation seed (default 0)"},
    {"data-scale", true, "divide displacements by this (default from the config)"},
    {"out", true, "weights file to write", PathRole::output},
    {"help", false, "this text"}};
const std::vector<FlagSpec> kInfoFlags = {{"model", true, "weights file", PathRole::input},
                                          {"help", false, "this text"}};
const std::vector<FlagSpec> kRewriteFlags = {
    {"model", true, "weights file to read", PathRole::input},
    {"out", true, "weights file to write (another path; rename it over the old one after)",
     PathRole::output},
    {"help", false, "this text"}};

}  // namespace

int cmd_model(const Tokens& tokens) {
  if (!tokens.empty() && (tokens[0] == "--help" || tokens[0] == "-h")) {
    std::puts(kModelUsage);
    return 0;
  }
  if (tokens.empty() || (tokens[0] != "init" && tokens[0] != "info" && tokens[0] != "rewrite"))
    fail(std::string(kModelUsage).substr(0, std::string(kModelUsage).find('\n')) +
         " (or info, rewrite; dice model --help)");
  const std::string verb = tokens[0];
  const Tokens rest(tokens.begin() + 1, tokens.end());
  const std::vector<FlagSpec>& flags =
      verb == "init" ? kInitFlags : verb == "info" ? kInfoFlags : kRewriteFlags;
  Args args("model " + verb, rest, flags);
  if (args.has("help")) {
    std::puts(Args::usage("model " + verb, flags).c_str());
    return 0;
  }
  if (verb == "init") {
    const std::string which = args.required("config");
    ModelConfig config;
    if (which == "tiny") {
      config = ModelConfig::tiny();
    } else if (which == "paper") {
      config = ModelConfig::paper();
    } else {
      config = ModelConfig::from_json_text(read_file(which, kMaxConfigFileBytes), which);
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
  const std::string path = args.required("model");
  const DiceModel model = DiceModel::load(path);
  if (verb == "rewrite") {
    const std::string out = args.required("out");
    model.save(out);
    std::printf("wrote %s: the %zu tensors of %s, with a content hash\n", out.c_str(),
                model.weights().tensors.size(), path.c_str());
    return 0;
  }
  int64_t params = 0;
  for (const auto& entry : model.weights().tensors) params += entry.second.numel();
  std::printf("%s: %zu tensors, %lld parameters, content hash %s\n%s\n", path.c_str(),
              model.weights().tensors.size(), static_cast<long long>(params),
              model.content_hash_verified() ? "verified" : "absent (loaded unverified)",
              model.config().to_json_text().c_str());
  return 0;
}

}  // namespace dice::cli
