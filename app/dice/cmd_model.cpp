#include <cmath>
#include <cstdio>

#include "app/dice/commands.h"

namespace dice::cli {

namespace {

const char* kModelUsage =
    "usage: dice model init --config tiny|paper|FILE.json --seed N --out FILE\n"
    "       dice model info --model FILE\n"
    "       dice model rewrite --model FILE --out FILE   (same tensors, with a content hash)\n"
    "       dice model set-selection --model FILE [--select S] [--omega W] [--radius R]\n"
    "                 [--distance D] [--medoid-temperature T|uniform] --chosen-on TEXT --out FILE\n"
    "       dice model set-selection --model FILE --clear --out FILE\n"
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
const std::vector<FlagSpec> kSetSelectionFlags = {
    {"model", true, "weights file to read", PathRole::input},
    {"select", true, "nms | random | clustering | kmedoids (default: as recorded, else nms)"},
    {"omega", true, "NMS threshold ω in metres (default: as recorded, else 1.0)"},
    {"radius", true, "clustering ADE radius r in metres (default: as recorded, else 1.0)"},
    {"distance", true,
     "NMS and k-medoids distance endpoint | ade (default: as recorded, else endpoint)"},
    {"medoid-temperature", true,
     "k-medoids weights softmax(score / T), T in (0, 1000], or 'uniform' (default: as recorded, "
     "else uniform)"},
    {"chosen-on", true,
     "where and how the values were chosen, e.g. 'zara1 val, lowest minFDE20 of nms:0.5,nms:1' "
     "(never the test split; `dice eval --write-selection` writes this itself)"},
    {"clear", false, "remove the recorded selection instead (back to the built-in defaults)"},
    {"out", true, "weights file to write (another path)", PathRole::output},
    {"help", false, "this text"}};

// A distance flag: a finite number of metres > 0, as the weights file requires.
double metres_flag(const Args& args, const char* name, double fallback) {
  const double v = args.number(name, fallback);
  return std::string(name) == "omega" ? checked_omega(v, "--omega")
                                      : checked_cluster_radius(v, std::string("--") + name);
}

}  // namespace

int cmd_model(const Tokens& tokens) {
  if (!tokens.empty() && (tokens[0] == "--help" || tokens[0] == "-h")) {
    std::puts(kModelUsage);
    return 0;
  }
  if (tokens.empty() || (tokens[0] != "init" && tokens[0] != "info" && tokens[0] != "rewrite" &&
                         tokens[0] != "set-selection"))
    fail(std::string(kModelUsage).substr(0, std::string(kModelUsage).find('\n')) +
         " (or info, rewrite, set-selection; dice model --help)");
  const std::string verb = tokens[0];
  const Tokens rest(tokens.begin() + 1, tokens.end());
  const std::vector<FlagSpec>& flags = verb == "init"            ? kInitFlags
                                       : verb == "info"          ? kInfoFlags
                                       : verb == "set-selection" ? kSetSelectionFlags
                                                                 : kRewriteFlags;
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
  DiceModel model = DiceModel::load(path);
  if (verb == "set-selection") {
    const std::string out = args.required("out");
    if (args.has("clear")) {
      for (const char* other :
           {"select", "omega", "radius", "distance", "medoid-temperature", "chosen-on"})
        if (args.has(other))
          fail(std::string("--clear removes the recorded selection; drop --") + other);
      model.set_selection_defaults(std::nullopt);
      model.save(out);
      std::printf("wrote %s: the tensors of %s, without recorded selection settings\n",
                  out.c_str(), path.c_str());
      return 0;
    }
    SelectionSettings s = model.selection_defaults().value_or(SelectionSettings{});
    if (args.has("select")) s.selector = parse_selector(args.required("select"));
    s.omega = metres_flag(args, "omega", s.omega);
    s.cluster_radius = metres_flag(args, "radius", s.cluster_radius);
    if (args.has("distance")) s.distance = parse_distance(args.required("distance"));
    if (args.has("medoid-temperature")) {
      const std::string t = args.required("medoid-temperature");
      s.medoid_temperature = t == "uniform"
                                 ? 0.0
                                 : checked_medoid_temperature(args.number("medoid-temperature", 0),
                                                              "--medoid-temperature");
    }
    s.chosen_on = args.required("chosen-on");
    model.set_selection_defaults(s);
    model.save(out);
    std::printf("wrote %s: the tensors of %s; selection %s\n", out.c_str(), path.c_str(),
                s.to_json_text().c_str());
    return 0;
  }
  if (verb == "rewrite") {
    const std::string out = args.required("out");
    model.save(out);
    std::printf("wrote %s: the %zu tensors of %s, with a content hash\n", out.c_str(),
                model.weights().tensors.size(), path.c_str());
    return 0;
  }
  int64_t params = 0;
  for (const auto& entry : model.weights().tensors) params += entry.second.numel();
  // One line, then the config JSON alone (scripts read everything after the first line).
  const auto& selection = model.selection_defaults();
  std::printf("%s: %zu tensors, %lld parameters, content hash %s; selection (the default of "
              "predict, eval, render and the viewer): %s\n%s\n",
              path.c_str(), model.weights().tensors.size(), static_cast<long long>(params),
              model.content_hash_verified() ? "verified" : "absent (loaded unverified)",
              selection ? selection->to_json_text().c_str()
                        : "none recorded (built-in: nms, ω = 1 m, endpoint distance; r = 1 m)",
              model.config().to_json_text().c_str());
  return 0;
}

}  // namespace dice::cli
