#include <algorithm>

#include "app/dice/commands.h"
#include "core/base/common.h"

namespace dice::cli {

const std::vector<FlagSpec> kSampleFlags = {
    {"scene", true, "scene JSON file (docs/scene.md)", PathRole::input},
    {"data", true, "ETH/UCY directory (default: $DICE_DATA)"},
    {"fold", true, "eth | hotel | univ | zara1 | zara2"},
    {"split", true, "train | val | test (default test)"},
    {"index", true, "sample index in the split or scene (default 0)"},
    {"agent", true, "only samples of this agent id (then --index counts among them)"},
};

std::vector<FlagSpec> operator+(std::vector<FlagSpec> a, const std::vector<FlagSpec>& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

ChosenSample choose_sample(const Args& args, const ModelConfig& config) {
  WindowSpec spec;
  spec.T_p = config.T_p;
  spec.T_f = config.T_f;
  spec.neighbour_radius = config.neighbour_radius;
  std::vector<Scene> scenes;
  std::string where;
  const bool from_scene = args.has("scene");
  if (from_scene) {
    if (args.has("data") || args.has("fold") || args.has("split"))
      fail("--scene: give either --scene FILE or --data DIR --fold F --split S, not both");
    scenes.push_back(read_scene_json(args.required("scene")));
    spec.require_future = false;  // a scene may end before the future of its last windows
    where = printable(scenes[0].name);
  } else {
    const std::string dir = resolve_data_dir(args.str("data", ""));
    if (dir.empty())
      fail("no input: pass --scene FILE, or --data DIR (or set DICE_DATA) with --fold and --split");
    const std::string fold = args.required("fold");
    const Split split = parse_split(args.str("split", "test"));
    scenes = load_split(dir, fold, split);
    where = fold + " " + split_name(split);
  }
  std::vector<SampleRef> refs = enumerate_windows(scenes, spec);
  if (args.has("agent")) {
    const int64_t id = args.integer("agent", 0, INT64_MIN, INT64_MAX);
    std::vector<SampleRef> mine;
    for (const SampleRef& r : refs)
      if (scenes[r.scene].agents[r.agent].id == id) mine.push_back(r);
    if (mine.empty())
      fail("--agent: no window of " + std::to_string(config.T_p) + " observed steps for agent " +
           std::to_string(id) + " in " + where);
    refs.swap(mine);
    where += " agent " + std::to_string(id);
  }
  if (refs.empty()) fail("no sample windows in " + where);
  const int64_t index = args.integer("index", 0, 0, INT64_MAX);
  if (index >= static_cast<int64_t>(refs.size()))
    fail("--index: " + std::to_string(index) + " is past the last sample (" + where + " has " +
         std::to_string(refs.size()) + ")");
  ChosenSample chosen;
  chosen.sample = build_sample(scenes, refs[index], spec);
  chosen.description = chosen.sample.scene_name + " agent " + std::to_string(chosen.sample.agent_id) +
                       " frame " + std::to_string(chosen.sample.frame) + " (sample " +
                       std::to_string(index) + " of " + std::to_string(refs.size()) + ", " + where +
                       ")";
  return chosen;
}

}  // namespace dice::cli
