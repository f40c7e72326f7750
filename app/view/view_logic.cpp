#include "app/view/view_logic.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <numeric>
#include <sstream>
#include <tuple>

#include "core/base/common.h"
#include "core/sampling/evaluate.h"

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

void WindowLookup::build(int count, const std::function<WindowFields(int)>& fields) {
  scenes_.clear();
  entries_.clear();
  std::vector<WindowFields> all;
  all.reserve(static_cast<size_t>(std::max(0, count)));
  for (int i = 0; i < count; ++i) {
    all.push_back(fields(i));
    scenes_.push_back(all.back().scene);
  }
  std::sort(scenes_.begin(), scenes_.end());
  scenes_.erase(std::unique(scenes_.begin(), scenes_.end()), scenes_.end());
  entries_.reserve(all.size());
  for (int i = 0; i < count; ++i) {
    const WindowFields& w = all[static_cast<size_t>(i)];
    const auto at = std::lower_bound(scenes_.begin(), scenes_.end(), w.scene);
    entries_.push_back({static_cast<int32_t>(at - scenes_.begin()), i, w.agent, w.frame});
  }
  std::sort(entries_.begin(), entries_.end(), [](const Entry& a, const Entry& b) {
    return std::tie(a.scene, a.agent, a.frame, a.index) <
           std::tie(b.scene, b.agent, b.frame, b.index);
  });
}

int WindowLookup::find(const std::string& scene, int64_t agent, int64_t frame) const {
  const auto name = std::lower_bound(scenes_.begin(), scenes_.end(), scene);
  if (name == scenes_.end() || *name != scene) return -1;
  const Entry key{static_cast<int32_t>(name - scenes_.begin()), -1, agent, frame};
  // The first entry of this identity: the smallest index, as the table is sorted by it last.
  const auto at =
      std::lower_bound(entries_.begin(), entries_.end(), key, [](const Entry& a, const Entry& b) {
        return std::tie(a.scene, a.agent, a.frame) < std::tie(b.scene, b.agent, b.frame);
      });
  if (at == entries_.end() || at->scene != key.scene || at->agent != agent || at->frame != frame)
    return -1;
  return at->index;
}

std::string absolute_path_list(const std::string& spec) {
  auto absolute = [](const std::string& path) {
    if (path.empty()) return path;
    std::error_code ec;
    const std::filesystem::path p = std::filesystem::absolute(path, ec);
    return ec ? path : p.lexically_normal().string();
  };
  std::string out;
  size_t at = 0;
  while (at <= spec.size()) {
    const size_t comma = std::min(spec.find(',', at), spec.size());
    if (at > 0) out += ',';
    out += absolute(spec.substr(at, comma - at));
    at = comma + 1;
  }
  return out;
}

int position_by_index(int steps_a, int position_a, int steps_b) {
  const int pos = position_a < 0 ? steps_a + 1 : std::min(position_a, steps_a + 1);
  if (pos >= steps_a) return steps_b + (pos - steps_a);  // "scored" or "selected"
  if (steps_b == 0) return 1;                            // only final samples: "selected"
  return std::min(pos, steps_b - 1);
}

double failure_value(const AgentEval& a, int column) {
  const double min_fde = a.min_fde.empty() ? 0.0 : a.min_fde[0];
  switch (column) {
    case 0:
      return a.index;  // evaluation order = browse order
    case 1:
      return static_cast<double>(a.agent);
    case 2:
      return static_cast<double>(a.frame);
    case 3:
      return min_fde;
    case 4:
      return a.oracle_fde;
    case 5:
      return a.min_fde.empty() ? 0.0 : min_fde - a.oracle_fde;
    case 6:
      return a.oracle_rank;
    default:
      return std::isnan(a.rank_corr) ? -2 : a.rank_corr;
  }
}

int failure_sort_column(int sort) { return sort == 1 ? 6 : sort == 2 ? 3 : 5; }

const char* failure_sort_name(int sort) {
  return sort == 1 ? "oracle rank" : sort == 2 ? "minFDE" : "regret";
}

std::vector<int> failure_order(const std::vector<AgentEval>& rows, int column, bool ascending) {
  std::vector<int> order(rows.size());
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
    const double va = failure_value(rows[a], column), vb = failure_value(rows[b], column);
    return ascending ? va < vb : va > vb;
  });
  return order;
}

}  // namespace dice::view
