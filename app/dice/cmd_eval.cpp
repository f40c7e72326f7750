#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>

#include "app/dice/commands.h"
#include "app/dice/options.h"
#include "app/dice/progress.h"
#include "core/evaluate.h"

namespace dice::cli {

int cmd_eval(const Tokens& tokens) {
  const std::vector<FlagSpec> flags =
      std::vector<FlagSpec>{{"model", true, "weights file"},
                            {"data", true, "ETH/UCY directory (default: $DICE_DATA)"},
                            {"fold", true, "eth | hotel | univ | zara1 | zara2"},
                            {"split", true, "train | val | test (default test)"},
                            {"ks", true, "comma-separated K values (default 1,5,10,20)"},
                            {"limit", true, "only the first N agents (after --stride)"},
                            {"stride", true, "every n-th agent (default 1)"},
                            {"json", true, "write the results here"},
                            {"per-agent", false, "include every agent's numbers in the JSON"},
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
  std::printf("%s %s: %d agents, M = %d, %s %d steps, select %s", fold.c_str(), split_name(split),
              r.agents, o.M, o.sampler == SamplerKind::ddim ? "DDIM" : "DDPM", o.steps,
              selector_name(o.select.selector));
  if (o.select.selector == SelectorKind::nms) std::printf(" (ω = %.3g m)", o.select.omega);
  if (o.select.selector == SelectorKind::clustering) std::printf(" (r = %.3g m)", o.select.cluster_radius);
  std::printf(", %.1f s\n", r.wall_seconds);
  std::printf("%5s %9s %9s %7s %9s %8s\n", "K", "minADE", "minFDE", "MR", "MR(max)", "regret");
  for (const EvalAtK& e : r.at_k)
    std::printf("%5d %9.3f %9.3f %7.3f %9.3f %8.3f\n", e.K, e.min_ade, e.min_fde, e.miss_rate,
                e.miss_rate_max, e.regret);
  std::printf("oracle best of %d: minADE %.3f minFDE %.3f; scorer rank correlation %.3f (%d agents)\n",
              o.M, r.oracle_ade, r.oracle_fde, r.mean_rank_corr, r.rank_corr_agents);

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
    j["wall_seconds"] = r.wall_seconds;
    nlohmann::ordered_json rows = nlohmann::ordered_json::array();
    for (const EvalAtK& e : r.at_k)
      rows.push_back({{"K", e.K}, {"min_ade", e.min_ade}, {"min_fde", e.min_fde},
                      {"miss_rate", e.miss_rate}, {"miss_rate_max", e.miss_rate_max},
                      {"regret", e.regret}});
    j["at_k"] = rows;
    j["oracle"] = {{"min_ade", r.oracle_ade}, {"min_fde", r.oracle_fde}};
    j["mean_rank_corr"] = std::isfinite(r.mean_rank_corr) ? nlohmann::json(r.mean_rank_corr)
                                                          : nlohmann::json(nullptr);
    if (args.has("per-agent")) {
      nlohmann::ordered_json per = nlohmann::ordered_json::array();
      for (const AgentEval& a : r.per_agent)
        per.push_back({{"index", a.index}, {"scene", a.scene}, {"agent", a.agent},
                       {"frame", a.frame}, {"min_ade", a.min_ade}, {"min_fde", a.min_fde},
                       {"oracle_ade", a.oracle_ade}, {"oracle_fde", a.oracle_fde},
                       {"oracle_rank", a.oracle_rank},
                       {"rank_corr", std::isfinite(a.rank_corr) ? nlohmann::json(a.rank_corr)
                                                                 : nlohmann::json(nullptr)}});
      j["per_agent"] = per;
    }
    write_file_atomic(*path, j.dump(2) + "\n");
  }
  return 0;
}

}  // namespace dice::cli
