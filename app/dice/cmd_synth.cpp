#include <cstdio>
#include <filesystem>
#include <system_error>

#include <unistd.h>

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
      {"count", true,
       "with --out-dir: N scenes, seeds SEED … SEED+N-1; scene k goes to val when k % 5 = 3, to "
       "test when k % 5 = 4, else to train (N >= 5)"},
      {"out-dir", true,
       "write a scene set instead of one file: DIR/train, DIR/val, DIR/test (a new or empty "
       "directory; dice train/eval --scenes DIR)"},
      {"help", false, "this text"}};
  Args args("synth", tokens, flags);
  if (args.has("help")) {
    std::puts(Args::usage("synth", flags).c_str());
    return 0;
  }
  const std::string kind = args.required("kind");
  if (kind != "pedestrians" && kind != "road")
    fail("--kind: expected pedestrians or road, got '" + kind + "'");
  const bool set = args.has("out-dir");
  if (set == args.has("out")) fail("--out / --out-dir: give exactly one of them");
  if (args.has("count") && !set) fail("--count: only with --out-dir (a scene set)");
  if (set && args.has("name")) fail("--name: not with --out-dir (each scene is named KIND-SEED)");
  const uint64_t seed = args.seed("seed", 1);
  const int count = set ? static_cast<int>(args.integer("count", 20, 5, 100000)) : 1;
  const int steps_default = kind == "road" ? RoadSceneOptions{}.steps : PedestrianSceneOptions{}.steps;
  const int steps = static_cast<int>(args.integer("steps", steps_default, 20, 100000));
  const int groups = static_cast<int>(args.integer("groups", PedestrianSceneOptions{}.groups, 1, 10000));
  const int vehicles = static_cast<int>(args.integer("vehicles", RoadSceneOptions{}.vehicles, 1, 10000));
  auto make = [&](uint64_t s) {
    Scene scene;
    if (kind == "pedestrians") {
      PedestrianSceneOptions o;
      o.seed = s;
      o.steps = steps;
      o.groups = groups;
      scene = make_pedestrian_scene(o);
    } else {
      RoadSceneOptions o;
      o.seed = s;
      o.steps = steps;
      o.vehicles = vehicles;
      scene = make_road_scene(o);
    }
    scene.name = kind + "-" + std::to_string(s);
    return scene;
  };
  if (!set) {
    Scene scene = make(seed);
    scene.name = args.str("name", scene.name);
    const std::string out = args.required("out");
    write_scene_json(scene, out);
    std::printf("wrote %s: %zu agents, %zu lanes, dt %.2f s\n", out.c_str(), scene.agents.size(),
                scene.lanes.size(), scene.dt);
    return 0;
  }
  namespace fs = std::filesystem;
  const std::string dir = args.required("out-dir");
  std::error_code ec;
  if (fs::exists(dir, ec) && !(fs::is_directory(dir, ec) && fs::is_empty(dir, ec)))
    fail("--out-dir: " + dir + " exists and is not an empty directory (a scene set is written "
         "whole, so nothing already there is mixed in or overwritten)");
  // The set is written into a sibling folder and renamed into place at the end, so an
  // interrupted run leaves no partial set that `--scenes` would read as a smaller one.
  fs::path target = fs::path(dir).lexically_normal();
  if (target.filename().empty()) target = target.parent_path();  // "runs/roads/"
  if (target.empty() || target.filename() == "." || target.filename() == "..")
    fail("--out-dir: '" + dir + "' does not name a new directory");
  const fs::path staging = target.parent_path() /
                           (target.filename().string() + ".tmp-" + std::to_string(::getpid()));
  fs::remove_all(staging, ec);
  int in_split[3] = {0, 0, 0};
  try {
    for (int k = 0; k < count; ++k) {
      const int split = k % 5 == 3 ? 1 : k % 5 == 4 ? 2 : 0;
      static const char* const names[] = {"train", "val", "test"};
      const fs::path folder = staging / names[split];
      fs::create_directories(folder, ec);
      if (ec) fail("--out-dir: cannot create " + folder.string() + " (" + ec.message() + ")");
      const Scene scene = make(seed + static_cast<uint64_t>(k));
      write_scene_json(scene, (folder / (scene.name + ".json")).string());
      ++in_split[split];
    }
    // rename(2) replaces an empty directory; a non-empty one was refused above.
    fs::rename(staging, target, ec);
    if (ec) fail("--out-dir: cannot rename " + staging.string() + " to " + target.string() + " (" +
                 ec.message() + ")");
  } catch (...) {
    std::error_code ignored;
    fs::remove_all(staging, ignored);
    throw;
  }
  std::printf("wrote %s: %d train, %d val, %d test scenes of kind %s (seeds %llu-%llu)\n",
              dir.c_str(), in_split[0], in_split[1], in_split[2], kind.c_str(),
              static_cast<unsigned long long>(seed),
              static_cast<unsigned long long>(seed + count - 1));
  return 0;
}

}  // namespace dice::cli
