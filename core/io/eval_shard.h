// Per-window evaluation numbers as JSON (`dice eval --per-agent`) and the shard files of
// `dice eval --shard i/n`, read back strictly and merged only when they are exactly the shards of
// one run (docs/eval.md, "Merging"). The viewer never writes these; the CLI and its fuzz target
// read them.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "core/sampling/evaluate.h"

namespace dice {

// One window's numbers: every value the means are made of, so a merge sums exactly what the
// unsharded run summed (JSON doubles round-trip exactly).
nlohmann::ordered_json agent_eval_json(const AgentEval& a);

// The reverse; `selections` × `Ks` is the shape `at` must have. Distances are finite and ≥ 0,
// rank correlations in [−1, 1] or null; errors name `where` and the field.
AgentEval agent_eval_from_json(const nlohmann::json& j, const std::string& where,
                               size_t selections, size_t Ks);

// Fields of a run that name files on the machine that ran it: shards from different hosts may
// differ there. The run is identified by everything else, which includes the content hashes of
// the model and the data and a digest of the window list (run_identity).
// "model" is also a prediction set's free-form model name (its files are identified by
// predictions_sha256 instead).
constexpr const char* kRunPathFields[] = {"model", "scene", "scenes", "predictions"};
nlohmann::json run_identity(const nlohmann::json& run);

// The chosen windows of a run, by position: windows `positions` in all, shard i of n holding
// the positions p with p mod n = i.
int shard_window_count(int positions, int index, int count);

struct EvalShard {
  std::string source;
  int index = 0, count = 1;
  int windows = 0;              // chosen windows of this shard (evaluated or skipped)
  nlohmann::json run;           // as written: the run's options, hashes and paths
  std::vector<AgentEval> agents;
  double wall_seconds = 0;
};

// A shard file's text, checked on its own: its run block (the fields merge needs, with their
// types and ranges), its shard block against the run, every per-agent entry, the declared agent
// count against the entries, and each entry's window against the shard's share of the run.
EvalShard parse_eval_shard(const std::string& text, const std::string& source);
EvalShard read_eval_shard(const std::string& path);

// The shards of one run, checked as a set: one run identity, one shard count, every shard
// exactly once, no window twice. Their agents in window order, ready for reduce_agent_evals.
std::vector<AgentEval> merge_eval_shards(const std::vector<EvalShard>& shards);

// The selections and Ks a shard's run block names (what each AgentEval::at holds).
std::vector<SelectOptions> run_selections(const nlohmann::json& run, const std::string& source);
std::vector<int> run_ks(const nlohmann::json& run, const std::string& source);

}  // namespace dice
