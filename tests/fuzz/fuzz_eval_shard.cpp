// A shard of `dice eval --shard i/n` (docs/eval.md), as `dice eval merge` reads it: the strict
// file, then a merge of the shard with itself (refused as a repeat unless it is the only one).
#include "core/io/eval_shard.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return dice::fuzz::run_reader(data, size, [](const std::string& text) {
    const dice::EvalShard shard = dice::parse_eval_shard(text, "fuzz.json");
    (void)dice::merge_eval_shards({shard});
  });
}
