#include "app/dice/progress.h"

#include <cstdio>
#include <unistd.h>

namespace dice::cli {

std::string format_duration(double s) {
  if (!(s >= 0) || s > 1e8) return "--:--";
  const long t = static_cast<long>(s + 0.5);
  char buf[32];
  if (t >= 3600)
    std::snprintf(buf, sizeof buf, "%ld:%02ld:%02ld", t / 3600, (t / 60) % 60, t % 60);
  else
    std::snprintf(buf, sizeof buf, "%ld:%02ld", t / 60, t % 60);
  return buf;
}

Progress::Progress(std::string label)
    : label_(std::move(label)), tty_(::isatty(2) != 0), start_(std::chrono::steady_clock::now()),
      last_print_(start_) {}

void Progress::update(long done, long total, const std::string& extra) {
  const auto now = std::chrono::steady_clock::now();
  const double since_print = std::chrono::duration<double>(now - last_print_).count();
  if (done < total && since_print < (tty_ ? 0.1 : 10.0) && printed_) return;
  last_print_ = now;
  printed_ = true;
  const double elapsed = std::chrono::duration<double>(now - start_).count();
  const double frac = total > 0 ? double(done) / double(total) : 0.0;
  const double eta = frac > 0 ? elapsed * (1.0 - frac) / frac : -1.0;
  const int width = 24;
  std::string bar(width, ' ');
  for (int i = 0; i < int(frac * width + 0.5) && i < width; ++i) bar[i] = '=';
  std::fprintf(stderr, "%s%s [%s] %3d%% %ld/%ld %s ETA %s%s", tty_ ? "\r" : "", label_.c_str(),
               bar.c_str(), int(frac * 100), done, total, extra.c_str(),
               format_duration(eta).c_str(), tty_ ? "\033[K" : "\n");
  std::fflush(stderr);
}

void Progress::finish() {
  if (tty_ && printed_) std::fputc('\n', stderr);
}

}  // namespace dice::cli
