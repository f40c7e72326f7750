#include <cstdio>

#include "app/dice/commands.h"
#include "core/data/synthetic.h"

namespace dice::cli {

int cmd_synth(const Tokens& tokens) {
  const std::vector<FlagSpec> flags = {
      {"kind", true, "pedestrians | road"},
      {"seed", true, "generator seed (default 1)"},
      {"steps", true, "recorded time steps (default 200 pedestrians, 120 road)"},
      {"groups", true, "pedestrian groups (default 12)"},
      {"vehicles", true, "vehicles (default 40)"},
      {"name", true, "scene name (default: the kind and seed)"},
      {"out", true, "scene JSON to write"},
      {"help", false, "this text"}};
  Args args("synth", tokens, flags);
  if (args.has("help")) {
    std::puts(Args::usage("synth", flags).c_str());
    return 0;
  }
  const std::string kind = args.required("kind");
  const std::string out = args.required("out");
  const uint64_t seed = args.seed("seed", 1);
  Scene scene;
  if (kind == "pedestrians") {
    PedestrianSceneOptions o;
    o.seed = seed;
    o.steps = static_cast<int>(args.integer("steps", o.steps, 20, 100000));
    o.groups = static_cast<int>(args.integer("groups", o.groups, 1, 10000));
    scene = make_pedestrian_scene(o);
  } else if (kind == "road") {
    RoadSceneOptions o;
    o.seed = seed;
    o.steps = static_cast<int>(args.integer("steps", o.steps, 20, 100000));
    o.vehicles = static_cast<int>(args.integer("vehicles", o.vehicles, 1, 10000));
    scene = make_road_scene(o);
  } else {
    fail("--kind: expected pedestrians or road, got '" + kind + "'");
  }
  scene.name = args.str("name", kind + "-" + std::to_string(seed));
  write_scene_json(scene, out);
  std::printf("wrote %s: %zu agents, %zu lanes, dt %.2f s\n", out.c_str(), scene.agents.size(),
              scene.lanes.size(), scene.dt);
  return 0;
}

}  // namespace dice::cli
