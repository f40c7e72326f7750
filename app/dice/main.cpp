// `dice`: the command line over the shared core.
#include <cstdio>
#include <cstring>
#include <exception>
#include <string>
#include <vector>

#include "app/dice/commands.h"
#include "core/base/common.h"
#include "core/base/version.h"

namespace {

const char* kUsage =
    "usage: dice COMMAND [flags]   (dice COMMAND --help lists the flags; dice --version)\n"
    "  data     split sizes of an ETH/UCY fold\n"
    "  predict  one prediction with its full trace (JSON)\n"
    "  bench    per-agent latency, time shares, GFLOP/s against the FMA peak\n"
    "  model    create (init), describe (info), rewrite or set the recorded selection of a weights file\n"
    "  train    stage 1 (denoiser) or stage 2 (scorer) training, resumable\n"
    "  eval     minADE/minFDE/MR at K = 1, 5, 10, 20 over a split\n"
    "  synth    write a synthetic scene (pedestrian groups or a road with lanes)\n"
    "  render   a figure (steps grid, panel, video) as PNG, SVG, .avi or .mp4, headless\n";

}  // namespace

int main(int argc, char** argv) {
  dice::keep_freed_memory();
  if (argc < 2 || !std::strcmp(argv[1], "--help") || !std::strcmp(argv[1], "-h")) {
    std::fputs(kUsage, argc < 2 ? stderr : stdout);
    return argc < 2 ? 2 : 0;
  }
  if (!std::strcmp(argv[1], "--version")) {
    std::printf("dice %s\n", dice::version());
    return 0;
  }
  const std::string command = argv[1];
  const std::vector<std::string> tokens(argv + 2, argv + argc);
  try {
    if (command == "data") return dice::cli::cmd_data(tokens);
    if (command == "predict") return dice::cli::cmd_predict(tokens);
    if (command == "bench") return dice::cli::cmd_bench(tokens);
    if (command == "model") return dice::cli::cmd_model(tokens);
    if (command == "synth") return dice::cli::cmd_synth(tokens);
    if (command == "render") return dice::cli::cmd_render(tokens);
    if (command == "eval") return dice::cli::cmd_eval(tokens);
    if (command == "train") return dice::cli::cmd_train(tokens);
    std::fprintf(stderr, "dice: unknown command '%s'\n%s", command.c_str(), kUsage);
    return 2;
  } catch (const dice::Error& e) {
    std::fprintf(stderr, "dice %s: %s\n", command.c_str(), e.what());
    return 1;
  } catch (const std::bad_alloc&) {
    std::fprintf(stderr, "dice %s: out of memory\n", command.c_str());
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "dice %s: internal error: %s\n", command.c_str(), e.what());
    return 3;
  }
}
