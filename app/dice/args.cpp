#include "app/dice/args.h"

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <sstream>

#include "core/base/common.h"

namespace dice::cli {

Args::Args(const std::string& command, const std::vector<std::string>& tokens,
           const std::vector<FlagSpec>& specs)
    : command_(command) {
  for (size_t i = 0; i < tokens.size(); ++i) {
    const std::string& tok = tokens[i];
    if (tok.rfind("--", 0) != 0 || tok.size() < 3)
      fail("unexpected argument '" + tok + "' (flags look like --name value)");
    std::string name = tok.substr(2), val;
    bool inline_value = false;
    if (const size_t eq = name.find('='); eq != std::string::npos) {
      val = name.substr(eq + 1);
      name = name.substr(0, eq);
      inline_value = true;
    }
    const FlagSpec* spec = nullptr;
    for (const FlagSpec& s : specs)
      if (s.name == name) spec = &s;
    if (!spec) {
      std::string known;
      for (const FlagSpec& s : specs) known += (known.empty() ? "--" : ", --") + s.name;
      fail("unknown flag --" + name + " (known: " + known + ")");
    }
    if (values_.count(name)) fail("--" + name + " given twice");
    if (spec->takes_value) {
      if (!inline_value) {
        if (i + 1 >= tokens.size() || tokens[i + 1].rfind("--", 0) == 0)
          fail("--" + name + ": expected a value");
        val = tokens[++i];
      }
      if (val.empty()) fail("--" + name + ": expected a value, found an empty string");
      values_[name] = val;
    } else {
      if (inline_value) fail("--" + name + ": is a switch and takes no value");
      values_[name] = "1";
    }
  }
  refuse_output_over_input(specs);
}

void refuse_same_file(const std::string& output_flag, const std::string& output,
                      const std::string& input_flag, const std::string& input) {
  std::error_code ec;
  if (!output.empty() && !input.empty() && std::filesystem::equivalent(output, input, ec) && !ec)
    fail(output_flag + ": " + output + " is the " + input_flag +
         " input; writing it would destroy the input (choose another output path)");
}

void refuse_same_output(const std::string& flag_a, const std::string& a, const std::string& flag_b,
                        const std::string& b) {
  namespace fs = std::filesystem;
  std::error_code ec_a, ec_b;
  bool same = fs::equivalent(a, b, ec_a) && !ec_a;
  if (ec_a) {  // one does not exist yet: the same path once links and dots are resolved
    const fs::path pa = fs::weakly_canonical(fs::absolute(a, ec_a), ec_a);
    const fs::path pb = fs::weakly_canonical(fs::absolute(b, ec_b), ec_b);
    same = !ec_a && !ec_b && pa == pb;
  }
  if (!same) return;
  // Two outputs through one device (/dev/null) lose nothing.
  const OutputTarget target = resolve_output(a);
  if (target.kind == OutputTarget::Kind::character_device ||
      target.kind == OutputTarget::Kind::descriptor)
    return;
  fail(flag_b + ": " + b + " is also the " + flag_a +
       " output; one would overwrite the other (give each output its own path)");
}

// Only files that exist can be the same file; std::filesystem::equivalent also sees through
// relative paths, symbolic links and hard links.
void Args::refuse_output_over_input(const std::vector<FlagSpec>& specs) const {
  for (size_t i = 0; i < specs.size(); ++i) {
    if (specs[i].path != PathRole::output || !has(specs[i].name)) continue;
    for (size_t j = i + 1; j < specs.size(); ++j)
      if (specs[j].path == PathRole::output && has(specs[j].name))
        refuse_same_output("--" + specs[i].name, values_.at(specs[i].name), "--" + specs[j].name,
                           values_.at(specs[j].name));
  }
  for (const FlagSpec& out_spec : specs) {
    if (out_spec.path != PathRole::output || !has(out_spec.name)) continue;
    const std::string& output = values_.at(out_spec.name);
    for (const FlagSpec& in_spec : specs) {
      if (in_spec.path != PathRole::input || !has(in_spec.name)) continue;
      std::stringstream list(values_.at(in_spec.name));
      std::string input;
      while (std::getline(list, input, ','))
        refuse_same_file("--" + out_spec.name, output, "--" + in_spec.name, input);
    }
  }
}

bool Args::has(const std::string& name) const { return values_.count(name) > 0; }

std::optional<std::string> Args::value(const std::string& name) const {
  auto it = values_.find(name);
  if (it == values_.end()) return std::nullopt;
  return it->second;
}

std::string Args::str(const std::string& name, const std::string& fallback) const {
  return value(name).value_or(fallback);
}

std::string Args::required(const std::string& name) const {
  auto v = value(name);
  if (!v || v->empty()) fail("--" + name + " is required");
  return *v;
}

namespace {
// strtoll and strtod skip leading blanks and take a '+'; a flag value is only the digits.
bool plain_integer_text(const std::string& text, bool allow_minus) {
  size_t start = allow_minus && !text.empty() && text[0] == '-' ? 1 : 0;
  return text.size() > start && text.find_first_not_of("0123456789", start) == std::string::npos;
}

int64_t parse_int(const std::string& flag, const std::string& text, int64_t min, int64_t max) {
  errno = 0;
  char* end = nullptr;
  const long long v = std::strtoll(text.c_str(), &end, 10);
  if (!plain_integer_text(text, true) || *end != '\0' || errno == ERANGE)
    fail("--" + flag + ": expected an integer, got '" + text + "'");
  if (v < min || v > max)
    fail("--" + flag + ": " + text + " is out of range [" + std::to_string(min) + ", " +
         std::to_string(max) + "]");
  return v;
}
}  // namespace

int64_t Args::integer(const std::string& name, int64_t fallback, int64_t min, int64_t max) const {
  auto v = value(name);
  if (!v) return fallback;
  return parse_int(name, *v, min, max);
}

uint64_t Args::seed(const std::string& name, uint64_t fallback) const {
  auto v = value(name);
  if (!v) return fallback;
  errno = 0;
  char* end = nullptr;
  const unsigned long long s = std::strtoull(v->c_str(), &end, 10);
  if (!plain_integer_text(*v, false) || *end != '\0' || errno == ERANGE)
    fail("--" + name + ": expected a non-negative integer, got '" + *v + "'");
  return s;
}

namespace {
// -?(digits[.digits] | .digits)([eE][+-]?digits)?: what strtod reads beyond it (hexadecimal
// 0x10, inf, nan, leading blanks) is no way to write a distance or a rate on a command line.
bool plain_decimal(const std::string& text) {
  size_t i = 0;
  const auto digits = [&] {
    const size_t from = i;
    while (i < text.size() && text[i] >= '0' && text[i] <= '9') ++i;
    return i > from;
  };
  if (i < text.size() && text[i] == '-') ++i;
  const bool whole = digits();
  bool fraction = false;
  if (i < text.size() && text[i] == '.') {
    ++i;
    fraction = digits();
  }
  if (!whole && !fraction) return false;
  if (i < text.size() && (text[i] == 'e' || text[i] == 'E')) {
    ++i;
    if (i < text.size() && (text[i] == '+' || text[i] == '-')) ++i;
    if (!digits()) return false;
  }
  return i == text.size();
}
}  // namespace

double parse_finite_number(const std::string& text, const std::string& flag) {
  errno = 0;
  char* end = nullptr;
  const double d = std::strtod(text.c_str(), &end);
  if (!plain_decimal(text) || *end != '\0' || errno == ERANGE || !std::isfinite(d))
    fail(flag + ": expected a finite number, got '" + text + "'");
  return d;
}

double Args::number(const std::string& name, double fallback) const {
  auto v = value(name);
  return v ? parse_finite_number(*v, "--" + name) : fallback;
}

std::vector<int64_t> Args::integer_list(const std::string& name,
                                        const std::vector<int64_t>& fallback, int64_t min,
                                        int64_t max) const {
  auto v = value(name);
  if (!v) return fallback;
  std::vector<int64_t> out;
  std::stringstream ss(*v);
  std::string item;
  while (std::getline(ss, item, ',')) out.push_back(parse_int(name, item, min, max));
  if (out.empty()) fail("--" + name + ": expected a comma-separated list of integers");
  return out;
}

std::string Args::usage(const std::string& command, const std::vector<FlagSpec>& specs) {
  std::string u = "usage: dice " + command;
  for (const FlagSpec& s : specs) u += "\n  --" + s.name + (s.takes_value ? " V" : "") + "  " + s.help;
  return u;
}

}  // namespace dice::cli
