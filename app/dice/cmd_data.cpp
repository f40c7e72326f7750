#include <cstdio>
#include <nlohmann/json.hpp>

#include "app/dice/commands.h"

namespace dice::cli {

int cmd_data(const Tokens& tokens) {
  const std::vector<FlagSpec> flags = {
      {"data", true, "ETH/UCY directory (default: $DICE_DATA)"},
      {"fold", true, "eth | hotel | univ | zara1 | zara2"},
      {"json", false, "print one JSON object"},
      {"help", false, "this text"}};
  Args args("data", tokens, flags);
  if (args.has("help")) {
    std::puts(Args::usage("data", flags).c_str());
    return 0;
  }
  const std::string dir = resolve_data_dir(args.str("data", ""));
  if (dir.empty()) fail("--data: no ETH/UCY directory given and DICE_DATA is not set");
  const std::string fold = args.required("fold");
  fold_by_name(fold);  // an unknown fold fails before any file is read
  const WindowSpec spec;
  nlohmann::ordered_json out;
  out["fold"] = fold;
  for (Split split : {Split::train, Split::val, Split::test}) {
    const std::vector<Scene> scenes = load_split(dir, fold, split);
    out[split_name(split)] = enumerate_windows(scenes, spec).size();
  }
  if (args.has("json")) {
    std::puts(out.dump().c_str());
  } else {
    std::printf("fold %s: train %zu, val %zu, test %zu samples (%d observed + %d future steps)\n",
                fold.c_str(), out["train"].get<size_t>(), out["val"].get<size_t>(),
                out["test"].get<size_t>(), spec.T_p, spec.T_f);
  }
  return 0;
}

}  // namespace dice::cli
