#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <limits>
#include <nlohmann/json.hpp>
#include <optional>
#include <tuple>

#include "app/dice/commands.h"
#include "app/dice/options.h"
#include "app/dice/progress.h"
#include "core/io/eval_shard.h"
#include "core/io/json_strict.h"
#include "core/io/prediction_set.h"
#include "core/sampling/evaluate.h"
#include "core/train/train.h"

namespace dice::cli {
namespace {

// "nms:0.5,clustering:1,kmedoids,kmedoids:4,random" → one SelectOptions each; the rest (K,
// distance, seed) from base. A bare kmedoids has uniform weights, kmedoids:T softmax(Ŝ/T).
std::vector<SelectOptions> parse_selections(const std::string& text, const SelectOptions& base) {
  std::vector<SelectOptions> out;
  size_t at = 0;
  while (at <= text.size()) {
    const size_t comma = std::min(text.find(',', at), text.size());
    const std::string item = text.substr(at, comma - at);
    const size_t colon = item.find(':');
    SelectOptions so = base;
    const std::string name = item.substr(0, colon);
    if (name != "nms" && name != "clustering" && name != "random" && name != "kmedoids" &&
        name != "first")
      fail("--selections: '" + item +
           "' is not nms[:ω], clustering[:r], kmedoids[:T], random or first");
    so.selector = parse_selector(name);
    if (so.selector == SelectorKind::kmedoids) so.medoid_temperature = 0;
    if (colon != std::string::npos) {
      if (so.selector == SelectorKind::random || so.selector == SelectorKind::first)
        fail("--selections: '" + item + "': " + name + " takes no parameter");
      const double v = parse_finite_number(item.substr(colon + 1), "--selections: '" + item + "'");
      if (so.selector == SelectorKind::nms)
        so.omega = checked_omega(v, "--selections: '" + item + "'");
      else if (so.selector == SelectorKind::kmedoids)
        so.medoid_temperature = checked_medoid_temperature(v, "--selections: '" + item + "'");
      else
        so.cluster_radius = checked_cluster_radius(v, "--selections: '" + item + "'");
    }
    out.push_back(so);
    at = comma + 1;
  }
  return out;
}

// The --selections spelling of one selection: "nms:0.5", "clustering:1", "kmedoids",
// "kmedoids:4", "random".
std::string selection_spec(const SelectOptions& s) {
  char buf[64];
  if (s.selector == SelectorKind::random) return "random";
  if (s.selector == SelectorKind::first) return "first";
  if (s.selector == SelectorKind::kmedoids && s.medoid_temperature == 0) return "kmedoids";
  if (s.selector == SelectorKind::kmedoids) {
    std::snprintf(buf, sizeof buf, "kmedoids:%.6g", s.medoid_temperature);
    return buf;
  }
  std::snprintf(buf, sizeof buf, "%s:%.6g", selector_name(s.selector),
                s.selector == SelectorKind::nms ? s.omega : s.cluster_radius);
  return buf;
}

// What --write-selection records, all by the lowest minFDE at the largest K (ties to the
// earlier entry): ω of the best nms entry, r of the best clustering entry, and the selector of
// the best entry overall. A parameter no entry swept keeps the model's value (recorded or
// built-in), and chosen_on says so, with where, on what and by which rule.
SelectionSettings choose_selection(const EvalResult& r, const SelectOptions& base,
                                   const std::string& where, const EvalOptions& eo,
                                   size_t windows) {
  if (r.agents == 0) fail("--write-selection: no agent was evaluated, so nothing can be chosen");
  size_t largest = 0;
  for (size_t i = 0; i < r.selections[0].at_k.size(); ++i)
    if (r.selections[0].at_k[i].K > r.selections[0].at_k[largest].K) largest = i;
  const auto fde_of = [&](size_t s) { return r.selections[s].at_k[largest].min_fde; };
  const auto best_of = [&](std::optional<SelectorKind> kind) {
    std::optional<size_t> best;
    for (size_t s = 0; s < r.selections.size(); ++s)
      if ((!kind || r.selections[s].select.selector == *kind) &&
          (!best || fde_of(s) < fde_of(*best)))
        best = s;
    return best;
  };
  const size_t overall = *best_of(std::nullopt);
  const auto nms = best_of(SelectorKind::nms), clustering = best_of(SelectorKind::clustering);
  const auto kmedoids = best_of(SelectorKind::kmedoids);
  SelectionSettings out;
  out.selector = r.selections[overall].select.selector;
  out.omega = nms ? r.selections[*nms].select.omega : base.omega;
  out.cluster_radius = clustering ? r.selections[*clustering].select.cluster_radius
                                  : base.cluster_radius;
  out.distance = base.distance;
  out.medoid_temperature =
      kmedoids ? r.selections[*kmedoids].select.medoid_temperature : base.medoid_temperature;
  const int K = r.selections[0].at_k[largest].K;
  const PredictOptions& o = eo.predict;
  const std::string scaled =
      eo.input_scale != 1.0 ? ", input x " + std::to_string(eo.input_scale) : "";
  char buf[512];
  std::snprintf(buf, sizeof buf,
                "%s, %d of %zu windows (stride %d, limit %d), M = %d %s %d steps seed %llu%s; "
                "by the lowest minFDE%d: selector %s (%.4f m)",
                where.c_str(), r.agents, windows, eo.stride, eo.limit, o.M,
                o.sampler == SamplerKind::ddim ? "DDIM" : "DDPM", o.steps,
                static_cast<unsigned long long>(o.seed), scaled.c_str(), K,
                selection_spec(r.selections[overall].select).c_str(), fde_of(overall));
  std::string text = buf;
  std::snprintf(buf, sizeof buf, nms ? ", ω of the nms entries (%.4f m)" : ", ω not swept",
                nms ? fde_of(*nms) : 0.0);
  text += buf;
  std::snprintf(buf, sizeof buf,
                clustering ? ", r of the clustering entries (%.4f m)" : ", r not swept",
                clustering ? fde_of(*clustering) : 0.0);
  text += buf;
  if (kmedoids)
    text += ", T of the kmedoids entries (" + selection_spec(r.selections[*kmedoids].select) + ")";
  else
    text += ", T not swept";
  text += "; entries ";
  for (size_t s = 0; s < r.selections.size(); ++s)
    text += (s ? ", " : "") + selection_spec(r.selections[s].select);
  out.chosen_on = text;
  return out;
}

nlohmann::ordered_json at_k_json(const std::vector<EvalAtK>& at_k) {
  nlohmann::ordered_json rows = nlohmann::ordered_json::array();
  for (const EvalAtK& e : at_k)
    rows.push_back({{"K", e.K}, {"min_ade", e.min_ade}, {"min_fde", e.min_fde},
                    {"miss_rate", e.miss_rate}, {"miss_rate_max", e.miss_rate_max},
                    {"regret", e.regret}});
  return rows;
}

nlohmann::json number_or_null(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr);
}

nlohmann::ordered_json result_json(const nlohmann::ordered_json& run, const EvalResult& r,
                                   bool per_agent) {
  nlohmann::ordered_json j = run;
  j["agents"] = r.agents;
  j["threads"] = r.threads;
  j["wall_seconds"] = r.wall_seconds;
  j["agents_per_second"] = r.agents_per_second;
  j["at_k"] = at_k_json(r.at_k);
  nlohmann::ordered_json sels = nlohmann::ordered_json::array();
  for (const SelectionEval& se : r.selections)
    sels.push_back({{"select", selector_name(se.select.selector)},
                    {"omega", se.select.omega},
                    {"cluster_radius", se.select.cluster_radius},
                    {"medoid_temperature", number_or_null(se.select.medoid_temperature == 0
                                                              ? std::nan("")
                                                              : se.select.medoid_temperature)},
                    {"label", selection_label(se.select)},
                    {"at_k", at_k_json(se.at_k)}});
  j["selections"] = sels;
  j["oracle"] = {{"min_ade", r.oracle_ade}, {"min_fde", r.oracle_fde}};
  j["mean_rank_corr"] = number_or_null(r.mean_rank_corr);
  j["centrality"] = {{"mean_rank_corr", number_or_null(r.mean_centrality_rank_corr)},
                     {"top1_ade", r.medoid_ade},
                     {"top1_fde", r.medoid_fde}};
  j["constant_velocity"] = {{"ade", r.cv_ade},
                            {"fde", r.cv_fde},
                            {"set_K", kCvSetSize},
                            {"set_min_ade", r.cv_set_min_ade},
                            {"set_min_fde", r.cv_set_min_fde}};
  if (per_agent) {
    nlohmann::ordered_json per = nlohmann::ordered_json::array();
    for (const AgentEval& a : r.per_agent) per.push_back(agent_eval_json(a));
    j["per_agent"] = per;
  }
  return j;
}

void print_tables(int M, const EvalResult& r);

void print_result(const std::string& what, const PredictOptions& o, double input_scale,
                  const EvalResult& r) {
  std::printf("%s: %d agents, M = %d, %s %d steps (%s)", what.c_str(), r.agents, o.M,
              o.sampler == SamplerKind::ddim ? "DDIM" : "DDPM", o.steps,
              precision_name(o.precision));
  if (input_scale != 1.0) std::printf(", input × %.3g (errors in recording metres)", input_scale);
  std::printf(", %.1f s (%.1f agents/s on %d threads)\n", r.wall_seconds, r.agents_per_second,
              r.threads);
  print_tables(o.M, r);
}

void print_set_result(const std::string& what, const PredictionSet& set, const EvalResult& r) {
  std::printf("%s: %d windows of %s, M = %d%s, %.1f s (%.1f windows/s on %d threads)\n",
              what.c_str(), r.agents,
              set.model_name().empty() ? "a prediction set" : printable(set.model_name()).c_str(),
              set.samples(), set.has_scores() ? ", with scores" : ", no scores", r.wall_seconds,
              r.agents_per_second, r.threads);
  print_tables(set.samples(), r);
}

void print_tables(int M, const EvalResult& r) {
  for (const SelectionEval& se : r.selections) {
    std::printf("select %s\n", selection_label(se.select).c_str());
    std::printf("%5s %9s %9s %7s %9s %8s\n", "K", "minADE", "minFDE", "MR", "MR(max)", "regret");
    for (const EvalAtK& e : se.at_k)
      std::printf("%5d %9.3f %9.3f %7.3f %9.3f %8.3f\n", e.K, e.min_ade, e.min_fde, e.miss_rate,
                  e.miss_rate_max, e.regret);
  }
  std::printf(
      "oracle best of %d: minADE %.3f minFDE %.3f; scorer rank correlation %.3f (%d agents)\n", M,
      r.oracle_ade, r.oracle_fde, r.mean_rank_corr, r.rank_corr_agents);
  std::printf("reference without parameters (centrality, -mean ADE to the other samples): rank "
              "correlation %.3f, its top-1 ADE %.3f FDE %.3f\n",
              r.mean_centrality_rank_corr, r.medoid_ade, r.medoid_fde);
  std::printf("reference without a model (constant velocity, the last observed step repeated): "
              "ADE %.3f FDE %.3f; as a fixed set of %d (headings 0, ±15°, ±30°, speeds ×0.5 … "
              "×1.25): minADE %.3f minFDE %.3f\n",
              r.cv_ade, r.cv_fde, kCvSetSize, r.cv_set_min_ade, r.cv_set_min_fde);
}

// "i/n" → (i, n) with 0 <= i < n.
std::pair<int, int> parse_shard(const std::string& text) {
  const size_t slash = text.find('/');
  const auto digits = [](const std::string& t) {
    return !t.empty() && t.size() <= 9 && t.find_first_not_of("0123456789") == std::string::npos;
  };
  if (slash == std::string::npos || !digits(text.substr(0, slash)) || !digits(text.substr(slash + 1)))
    fail("--shard: expected i/n (this process evaluates every n-th window from offset i), got '" +
         text + "'");
  const int i = std::stoi(text.substr(0, slash)), n = std::stoi(text.substr(slash + 1));
  if (n < 1 || i >= n)
    fail("--shard: " + text + ": expected 0 <= i < n (shards 0/" + std::to_string(std::max(n, 1)) +
         " to " + std::to_string(std::max(n, 1) - 1) + "/" + std::to_string(std::max(n, 1)) + ")");
  return {i, n};
}

// `dice eval merge A.json B.json … --json OUT`: the shards of one run back into its result.
int cmd_eval_merge(const Tokens& tokens) {
  std::vector<std::string> files;
  Tokens flag_tokens;
  for (size_t i = 0; i < tokens.size(); ++i) {
    if (tokens[i].rfind("--", 0) == 0) {
      flag_tokens.assign(tokens.begin() + static_cast<long>(i), tokens.end());
      break;
    }
    files.push_back(tokens[i]);
  }
  const std::vector<FlagSpec> flags = {
      {"json", true, "write the merged result here (the same fields as an unsharded run)",
       PathRole::output},
      {"per-agent", false, "include every agent's numbers in the JSON"},
      {"help", false, "this text"}};
  Args args("eval merge SHARD.json…", flag_tokens, flags);
  if (args.has("help")) {
    std::puts(Args::usage("eval merge SHARD.json [SHARD.json …]", flags).c_str());
    return 0;
  }
  if (files.empty()) fail("eval merge: give the shards' JSON files, then --json OUT");
  if (auto out = args.value("json"))
    for (const std::string& f : files) refuse_same_file("--json", *out, "shard", f);

  std::vector<EvalShard> shards;
  for (const std::string& file : files) shards.push_back(read_eval_shard(file));
  std::vector<AgentEval> agents = merge_eval_shards(shards);
  const nlohmann::ordered_json run = shards.front().run;
  const std::vector<SelectOptions> selections = run_selections(run, files.front());
  const std::vector<int> Ks = run_ks(run, files.front());
  const int count = shards.front().count;
  double wall = 0;
  for (const EvalShard& shard : shards) wall += shard.wall_seconds;
  EvalResult r = reduce_agent_evals(std::move(agents), selections, Ks);
  r.wall_seconds = wall;
  r.agents_per_second = wall > 0 ? r.agents / wall : 0;
  r.threads = 0;
  PredictOptions o;
  double input_scale = 1;
  if (run.contains("predictions_sha256")) {
    if (!run.contains("samples")) fail(files.front() + ": run: no \"samples\"");
    const int M = static_cast<int>(
        json_integer(run.at("samples"), files.front() + ": run.samples", 1, kMaxSamples));
    std::printf("merged %d shards of a prediction set: %d windows\n", count, r.agents);
    print_tables(M, r);
  } else {
    try {
      o.M = static_cast<int>(
          json_integer(run.at("samples"), files.front() + ": run.samples", 1, kMaxSamples));
      o.steps = static_cast<int>(
          json_integer(run.at("steps"), files.front() + ": run.steps", 1, 1000000));
      o.sampler = parse_sampler(run.at("sampler").get<std::string>());
      input_scale = run.at("input_scale").get<double>();
      if (run.contains("precision"))
        o.precision = parse_precision(run.at("precision").get<std::string>(),
                                      files.front() + ": run.precision");
    } catch (const nlohmann::json::exception& e) {
      fail(files.front() + ": run: " + e.what());
    }
    print_result("merged " + std::to_string(count) + " shards", o, input_scale, r);
  }
  if (auto path = args.value("json")) {
    nlohmann::ordered_json out = result_json(run, r, args.has("per-agent"));
    out["merged_shards"] = count;
    out.erase("threads");
    write_file_atomic(*path, out.dump(2) + "\n");
  }
  return 0;
}

// --selections (replacing --select/--omega/--radius): the first is eo.predict.select, the rest
// are scored on the same samples.
void apply_selections(const Args& args, const SelectOptions& base, EvalOptions& eo) {
  const auto list = args.value("selections");
  if (!list) return;
  for (const char* replaced : {"select", "omega", "radius"})
    if (args.has(replaced))
      fail(std::string("--selections replaces --") + replaced + "; give one or the other");
  std::vector<SelectOptions> all = parse_selections(*list, base);
  eo.predict.select = all.front();
  eo.extra_selections.assign(all.begin() + 1, all.end());
}

// One window's line of windows_sha256: what identifies a window on any host.
std::string window_id_line(const std::string& scene, int64_t agent, int64_t frame) {
  return scene + '\0' + std::to_string(agent) + '\0' + std::to_string(frame) + '\n';
}

// The run's selections, as shards record them and merge reads them (run_selections).
nlohmann::ordered_json selections_json(const EvalOptions& eo) {
  nlohmann::ordered_json list = nlohmann::ordered_json::array();
  std::vector<SelectOptions> all = {eo.predict.select};
  all.insert(all.end(), eo.extra_selections.begin(), eo.extra_selections.end());
  for (const SelectOptions& so : all)
    list.push_back({{"select", selector_name(so.selector)},
                    {"omega", so.omega},
                    {"cluster_radius", so.cluster_radius},
                    {"medoid_temperature", so.medoid_temperature}});
  return list;
}

// Updates `bar` with the rate so far, in `unit`s per second.
ProgressFn rate_progress(Progress& bar, const char* unit) {
  const auto started = std::chrono::steady_clock::now();
  return [&bar, started, unit](int done, int total) {
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    char rate[48];
    std::snprintf(rate, sizeof rate, "%.1f %s/s", seconds > 0 ? done / seconds : 0.0, unit);
    bar.update(done, total, rate);
  };
}

// The result JSON: the flat fields first (the layout scripts/results_tables.py reads), then for
// a shard the run again as one object, what shards must share to be merged.
void write_result_json(const std::string& path, const nlohmann::ordered_json& run,
                       const EvalResult& r, const EvalOptions& eo, bool per_agent, bool sharded) {
  nlohmann::ordered_json j = result_json(run, r, per_agent || sharded);
  if (sharded) {
    j["shard"] = {
        {"index", eo.shard_index},
        {"count", eo.shard_count},
        {"windows", shard_window_count(run["windows"].get<int>(), eo.shard_index, eo.shard_count)}};
    j["run"] = run;
  }
  write_file_atomic(path, j.dump(2) + "\n");
}

std::string shard_tag(const EvalOptions& eo, bool sharded) {
  return sharded ? " shard " + std::to_string(eo.shard_index) + "/" + std::to_string(eo.shard_count)
                 : std::string();
}

// `dice eval --predictions SET`: another model's samples, measured as a model run is.
int eval_prediction_set(const Args& args) {
  for (const char* flag :
       {"model", "data", "fold", "split", "scene", "scenes", "no-lanes", "part", "write-selection",
        "input-scale", "samples", "steps", "sampler", "eta-ddim", "seed", "precision", "k",
        "write-predictions", "predictions-per-file"})
    if (args.has(flag))
      fail(std::string("--predictions: --") + flag +
           " does not apply to a prediction set (its samples are given; docs/predictions.md)");
  const std::vector<std::string> paths = prediction_set_paths(args.required("predictions"));
  if (auto out = args.value("json"))
    for (const std::string& p : paths) refuse_same_file("--json", *out, "prediction set", p);
  const PredictionSet set = PredictionSet::open(paths);
  EvalOptions eo;
  eo.predict.M = set.samples();
  SelectOptions& base = eo.predict.select;
  base.selector = args.has("select") ? parse_selector(args.required("select"))
                  : set.has_scores() ? SelectorKind::nms
                                     : SelectorKind::clustering;
  base.omega = checked_omega(args.number("omega", 1.0), "--omega");
  base.distance =
      args.has("distance") ? parse_distance(args.required("distance")) : TrajDistance::endpoint;
  base.cluster_radius = checked_cluster_radius(args.number("radius", 1.0), "--radius");
  base.medoid_temperature =
      args.has("medoid-temperature")
          ? checked_medoid_temperature(args.number("medoid-temperature", 0), "--medoid-temperature")
          : 0;
  base.seed = args.seed("select-seed", 0);
  eo.threads = static_cast<int>(args.integer("threads", 0, 0, 1024));
  const std::vector<int64_t> default_ks =
      set.samples() >= 20 ? std::vector<int64_t>{1, 5, 10, 20} : std::vector<int64_t>{1};
  std::vector<int64_t> ks = args.integer_list("ks", default_ks, 1, 100000);
  eo.Ks.assign(ks.begin(), ks.end());
  eo.limit = static_cast<int>(args.integer("limit", 0, 0, INT32_MAX));
  eo.stride = static_cast<int>(args.integer("stride", 1, 1, INT32_MAX));
  if (auto shard = args.value("shard"))
    std::tie(eo.shard_index, eo.shard_count) = parse_shard(*shard);
  apply_selections(args, base, eo);

  nlohmann::ordered_json run;
  nlohmann::ordered_json files = nlohmann::ordered_json::array();
  for (const std::string& p : paths) files.push_back(path_to_json(p));
  run["predictions"] = files;
  run["predictions_sha256"] = set.content_hash();
  run["model"] = set.model_name();
  {
    Sha256 chosen;
    const std::vector<int> run_windows =
        chosen_windows(static_cast<int>(set.windows()), eo.stride, eo.limit);
    for (int i : run_windows) {
      const std::string id = window_id_line(set.scene(i), set.agent(i), set.frame(i));
      chosen.update(id.data(), id.size());
    }
    run["windows"] = run_windows.size();
    run["windows_sha256"] = chosen.hex_digest();
  }
  run["samples"] = set.samples();
  run["select"] = selector_name(eo.predict.select.selector);
  run["omega"] = eo.predict.select.omega;
  run["cluster_radius"] = eo.predict.select.cluster_radius;
  run["distance"] = distance_name(eo.predict.select.distance);
  run["select_seed"] = eo.predict.select.seed;
  run["ks"] = eo.Ks;
  run["limit"] = eo.limit;
  run["stride"] = eo.stride;
  run["selections"] = selections_json(eo);

  const std::string what = paths.size() == 1
                               ? paths.front()
                               : paths.front() + " … (" + std::to_string(paths.size()) + " files)";
  const bool sharded = args.has("shard");
  Progress bar("eval " + what + shard_tag(eo, sharded));
  const EvalResult r = evaluate_set(set, eo, rate_progress(bar, "windows"));
  bar.finish();
  print_set_result(what + (sharded ? " (shard " + *args.value("shard") + ")" : std::string()), set,
                   r);
  if (auto path = args.value("json"))
    write_result_json(*path, run, r, eo, args.has("per-agent"), sharded);
  return 0;
}

}  // namespace

int cmd_eval(const Tokens& tokens) {
  if (!tokens.empty() && tokens[0] == "merge")
    return cmd_eval_merge(Tokens(tokens.begin() + 1, tokens.end()));
  std::vector<FlagSpec> predict_flags = kPredictFlags;
  for (FlagSpec& f : predict_flags)
    if (f.name == "threads") f.help = "agents evaluated at once, one thread each (default: every core)";
  const std::vector<FlagSpec> flags =
      std::vector<FlagSpec>{
          {"model", true, "weights file", PathRole::input},
          {"data", true, "ETH/UCY directory (default: $DICE_DATA)"},
          {"fold", true, "eth | hotel | univ | zara1 | zara2"},
          {"split", true, "train | val | test (default test)"},
          {"scene", true, "evaluate the windows of a scene file instead", PathRole::input},
          {"scenes", true,
           "evaluate a split of a scene set instead: DIR/train, DIR/val, "
           "DIR/test of scene files (--split, default test)"},
          {"no-lanes", false,
           "remove every lane before predicting (the same windows without the "
           "map: what the map branch adds)"},
          {"ks", true, "comma-separated K values (default 1,5,10,20)"},
          {"limit", true, "only the first N agents (after --stride)"},
          {"stride", true, "every n-th agent (default 1)"},
          {"part", true,
           "with --split val: held | fit, only the windows dice train "
           "--candidates val holds out for the scorer (held) or trains it on (fit)"},
          {"shard", true,
           "i/n: every n-th of those agents from offset i, a partial result for "
           "`dice eval merge` (docs/eval.md)"},
          {"json", true, "write the results here", PathRole::output},
          {"per-agent", false, "include every agent's numbers in the JSON"},
          {"selections", true,
           "several selections on the same samples, e.g. nms:0.5,nms:1,clustering:0.5,random "
           "(replaces --select/--omega/--radius)"},
          {"write-selection", true,
           "with --selections on a train or val split: write a copy of the "
           "model recording the one with the lowest minFDE at the largest K "
           "(docs/eval.md)",
           PathRole::output},
          {"predictions", true,
           "evaluate a prediction set instead of a model: FILE, A,B,… or a "
           "directory of set files (docs/predictions.md)"},
          {"write-predictions", true,
           "also write every evaluated window's samples, scores, history, "
           "truth and ids as a prediction set (docs/predictions.md)",
           PathRole::output},
          {"predictions-per-file", true,
           "with --write-predictions: N windows per file, FILE.part-0000… "
           "(default: one file)"},
          {"input-scale", true,
           "multiply scene coordinates by S before the model, report metres of the "
           "recording (MID's ETH convention: 0.6; default 1)"},
          {"help", false, "this text"}} +
      predict_flags;
  Args args("eval", tokens, flags);
  if (args.has("help")) {
    std::puts((Args::usage("eval", flags) +
               "\n  dice eval merge SHARD.json [SHARD.json …] --json OUT  combines --shard results")
                  .c_str());
    return 0;
  }
  if (args.has("predictions")) return eval_prediction_set(args);
  const std::string model_path = args.required("model");
  DiceModel model = DiceModel::load(model_path);
  EvalOptions eo;
  eo.predict = predict_options_from(args, model);
  eo.threads = static_cast<int>(args.integer("threads", 0, 0, 1024));
  std::vector<int64_t> ks = args.integer_list("ks", {1, 5, 10, 20}, 1, 100000);
  eo.Ks.assign(ks.begin(), ks.end());
  eo.limit = static_cast<int>(args.integer("limit", 0, 0, INT32_MAX));
  eo.stride = static_cast<int>(args.integer("stride", 1, 1, INT32_MAX));
  if (auto shard = args.value("shard")) std::tie(eo.shard_index, eo.shard_count) = parse_shard(*shard);
  eo.input_scale = args.number("input-scale", 1.0);
  if (!(eo.input_scale > 0) || !std::isfinite(eo.input_scale))
    fail("--input-scale: expected a factor > 0, got " + args.str("input-scale", ""));
  apply_selections(args, eo.predict.select, eo);
  const std::optional<std::string> write_selection = args.value("write-selection");
  if (write_selection) {
    // Settings chosen here become every later run's default, so they must not see the windows
    // the model is reported on.
    if (args.has("scene"))
      fail("--write-selection: choose on a dataset split (--fold F --split val), not a scene file");
    if (parse_split(args.str("split", "test")) == Split::test)
      fail("--write-selection: refusing to choose selection settings on the test split; pass "
           "--split val");
    if (!args.has("selections"))
      fail("--write-selection: give the candidates with --selections, e.g. "
           "nms:0.5,nms:1,clustering:1");
    if (args.has("shard"))
      fail("--write-selection: a shard sees part of the split; choose on an unsharded run");
  }
  const std::optional<std::string> write_predictions = args.value("write-predictions");
  if (args.has("predictions-per-file") && !write_predictions)
    fail("--predictions-per-file: only with --write-predictions FILE");
  if (write_predictions && eo.input_scale != 1.0)
    fail("--write-predictions: a set holds world metres of the recording; drop --input-scale");
  std::vector<SetWindow> kept_windows;  // M = 0: a window the run did not measure
  const std::optional<std::string> part = args.value("part");
  if (part) {
    // The partition of `dice train --candidates val`: selection settings chosen on the held part
    // have not seen the windows a val-trained scorer fitted.
    if (*part != "held" && *part != "fit")
      fail("--part: expected held or fit, got '" + *part + "'");
    if (args.has("scene") || parse_split(args.str("split", "test")) != Split::val)
      fail("--part: the scorer's held-out blocks are blocks of the validation split; pass --split val");
  }
  std::vector<Scene> scenes;
  std::string what;
  nlohmann::ordered_json run;
  if (args.has("scene")) {
    if (args.has("data") || args.has("fold") || args.has("split") || args.has("scenes"))
      fail("--scene: give one of --scene FILE, --scenes DIR or --data DIR --fold F, not two");
    scenes.push_back(read_scene_json(args.required("scene")));
    what = printable(scenes[0].name);
    run["scene"] = path_to_json(args.required("scene"));
  } else if (args.has("scenes")) {
    if (args.has("data") || args.has("fold"))
      fail("--scenes: give either --scenes DIR or --data DIR --fold F, not both");
    const std::string dir = args.required("scenes");
    const Split split = parse_split(args.str("split", "test"));
    // Every *.json in a split's folder is read as a scene: a result written there would break
    // the next load of that split.
    if (args.has("json")) {
      namespace fs = std::filesystem;
      std::error_code set_ec, out_ec;
      const std::string set_root = fs::weakly_canonical(dir, set_ec).string() + "/";
      const std::string out = fs::weakly_canonical(args.str("json", ""), out_ec).string();
      if (!set_ec && !out_ec && out.compare(0, set_root.size(), set_root) == 0)
        fail("--json: " + args.str("json", "") + " is inside the scene set " + dir +
             " (its folders are read as scenes); write the result elsewhere");
    }
    scenes = load_scene_set(dir, split);
    what = dir + " " + split_name(split);
    run["scenes"] = path_to_json(dir);
    run["split"] = split_name(split);
  } else {
    const std::string dir = resolve_data_dir(args.str("data", ""));
    if (dir.empty()) fail("--data: no ETH/UCY directory given and DICE_DATA is not set");
    const std::string fold = args.required("fold");
    const Split split = parse_split(args.str("split", "test"));
    scenes = load_split(dir, fold, split);
    what = fold + " " + split_name(split);
    run["fold"] = fold;
    run["split"] = split_name(split);
  }
  if (args.has("no-lanes")) {
    for (Scene& s : scenes) s.lanes.clear();
    what += ", lanes removed";
  }
  run["lanes"] = !args.has("no-lanes");
  WindowSpec spec;
  spec.T_p = model.config().T_p;
  spec.T_f = model.config().T_f;
  std::vector<SampleRef> windows = enumerate_windows(scenes, spec);
  if (part) {
    const bool held = *part == "held";
    std::vector<SampleRef> kept;
    for (size_t i = 0; i < windows.size(); ++i)
      if (in_scorer_holdout(i) == held) kept.push_back(windows[i]);
    windows = std::move(kept);
    run["part"] = *part;
    what += " (" + *part + " part)";
  }

  const PredictOptions& o = eo.predict;
  run["model"] = path_to_json(model_path);
  // What identifies the run wherever it ran (docs/eval.md, "Merging"): the weights' bytes, the
  // data as read, and the chosen windows; paths may differ between hosts.
  run["model_sha256"] = sha256_hex(read_file(model_path, uint64_t(4) << 30));
  {
    Sha256 data;
    for (const Scene& scene : scenes) {
      const std::string text = scene_to_json_text(scene);
      data.update(text.data(), text.size());
    }
    run["data_sha256"] = data.hex_digest();
    Sha256 chosen;
    const std::vector<int> run_windows =
        chosen_windows(static_cast<int>(windows.size()), eo.stride, eo.limit);
    for (int i : run_windows) {
      const SampleRef& w = windows[i];
      const std::string id =
          window_id_line(scenes[w.scene].name, scenes[w.scene].agents[w.agent].id, w.frame);
      chosen.update(id.data(), id.size());
    }
    run["windows"] = run_windows.size();
    run["windows_sha256"] = chosen.hex_digest();
  }
  run["samples"] = o.M;
  run["sampler"] = o.sampler == SamplerKind::ddim ? "ddim" : "ddpm";
  run["steps"] = o.steps;
  run["precision"] = precision_name(o.precision);
  run["eta_ddim"] = o.eta_ddim;
  run["seed"] = o.seed;
  run["select"] = selector_name(o.select.selector);
  run["omega"] = o.select.omega;
  run["cluster_radius"] = o.select.cluster_radius;
  run["distance"] = distance_name(o.select.distance);
  run["select_seed"] = o.select.seed;
  run["ks"] = eo.Ks;
  run["limit"] = eo.limit;
  run["stride"] = eo.stride;
  run["input_scale"] = eo.input_scale;
  run["selections"] = selections_json(eo);
  run["model_selection"] = model.selection_defaults()
                               ? nlohmann::ordered_json::parse(
                                     model.selection_defaults()->to_json_text())
                               : nlohmann::ordered_json(nullptr);
  if (const std::string note = recorded_selection_note(model); !note.empty())
    std::printf("%s\n", note.c_str());

  if (write_predictions) {
    kept_windows.resize(windows.size());
    eo.keep_prediction = [&](int index, const Prediction& p) {
      SetWindow& w = kept_windows[static_cast<size_t>(index)];
      w.M = p.options.M;
      w.sample = p.sample;
      w.sample.lanes.clear();
      w.samples_world = p.traj_world;
      w.scores = p.scores;
    };
  }
  const bool sharded = args.has("shard");
  Progress bar("eval " + what + shard_tag(eo, sharded));
  const EvalResult r = evaluate(model, scenes, windows, eo, rate_progress(bar, "agents"));
  bar.finish();
  print_result(what + (sharded ? " (shard " + *args.value("shard") + ")" : std::string()), o,
               eo.input_scale, r);
  if (auto path = args.value("json"))
    write_result_json(*path, run, r, eo, args.has("per-agent"), sharded);
  if (write_predictions) {
    std::vector<SetWindow> measured;
    for (SetWindow& w : kept_windows)
      if (w.M > 0) measured.push_back(std::move(w));
    SetWriteOptions wo;
    wo.model = model.config().name;
    wo.source = model_path;
    wo.windows_per_file = args.integer("predictions-per-file", 0, 1, kMaxSetWindows);
    const std::vector<std::string> files = write_prediction_set(measured, *write_predictions, wo);
    std::printf(
        "wrote %zu windows × M = %d as a prediction set: %s%s\n", measured.size(), o.M,
        files.front().c_str(),
        files.size() > 1 ? (" … (" + std::to_string(files.size()) + " files)").c_str() : "");
  }
  if (write_selection) {
    const SelectionSettings chosen =
        choose_selection(r, default_select_options(model), what, eo, windows.size());
    model.set_selection_defaults(chosen);
    model.save(*write_selection);
    std::printf("wrote %s: the weights of %s; %s\n", write_selection->c_str(), model_path.c_str(),
                recorded_selection_note(model).c_str());
  }
  return 0;
}

}  // namespace dice::cli
