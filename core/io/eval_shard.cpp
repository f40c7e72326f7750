#include "core/io/eval_shard.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <set>

#include "core/base/common.h"
#include "core/io/json_strict.h"
#include "core/sampling/diffusion.h"
#include "core/sampling/select.h"

namespace dice {

namespace {

using nlohmann::json;

// Shard files hold one entry per window: the largest real split (univ test) has ~25 000.
constexpr uint64_t kMaxShardBytes = uint64_t(1) << 30;
constexpr size_t kMaxSelections = 1000;
constexpr size_t kMaxKs = 64;

json number_or_null(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

const json& field(const json& j, const char* name, const std::string& where) {
  if (!j.is_object()) fail(where + ": expected an object, found " + json_snippet(j, 40));
  const auto it = j.find(name);
  if (it == j.end()) fail(where + ": field \"" + name + "\" is missing");
  return *it;
}

// Per-window errors are at most a million kilometres: sums of a few million of them stay finite.
constexpr double kMaxMetres = 1e9;

bool is_metres(const json& v) {
  return v.is_number() && v.get<double>() >= 0 && v.get<double>() <= kMaxMetres;
}

// A distance or error in metres: in [0, 1e9] (a negative ADE would make a negative mean, 1e308s
// an infinite one).
double metres(const json& j, const char* name, const std::string& where) {
  const json& v = field(j, name, where);
  if (!is_metres(v))
    fail(where + "." + name + ": expected metres in [0, 1e9], found " + json_snippet(v, 40));
  return v.get<double>();
}

// A rank correlation: in [−1, 1], or null where it is undefined.
double correlation(const json& j, const char* name, const std::string& where) {
  const json& v = field(j, name, where);
  if (v.is_null()) return NAN;
  if (!v.is_number() || !(v.get<double>() >= -1 && v.get<double>() <= 1))
    fail(where + "." + name + ": expected a number in [-1, 1] or null, found " +
         json_snippet(v, 40));
  return v.get<double>();
}

std::vector<double> metres_list(const json& j, const char* name, const std::string& where,
                                size_t expected) {
  const json& v = field(j, name, where);
  if (!v.is_array() || v.size() != expected)
    fail(where + "." + name + ": expected an array of " + std::to_string(expected) +
         " numbers (one per K), found " + json_snippet(v, 40));
  std::vector<double> out;
  for (size_t i = 0; i < v.size(); ++i) {
    if (!is_metres(v[i]))
      fail(where + "." + name + "[" + std::to_string(i) + "]: expected metres in [0, 1e9], found " +
           json_snippet(v[i], 40));
    out.push_back(v[i].get<double>());
  }
  return out;
}

std::string text_of(const json& j, const char* name, const std::string& where) {
  const json& v = field(j, name, where);
  if (!v.is_string()) fail(where + "." + name + ": expected a string, found " + json_snippet(v, 40));
  return v.get<std::string>();
}

bool is_hex_digest(const json& v) {
  if (!v.is_string() || v.get_ref<const std::string&>().size() != 64) return false;
  return v.get_ref<const std::string&>().find_first_not_of("0123456789abcdef") == std::string::npos;
}

}  // namespace

nlohmann::ordered_json agent_eval_json(const AgentEval& a) {
  nlohmann::ordered_json at = nlohmann::ordered_json::array();
  for (const auto& per_selection : a.at) {
    nlohmann::ordered_json row = nlohmann::ordered_json::array();
    for (const AgentAtK& e : per_selection)
      row.push_back({e.min_ade, e.min_fde, e.regret, e.miss, e.miss_max});
    at.push_back(row);
  }
  return {{"index", a.index}, {"scene", a.scene}, {"agent", a.agent}, {"frame", a.frame},
          {"min_ade", a.min_ade}, {"min_fde", a.min_fde}, {"oracle_ade", a.oracle_ade},
          {"oracle_fde", a.oracle_fde}, {"oracle_rank", a.oracle_rank},
          {"rank_corr", number_or_null(a.rank_corr)},
          {"centrality_rank_corr", number_or_null(a.centrality_rank_corr)},
          {"medoid_ade", a.medoid_ade}, {"medoid_fde", a.medoid_fde},
          {"cv_ade", a.cv_ade}, {"cv_fde", a.cv_fde},
          {"cv_set_min_ade", a.cv_set_min_ade}, {"cv_set_min_fde", a.cv_set_min_fde},
          {"seed", a.seed}, {"select_seed", a.select_seed}, {"at", at}};
}

AgentEval agent_eval_from_json(const json& j, const std::string& where, size_t selections,
                               size_t Ks) {
  AgentEval a;
  if (!j.is_object()) fail(where + ": expected an object, found " + json_snippet(j, 40));
  a.index = static_cast<int>(
      json_integer(field(j, "index", where), where + ".index", 0, std::numeric_limits<int>::max()));
  a.scene = text_of(j, "scene", where);
  a.agent = json_integer(field(j, "agent", where), where + ".agent", INT64_MIN, INT64_MAX);
  a.frame = json_integer(field(j, "frame", where), where + ".frame", INT64_MIN, INT64_MAX);
  a.min_ade = metres_list(j, "min_ade", where, Ks);
  a.min_fde = metres_list(j, "min_fde", where, Ks);
  a.oracle_ade = metres(j, "oracle_ade", where);
  a.oracle_fde = metres(j, "oracle_fde", where);
  a.oracle_rank = static_cast<int>(json_integer(field(j, "oracle_rank", where),
                                                where + ".oracle_rank", 0, 100000));
  a.rank_corr = correlation(j, "rank_corr", where);
  a.centrality_rank_corr = correlation(j, "centrality_rank_corr", where);
  a.medoid_ade = metres(j, "medoid_ade", where);
  a.medoid_fde = metres(j, "medoid_fde", where);
  a.cv_ade = metres(j, "cv_ade", where);
  a.cv_fde = metres(j, "cv_fde", where);
  a.cv_set_min_ade = metres(j, "cv_set_min_ade", where);
  a.cv_set_min_fde = metres(j, "cv_set_min_fde", where);
  if (!j.contains("seed") || !j.contains("select_seed"))
    fail(where + ": no seed: written before each window had its own seed (dice eval of "
         "2026-12-21); re-run that shard");
  a.seed = static_cast<uint64_t>(json_integer(j["seed"], where + ".seed", 0, INT64_MAX));
  a.select_seed =
      static_cast<uint64_t>(json_integer(j["select_seed"], where + ".select_seed", 0, INT64_MAX));
  const json& at = field(j, "at", where);
  if (!at.is_array() || at.size() != selections)
    fail(where + ".at: expected one row per selection (" + std::to_string(selections) +
         "), found " + json_snippet(at, 40));
  for (size_t s = 0; s < at.size(); ++s) {
    const std::string row_where = where + ".at[" + std::to_string(s) + "]";
    if (!at[s].is_array() || at[s].size() != Ks)
      fail(row_where + ": expected one entry per K (" + std::to_string(Ks) + "), found " +
           json_snippet(at[s], 40));
    std::vector<AgentAtK> per_selection;
    for (size_t k = 0; k < at[s].size(); ++k) {
      const json& e = at[s][k];
      const std::string entry = row_where + "[" + std::to_string(k) + "]";
      const auto finite_metres = [&](size_t i) { return i < e.size() && is_metres(e[i]); };
      // The regret is minFDE(kept) − minFDE(all): ≥ 0 as well.
      if (!e.is_array() || e.size() != 5 || !finite_metres(0) || !finite_metres(1) ||
          !finite_metres(2) || !e[3].is_boolean() || !e[4].is_boolean())
        fail(entry + ": expected [min_ade, min_fde, regret, miss, miss_max] (metres in [0, 1e9], "
             "then booleans), found " + json_snippet(e, 60));
      per_selection.push_back({e[0].get<double>(), e[1].get<double>(), e[2].get<double>(),
                               e[3].get<bool>(), e[4].get<bool>()});
    }
    a.at.push_back(std::move(per_selection));
  }
  return a;
}

json run_identity(const json& run) {
  json identity = run;
  for (const char* name : kRunPathFields) identity.erase(name);
  return identity;
}

int shard_window_count(int positions, int index, int count) {
  if (positions <= index) return 0;
  return (positions - index + count - 1) / count;
}

std::vector<SelectOptions> run_selections(const json& run, const std::string& source) {
  const json& list = field(run, "selections", source + ": run");
  if (!list.is_array() || list.empty() || list.size() > kMaxSelections)
    fail(source + ": run.selections: expected 1 to " + std::to_string(kMaxSelections) +
         " selections, found " + json_snippet(list, 40));
  std::vector<SelectOptions> out;
  for (size_t i = 0; i < list.size(); ++i) {
    const std::string where = source + ": run.selections[" + std::to_string(i) + "]";
    SelectOptions so;
    try {
      so.selector = parse_selector(text_of(list[i], "select", where));
    } catch (const Error& e) {
      fail(where + ".select: " + e.what());
    }
    const json& omega = field(list[i], "omega", where);
    const json& radius = field(list[i], "cluster_radius", where);
    if (!omega.is_number() || !radius.is_number())
      fail(where + ": omega and cluster_radius must be numbers");
    so.omega = checked_omega(omega.get<double>(), where + ".omega");
    so.cluster_radius = checked_cluster_radius(radius.get<double>(), where + ".cluster_radius");
    // Shards written before k-medoids have no temperature: uniform weights.
    if (list[i].contains("medoid_temperature")) {
      const json& t = list[i].at("medoid_temperature");
      if (!t.is_number())
        fail(where + ".medoid_temperature must be a number (0 = uniform weights)");
      so.medoid_temperature = t.get<double>();
      if (so.medoid_temperature != 0)
        checked_medoid_temperature(so.medoid_temperature, where + ".medoid_temperature");
    }
    out.push_back(so);
  }
  return out;
}

std::vector<int> run_ks(const json& run, const std::string& source) {
  const json& list = field(run, "ks", source + ": run");
  if (!list.is_array() || list.empty() || list.size() > kMaxKs)
    fail(source + ": run.ks: expected 1 to " + std::to_string(kMaxKs) + " values of K, found " +
         json_snippet(list, 40));
  std::vector<int> out;
  for (size_t i = 0; i < list.size(); ++i)
    out.push_back(static_cast<int>(
        json_integer(list[i], source + ": run.ks[" + std::to_string(i) + "]", 1, 100000)));
  return out;
}

EvalShard parse_eval_shard(const std::string& text, const std::string& source) {
  const json j = parse_json_strict(text, source);
  if (!j.is_object() || !j.contains("shard") || !j.contains("run"))
    fail(source + ": not a shard of dice eval (no \"shard\" or \"run\"; write shards with "
         "--shard i/n --json)");
  EvalShard shard;
  shard.source = source;
  shard.run = j["run"];
  if (!shard.run.is_object()) fail(source + ": run: expected an object");
  // A model run is identified by its weights, data and windows; a prediction set's run by the
  // set's content and its windows (docs/predictions.md, "Identity").
  const bool of_set = shard.run.contains("predictions_sha256");
  for (const char* digest :
       of_set ? std::vector<const char*>{"predictions_sha256", "windows_sha256"}
              : std::vector<const char*>{"model_sha256", "data_sha256", "windows_sha256"})
    if (!shard.run.contains(digest) || !is_hex_digest(shard.run[digest]))
      fail(source + ": run." + digest + ": missing or not a SHA-256 hex digest (shards written "
           "before dice identified runs by content; re-run that shard)");
  const int positions = static_cast<int>(json_integer(field(shard.run, "windows", source + ": run"),
                                                      source + ": run.windows", 0, 100000000));
  const json& block = j["shard"];
  shard.count = static_cast<int>(
      json_integer(field(block, "count", source + ": shard"), source + ": shard.count", 1, 1000000));
  shard.index = static_cast<int>(json_integer(field(block, "index", source + ": shard"),
                                              source + ": shard.index", 0, shard.count - 1));
  const int expected_windows = shard_window_count(positions, shard.index, shard.count);
  shard.windows = static_cast<int>(json_integer(field(block, "windows", source + ": shard"),
                                                source + ": shard.windows", expected_windows,
                                                expected_windows,
                                                " (shard " + std::to_string(shard.index) + "/" +
                                                    std::to_string(shard.count) + " of a run of " +
                                                    std::to_string(positions) + " windows)"));
  const int stride = static_cast<int>(
      json_integer(field(shard.run, "stride", source + ": run"), source + ": run.stride", 1,
                   std::numeric_limits<int>::max()));
  const size_t selections = run_selections(shard.run, source).size();
  const size_t Ks = run_ks(shard.run, source).size();
  if (j.contains("wall_seconds")) {
    const json& w = j["wall_seconds"];
    if (!w.is_number() || !std::isfinite(w.get<double>()) || w.get<double>() < 0)
      fail(source + ": wall_seconds: expected a finite number ≥ 0, found " + json_snippet(w, 40));
    shard.wall_seconds = w.get<double>();
  }
  const json& per_agent = field(j, "per_agent", source);
  if (!per_agent.is_array()) fail(source + ": per_agent: expected an array (shards always carry it)");
  const int64_t declared = json_integer(field(j, "agents", source), source + ": agents", 0,
                                        shard.windows, " (the windows of this shard)");
  if (static_cast<int64_t>(per_agent.size()) != declared)
    fail(source + ": per_agent holds " + std::to_string(per_agent.size()) + " entries, \"agents\" "
         "says " + std::to_string(declared) + "; the file was changed after dice eval wrote it");
  std::set<int> seen;
  for (size_t a = 0; a < per_agent.size(); ++a) {
    const std::string where = source + ": per_agent[" + std::to_string(a) + "]";
    AgentEval agent = agent_eval_from_json(per_agent[a], where, selections, Ks);
    // Window i of the split is chosen at position i / stride when i is a multiple of the stride.
    const int position = agent.index / stride;
    if (agent.index % stride != 0 || position >= positions ||
        position % shard.count != shard.index)
      fail(where + ".index: window " + std::to_string(agent.index) + " is not one of shard " +
           std::to_string(shard.index) + "/" + std::to_string(shard.count) + "'s windows");
    if (!seen.insert(agent.index).second)
      fail(where + ".index: window " + std::to_string(agent.index) + " appears twice in the shard");
    shard.agents.push_back(std::move(agent));
  }
  return shard;
}

EvalShard read_eval_shard(const std::string& path) {
  return parse_eval_shard(read_file(path, kMaxShardBytes), path);
}

std::vector<AgentEval> merge_eval_shards(const std::vector<EvalShard>& shards) {
  if (shards.empty()) fail("eval merge: no shards given");
  const EvalShard& first = shards.front();
  const json identity = run_identity(first.run);
  std::vector<const EvalShard*> by_index(first.count, nullptr);
  std::set<int> windows;
  std::vector<AgentEval> agents;
  for (const EvalShard& shard : shards) {
    if (shard.count != first.count)
      fail(shard.source + ": shard.count: this shard is one of " + std::to_string(shard.count) +
           ", " + first.source + " one of " + std::to_string(first.count));
    const json theirs = run_identity(shard.run);
    if (theirs != identity) {
      std::string differs;
      for (const auto& [key, value] : identity.items())
        if (!shard.run.contains(key) || shard.run[key] != value) {
          differs = key;
          break;
        }
      if (differs.empty())
        for (const auto& item : theirs.items())
          if (!identity.contains(item.key())) {
            differs = item.key();
            break;
          }
      fail(shard.source + ": run." + differs + ": this shard comes from another evaluation than " +
           first.source + " (model, data, windows or options differ)");
    }
    if (by_index[shard.index])
      fail(shard.source + ": shard " + std::to_string(shard.index) + "/" +
           std::to_string(shard.count) + " is given twice (also " +
           by_index[shard.index]->source + ")");
    by_index[shard.index] = &shard;
    for (const AgentEval& a : shard.agents) {
      if (!windows.insert(a.index).second)
        fail(shard.source + ": window " + std::to_string(a.index) + " is in two shards");
      agents.push_back(a);
    }
  }
  for (int i = 0; i < first.count; ++i)
    if (!by_index[i])
      fail("eval merge: shard " + std::to_string(i) + "/" + std::to_string(first.count) +
           " is missing; every shard 0 … " + std::to_string(first.count - 1) + " is needed");
  return agents;
}

}  // namespace dice
