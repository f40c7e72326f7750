#include "core/io/json_strict.h"

#include <set>
#include <vector>

#include "core/base/common.h"

namespace dice {

namespace {

using nlohmann::json;

struct Container {
  bool is_object = false;
  std::set<std::string> keys;
  std::string current_key;
  size_t elements = 0;  // arrays: values seen so far
};

// Thrown from inside the parser callback, so the parse stops at the offending token.
struct StrictViolation {
  std::string message;
};

std::string path_of(const std::vector<Container>& stack) {
  std::string path;
  for (const Container& c : stack) {
    if (c.is_object) {
      if (!c.current_key.empty()) path += (path.empty() ? "" : ".") + printable(c.current_key, 40);
    } else if (c.elements > 0) {
      path += "[" + std::to_string(c.elements - 1) + "]";
    }
  }
  return path;
}

}  // namespace

json parse_json_strict(const std::string& text, const std::string& source) {
  std::vector<Container> stack;
  const auto count_element = [&] {
    if (!stack.empty() && !stack.back().is_object) ++stack.back().elements;
  };
  const json::parser_callback_t check = [&](int, json::parse_event_t event, json& parsed) {
    switch (event) {
      case json::parse_event_t::object_start:
      case json::parse_event_t::array_start:
        count_element();
        if (stack.size() >= static_cast<size_t>(kMaxJsonDepth)) {
          const std::string where = path_of(stack);
          throw StrictViolation{(where.empty() ? "" : where + ": ") + "nesting deeper than " +
                                std::to_string(kMaxJsonDepth) + " levels"};
        }
        stack.push_back({event == json::parse_event_t::object_start, {}, {}, 0});
        break;
      case json::parse_event_t::key: {
        Container& object = stack.back();
        const std::string& key = parsed.get_ref<const std::string&>();
        object.current_key = key;
        if (!object.keys.insert(key).second) {
          stack.back().current_key.clear();
          const std::string where = path_of(stack);
          throw StrictViolation{(where.empty() ? "" : where + ": ") + "key \"" +
                                printable(key, 40) + "\" appears twice in one object"};
        }
        break;
      }
      case json::parse_event_t::value:
        count_element();
        break;
      case json::parse_event_t::object_end:
      case json::parse_event_t::array_end:
        if (!stack.empty()) stack.pop_back();
        break;
    }
    return true;
  };
  try {
    return json::parse(text, check);
  } catch (const StrictViolation& v) {
    fail(source + ": " + v.message);
  } catch (const json::parse_error& e) {
    fail(source + ": invalid JSON at byte " + std::to_string(e.byte) + " (" + e.what() + ")");
  } catch (const json::exception& e) {  // e.g. a number too large for a double
    fail(source + ": invalid JSON (" + e.what() + ")");
  }
}

int64_t json_integer(const json& value, const std::string& where, int64_t lo, int64_t hi,
                     const std::string& note) {
  if (!value.is_number_integer() ||
      (value.is_number_unsigned() && value.get<uint64_t>() > static_cast<uint64_t>(hi)) ||
      value.get<int64_t>() < lo || value.get<int64_t>() > hi)
    fail(where + ": expected an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) +
         "]" + note + ", found " + json_snippet(value, 40));
  return value.get<int64_t>();
}

std::string json_snippet(const json& value, size_t max_bytes) {
  if (value.is_array() && value.size() > 64)
    return "an array of " + std::to_string(value.size()) + " values";
  if (value.is_object() && value.size() > 64)
    return "an object of " + std::to_string(value.size()) + " fields";
  if (value.is_string() && value.get_ref<const std::string&>().size() > 4 * max_bytes)
    return printable("\"" + value.get_ref<const std::string&>().substr(0, 4 * max_bytes),
                     max_bytes);
  return printable(value.dump(-1, ' ', false, json::error_handler_t::replace), max_bytes);
}

}  // namespace dice
