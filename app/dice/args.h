// A strict command-line flag parser: `--name value`, `--name=value` and switches. Unknown flags,
// missing or empty values and malformed numbers are one-line errors naming the flag, and so is
// an output flag naming the same file as an input flag (the write would destroy the input).
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

namespace dice::cli {

// What a flag's value names, so Args can refuse an output that would overwrite an input.
enum class PathRole { none, input, output };

struct FlagSpec {
  std::string name;   // without the leading dashes
  bool takes_value;
  std::string help;
  PathRole path = PathRole::none;  // input values may be comma-separated lists
};

// A finite number written plainly (digits, sign or point first; no "inf", "nan" or spaces), or
// a one-line error naming `flag`: what Args::number reads, for values that hold several numbers.
double parse_finite_number(const std::string& text, const std::string& flag);

// Fails when `output` and `input` name one existing file (the message names both flags).
void refuse_same_file(const std::string& output_flag, const std::string& output,
                      const std::string& input_flag, const std::string& input);

// Fails when two output flags name one file, existing or not (the second write would replace
// the first); the same character device (/dev/null) twice is allowed.
void refuse_same_output(const std::string& flag_a, const std::string& a, const std::string& flag_b,
                        const std::string& b);

class Args {
 public:
  Args(const std::string& command, const std::vector<std::string>& tokens,
       const std::vector<FlagSpec>& specs);

  bool has(const std::string& name) const;
  std::optional<std::string> value(const std::string& name) const;
  std::string str(const std::string& name, const std::string& fallback) const;
  std::string required(const std::string& name) const;
  int64_t integer(const std::string& name, int64_t fallback, int64_t min, int64_t max) const;
  uint64_t seed(const std::string& name, uint64_t fallback) const;
  double number(const std::string& name, double fallback) const;
  std::vector<int64_t> integer_list(const std::string& name, const std::vector<int64_t>& fallback,
                                    int64_t min, int64_t max) const;

  static std::string usage(const std::string& command, const std::vector<FlagSpec>& specs);

 private:
  void refuse_output_over_input(const std::vector<FlagSpec>& specs) const;

  std::string command_;
  std::map<std::string, std::string> values_;
};

}  // namespace dice::cli
