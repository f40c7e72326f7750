#include <cmath>
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <nlohmann/json.hpp>

#include "app/dice/commands.h"
#include "app/dice/options.h"
#include "app/dice/progress.h"
#include "core/evaluate.h"

namespace dice::cli {
namespace {

// "nms:0.5,clustering:1,random" → one SelectOptions each; the rest (K, distance, seed) from base.
std::vector<SelectOptions> parse_selections(const std::string& text, const SelectOptions& base) {
  std::vector<SelectOptions> out;
  size_t at = 0;
  while (at <= text.size()) {
    const size_t comma = std::min(text.find(',', at), text.size());
    const std::string item = text.substr(at, comma - at);
    const size_t colon = item.find(':');
    SelectOptions so = base;
    const std::string name = item.substr(0, colon);
    if (name != "nms" && name != "clustering" && name != "random")
      fail("--selections: '" + item + "' is not nms[:ω], clustering[:r] or random");
    so.selector = parse_selector(name);
    if (colon != std::string::npos) {
      if (so.selector == SelectorKind::random)
        fail("--selections: '" + item + "': random takes no parameter");
      const std::string number = item.substr(colon + 1);
      char* end = nullptr;
      const double v = std::strtod(number.c_str(), &end);
      if (number.empty() || *end != '\0' || !(v > 0) || !std::isfinite(v))
        fail("--selections: '" + item + "': expected a distance > 0 in metres after ':'");
      (so.selector == SelectorKind::nms ? so.omega : so.cluster_radius) = v;
    }
    out.push_back(so);
    at = comma + 1;
  }
  return out;
}

std::string selection_label(const SelectOptions& s) {
  char buf[64];
  if (s.selector == SelectorKind::nms)
    std::snprintf(buf, sizeof buf, "nms (ω = %.3g m)", s.omega);
  else if (s.selector == SelectorKind::clustering)
    std::snprintf(buf, sizeof buf, "clustering (r = %.3g m)", s.cluster_radius);
  else
    std::snprintf(buf, sizeof buf, "random");
  return buf;
}

nlohmann::ordered_json at_k_json(const std::vector<EvalAtK>& at_k) {
  nlohmann::ordered_json rows = nlohmann::ordered_json::array();
  for (const EvalAtK& e : at_k)
    rows.push_back({{"K", e.K}, {"min_ade", e.min_ade}, {"min_fde", e.min_fde},
                    {"miss_rate", e.miss_rate}, {"miss_rate_max", e.miss_rate_max},
                    {"regret", e.regret}});
  return rows;
}

}  // namespace

int cmd_eval(const Tokens& tokens) {
  const std::vector<FlagSpec> flags =
      std::vector<FlagSpec>{{"model", true, "weights file", PathRole::input},
                            {"data", true, "ETH/UCY directory (default: $DICE_DATA)"},
                            {"fold", true, "eth | hotel | univ | zara1 | zara2"},
                            {"split", true, "train | val | test (default test)"},
                            {"ks", true, "comma-separated K values (default 1,5,10,20)"},
                            {"limit", true, "only the first N agents (after --stride)"},
                            {"stride", true, "every n-th agent (default 1)"},
                            {"json", true, "write the results here", PathRole::output},
                            {"per-agent", false, "include every agent's numbers in the JSON"},
                            {"selections", true,
                             "several selections on the same samples, e.g. nms:0.5,nms:1,clustering:0.5,random "
                             "(replaces --select/--omega/--radius)"},
                            {"input-scale", true,
                             "multiply scene coordinates by S before the model, report metres of the "
                             "recording (MID's ETH convention: 0.6; default 1)"},
                            {"help", false, "this text"}} +
      kPredictFlags;
  Args args("eval", tokens, flags);
  if (args.has("help")) {
    std::puts(Args::usage("eval", flags).c_str());
    return 0;
  }
  const std::string model_path = args.required("model");
  const DiceModel model = DiceModel::load(model_path);
  const std::string dir = resolve_data_dir(args.str("data", ""));
  if (dir.empty()) fail("--data: no ETH/UCY directory given and DICE_DATA is not set");
  const std::string fold = args.required("fold");
  const Split split = parse_split(args.str("split", "test"));
  EvalOptions eo;
  eo.predict = predict_options_from(args, model.config());
  std::vector<int64_t> ks = args.integer_list("ks", {1, 5, 10, 20}, 1, 100000);
  eo.Ks.assign(ks.begin(), ks.end());
  eo.limit = static_cast<int>(args.integer("limit", 0, 0, INT32_MAX));
  eo.stride = static_cast<int>(args.integer("stride", 1, 1, INT32_MAX));
  eo.input_scale = args.number("input-scale", 1.0);
  if (!(eo.input_scale > 0) || !std::isfinite(eo.input_scale))
    fail("--input-scale: expected a factor > 0, got " + args.str("input-scale", ""));
  if (auto list = args.value("selections")) {
    for (const char* replaced : {"select", "omega", "radius"})
      if (args.has(replaced))
        fail(std::string("--selections replaces --") + replaced + "; give one or the other");
    std::vector<SelectOptions> all = parse_selections(*list, eo.predict.select);
    eo.predict.select = all.front();
    eo.extra_selections.assign(all.begin() + 1, all.end());
  }
  const std::vector<Scene> scenes = load_split(dir, fold, split);
  WindowSpec spec;
  spec.T_p = model.config().T_p;
  spec.T_f = model.config().T_f;
  const std::vector<SampleRef> windows = enumerate_windows(scenes, spec);

  Progress bar("eval " + fold + " " + split_name(split));
  const EvalResult r = evaluate(model, scenes, windows, eo, [&](int done, int total) {
    bar.update(done, total);
  });
  bar.finish();

  const PredictOptions& o = eo.predict;
  std::printf("%s %s: %d agents, M = %d, %s %d steps", fold.c_str(), split_name(split), r.agents,
              o.M, o.sampler == SamplerKind::ddim ? "DDIM" : "DDPM", o.steps);
  if (eo.input_scale != 1.0) std::printf(", input × %.3g (errors in recording metres)", eo.input_scale);
  std::printf(", %.1f s\n", r.wall_seconds);
  for (const SelectionEval& se : r.selections) {
    std::printf("select %s\n", selection_label(se.select).c_str());
    std::printf("%5s %9s %9s %7s %9s %8s\n", "K", "minADE", "minFDE", "MR", "MR(max)", "regret");
    for (const EvalAtK& e : se.at_k)
      std::printf("%5d %9.3f %9.3f %7.3f %9.3f %8.3f\n", e.K, e.min_ade, e.min_fde, e.miss_rate,
                  e.miss_rate_max, e.regret);
  }
  std::printf("oracle best of %d: minADE %.3f minFDE %.3f; scorer rank correlation %.3f (%d agents)\n",
              o.M, r.oracle_ade, r.oracle_fde, r.mean_rank_corr, r.rank_corr_agents);
  std::printf("reference without parameters (centrality, -mean ADE to the other samples): rank "
              "correlation %.3f, its top-1 ADE %.3f FDE %.3f\n",
              r.mean_centrality_rank_corr, r.medoid_ade, r.medoid_fde);

  if (auto path = args.value("json")) {
    nlohmann::ordered_json j;
    j["fold"] = fold;
    j["split"] = split_name(split);
    j["model"] = model_path;
    j["agents"] = r.agents;
    j["samples"] = o.M;
    j["sampler"] = o.sampler == SamplerKind::ddim ? "ddim" : "ddpm";
    j["steps"] = o.steps;
    j["seed"] = o.seed;
    j["select"] = selector_name(o.select.selector);
    j["omega"] = o.select.omega;
    j["cluster_radius"] = o.select.cluster_radius;
    j["limit"] = eo.limit;
    j["stride"] = eo.stride;
    j["input_scale"] = eo.input_scale;
    j["wall_seconds"] = r.wall_seconds;
    j["at_k"] = at_k_json(r.at_k);
    nlohmann::ordered_json sels = nlohmann::ordered_json::array();
    for (const SelectionEval& se : r.selections)
      sels.push_back({{"select", selector_name(se.select.selector)},
                      {"omega", se.select.omega},
                      {"cluster_radius", se.select.cluster_radius},
                      {"label", selection_label(se.select)},
                      {"at_k", at_k_json(se.at_k)}});
    j["selections"] = sels;
    j["oracle"] = {{"min_ade", r.oracle_ade}, {"min_fde", r.oracle_fde}};
    j["mean_rank_corr"] = std::isfinite(r.mean_rank_corr) ? nlohmann::json(r.mean_rank_corr)
                                                          : nlohmann::json(nullptr);
    j["centrality"] = {{"mean_rank_corr", std::isfinite(r.mean_centrality_rank_corr)
                                              ? nlohmann::json(r.mean_centrality_rank_corr)
                                              : nlohmann::json(nullptr)},
                       {"top1_ade", r.medoid_ade},
                       {"top1_fde", r.medoid_fde}};
    if (args.has("per-agent")) {
      nlohmann::ordered_json per = nlohmann::ordered_json::array();
      for (const AgentEval& a : r.per_agent)
        per.push_back({{"index", a.index}, {"scene", a.scene}, {"agent", a.agent},
                       {"frame", a.frame}, {"min_ade", a.min_ade}, {"min_fde", a.min_fde},
                       {"oracle_ade", a.oracle_ade}, {"oracle_fde", a.oracle_fde},
                       {"oracle_rank", a.oracle_rank},
                       {"centrality_rank_corr", std::isfinite(a.centrality_rank_corr)
                                                    ? nlohmann::json(a.centrality_rank_corr)
                                                    : nlohmann::json(nullptr)},
                       {"rank_corr", std::isfinite(a.rank_corr) ? nlohmann::json(a.rank_corr)
                                                                 : nlohmann::json(nullptr)}});
      j["per_agent"] = per;
    }
    write_file_atomic(*path, j.dump(2) + "\n");
  }
  return 0;
}

}  // namespace dice::cli
