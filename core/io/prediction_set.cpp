#include "core/io/prediction_set.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <set>

#include "core/base/common.h"
#include "core/data/scene.h"
#include "core/io/json_strict.h"
#include "core/io/trace_io.h"

namespace dice {

using nlohmann::json;

struct PredictionSet::File {
  std::shared_ptr<const MappedFile> map;
  SafetensorsLayout layout;
  std::string path;
  int64_t N = 0;
  int M = 0, T_p = 0, T_f = 0, S = 0, B = 0;
  double dt = 0;
  std::vector<std::string> scenes;
  std::string model, source, states_frame = "world", states_kind = "positions";
  double states_scale = 1;
  std::vector<std::string> step_labels;
  const TensorLayout *samples = nullptr, *history = nullptr, *scene = nullptr, *agent = nullptr,
                     *frame = nullptr, *scores = nullptr, *future = nullptr, *states = nullptr,
                     *neighbours = nullptr, *neighbour_valid = nullptr, *neighbour_id = nullptr;
  std::string hash;

  const unsigned char* at(const TensorLayout* t, uint64_t index) const {
    return map->data() + layout.data_start + t->begin + index * dtype_bytes(t->dtype);
  }
  float real(const TensorLayout* t, uint64_t index) const {
    return load_float(t->dtype, at(t, index));
  }
  int64_t integer(const TensorLayout* t, uint64_t index) const {
    return load_integer(t->dtype, at(t, index));
  }
};

namespace {

const std::set<std::string> kMetadataKeys = {
    "format",      "version",      "windows",     "samples",      "history_steps", "future_steps",
    "dt",          "scenes",       "model",       "source",       "steps",         "states_frame",
    "states_kind", "states_scale", "step_labels", kContentHashKey};
const std::set<std::string> kTensorNames = {
    "samples", "history", "scene",      "agent",           "frame",       "scores",
    "future",  "states",  "neighbours", "neighbour_valid", "neighbour_id"};

std::string shape_text(const std::vector<int64_t>& shape) {
  std::string text = "[";
  for (size_t i = 0; i < shape.size(); ++i) text += (i ? ", " : "") + std::to_string(shape[i]);
  return text + "]";
}

// "samples[12][3][7][0]": the element of a row-major tensor at a flat index.
std::string element_name(const TensorLayout& t, uint64_t flat) {
  std::vector<uint64_t> index(t.shape.size());
  for (size_t d = t.shape.size(); d-- > 0;) {
    const uint64_t extent = static_cast<uint64_t>(t.shape[d]);
    index[d] = extent ? flat % extent : 0;
    flat = extent ? flat / extent : 0;
  }
  std::string text = t.name;
  for (uint64_t i : index) text += "[" + std::to_string(i) + "]";
  return text;
}

class FileChecker {
 public:
  explicit FileChecker(PredictionSet::File& f) : f_(f) {}

  [[noreturn]] void error(const std::string& what) const { fail(f_.path + ": " + what); }

  const std::string& meta(const std::string& key) const {
    const auto it = f_.layout.metadata.find(key);
    if (it == f_.layout.metadata.end())
      error("metadata: no \"" + key + "\" (a prediction set names it; docs/predictions.md)");
    return it->second;
  }
  bool has_meta(const std::string& key) const { return f_.layout.metadata.count(key) > 0; }

  int64_t count(const std::string& key, int64_t lo, int64_t hi) const {
    const std::string& text = meta(key);
    const auto bad = [&] {
      error("metadata \"" + key + "\": expected a decimal integer in [" + std::to_string(lo) +
            ", " + std::to_string(hi) + "], got \"" + printable(text, 40) + "\"");
    };
    if (text.empty() || text.size() > 18) bad();
    int64_t v = 0;
    for (char c : text) {
      if (c < '0' || c > '9') bad();
      v = v * 10 + (c - '0');
    }
    if (v < lo || v > hi) bad();
    return v;
  }

  double number(const std::string& key, double lo, double hi) const {
    const std::string& text = meta(key);
    // Decimal only: digits, sign, point, exponent (no hex, inf, nan or spaces strtod would take).
    const bool decimal = !text.empty() && text.size() <= 64 &&
                         text.find_first_not_of("0123456789+-.eE") == std::string::npos;
    char* end = nullptr;
    const double v = decimal ? std::strtod(text.c_str(), &end) : NAN;
    if (!decimal || *end != '\0' || !std::isfinite(v) || v < lo || v > hi)
      error("metadata \"" + key + "\": expected a number in [" + shown(lo) + ", " + shown(hi) +
            "], got \"" + printable(text, 40) + "\"");
    return v;
  }

  std::vector<std::string> string_list(const std::string& key, size_t lo, size_t hi) const {
    const json list = parse_json_strict(meta(key), f_.path + ": metadata \"" + key + "\"");
    if (!list.is_array() || list.size() < lo || list.size() > hi)
      error("metadata \"" + key + "\": expected a JSON array of " + std::to_string(lo) + " to " +
            std::to_string(hi) + " strings");
    std::vector<std::string> out;
    for (size_t i = 0; i < list.size(); ++i) {
      if (!list[i].is_string())
        error("metadata \"" + key + "\"[" + std::to_string(i) + "]: expected a string");
      out.push_back(list[i].get<std::string>());
    }
    return out;
  }

  const TensorLayout* tensor(const std::string& name, bool required, bool floats, bool integers,
                             std::vector<int64_t> shape) const {
    const TensorLayout* t = f_.layout.find(name);
    if (!t) {
      if (required)
        error("no tensor \"" + name + "\" (a prediction set needs it; docs/predictions.md)");
      return nullptr;
    }
    const bool is_float = is_float_dtype(t->dtype);
    const bool is_mask = t->dtype == DType::U8;
    const bool ok = floats ? is_float : integers ? (!is_float && !is_mask) : is_mask;
    if (!ok)
      error("tensor \"" + name + "\": dtype " + dtype_name(t->dtype) + ", expected " +
            (floats     ? "F32, F16 or BF16"
             : integers ? "I32 or I64"
                        : "U8"));
    if (t->shape != shape)
      error("tensor \"" + name + "\": shape " + shape_text(t->shape) + ", expected " +
            shape_text(shape) + " (from the metadata: windows, samples, history_steps, " +
            "future_steps, steps)");
    return t;
  }

  void finite(const TensorLayout* t, const char* what) const {
    if (!t) return;
    const uint64_t n = t->numel();
    for (uint64_t i = 0; i < n; ++i) {
      const float v = f_.real(t, i);
      if (!std::isfinite(v))
        error(element_name(*t, i) + ": " + (std::isnan(v) ? "NaN" : "infinite") + "; every " +
              what + " must be finite");
    }
  }

 private:
  static std::string shown(double v) {
    char text[32];
    std::snprintf(text, sizeof text, "%g", v);
    return text;
  }
  PredictionSet::File& f_;
};

std::shared_ptr<PredictionSet::File> check_file(std::shared_ptr<const MappedFile> map) {
  auto file = std::make_shared<PredictionSet::File>();
  PredictionSet::File& f = *file;
  f.map = std::move(map);
  f.path = f.map->path();
  f.layout = parse_safetensors_layout(f.map->data(), f.map->size(), f.path);
  const FileChecker c(f);
  for (const auto& entry : f.layout.metadata)
    if (!kMetadataKeys.count(entry.first))
      c.error("metadata \"" + printable(entry.first, 60) +
              "\" is not a key of a prediction set (docs/predictions.md lists them)");
  if (c.meta("format") != "dice-predictions")
    c.error("metadata \"format\": expected \"dice-predictions\", got \"" +
            printable(c.meta("format"), 40) + "\" (is this a prediction set? docs/predictions.md)");
  if (c.meta("version") != "1")
    c.error("metadata \"version\": this dice reads prediction sets of version 1, the file is \"" +
            printable(c.meta("version"), 20) + "\"");
  f.N = c.count("windows", 1, kMaxSetWindows);
  f.M = static_cast<int>(c.count("samples", 1, kMaxSamples));
  f.T_p = static_cast<int>(c.count("history_steps", 1, 1000));
  f.T_f = static_cast<int>(c.count("future_steps", 1, 1000));
  f.dt = c.number("dt", 1e-9, 1e9);
  f.scenes = c.string_list("scenes", 1, kMaxSetScenes);
  if (c.has_meta("model")) f.model = c.meta("model");
  if (c.has_meta("source")) f.source = c.meta("source");
  for (const TensorLayout& t : f.layout.tensors)
    if (!kTensorNames.count(t.name))
      c.error("tensor \"" + printable(t.name, 60) +
              "\" is not a tensor of a prediction set (docs/predictions.md lists them)");

  const int64_t N = f.N, M = f.M, T_p = f.T_p, T_f = f.T_f;
  f.samples = c.tensor("samples", true, true, false, {N, M, T_f, 2});
  f.history = c.tensor("history", true, true, false, {N, T_p, 2});
  f.scene = c.tensor("scene", true, false, true, {N});
  f.agent = c.tensor("agent", true, false, true, {N});
  f.frame = c.tensor("frame", true, false, true, {N});
  f.scores = c.tensor("scores", false, true, false, {N, M});
  f.future = c.tensor("future", false, true, false, {N, T_f, 2});
  const bool states_declared = c.has_meta("steps");
  if (states_declared != (f.layout.find("states") != nullptr))
    c.error(states_declared ? "metadata \"steps\" is given but there is no tensor \"states\""
                            : "tensor \"states\" needs the metadata \"steps\" (S)");
  if (states_declared) {
    f.S = static_cast<int>(c.count("steps", 1, kMaxSetSteps));
    f.states = c.tensor("states", true, true, false, {N, f.S, M, T_f, 2});
    if (c.has_meta("states_frame")) {
      f.states_frame = c.meta("states_frame");
      if (f.states_frame != "world" && f.states_frame != "agent")
        c.error("metadata \"states_frame\": expected world or agent");
    }
    if (c.has_meta("states_kind")) {
      f.states_kind = c.meta("states_kind");
      if (f.states_kind != "positions" && f.states_kind != "displacements" &&
          f.states_kind != "velocities")
        c.error("metadata \"states_kind\": expected positions, displacements or velocities");
    }
    if (c.has_meta("states_scale")) f.states_scale = c.number("states_scale", 1e-9, 1e9);
    if (c.has_meta("step_labels")) {
      f.step_labels = c.string_list("step_labels", f.S, f.S);
    }
  } else {
    for (const char* key : {"states_frame", "states_kind", "states_scale", "step_labels"})
      if (c.has_meta(key))
        c.error(std::string("metadata \"") + key + "\" describes states, and there are none");
  }
  const TensorLayout* nb = f.layout.find("neighbours");
  const bool any_neighbours =
      nb || f.layout.find("neighbour_valid") || f.layout.find("neighbour_id");
  if (any_neighbours) {
    if (!nb || nb->shape.size() != 4)
      c.error(
          "tensor \"neighbours\": expected shape [windows, B, history_steps, 2] beside "
          "neighbour_valid and neighbour_id");
    const int64_t B = nb->shape[1];
    if (B > 100000) c.error("tensor \"neighbours\": more than 100 000 neighbours per window");
    f.B = static_cast<int>(B);
    f.neighbours = c.tensor("neighbours", true, true, false, {N, B, T_p, 2});
    f.neighbour_valid = c.tensor("neighbour_valid", true, false, false, {N, B, T_p});
    f.neighbour_id = c.tensor("neighbour_id", true, false, true, {N, B});
  }

  // Now the data: every value, once.
  c.finite(f.samples, "position");
  c.finite(f.history, "position");
  c.finite(f.scores, "score");
  c.finite(f.future, "position");
  c.finite(f.states, "state");
  c.finite(f.neighbours, "position");
  for (int64_t i = 0; i < N; ++i) {
    const int64_t s = f.integer(f.scene, i);
    if (s < 0 || s >= static_cast<int64_t>(f.scenes.size()))
      c.error(element_name(*f.scene, i) + ": " + std::to_string(s) + " is not an index into the " +
              std::to_string(f.scenes.size()) + " scenes");
    const int64_t frame = f.integer(f.frame, i);
    if (frame < -kMaxFrameId || frame > kMaxFrameId)
      c.error(element_name(*f.frame, i) + ": " + std::to_string(frame) +
              " is outside ±10^12 (frame ids are bounded so differences cannot overflow)");
  }
  if (f.neighbour_valid) {
    const uint64_t n = f.neighbour_valid->numel();
    for (uint64_t i = 0; i < n; ++i)
      if (f.integer(f.neighbour_valid, i) > 1)
        c.error(element_name(*f.neighbour_valid, i) + ": " +
                std::to_string(f.integer(f.neighbour_valid, i)) + ", expected 0 or 1");
  }

  const std::string_view data(reinterpret_cast<const char*>(f.map->data()) + f.layout.data_start,
                              f.layout.buffer_bytes);
  f.hash = safetensors_content_hash(f.layout, data);
  if (const auto stored = f.layout.metadata.find(kContentHashKey);
      stored != f.layout.metadata.end() && stored->second != f.hash)
    c.error("content hash mismatch (" + std::string(kContentHashKey) + " " +
            printable(stored->second.substr(0, 16)) + "…, contents hash to " +
            f.hash.substr(0, 16) +
            "…): the file changed after it was written (a bit flip, a "
            "truncated copy or an edit); restore it, or write it again");
  return file;
}

std::string set_hash(const std::vector<std::shared_ptr<const PredictionSet::File>>& files) {
  Sha256 hash;
  const std::string tag = "dice-prediction-set-v1";
  hash.update(tag.c_str(), tag.size() + 1);
  for (const auto& f : files) hash.update(f->hash.c_str(), f->hash.size() + 1);
  return hash.hex_digest();
}

}  // namespace

std::vector<std::string> prediction_set_paths(const std::string& spec) {
  if (spec.empty())
    fail("--predictions: expected a set file, a comma-separated list or a directory");
  std::vector<std::string> out;
  std::error_code ec;
  if (spec.find(',') == std::string::npos && std::filesystem::is_directory(spec, ec)) {
    for (const auto& entry : std::filesystem::directory_iterator(spec, ec))
      if (entry.path().extension() == ".safetensors") out.push_back(entry.path().string());
    if (ec) fail(spec + ": cannot list the directory (" + ec.message() + ")");
    std::sort(out.begin(), out.end());
    if (out.empty()) fail(spec + ": the directory holds no *.safetensors prediction set files");
    return out;
  }
  size_t at = 0;
  while (at <= spec.size()) {
    const size_t comma = std::min(spec.find(',', at), spec.size());
    const std::string item = spec.substr(at, comma - at);
    if (item.empty()) fail("--predictions: an empty name in '" + printable(spec) + "'");
    out.push_back(item);
    at = comma + 1;
  }
  return out;
}

PredictionSet PredictionSet::open(const std::vector<std::string>& paths) {
  if (paths.empty()) fail("--predictions: no files given");
  std::vector<std::shared_ptr<const File>> files;
  for (const std::string& path : paths)
    files.push_back(check_file(MappedFile::open(path, kMaxSetFileBytes)));
  return assemble(std::move(files));
}

PredictionSet PredictionSet::from_bytes(std::string bytes, const std::string& name) {
  return assemble({check_file(MappedFile::from_bytes(std::move(bytes), name))});
}

// Checked files as one set: they must agree (docs/predictions.md, "Several files as one set").
PredictionSet PredictionSet::assemble(std::vector<std::shared_ptr<const File>> files) {
  PredictionSet set;
  const File& first = *files.front();
  for (const auto& f : files) {
    const auto differs = [&](const std::string& what, const std::string& a, const std::string& b) {
      fail(f->path + ": " + what + " " + b + ", but " + first.path + " has " + a +
           "; the files of one set must agree (docs/predictions.md)");
    };
    if (f->M != first.M) differs("samples", std::to_string(first.M), std::to_string(f->M));
    if (f->T_p != first.T_p)
      differs("history_steps", std::to_string(first.T_p), std::to_string(f->T_p));
    if (f->T_f != first.T_f)
      differs("future_steps", std::to_string(first.T_f), std::to_string(f->T_f));
    if (f->dt != first.dt) differs("dt", std::to_string(first.dt), std::to_string(f->dt));
    if (f->S != first.S) differs("steps", std::to_string(first.S), std::to_string(f->S));
    if (f->model != first.model)
      differs("model", "\"" + first.model + "\"", "\"" + f->model + "\"");
    if ((f->scores != nullptr) != (first.scores != nullptr))
      differs("scores", first.scores ? "them" : "none", f->scores ? "" : "none");
    if ((f->future != nullptr) != (first.future != nullptr))
      differs("future", first.future ? "it" : "none", f->future ? "" : "none");
    if (f->states_frame != first.states_frame || f->states_kind != first.states_kind ||
        f->states_scale != first.states_scale)
      differs("states_frame/kind/scale", first.states_frame + "/" + first.states_kind,
              f->states_frame + "/" + f->states_kind);
    set.first_.push_back(set.windows_);
    set.windows_ += f->N;
    set.paths_.push_back(f->path);
  }
  if (set.windows_ > kMaxSetWindows)
    fail("--predictions: " + std::to_string(set.windows_) + " windows in all, more than " +
         std::to_string(kMaxSetWindows));
  set.M_ = first.M;
  set.T_p_ = first.T_p;
  set.T_f_ = first.T_f;
  set.steps_ = first.S;
  set.dt_ = first.dt;
  set.has_scores_ = first.scores != nullptr;
  set.has_future_ = first.future != nullptr;
  for (const auto& f : files) set.has_neighbours_ = set.has_neighbours_ || f->neighbours != nullptr;
  set.model_ = first.model;
  set.source_ = first.source;
  set.hash_ = set_hash(files);
  set.files_ = std::move(files);
  return set;
}

const PredictionSet::File& PredictionSet::file_of(int64_t i, int64_t& local) const {
  if (i < 0 || i >= windows_)
    fail("prediction set: window " + std::to_string(i) + " is not in [0, " +
         std::to_string(windows_) + ")");
  const size_t k =
      static_cast<size_t>(std::upper_bound(first_.begin(), first_.end(), i) - first_.begin() - 1);
  local = i - first_[k];
  return *files_[k];
}

std::string PredictionSet::scene(int64_t i) const {
  int64_t w = 0;
  const File& f = file_of(i, w);
  return f.scenes[static_cast<size_t>(f.integer(f.scene, w))];
}

int64_t PredictionSet::agent(int64_t i) const {
  int64_t w = 0;
  const File& f = file_of(i, w);
  return f.integer(f.agent, w);
}

int64_t PredictionSet::frame(int64_t i) const {
  int64_t w = 0;
  const File& f = file_of(i, w);
  return f.integer(f.frame, w);
}

AgentSample PredictionSet::sample(int64_t i) const {
  int64_t w = 0;
  const File& f = file_of(i, w);
  AgentSample s;
  s.scene_name = f.scenes[static_cast<size_t>(f.integer(f.scene, w))];
  s.agent_id = f.integer(f.agent, w);
  s.frame = f.integer(f.frame, w);
  s.dt = f.dt;
  const uint64_t h0 = static_cast<uint64_t>(w) * f.T_p * 2;
  for (int t = 0; t < f.T_p; ++t)
    s.history.emplace_back(f.real(f.history, h0 + 2 * t), f.real(f.history, h0 + 2 * t + 1));
  if (f.future) {
    const uint64_t f0 = static_cast<uint64_t>(w) * f.T_f * 2;
    for (int t = 0; t < f.T_f; ++t)
      s.future.emplace_back(f.real(f.future, f0 + 2 * t), f.real(f.future, f0 + 2 * t + 1));
  }
  for (int b = 0; b < f.B; ++b) {
    Neighbour n;
    const uint64_t row = static_cast<uint64_t>(w) * f.B + b;
    bool any = false;
    for (int t = 0; t < f.T_p; ++t) {
      const uint8_t valid = static_cast<uint8_t>(f.integer(f.neighbour_valid, row * f.T_p + t));
      n.valid.push_back(valid);
      n.history.emplace_back(f.real(f.neighbours, (row * f.T_p + t) * 2),
                             f.real(f.neighbours, (row * f.T_p + t) * 2 + 1));
      any = any || valid;
    }
    if (!any) continue;  // padding
    n.id = f.integer(f.neighbour_id, row);
    s.neighbours.push_back(std::move(n));
  }
  return s;
}

Prediction PredictionSet::unselected_prediction(int64_t i, bool with_steps) const {
  int64_t w = 0;
  const File& f = file_of(i, w);
  Prediction p;
  p.model_free = true;
  p.model_name = f.model;
  p.model_source = f.source.empty() ? f.path : f.source;
  p.sample = sample(i);
  ModelConfig& c = p.config;
  c.name = f.model.empty() ? "prediction set" : f.model;
  c.T_p = f.T_p;
  c.T_f = f.T_f;
  c.data_scale = 1;
  c.dt = f.dt;
  p.frame = make_agent_frame(p.sample.history);
  p.input = make_model_input(p.sample, p.frame);
  PredictOptions& opt = p.options;
  opt.M = f.M;
  const uint64_t count = static_cast<uint64_t>(f.M) * f.T_f * 2;
  p.traj_world.resize(count);
  for (uint64_t k = 0; k < count; ++k) p.traj_world[k] = f.real(f.samples, w * count + k);
  p.sampling.y0 = world_to_model_units(p.traj_world, f.M, f.T_f, p.frame);
  p.traj_local = model_units_to_local(p.sampling.y0, f.M, f.T_f, 1.0);
  if (f.scores) {
    for (int m = 0; m < f.M; ++m)
      p.scores.push_back(f.real(f.scores, static_cast<uint64_t>(w) * f.M + m));
    p.probs = score_probabilities(p.scores);
  }
  if (with_steps && f.states) {
    for (int step = 0; step < f.S; ++step) {
      TraceStep st;
      if (!f.step_labels.empty()) st.label = f.step_labels[step];
      st.eta = f.S - step;
      st.eta_next = st.eta - 1;
      std::vector<float> values(count);
      const uint64_t base = (static_cast<uint64_t>(w) * f.S + step) * count;
      for (uint64_t k = 0; k < count; ++k) values[k] = f.real(f.states, base + k);
      std::vector<float> world = states_to_world(values, f.M, f.T_f, f.states_frame, f.states_kind,
                                                 f.states_scale, f.dt, p.frame);
      for (float& v : world)  // a tiny scale can take finite states past float's range
        if (!std::isfinite(v))
          fail(f.path + ": states of window " + std::to_string(i) + " step " +
               std::to_string(step) + " leave float's range in world metres (see states_scale)");
      st.y = world_to_model_units(world, f.M, f.T_f, p.frame);
      p.sampling.steps.push_back(std::move(st));
    }
  }
  opt.steps = static_cast<int>(p.sampling.steps.size());
  opt.record_trace = opt.steps > 0;
  c.H = std::max(1, opt.steps);
  opt.select.K = std::min(20, f.M);
  opt.select.selector = p.scores.empty() ? SelectorKind::clustering : SelectorKind::nms;
  if (!p.sample.future.empty()) {
    p.has_truth = true;
    for (const Vec2& world : p.sample.future) {
      const Vec2 local = p.frame.to_local(world);
      p.truth_world.push_back(static_cast<float>(world.x()));
      p.truth_world.push_back(static_cast<float>(world.y()));
      p.truth_local.push_back(static_cast<float>(local.x()));
      p.truth_local.push_back(static_cast<float>(local.y()));
    }
  }
  return p;
}

Prediction PredictionSet::prediction(int64_t i, const SelectOptions& select) const {
  Prediction p = unselected_prediction(i, true);
  p.options.select = select;
  reselect(p, select);
  return p;
}

// ---- writing ----

namespace {

struct Blob {
  std::string name;
  DType dtype;
  std::vector<int64_t> shape;
  std::string bytes;
};

void put_f32(std::string& out, float v) {
  uint32_t bits;
  std::memcpy(&bits, &v, 4);
  for (int i = 0; i < 4; ++i) out.push_back(static_cast<char>((bits >> (8 * i)) & 0xFF));
}

void put_int(std::string& out, uint64_t v, int bytes) {
  for (int i = 0; i < bytes; ++i) out.push_back(static_cast<char>((v >> (8 * i)) & 0xFF));
}

std::string part_path(const std::string& path, size_t part) {
  char tail[32];
  std::snprintf(tail, sizeof tail, ".part-%04zu", part);
  const size_t slash = path.find_last_of('/');
  const size_t dot = path.find_last_of('.');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash) || dot == 0 ||
      dot == slash + 1)
    return path + tail;
  return path.substr(0, dot) + tail + path.substr(dot);
}

}  // namespace

std::string serialize_prediction_set(const std::vector<SetWindow>& windows,
                                     const SetWriteOptions& options) {
  if (windows.empty()) fail("prediction set: no windows to write");
  const SetWindow& first = windows.front();
  const int T_p = static_cast<int>(first.sample.history.size());
  const bool with_scores = !first.scores.empty();
  const int M = first.M;
  if (M < 1) fail("prediction set: the first window gives no sample count M");
  const int T_f = static_cast<int>(first.samples_world.size() / (2 * static_cast<size_t>(M)));
  const bool with_future = !first.sample.future.empty();
  size_t B = 0;
  for (const SetWindow& w : windows) B = std::max(B, w.sample.neighbours.size());
  std::vector<std::string> scenes;
  std::map<std::string, int> scene_index;
  const int64_t N = static_cast<int64_t>(windows.size());
  Blob samples{"samples", DType::F32, {N, M, T_f, 2}, {}},
      history{"history", DType::F32, {N, T_p, 2}, {}}, scene{"scene", DType::I32, {N}, {}},
      agent{"agent", DType::I64, {N}, {}}, frame{"frame", DType::I64, {N}, {}},
      scores{"scores", DType::F32, {N, M}, {}}, future{"future", DType::F32, {N, T_f, 2}, {}},
      nbrs{"neighbours", DType::F32, {N, int64_t(B), T_p, 2}, {}},
      nbr_valid{"neighbour_valid", DType::U8, {N, int64_t(B), T_p}, {}},
      nbr_id{"neighbour_id", DType::I64, {N, int64_t(B)}, {}};
  for (size_t n = 0; n < windows.size(); ++n) {
    const SetWindow& w = windows[n];
    const std::string where = "prediction set: window " + std::to_string(n) + " (" +
                              w.sample.scene_name + " agent " + std::to_string(w.sample.agent_id) +
                              ")";
    if (w.sample.history.size() != size_t(T_p) || w.samples_world.size() != size_t(M) * T_f * 2 ||
        (w.scores.size() != (with_scores ? size_t(M) : 0)) ||
        (w.sample.future.size() != (with_future ? size_t(T_f) : 0)))
      fail(where + ": its sizes differ from the first window's (M, T_p, T_f, scores, future)");
    auto [it, fresh] = scene_index.emplace(w.sample.scene_name, static_cast<int>(scenes.size()));
    if (fresh) scenes.push_back(w.sample.scene_name);
    put_int(scene.bytes, static_cast<uint32_t>(it->second), 4);
    put_int(agent.bytes, static_cast<uint64_t>(w.sample.agent_id), 8);
    put_int(frame.bytes, static_cast<uint64_t>(w.sample.frame), 8);
    for (const Vec2& q : w.sample.history) {
      put_f32(history.bytes, static_cast<float>(q.x()));
      put_f32(history.bytes, static_cast<float>(q.y()));
    }
    for (float v : w.samples_world) put_f32(samples.bytes, v);
    for (float v : w.scores) put_f32(scores.bytes, v);
    for (const Vec2& q : w.sample.future) {
      put_f32(future.bytes, static_cast<float>(q.x()));
      put_f32(future.bytes, static_cast<float>(q.y()));
    }
    for (size_t b = 0; b < B; ++b) {
      const bool real = b < w.sample.neighbours.size();
      put_int(nbr_id.bytes, real ? static_cast<uint64_t>(w.sample.neighbours[b].id) : 0, 8);
      for (int t = 0; t < T_p; ++t) {
        const Vec2 q = real ? w.sample.neighbours[b].history[t] : Vec2::Zero();
        put_f32(nbrs.bytes, static_cast<float>(q.x()));
        put_f32(nbrs.bytes, static_cast<float>(q.y()));
        nbr_valid.bytes.push_back(real ? static_cast<char>(w.sample.neighbours[b].valid[t] ? 1 : 0)
                                       : 0);
      }
    }
  }
  std::vector<Blob*> blobs = {&agent, &frame, &history, &samples, &scene};
  if (with_scores) blobs.push_back(&scores);
  if (with_future) blobs.push_back(&future);
  if (B > 0) {
    blobs.push_back(&nbrs);
    blobs.push_back(&nbr_id);
    blobs.push_back(&nbr_valid);
  }
  std::sort(blobs.begin(), blobs.end(),
            [](const Blob* a, const Blob* b) { return a->name < b->name; });

  std::map<std::string, std::string> metadata = {
      {"format", "dice-predictions"},         {"version", "1"},
      {"windows", std::to_string(N)},         {"samples", std::to_string(M)},
      {"history_steps", std::to_string(T_p)}, {"future_steps", std::to_string(T_f)},
      {"dt", json(first.sample.dt).dump()},   {"scenes", json(scenes).dump()}};
  if (!options.model.empty()) metadata["model"] = options.model;
  if (!options.source.empty()) metadata["source"] = options.source;
  json header = json::object();
  std::vector<TensorDescription> table;
  std::string data;
  uint64_t offset = 0;
  for (const Blob* b : blobs) offset += b->bytes.size();
  data.reserve(offset);
  offset = 0;
  for (const Blob* b : blobs) {
    header[b->name] = {{"dtype", dtype_name(b->dtype)},
                       {"shape", b->shape},
                       {"data_offsets", {offset, offset + b->bytes.size()}}};
    table.push_back({b->name, dtype_name(b->dtype), b->shape});
    offset += b->bytes.size();
    data += b->bytes;
  }
  json meta = json::object();
  for (const auto& [key, value] : metadata) meta[key] = value;
  meta[kContentHashKey] = content_hash(metadata, table, data);
  header["__metadata__"] = std::move(meta);
  std::string text = header.dump();
  text.append((8 - text.size() % 8) % 8, ' ');
  std::string out;
  out.reserve(8 + text.size() + data.size());
  put_int(out, text.size(), 8);
  out += text;
  out += data;
  if (out.size() > kMaxSetFileBytes)
    fail("prediction set: " + std::to_string(out.size()) + " bytes in one file, more than the " +
         "4 GiB a set file may hold; split it (--predictions-per-file)");
  return out;
}

std::vector<std::string> write_prediction_set(const std::vector<SetWindow>& windows,
                                              const std::string& path,
                                              const SetWriteOptions& options) {
  if (windows.empty()) fail(path + ": no windows to write");
  std::vector<std::string> written;
  if (options.windows_per_file <= 0) {
    write_file_atomic(path, serialize_prediction_set(windows, options));
    return {path};
  }
  const size_t per = static_cast<size_t>(options.windows_per_file);
  if ((windows.size() + per - 1) / per > 10000)
    fail(path + ": more than 10 000 files of " + std::to_string(per) +
         " windows; give --predictions-per-file a larger N");
  for (size_t begin = 0, part = 0; begin < windows.size(); begin += per, ++part) {
    const std::vector<SetWindow> slice(windows.begin() + begin,
                                       windows.begin() + std::min(windows.size(), begin + per));
    const std::string name = part_path(path, part);
    write_file_atomic(name, serialize_prediction_set(slice, options));
    written.push_back(name);
  }
  return written;
}

}  // namespace dice
