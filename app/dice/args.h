// A strict command-line flag parser: `--name value`, `--name=value` and switches. Unknown flags,
// missing values and malformed numbers are one-line errors naming the flag.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

namespace dice::cli {

struct FlagSpec {
  std::string name;   // without the leading dashes
  bool takes_value;
  std::string help;
};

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
  std::string command_;
  std::map<std::string, std::string> values_;
};

}  // namespace dice::cli
