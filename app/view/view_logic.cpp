#include "app/view/view_logic.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <numeric>
#include <sstream>

#include "core/base/common.h"

namespace dice::view {

void KeyQueue::push(int key, int action, int mods) {
  if (action != 1 && action != 2) return;
  events_.push_back({key, mods, action == 2});
}

std::vector<KeyEvent> KeyQueue::drain() {
  std::vector<KeyEvent> out;
  out.swap(events_);
  return out;
}

void InputTrickle::key(int key, bool down) {
  events_.push_back({true, key, down, 0});
  if (std::find(touched_.begin(), touched_.end(), key) == touched_.end()) touched_.push_back(key);
}

void InputTrickle::character(unsigned codepoint) { events_.push_back({false, 0, false, codepoint}); }

bool InputTrickle::is_down(int key) const {
  return std::find(down_.begin(), down_.end(), key) != down_.end();
}

namespace {
// GLFW key codes: below 256 printable keys (their meaning arrives as a character), from 340 the
// modifiers; the rest (Enter, Backspace, arrows, …) act through their key state.
bool is_modifier(int key) { return key >= 340 && key <= 347; }
}  // namespace

InputTrickle::Frame InputTrickle::next_frame() {
  Frame frame;
  // Keys pressed in this frame whose key state ImGui acts on: Enter and the like, and any key
  // pressed with Ctrl or Super (Ctrl+A). A printable key's character is enough on its own, and
  // a modifier matters only with such a key, which already holds the frame.
  std::vector<int> acting;
  size_t used = 0;
  for (; used < events_.size(); ++used) {
    const Event& e = events_[used];
    if (!e.is_key) {
      frame.characters.push_back(e.codepoint);
      continue;
    }
    if (e.down) {
      if (!is_down(e.key)) down_.push_back(e.key);
      const bool command = is_down(341) || is_down(345) || is_down(343) || is_down(347);
      if ((e.key >= 256 && !is_modifier(e.key)) || (e.key < 256 && command))
        acting.push_back(e.key);
    } else {
      // Released in the frame it was pressed in: ImGui would never see it down. Stop here.
      if (std::find(acting.begin(), acting.end(), e.key) != acting.end()) break;
      down_.erase(std::remove(down_.begin(), down_.end(), e.key), down_.end());
    }
  }
  events_.erase(events_.begin(), events_.begin() + static_cast<std::ptrdiff_t>(used));
  return frame;
}

std::vector<int> divisors(int H) {
  std::vector<int> out;
  for (int d = 1; d <= H; ++d)
    if (H % d == 0) out.push_back(d);
  return out;
}

int step_divisor(int H, int S, int direction) {
  if (H < 1) return std::max(1, S);
  const std::vector<int> all = divisors(H);
  if (direction > 0) {
    for (int d : all)
      if (d > S) return d;
    return H;
  }
  for (auto it = all.rbegin(); it != all.rend(); ++it)
    if (*it < S) return *it;
  return 1;
}

int nearest_divisor(int H, int S) {
  if (H < 1) return std::max(1, S);
  int best = 1;
  for (int d : divisors(H))
    if (std::abs(d - S) < std::abs(best - S)) best = d;  // ties: the smaller, fewer network calls
  return best;
}

std::string gui_wording(const std::string& message) {
  static const std::pair<const char*, const char*> kNames[] = {
      {"--samples: ", "M samples: "}, {"--steps: ", "DDIM steps S: "}, {"--k: ", "K kept: "},
      {"--omega: ", "ω: "},           {"--seed: ", "seed: "},          {"--eta-ddim: ", "η_DDIM: "},
      {"--select: ", "selector: "},   {"--sampler: ", "sampler: "}};
  std::string out = message;
  for (const auto& [flag, knob] : kNames) {
    const std::string f = flag;
    for (size_t at = out.find(f); at != std::string::npos; at = out.find(f, at))
      out.replace(at, f.size(), knob);
  }
  return out;
}

bool matches_query(const WindowFields& window, const std::string& query) {
  auto lower = [](std::string s) {
    for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    return s;
  };
  const auto whole_number = [](const std::string& w, int64_t& value) {
    if (w.empty() || w.size() > 18 || w.find_first_not_of("0123456789") != std::string::npos)
      return false;
    value = std::stoll(w);
    return true;
  };
  const std::string scene = lower(window.scene);
  std::istringstream in(lower(query));
  std::vector<std::string> words;
  for (std::string w; in >> w;) words.push_back(w);
  for (size_t i = 0; i < words.size(); ++i) {
    const std::string& w = words[i];
    int64_t value = 0;
    const bool named = (w == "agent" || w == "frame" || w == "window" || w == "scene") &&
                       i + 1 < words.size();
    if (named) {
      const std::string& v = words[++i];
      if (w == "scene") {
        if (scene.find(v) == std::string::npos) return false;
      } else if (!whole_number(v, value) ||
                 value != (w == "agent" ? window.agent : w == "frame" ? window.frame
                                                                      : window.index)) {
        return false;
      }
    } else if (w.size() > 1 && w[0] == '#' && whole_number(w.substr(1), value)) {
      if (value != window.index) return false;
    } else if (whole_number(w, value)) {
      if (value != window.index && value != window.agent && value != window.frame) return false;
    } else if (scene.find(w) == std::string::npos) {
      return false;
    }
  }
  return true;
}

double eta_seconds(int done, int total, double elapsed) {
  if (done <= 0 || total <= 0 || elapsed <= 0) return -1;
  return elapsed / done * std::max(0, total - done);
}

std::string format_duration(double seconds) {
  char text[48];
  const long s = std::lround(std::max(0.0, seconds));
  if (s < 60)
    std::snprintf(text, sizeof text, "%ld s", s);
  else if (s < 3600)
    std::snprintf(text, sizeof text, "%ld min %02ld s", s / 60, s % 60);
  else
    std::snprintf(text, sizeof text, "%ld h %02ld min", s / 3600, (s % 3600) / 60);
  return text;
}

}  // namespace dice::view
