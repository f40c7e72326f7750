#include "core/data/dataset.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <numeric>
#include <optional>
#include <string_view>
#include <unordered_map>

namespace dice {

namespace {

constexpr int64_t kEthUcyFrameStep = 10;  // 2.5 Hz annotations, frame ids step by 10
constexpr double kEthUcyDt = 0.4;
// The largest ETH/UCY file is about 2 MB; a bigger "text file" is something else.
constexpr uint64_t kMaxEthUcyBytes = uint64_t(256) << 20;

bool is_blank(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f'; }

// from_chars is locale-independent and fast, but refuses a leading '+'.
bool parse_double(std::string_view token, double& value) {
  if (token.size() > 1 && token[0] == '+' && token[1] != '-' && token[1] != '+')
    token.remove_prefix(1);
  const char* end = token.data() + token.size();
  auto [ptr, ec] = std::from_chars(token.data(), end, value, std::chars_format::general);
  return ec == std::errc() && ptr == end;
}

// The files write ids as "1.0"; an id like "1.5" means the columns are not what we think.
bool parse_integral(std::string_view token, int64_t& value) {
  const char* end = token.data() + token.size();
  {
    std::string_view digits = token;
    if (digits.size() > 1 && digits[0] == '+') digits.remove_prefix(1);
    auto [ptr, ec] = std::from_chars(digits.data(), end, value);
    if (ec == std::errc() && ptr == end) return true;
  }
  double number = 0;
  if (!parse_double(token, number)) return false;
  if (!std::isfinite(number) || number != std::floor(number) || std::abs(number) > 9.0e15)
    return false;
  value = int64_t(number);
  return true;
}

struct EthUcyRow {
  int64_t frame = 0;
  int64_t agent = 0;
  double x = 0, y = 0;
  int line = 0;
};

std::vector<EthUcyRow> parse_eth_ucy_rows(const std::string& text, const std::string& path) {
  std::vector<EthUcyRow> rows;
  rows.reserve(text.size() / 24);
  const auto where = [&](int line) { return path + ":" + std::to_string(line) + ": "; };
  static const char* const kFieldNames[4] = {"frame id", "agent id", "x", "y"};

  size_t pos = 0;
  int line = 0;
  while (pos < text.size()) {
    ++line;
    size_t end = text.find('\n', pos);
    if (end == std::string::npos) end = text.size();
    std::string_view fields[4];
    int count = 0;
    for (size_t i = pos; i < end;) {
      while (i < end && is_blank(text[i])) ++i;
      if (i == end) break;
      const size_t start = i;
      while (i < end && !is_blank(text[i])) ++i;
      if (count < 4) fields[count] = std::string_view(text.data() + start, i - start);
      ++count;
    }
    pos = end + 1;
    if (count == 0) continue;
    if (count != 4)
      fail(where(line) + "expected 4 fields `frame agent x y`, found " + std::to_string(count));

    EthUcyRow row;
    row.line = line;
    int64_t* ids[2] = {&row.frame, &row.agent};
    for (int f = 0; f < 2; ++f)
      if (!parse_integral(fields[f], *ids[f]))
        fail(where(line) + kFieldNames[f] + ": expected an integer, found '" +
             printable(fields[f], 40) + "'");
    if (row.frame < -kMaxFrameId || row.frame > kMaxFrameId)
      fail(where(line) + "frame id " + std::to_string(row.frame) + " is outside ±" +
           std::to_string(kMaxFrameId) + " (docs/limits.md)");
    double* coords[2] = {&row.x, &row.y};
    for (int f = 0; f < 2; ++f) {
      if (!parse_double(fields[2 + f], *coords[f]))
        fail(where(line) + kFieldNames[2 + f] + ": expected a number, found '" +
             printable(fields[2 + f], 40) + "'");
      if (!std::isfinite(*coords[f]))
        fail(where(line) + kFieldNames[2 + f] + ": expected a finite number, found '" +
             printable(fields[2 + f], 40) + "'");
    }
    rows.push_back(row);
  }
  return rows;
}

bool window_fits(const AgentTrack& track, int current, int frames_before, int frames_after,
                 int64_t frame_step) {
  const int n = int(track.points.size());
  if (current - frames_before < 0 || current + frames_after >= n) return false;
  for (int k = current - frames_before + 1; k <= current + frames_after; ++k)
    if (track.points[k].frame - track.points[k - 1].frame != frame_step) return false;
  return true;
}

void check_spec(const WindowSpec& spec) {
  if (spec.T_p < 1) fail("window spec: T_p must be at least 1, found " + std::to_string(spec.T_p));
  if (spec.T_f < 0)
    fail("window spec: T_f must not be negative, found " + std::to_string(spec.T_f));
  if (!(spec.neighbour_radius >= 0))
    fail("window spec: neighbour_radius must be a non-negative number of metres");
}

// Index of the point at `frame`, or -1; tracks are sorted by frame.
int point_at_frame(const AgentTrack& track, int64_t frame) {
  const auto& pts = track.points;
  if (pts.empty() || frame < pts.front().frame || frame > pts.back().frame) return -1;
  auto it = std::lower_bound(pts.begin(), pts.end(), frame,
                             [](const TrackPoint& p, int64_t f) { return p.frame < f; });
  return (it != pts.end() && it->frame == frame) ? int(it - pts.begin()) : -1;
}

struct RecordingFiles {
  const char* fold;
  std::vector<const char*> test_recordings;
};

const std::vector<const char*>& all_recordings() {
  static const std::vector<const char*> names = {"biwi_eth",      "biwi_hotel",    "crowds_zara01",
                                                 "crowds_zara02", "crowds_zara03", "students001",
                                                 "students003",   "uni_examples"};
  return names;
}

const std::vector<RecordingFiles>& fold_table() {
  static const std::vector<RecordingFiles> table = {
      {"eth", {"biwi_eth"}},
      {"hotel", {"biwi_hotel"}},
      {"univ", {"students001", "students003"}},
      {"zara1", {"crowds_zara01"}},
      {"zara2", {"crowds_zara02"}},
  };
  return table;
}

}  // namespace

Scene read_eth_ucy(const std::string& path) {
  std::error_code ec;
  // An ifstream "opens" a directory and reads nothing, which would pass for an empty file.
  if (std::filesystem::is_directory(path, ec))
    fail(path + ": is a directory, expected an ETH/UCY text file");
  return parse_eth_ucy(read_file(path, kMaxEthUcyBytes), path);
}

Scene parse_eth_ucy(const std::string& text, const std::string& path) {
  std::vector<EthUcyRow> rows = parse_eth_ucy_rows(text, path);
  if (rows.empty()) fail(path + ": no observations (expected lines `frame agent x y`)");

  // Agents sorted by id, so the order never depends on how the file happens to be laid out.
  std::unordered_map<int64_t, size_t> rows_per_agent;
  for (const EthUcyRow& row : rows) ++rows_per_agent[row.agent];
  std::vector<int64_t> ids;
  ids.reserve(rows_per_agent.size());
  for (const auto& entry : rows_per_agent) ids.push_back(entry.first);
  std::sort(ids.begin(), ids.end());
  std::unordered_map<int64_t, size_t> agent_index;
  agent_index.reserve(ids.size());
  std::vector<std::vector<const EthUcyRow*>> tracks(ids.size());
  for (size_t a = 0; a < ids.size(); ++a) {
    agent_index[ids[a]] = a;
    tracks[a].reserve(rows_per_agent[ids[a]]);
  }
  for (const EthUcyRow& row : rows) tracks[agent_index[row.agent]].push_back(&row);

  const EthUcyRow* duplicate = nullptr;
  const EthUcyRow* duplicate_first = nullptr;
  int64_t frame_step = 0;
  for (auto& track : tracks) {
    std::stable_sort(track.begin(), track.end(),
                     [](const EthUcyRow* a, const EthUcyRow* b) { return a->frame < b->frame; });
    for (size_t k = 1; k < track.size(); ++k) {
      const int64_t gap = track[k]->frame - track[k - 1]->frame;
      if (gap == 0) {
        // stable_sort keeps file order, so track[k] is the later of the two lines
        if (!duplicate || track[k]->line < duplicate->line) {
          duplicate = track[k];
          duplicate_first = track[k - 1];
        }
      } else {
        frame_step = std::gcd(frame_step, gap);
      }
    }
  }
  if (duplicate)
    fail(path + ":" + std::to_string(duplicate->line) + ": duplicate row for agent " +
         std::to_string(duplicate->agent) + " at frame " + std::to_string(duplicate->frame) +
         " (first at line " + std::to_string(duplicate_first->line) + ")");

  bool step_from_tracks = frame_step > 0;
  if (!step_from_tracks) {
    // No agent was seen twice: the spacing of the frames themselves is the best evidence left.
    std::vector<int64_t> frames;
    frames.reserve(rows.size());
    for (const EthUcyRow& row : rows) frames.push_back(row.frame);
    std::sort(frames.begin(), frames.end());
    for (size_t k = 1; k < frames.size(); ++k)
      frame_step = std::gcd(frame_step, frames[k] - frames[k - 1]);
    if (frame_step == 0) frame_step = kEthUcyFrameStep;
  }
  // Every track must sit on one common frame grid, or neighbours never line up in time.
  const int64_t grid_origin = rows.front().frame;
  for (const EthUcyRow& row : rows)
    if ((row.frame - grid_origin) % frame_step != 0)
      fail(path + ":" + std::to_string(row.line) + ": frame id " + std::to_string(row.frame) +
           " is off the frame grid " + std::to_string(grid_origin) + " + k*" +
           std::to_string(frame_step) + " (frame step = gcd of frame differences " +
           (step_from_tracks ? "within tracks)" : "between frames)"));

  Scene scene;
  // A name is text (JSON, figures): a file name's bytes that are not UTF-8 become \xNN.
  scene.name = path_to_json(std::filesystem::path(path).stem().string());
  scene.source = path;
  scene.dt = kEthUcyDt;
  scene.frame_step = frame_step;
  scene.agents.resize(ids.size());
  for (size_t a = 0; a < ids.size(); ++a) {
    AgentTrack& agent = scene.agents[a];
    agent.id = ids[a];
    agent.type = "pedestrian";
    agent.points.reserve(tracks[a].size());
    for (const EthUcyRow* row : tracks[a]) agent.points.push_back({row->frame, row->x, row->y});
  }
  return scene;
}

std::vector<SampleRef> enumerate_windows(const std::vector<Scene>& scenes, const WindowSpec& spec) {
  check_spec(spec);
  std::vector<SampleRef> refs;
  for (size_t s = 0; s < scenes.size(); ++s) {
    const Scene& scene = scenes[s];
    for (size_t a = 0; a < scene.agents.size(); ++a) {
      const auto& pts = scene.agents[a].points;
      const int n = int(pts.size());
      // run_start[k]: first index of the gap-free run holding k; run_end likewise, last index.
      std::vector<int> run_start(n), run_end(n);
      for (int k = 0; k < n; ++k)
        run_start[k] =
            (k > 0 && pts[k].frame - pts[k - 1].frame == scene.frame_step) ? run_start[k - 1] : k;
      for (int k = n - 1; k >= 0; --k)
        run_end[k] =
            (k + 1 < n && pts[k + 1].frame - pts[k].frame == scene.frame_step) ? run_end[k + 1] : k;
      for (int c = 0; c < n; ++c) {
        if (c - run_start[c] < spec.T_p - 1) continue;
        if (spec.require_future && run_end[c] - c < spec.T_f) continue;
        refs.push_back({int(s), int(a), c, pts[c].frame});
      }
    }
  }
  return refs;
}

AgentSample build_sample(const std::vector<Scene>& scenes, const SampleRef& ref,
                         const WindowSpec& spec) {
  check_spec(spec);
  if (ref.scene < 0 || ref.scene >= int(scenes.size()))
    fail("sample: scene index " + std::to_string(ref.scene) + " out of range");
  const Scene& scene = scenes[ref.scene];
  if (ref.agent < 0 || ref.agent >= int(scene.agents.size()))
    fail("sample: agent index " + std::to_string(ref.agent) + " out of range in scene " +
         scene.name);
  const AgentTrack& target = scene.agents[ref.agent];
  const std::string who = "scene " + scene.name + " agent " + std::to_string(target.id);
  if (ref.current < 0 || ref.current >= int(target.points.size()))
    fail("sample: point index " + std::to_string(ref.current) + " out of range for " + who);
  if (!window_fits(target, ref.current, spec.T_p - 1, 0, scene.frame_step))
    fail("sample: " + who + " has no " + std::to_string(spec.T_p) +
         " consecutive history steps ending at frame " +
         std::to_string(target.points[ref.current].frame));
  const bool has_future = window_fits(target, ref.current, 0, spec.T_f, scene.frame_step);
  if (spec.require_future && !has_future)
    fail("sample: " + who + " has no " + std::to_string(spec.T_f) +
         " consecutive future steps after frame " +
         std::to_string(target.points[ref.current].frame));

  AgentSample sample;
  sample.scene_name = scene.name;
  sample.agent_id = target.id;
  sample.frame = target.points[ref.current].frame;
  sample.dt = scene.dt;
  const int first = ref.current - spec.T_p + 1;
  sample.history.reserve(spec.T_p);
  for (int k = first; k <= ref.current; ++k)
    sample.history.emplace_back(target.points[k].x, target.points[k].y);
  if (has_future && spec.T_f > 0) {
    sample.future.reserve(spec.T_f);
    for (int k = ref.current + 1; k <= ref.current + spec.T_f; ++k)
      sample.future.emplace_back(target.points[k].x, target.points[k].y);
  }

  const Vec2 current = sample.history.back();
  for (size_t j = 0; j < scene.agents.size(); ++j) {
    if (int(j) == ref.agent) continue;
    const AgentTrack& other = scene.agents[j];
    const int now = point_at_frame(other, sample.frame);
    if (now < 0) continue;
    const Vec2 there(other.points[now].x, other.points[now].y);
    if ((there - current).norm() > spec.neighbour_radius) continue;
    Neighbour neighbour;
    neighbour.id = other.id;
    neighbour.history.assign(spec.T_p, Vec2::Zero());
    neighbour.valid.assign(spec.T_p, 0);
    // Walk the neighbour's track backwards alongside the target's history frames.
    int k = now;
    for (int t = spec.T_p - 1; t >= 0; --t) {
      const int64_t frame = target.points[first + t].frame;
      while (k >= 0 && other.points[k].frame > frame) --k;
      if (k < 0) break;
      if (other.points[k].frame == frame) {
        neighbour.history[t] = Vec2(other.points[k].x, other.points[k].y);
        neighbour.valid[t] = 1;
      }
    }
    sample.neighbours.push_back(std::move(neighbour));
  }
  std::sort(sample.neighbours.begin(), sample.neighbours.end(),
            [](const Neighbour& a, const Neighbour& b) { return a.id < b.id; });
  sample.lanes = scene.lanes;
  return sample;
}

Split parse_split(const std::string& name) {
  if (name == "train") return Split::train;
  if (name == "val") return Split::val;
  if (name == "test") return Split::test;
  fail("unknown split '" + name + "' (expected train, val or test)");
}

const char* split_name(Split split) {
  switch (split) {
    case Split::train:
      return "train";
    case Split::val:
      return "val";
    case Split::test:
      return "test";
  }
  return "?";
}

const std::vector<std::string>& fold_names() {
  static const std::vector<std::string> names = [] {
    std::vector<std::string> out;
    for (const RecordingFiles& entry : fold_table()) out.push_back(entry.fold);
    return out;
  }();
  return names;
}

Fold fold_by_name(const std::string& name) {
  for (const RecordingFiles& entry : fold_table()) {
    if (name != entry.fold) continue;
    Fold fold;
    fold.name = name;
    const auto& test = entry.test_recordings;
    for (const char* recording : all_recordings()) {
      const bool held_out = std::any_of(test.begin(), test.end(), [&](const char* t) {
        return std::string_view(t) == recording;
      });
      if (held_out) {
        fold.test_files.push_back(std::string("all_data/") + recording + ".txt");
      } else {
        fold.train_files.push_back(std::string("train/") + recording + "_train.txt");
        fold.val_files.push_back(std::string("val/") + recording + "_val.txt");
      }
    }
    return fold;
  }
  std::string valid;
  for (const std::string& known : fold_names()) valid += (valid.empty() ? "" : ", ") + known;
  fail("unknown fold '" + name + "' (valid folds: " + valid + ")");
}

std::vector<Scene> load_split(const std::string& data_dir, const std::string& fold_name,
                              Split split) {
  const Fold fold = fold_by_name(fold_name);
  namespace fs = std::filesystem;
  if (data_dir.empty())
    fail("no ETH/UCY data directory given (pass the data directory or set DICE_DATA)");
  std::error_code ec;
  if (!fs::is_directory(data_dir, ec)) fail(data_dir + ": ETH/UCY data directory not found");
  const std::vector<std::string>& files = split == Split::train ? fold.train_files
                                          : split == Split::val ? fold.val_files
                                                                : fold.test_files;
  std::vector<Scene> scenes;
  scenes.reserve(files.size());
  for (const std::string& relative : files) {
    const std::string path = (fs::path(data_dir) / relative).string();
    if (!fs::is_regular_file(path, ec))
      fail(path + ": ETH/UCY file not found (needed by fold " + fold_name + ", split " +
           split_name(split) + ")");
    scenes.push_back(read_eth_ucy(path));
  }
  return scenes;
}

std::vector<Scene> load_scene_set(const std::string& dir, Split split) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (dir.empty()) fail("--scenes: no scene-set directory given");
  if (!fs::is_directory(dir, ec)) fail(dir + ": scene-set directory not found");
  const fs::path folder = fs::path(dir) / split_name(split);
  if (!fs::is_directory(folder, ec))
    fail(folder.string() + ": scene set has no " + split_name(split) +
         " folder (expected DIR/train, DIR/val and DIR/test holding scene JSON files)");
  auto scene_files = [](const fs::path& in) {
    std::error_code list_ec;
    std::vector<std::string> found;
    for (const auto& entry : fs::directory_iterator(in, list_ec))
      if (entry.is_regular_file() && entry.path().extension() == ".json")
        found.push_back(entry.path().string());
    if (list_ec) fail(in.string() + ": cannot list the folder (" + list_ec.message() + ")");
    std::sort(found.begin(), found.end());
    return found;
  };
  const std::vector<std::string> files = scene_files(folder);
  if (files.empty()) fail(folder.string() + ": no scene files (*.json) in this split");
  auto seconds = [](double v) {
    char text[32];
    std::snprintf(text, sizeof text, "%g", v);
    return std::string(text);
  };
  // One time base per set, the train split's (the model's dt comes from it): windows count
  // steps, so a set mixing frame rates would mix speeds.
  std::string reference_file = files.front();
  std::optional<Scene> reference;
  const fs::path train_folder = fs::path(dir) / split_name(Split::train);
  if (split != Split::train && fs::is_directory(train_folder, ec)) {
    const std::vector<std::string> train_files = scene_files(train_folder);
    if (!train_files.empty()) {
      reference_file = train_files.front();
      reference = read_scene_json(reference_file);
    }
  }
  std::vector<Scene> scenes;
  scenes.reserve(files.size());
  for (const std::string& f : files) {
    scenes.push_back(read_scene_json(f));
    if (!reference) reference = scenes.front();
    if (scenes.back().dt != reference->dt || scenes.back().frame_step != reference->frame_step)
      fail(f + ": dt " + seconds(scenes.back().dt) + " s, frame_step " +
           std::to_string(scenes.back().frame_step) + ", but " + reference_file + " has dt " +
           seconds(reference->dt) + " s, frame_step " + std::to_string(reference->frame_step) +
           " (a scene set has one time base)");
  }
  return scenes;
}

std::string resolve_data_dir(const std::string& flag_value) {
  if (!flag_value.empty()) return flag_value;
  const char* from_env = std::getenv("DICE_DATA");
  return from_env ? std::string(from_env) : std::string();
}

Scene scene_from_sample(const AgentSample& sample) {
  const int Tp = static_cast<int>(sample.history.size());
  if (Tp < 1) fail("scene_from_sample: the sample has no history");
  Scene scene;
  scene.name = sample.scene_name;
  scene.source = "sample of " + sample.scene_name;
  scene.dt = sample.dt;
  scene.frame_step = 1;
  const int64_t first = sample.frame - (Tp - 1);
  AgentTrack target;
  target.id = sample.agent_id;
  for (int k = 0; k < Tp; ++k)
    target.points.push_back({first + k, sample.history[k].x(), sample.history[k].y()});
  for (size_t k = 0; k < sample.future.size(); ++k)
    target.points.push_back({sample.frame + 1 + static_cast<int64_t>(k), sample.future[k].x(),
                             sample.future[k].y()});
  scene.agents.push_back(std::move(target));
  for (const Neighbour& n : sample.neighbours) {
    if (n.id == sample.agent_id) fail("scene_from_sample: neighbour id " + std::to_string(n.id) + " is the target's");
    AgentTrack track;
    track.id = n.id;
    for (int k = 0; k < Tp && k < static_cast<int>(n.history.size()); ++k)
      if (k < static_cast<int>(n.valid.size()) && n.valid[k])
        track.points.push_back({first + k, n.history[k].x(), n.history[k].y()});
    if (!track.points.empty()) scene.agents.push_back(std::move(track));
  }
  scene.lanes = sample.lanes;
  return scene;
}

AgentSample agent_sample(const Scene& scene, int64_t agent_id, const WindowSpec& spec) {
  WindowSpec any = spec;
  any.require_future = false;
  const std::vector<Scene> scenes = {scene};
  for (const SampleRef& r : enumerate_windows(scenes, any))
    if (scene.agents[r.agent].id == agent_id) return build_sample(scenes, r, any);
  fail("scene " + scene.name + ": agent " + std::to_string(agent_id) + " has no window of " +
       std::to_string(spec.T_p) + " observed steps");
}

}  // namespace dice
