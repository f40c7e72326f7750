#include "core/io/json_strict.h"

#include <utility>
#include <vector>

#include "core/base/common.h"

namespace dice {

namespace {

using nlohmann::json;

// Builds the document from nlohmann's SAX events, checking depth and repeated keys on the way.
// Not a parser callback: with a callback, nlohmann's parser rescans the parent container at
// each object's end, so an array of n objects took O(n²) time (100 000 empty objects: 3.8 s
// against 0.02 s here).
class StrictBuilder {
 public:
  // The innermost open containers, outermost first. A pointer stays valid while it is on the
  // stack: a container only grows while it is the innermost one.
  struct Open {
    json* container;
    std::string key;      // objects: the key whose value comes next
    size_t elements = 0;  // arrays: values seen so far
  };

  json root;
  std::string violation;  // set when a strict rule is broken; the parse stops there
  bool syntax_error = false;
  size_t error_byte = 0;
  std::string error_text;

  bool null() { return add(json(nullptr)); }
  bool boolean(bool v) { return add(json(v)); }
  bool number_integer(json::number_integer_t v) { return add(json(v)); }
  bool number_unsigned(json::number_unsigned_t v) { return add(json(v)); }
  bool number_float(json::number_float_t v, const json::string_t&) { return add(json(v)); }
  bool string(json::string_t& v) { return add(json(std::move(v))); }
  bool binary(json::binary_t& v) { return add(json::binary(std::move(v))); }
  bool start_object(size_t) { return open(json::object()); }
  bool start_array(size_t) { return open(json::array()); }
  bool end_object() { return close(); }
  bool end_array() { return close(); }

  bool key(json::string_t& k) {
    Open& object = stack_.back();
    if (object.container->contains(k)) {
      object.key.clear();
      violation = where() + "key \"" + printable(k, 40) + "\" appears twice in one object";
      return false;
    }
    object.key = std::move(k);
    return true;
  }

  bool parse_error(size_t, const std::string&, const nlohmann::detail::exception& e) {
    syntax_error = true;
    error_text = e.what();
    // A number too large for a double is an out_of_range error: it has no byte to name.
    if (const auto* syntax = dynamic_cast<const json::parse_error*>(&e)) error_byte = syntax->byte;
    return false;
  }

 private:
  std::vector<Open> stack_;

  // Places `value` where the next value goes and returns where it now lives.
  json* place(json&& value) {
    if (stack_.empty()) {
      root = std::move(value);
      return &root;
    }
    Open& parent = stack_.back();
    if (parent.container->is_array()) {
      ++parent.elements;
      parent.container->get_ref<json::array_t&>().push_back(std::move(value));
      return &parent.container->get_ref<json::array_t&>().back();
    }
    auto& object = parent.container->get_ref<json::object_t&>();
    return &(object[parent.key] = std::move(value));
  }

  bool add(json&& value) {
    place(std::move(value));
    return true;
  }

  bool open(json&& empty) {
    if (stack_.size() >= static_cast<size_t>(kMaxJsonDepth)) {
      if (stack_.back().container->is_array()) ++stack_.back().elements;
      violation = where() + "nesting deeper than " + std::to_string(kMaxJsonDepth) + " levels";
      return false;
    }
    json* container = place(std::move(empty));
    stack_.push_back({container, {}, 0});
    return true;
  }

  bool close() {
    stack_.pop_back();
    return true;
  }

  std::string where() const {
    std::string path;
    for (const Open& c : stack_) {
      if (c.container->is_object()) {
        if (!c.key.empty()) path += (path.empty() ? "" : ".") + printable(c.key, 40);
      } else if (c.elements > 0) {
        path += "[" + std::to_string(c.elements - 1) + "]";
      }
    }
    return path.empty() ? path : path + ": ";
  }
};

}  // namespace

json parse_json_strict(const std::string& text, const std::string& source) {
  StrictBuilder builder;
  bool ok = false;
  try {
    ok = json::sax_parse(text, &builder);
  } catch (const json::exception& e) {
    fail(source + ": invalid JSON (" + e.what() + ")");
  }
  if (!builder.violation.empty()) fail(source + ": " + builder.violation);
  if (builder.syntax_error || !ok) {
    if (builder.error_byte > 0)
      fail(source + ": invalid JSON at byte " + std::to_string(builder.error_byte) + " (" +
           builder.error_text + ")");
    fail(source + ": invalid JSON (" + builder.error_text + ")");
  }
  return std::move(builder.root);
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
