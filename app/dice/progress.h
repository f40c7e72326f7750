// A progress line on stderr: redrawn in place on a terminal, a plain line every few seconds
// otherwise (CI logs stay short).
#pragma once

#include <chrono>
#include <string>

namespace dice::cli {

class Progress {
 public:
  explicit Progress(std::string label);
  // done of total units; `extra` is appended (loss, samples/s, …).
  void update(long done, long total, const std::string& extra = "");
  void finish();

 private:
  std::string label_;
  bool tty_;
  std::chrono::steady_clock::time_point start_, last_print_;
  bool printed_ = false;
};

std::string format_duration(double seconds);

}  // namespace dice::cli
