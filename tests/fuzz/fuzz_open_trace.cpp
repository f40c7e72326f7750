// A trace in the open form (docs/trace.md: no model config, any sampler's samples), minimal or
// full, as `dice render --trace` reads it; what reads is written again and must read back.
#include "core/io/trace_io.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return dice::fuzz::run_reader(data, size, [](const std::string& text) {
    const dice::Prediction p = dice::prediction_from_trace_json(text, "fuzz.json");
    if (!p.model_free) return;
    const std::string again = dice::prediction_to_trace_json(p);
    const dice::Prediction q = dice::prediction_from_trace_json(again, "again.json");
    if (dice::prediction_to_trace_json(q) != again) {
      std::fprintf(stderr, "finding: an open trace written and read again differs\n");
      std::abort();
    }
  });
}
