// The one way dice parses JSON it did not write itself in this process: scene files, traces,
// model configs, view states, checkpoint metadata. Refuses what nlohmann's parser accepts but a
// reader must not: nesting deeper than kMaxJsonDepth (the recursive dump of such a value, e.g.
// into an error message, overflows the stack) and a key repeated in one object (the last one
// would silently win).
#pragma once

#include <nlohmann/json.hpp>
#include <string>

namespace dice {

constexpr int kMaxJsonDepth = 64;

// `source` names the file (and field) in errors: "SOURCE: invalid JSON at byte 12 (...)",
// "SOURCE: agents[3].track: nesting deeper than 64 levels", "SOURCE: agents[0]: key \"id\"
// appears twice".
nlohmann::json parse_json_strict(const std::string& text, const std::string& source);

// `value` as an integer in [lo, hi], or an Error "WHERE: expected an integer in [lo, hi]NOTE,
// found …". Refuses floats: nlohmann's get<int>() of 1.9e19 is a float-to-int conversion,
// undefined behaviour when out of range.
int64_t json_integer(const nlohmann::json& value, const std::string& where, int64_t lo, int64_t hi,
                     const std::string& note = "");

// A value quoted for an error message: compact JSON, one line, at most `max_bytes`.
std::string json_snippet(const nlohmann::json& value, size_t max_bytes = 60);

}  // namespace dice
