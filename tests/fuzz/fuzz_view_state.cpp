// dice-view's saved view state (`--state FILE`): strict JSON, then the state fields.
#include "app/view/view_state.h"
#include "core/io/json_strict.h"
#include "tests/fuzz/fuzz_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  return dice::fuzz::run_reader(data, size, [](const std::string& text) {
    (void)dice::view::state_from_json(dice::parse_json_strict(text, "fuzz.json"));
  });
}
