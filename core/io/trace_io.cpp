#include "core/io/trace_io.h"

#include <cmath>
#include <nlohmann/json.hpp>
#include <set>

#include "core/io/json_strict.h"
#include "core/sampling/select.h"

namespace dice {
namespace {

using nlohmann::json;

constexpr uint64_t kMaxTraceBytes = uint64_t(2) << 30;

// A JSON value with the path that reached it, so every complaint can say where it was.
struct Field {
  const json& value;
  std::string path;
  const std::string& source;

  [[noreturn]] void bad(const std::string& expected) const {
    fail(source + ": " + path + ": expected " + expected + " (got " + json_snippet(value, 40) +
         ")");
  }
  [[noreturn]] void inconsistent(const std::string& what) const {
    fail(source + ": " + path + ": " + what);
  }
  Field operator[](const char* key) const {
    if (!value.is_object()) bad("an object");
    const auto it = value.find(key);
    if (it == value.end())
      fail(source + ": " + (path.empty() ? "" : path + ".") + key + ": missing");
    return {*it, path.empty() ? key : path + "." + key, source};
  }
  Field operator[](size_t i) const {
    return {value[i], path + "[" + std::to_string(i) + "]", source};
  }
  size_t array_size(long expected = -1) const {
    if (!value.is_array()) bad(expected < 0 ? "an array" : "an array of " + std::to_string(expected));
    if (expected >= 0 && value.size() != static_cast<size_t>(expected))
      fail(source + ": " + path + ": expected " + std::to_string(expected) + " entries, found " +
           std::to_string(value.size()));
    return value.size();
  }
  bool is_null() const { return value.is_null(); }

  double number() const {
    if (!value.is_number()) bad("a number");
    return value.get<double>();
  }
  double number_in(double lo, double hi, const std::string& range) const {
    const double v = number();
    if (!(v >= lo && v <= hi)) bad("a number " + range);
    return v;
  }
  double number_or_nan() const { return value.is_null() ? NAN : number(); }
  float single() const { return static_cast<float>(number()); }
  int64_t integer(int64_t lo = INT64_MIN, int64_t hi = INT64_MAX) const {
    if (!value.is_number_integer()) bad("an integer");
    if (value.is_number_unsigned() && value.get<uint64_t>() > static_cast<uint64_t>(INT64_MAX))
      bad("an integer ≤ " + std::to_string(hi));
    const int64_t v = value.get<int64_t>();
    if (v < lo || v > hi) bad("an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
    return v;
  }
  int small_int(int lo = -1000000000, int hi = 1000000000) const {
    return static_cast<int>(integer(lo, hi));
  }
  uint64_t unsigned_integer() const {
    if (!value.is_number_unsigned() && !(value.is_number_integer() && value.get<int64_t>() >= 0))
      bad("a non-negative integer");
    return value.get<uint64_t>();
  }
  bool boolean() const {
    if (!value.is_boolean()) bad("true or false");
    return value.get<bool>();
  }
  std::string string() const {
    if (!value.is_string()) bad("a string");
    return value.get<std::string>();
  }
  std::string one_of(std::initializer_list<const char*> names) const {
    const std::string s = string();
    std::string list;
    for (const char* n : names) {
      if (s == n) return s;
      list += (list.empty() ? "" : " | ") + std::string("\"") + n + "\"";
    }
    bad(list);
  }
  Vec2 point() const {
    array_size(2);
    return Vec2((*this)[size_t{0}].number(), (*this)[size_t{1}].number());
  }
  std::vector<Vec2> points(long expected = -1) const {
    std::vector<Vec2> out;
    const size_t n = array_size(expected);
    for (size_t i = 0; i < n; ++i) out.push_back((*this)[i].point());
    return out;
  }
  std::vector<float> floats(long expected) const {
    std::vector<float> out;
    const size_t n = array_size(expected);
    for (size_t i = 0; i < n; ++i) out.push_back((*this)[i].single());
    return out;
  }
  // [T][2] → 2T floats.
  std::vector<float> pairs(int T) const {
    std::vector<float> out;
    array_size(T);
    for (int t = 0; t < T; ++t) {
      const Field xy = (*this)[static_cast<size_t>(t)];
      xy.array_size(2);
      out.push_back(xy[size_t{0}].single());
      out.push_back(xy[size_t{1}].single());
    }
    return out;
  }
  // [M][T][2] → a flat row-major buffer.
  std::vector<float> nested(int M, int T) const {
    std::vector<float> out;
    array_size(M);  // before the reserve: M comes from the file and may be a lie
    out.reserve(static_cast<size_t>(M) * T * 2);
    for (int m = 0; m < M; ++m) {
      const Field sample = (*this)[static_cast<size_t>(m)];
      sample.array_size(T);
      for (int t = 0; t < T; ++t) {
        const Field xy = sample[static_cast<size_t>(t)];
        xy.array_size(2);
        out.push_back(xy[size_t{0}].single());
        out.push_back(xy[size_t{1}].single());
      }
    }
    return out;
  }
};

// Decisions that contradict each other or the kept list would draw a figure no selector can
// produce, so the file is refused rather than shown.
void check_decisions(const Field& decisions, const Selection& selection,
                     const std::vector<int>& kept_position, const SelectOptions& options) {
  const int M = static_cast<int>(selection.decisions.size());
  std::vector<int> candidate_at_rank(M, -1);
  for (int j = 0; j < M; ++j) {
    const Decision& d = selection.decisions[j];
    const Field f = decisions[static_cast<size_t>(j)];
    const bool listed = kept_position[j] >= 0;
    if (d.kept != listed)
      f["kept"].inconsistent(std::string(d.kept ? "true" : "false") + " but candidate " +
                             std::to_string(j) + (listed ? " is" : " is not") +
                             " in selection.kept");
    if (d.kept_order != kept_position[j])
      f["kept_order"].inconsistent("expected " + std::to_string(kept_position[j]) +
                                   " (its place in selection.kept), found " +
                                   std::to_string(d.kept_order));
    if (d.filled && !d.kept) f["filled"].inconsistent("true for a candidate that is not kept");
    if (d.kept && !d.filled && d.suppressed_by >= 0)
      f["suppressed_by"].inconsistent("a kept candidate (not filled) cannot be suppressed");
    if (d.suppressed_by >= 0) {
      if (d.suppressed_by == j) f["suppressed_by"].inconsistent("a candidate cannot suppress itself");
      if (kept_position[d.suppressed_by] < 0)
        f["suppressed_by"].inconsistent("candidate " + std::to_string(d.suppressed_by) +
                                        " is not kept, so it suppresses nothing");
      if (!(d.distance >= 0)) f["distance"].bad("a distance ≥ 0 to the suppressing candidate");
      if (options.selector == SelectorKind::nms && d.distance > options.omega * (1 + 1e-9) + 1e-12)
        f["distance"].inconsistent("NMS suppresses only within ω = " +
                                   std::to_string(options.omega) + ", found distance " +
                                   std::to_string(d.distance));
    }
    if (d.rank >= 0) {
      if (candidate_at_rank[d.rank] >= 0)
        f["rank"].inconsistent("rank " + std::to_string(d.rank) + " is also candidate " +
                               std::to_string(candidate_at_rank[d.rank]) + "'s");
      candidate_at_rank[d.rank] = j;
    }
  }
}

// Fields of the open form, so a typo in an optional field is refused rather than ignored.
void only_fields(const Field& f, std::initializer_list<const char*> known) {
  if (!f.value.is_object()) f.bad("an object");
  for (const auto& item : f.value.items()) {
    bool ok = false;
    std::string list;
    for (const char* k : known) {
      ok = ok || item.key() == k;
      list += (list.empty() ? "" : ", ") + std::string(k);
    }
    if (!ok)
      fail(f.source + ": " + (f.path.empty() ? "" : f.path + ".") + printable(item.key(), 40) +
           ": not a field of the open trace form (known: " + list + ")");
  }
}

bool has(const Field& f, const char* key) { return f.value.is_object() && f.value.contains(key); }

}  // namespace

// [M][T][2] in the declared frame and kind → world positions, M×T×2 (docs/trace.md, "States").
std::vector<float> states_to_world(const std::vector<float>& values, int M, int T,
                                   const std::string& frame, const std::string& kind,
                                   double scale, double dt, const AgentFrame& agent) {
  std::vector<float> out(values.size());
  for (int m = 0; m < M; ++m) {
    Vec2 position = frame == "agent" ? Vec2::Zero() : agent.origin;
    for (int t = 0; t < T; ++t) {
      const size_t i = (static_cast<size_t>(m) * T + t) * 2;
      Vec2 v(values[i] / scale, values[i + 1] / scale);
      if (kind == "velocities") v *= dt;
      if (kind == "positions") position = v;
      else position += v;
      const Vec2 world = frame == "agent" ? agent.to_world(position) : position;
      out[i] = static_cast<float>(world.x());
      out[i + 1] = static_cast<float>(world.y());
    }
  }
  return out;
}

// World positions M×T×2 → model units of a model with data_scale 1: agent-frame displacements.
std::vector<float> world_to_model_units(const std::vector<float>& world, int M, int T,
                                        const AgentFrame& agent) {
  std::vector<float> out(world.size());
  for (int m = 0; m < M; ++m) {
    Vec2 previous = Vec2::Zero();
    for (int t = 0; t < T; ++t) {
      const size_t i = (static_cast<size_t>(m) * T + t) * 2;
      const Vec2 local = agent.to_local(Vec2(world[i], world[i + 1]));
      out[i] = static_cast<float>(local.x() - previous.x());
      out[i + 1] = static_cast<float>(local.y() - previous.y());
      previous = local;
    }
  }
  return out;
}

namespace {

// A trace without a model config: what any sampler has (docs/trace.md, "The open form").
Prediction open_trace(const Field& root, const std::string& source) {
  only_fields(root, {"format", "version", "model", "sample", "samples", "scores", "states",
                     "steps", "options"});
  Prediction p;
  p.model_free = true;
  if (has(root, "model")) {
    const Field model = root["model"];
    only_fields(model, {"name", "source"});
    if (has(model, "name")) p.model_name = model["name"].string();
    if (has(model, "source")) p.model_source = model["source"].string();
  }
  const Field s = root["sample"];
  only_fields(s, {"scene", "agent", "frame", "dt", "history", "future", "neighbours", "lanes"});
  if (has(s, "scene")) p.sample.scene_name = s["scene"].string();
  if (has(s, "agent")) p.sample.agent_id = s["agent"].integer();
  if (has(s, "frame")) p.sample.frame = s["frame"].integer(-kMaxFrameId, kMaxFrameId);
  p.sample.dt = s["dt"].number_in(1e-9, 1e9, "in [1e-9, 1e9] (seconds)");
  const Field history = s["history"];
  const size_t T_p = history.array_size();
  if (T_p < 1 || T_p > 1000) history.bad("1 to 1000 observed positions [x, y]");
  p.sample.history = history.points();

  const Field world = root["samples"]["world"];
  only_fields(root["samples"], {"world"});
  const size_t M = world.array_size();
  if (M < 1 || M > static_cast<size_t>(kMaxSamples))
    world.bad("1 to " + std::to_string(kMaxSamples) + " samples");
  const size_t T = world[size_t{0}].array_size();
  if (T < 1 || T > 1000) world[size_t{0}].bad("1 to 1000 future positions [x, y]");
  if (has(s, "future") && s["future"].array_size() != 0)
    p.sample.future = s["future"].points(static_cast<long>(T));
  if (has(s, "neighbours")) {
    const Field nbrs = s["neighbours"];
    for (size_t i = 0, n = nbrs.array_size(); i < n; ++i) {
      const Field f = nbrs[i];
      only_fields(f, {"id", "history", "valid"});
      Neighbour nb;
      nb.id = f["id"].integer();
      nb.history = f["history"].points(static_cast<long>(T_p));
      const Field valid = f["valid"];
      valid.array_size(static_cast<long>(T_p));
      for (size_t k = 0; k < T_p; ++k)
        nb.valid.push_back(static_cast<uint8_t>(valid[k].small_int(0, 1)));
      p.sample.neighbours.push_back(std::move(nb));
    }
  }
  if (has(s, "lanes")) {
    const Field lanes = s["lanes"];
    for (size_t i = 0, n = lanes.array_size(); i < n; ++i) {
      only_fields(lanes[i], {"id", "points"});
      p.sample.lanes.push_back(Lane{lanes[i]["id"].integer(), lanes[i]["points"].points()});
    }
  }

  ModelConfig& c = p.config;
  c.name = p.model_name.empty() ? "model-free trace" : p.model_name;
  c.T_p = static_cast<int>(T_p);
  c.T_f = static_cast<int>(T);
  c.data_scale = 1;
  c.dt = p.sample.dt;
  p.frame = make_agent_frame(p.sample.history);
  p.input = make_model_input(p.sample, p.frame);

  PredictOptions& opt = p.options;
  opt.M = static_cast<int>(M);
  p.traj_world = world.nested(opt.M, c.T_f);
  for (float v : p.traj_world)
    if (!std::isfinite(v)) world.bad("finite positions in metres");
  p.traj_local = world_to_model_units(p.traj_world, opt.M, c.T_f, p.frame);
  p.sampling.y0 = p.traj_local;
  p.traj_local = model_units_to_local(p.sampling.y0, opt.M, c.T_f, 1.0);

  if (has(root, "scores")) {
    p.scores = root["scores"].floats(static_cast<long>(M));
    for (float v : p.scores)
      if (!std::isfinite(v)) root["scores"].bad("finite scores");
    p.probs = score_probabilities(p.scores);
  }

  std::string frame = "world", kind = "positions";
  double scale = 1;
  if (has(root, "states")) {
    const Field states = root["states"];
    only_fields(states, {"frame", "kind", "scale"});
    if (has(states, "frame")) frame = states["frame"].one_of({"world", "agent"});
    if (has(states, "kind"))
      kind = states["kind"].one_of({"positions", "displacements", "velocities"});
    if (has(states, "scale")) scale = states["scale"].number_in(1e-9, 1e9, "in [1e-9, 1e9] (units per metre)");
  }
  if (has(root, "steps")) {
    const Field steps = root["steps"];
    const size_t S = steps.array_size();
    if (S > 100000) steps.bad("at most 100 000 steps");
    for (size_t i = 0; i < S; ++i) {
      const Field f = steps[i];
      only_fields(f, {"label", "time", "y", "x0"});
      TraceStep st;
      if (has(f, "label")) st.label = f["label"].string();
      if (has(f, "time")) st.time = f["time"].number();
      st.eta = static_cast<int>(S - i);
      st.eta_next = st.eta - 1;
      const auto states_of = [&](const Field& a) {
        std::vector<float> values = a.nested(opt.M, c.T_f);
        for (float v : values)
          if (!std::isfinite(v)) a.bad("finite states");
        const std::vector<float> world_states =
            states_to_world(values, opt.M, c.T_f, frame, kind, scale, p.sample.dt, p.frame);
        for (float v : world_states)  // a tiny scale can take finite states past float's range
          if (!std::isfinite(v)) a.bad("states that stay finite in world metres (see states.scale)");
        return world_to_model_units(world_states, opt.M, c.T_f, p.frame);
      };
      st.y = states_of(f["y"]);
      if (has(f, "x0")) st.x0 = states_of(f["x0"]);
      p.sampling.steps.push_back(std::move(st));
    }
  }
  opt.steps = static_cast<int>(p.sampling.steps.size());
  opt.record_trace = opt.steps > 0;
  c.H = std::max(1, opt.steps);

  // The selection is made here, by the core's selectors, from what the file asks for.
  SelectOptions& sel = opt.select;
  sel.K = std::min(20, opt.M);
  sel.selector = p.scores.empty() ? SelectorKind::clustering : SelectorKind::nms;
  if (has(root, "options")) {
    const Field o = root["options"];
    only_fields(o, {"k", "select", "omega", "cluster_radius", "distance", "medoid_temperature",
                    "select_seed"});
    if (has(o, "k")) sel.K = o["k"].small_int(1, opt.M);
    if (has(o, "select"))
      sel.selector =
          parse_selector(o["select"].one_of({"nms", "random", "clustering", "kmedoids", "first"}));
    if (has(o, "medoid_temperature"))
      sel.medoid_temperature =
          o["medoid_temperature"].number_in(1e-300, kMaxMedoidTemperature, "in (0, 1000]");
    if (has(o, "omega")) sel.omega = o["omega"].number_in(0, kMaxSelectDistance, "in [0, 1000] (metres)");
    if (has(o, "cluster_radius"))
      sel.cluster_radius =
          o["cluster_radius"].number_in(1e-300, kMaxSelectDistance, "in (0, 1000] (metres)");
    if (has(o, "distance")) sel.distance = parse_distance(o["distance"].one_of({"endpoint", "ade"}));
    if (has(o, "select_seed")) sel.seed = o["select_seed"].unsigned_integer();
  }
  if (sel.selector == SelectorKind::nms && p.scores.empty())
    fail(source +
         ": options.select: NMS ranks by score and this trace has no scores; use "
         "clustering, kmedoids or random (which need none), or record scores");
  if (sel.medoid_temperature != 0 && p.scores.empty())
    fail(source +
         ": options.medoid_temperature: weighted k-medoids weighs by score and this "
         "trace has no scores; leave it out for uniform weights, or record scores");
  if (!p.sample.future.empty()) {
    p.has_truth = true;
    for (const Vec2& w : p.sample.future) {
      const Vec2 local = p.frame.to_local(w);
      p.truth_world.push_back(static_cast<float>(w.x()));
      p.truth_world.push_back(static_cast<float>(w.y()));
      p.truth_local.push_back(static_cast<float>(local.x()));
      p.truth_local.push_back(static_cast<float>(local.y()));
    }
  }
  reselect(p, sel);
  return p;
}

}  // namespace

Prediction prediction_from_trace_json(const std::string& text, const std::string& source) {
  const json doc = parse_json_strict(text, source);
  const Field root{doc, "", source};
  if (root["format"].string() != "dice-trace")
    fail(source + ": format: expected \"dice-trace\" (is this a trace from dice predict --json?)");
  const int64_t version = root["version"].integer();
  if (version != 1)
    fail(source + ": version: this dice reads trace version 1, the file is version " +
         std::to_string(version));
  // Without a model config the trace is in the open form: any sampler's samples.
  if (!doc.contains("model") || !doc["model"].is_object() || !doc["model"].contains("config"))
    return open_trace(root, source);

  Prediction p;
  const Field model = root["model"];
  p.model_source = path_from_json(model["source"].string(), source + ": model.source");
  if (!model["config"].value.is_object()) model["config"].bad("an object");
  p.config = ModelConfig::from_json_text(model["config"].value.dump(), source + ": model.config");
  const int T = p.config.T_f;

  const Field o = root["options"];
  PredictOptions& opt = p.options;
  opt.M = o["samples"].small_int(1, kMaxSamples);
  const int M = opt.M;
  opt.sampler = parse_sampler(o["sampler"].one_of({"ddim", "ddpm"}));
  opt.steps = o["steps"].small_int(1, p.config.H);
  const int gamma = o["gamma"].small_int(1, p.config.H);
  if (static_cast<int64_t>(gamma) * opt.steps != p.config.H)
    fail(source + ": options.gamma: γ = " + std::to_string(gamma) + " times S = " +
         std::to_string(opt.steps) + " is not H = " + std::to_string(p.config.H));
  if (opt.sampler == SamplerKind::ddpm && gamma != 1)
    fail(source + ": options.gamma: DDPM walks every step, so γ must be 1, found " +
         std::to_string(gamma));
  opt.eta_ddim = o["eta_ddim"].number_in(0, 1, "in [0, 1]");
  opt.seed = o["seed"].unsigned_integer();
  SelectOptions& sel = opt.select;
  sel.K = o["k"].small_int(1, M);
  sel.selector =
      parse_selector(o["select"].one_of({"nms", "random", "clustering", "kmedoids", "first"}));
  sel.omega = o["omega"].number_in(0, kMaxSelectDistance, "in [0, 1000] (metres)");
  // Written only for weighted k-medoids (traces older than the selector have none).
  if (o.value.is_object() && o.value.contains("medoid_temperature"))
    sel.medoid_temperature =
        o["medoid_temperature"].number_in(1e-300, kMaxMedoidTemperature, "in (0, 1000]");
  sel.distance = parse_distance(o["distance"].one_of({"endpoint", "ade"}));
  sel.cluster_radius =
      o["cluster_radius"].number_in(1e-300, kMaxSelectDistance, "in (0, 1000] (metres)");
  sel.seed = o["select_seed"].unsigned_integer();
  // Absent in fp32 traces (and in every trace older than the option).
  if (o.value.is_object() && o.value.contains("precision"))
    opt.precision = parse_precision(o["precision"].one_of({"fp32", "bf16"}));

  const Field s = root["sample"];
  p.sample.scene_name = s["scene"].string();
  p.sample.agent_id = s["agent"].integer();
  p.sample.frame = s["frame"].integer(-kMaxFrameId, kMaxFrameId);  // as scenes and open traces
  p.sample.dt = s["dt"].number_in(1e-9, 1e9, "in [1e-9, 1e9] (seconds)");
  p.sample.history = s["history"].points(p.config.T_p);
  const Field future = s["future"];
  if (future.array_size() != 0) p.sample.future = future.points(T);
  const Field nbrs = s["neighbours"];
  for (size_t i = 0, n = nbrs.array_size(); i < n; ++i) {
    const Field f = nbrs[i];
    Neighbour nb;
    nb.id = f["id"].integer();
    nb.history = f["history"].points(p.config.T_p);
    const Field valid = f["valid"];
    valid.array_size(p.config.T_p);
    for (int k = 0; k < p.config.T_p; ++k)
      nb.valid.push_back(static_cast<uint8_t>(valid[static_cast<size_t>(k)].small_int(0, 1)));
    p.sample.neighbours.push_back(std::move(nb));
  }
  const Field lanes = s["lanes"];
  for (size_t i = 0, n = lanes.array_size(); i < n; ++i)
    p.sample.lanes.push_back(Lane{lanes[i]["id"].integer(), lanes[i]["points"].points()});

  const Field frame = root["frame"];
  p.frame.origin = frame["origin"].point();
  p.frame.theta = frame["theta"].number();
  const double c = std::cos(p.frame.theta), sn = std::sin(p.frame.theta);
  p.frame.R << c, -sn, sn, c;
  p.input = make_model_input(p.sample, p.frame);

  const Field context = root["context"];
  p.context = context.floats(p.config.d_context);

  const Field steps = root["steps"];
  const size_t S = steps.array_size();
  opt.record_trace = S > 0;
  if (S > 0 && S != static_cast<size_t>(opt.steps))
    steps.inconsistent("holds " + std::to_string(S) + " steps but options.steps is " +
                       std::to_string(opt.steps));
  for (size_t i = 0; i < S; ++i) {
    const Field f = steps[i];
    if (f["index"].integer() != static_cast<int64_t>(i)) f["index"].bad(std::to_string(i));
    TraceStep st;
    st.eta = f["eta"].small_int(0, p.config.H);
    st.eta_next = f["eta_next"].small_int(0, p.config.H);
    st.alpha_bar = f["alpha_bar"].number_in(0, 1, "in [0, 1]");
    st.alpha_bar_next = f["alpha_bar_next"].number_in(0, 1, "in [0, 1]");
    st.y = f["y"].nested(M, T);
    st.eps = f["eps"].nested(M, T);
    st.x0 = f["x0"].nested(M, T);
    // The steps are the sampler's visit order: η = H, H − γ, …, γ, each to η − γ.
    const int expected_eta = p.config.H - static_cast<int>(i) * gamma;
    if (st.eta != expected_eta)
      f["eta"].inconsistent("expected η = " + std::to_string(expected_eta) + " (H − " +
                            std::to_string(i) + "γ), found " + std::to_string(st.eta));
    if (st.eta_next != st.eta - gamma)
      f["eta_next"].inconsistent("expected η − γ = " + std::to_string(st.eta - gamma) +
                                 ", found " + std::to_string(st.eta_next));
    p.sampling.steps.push_back(std::move(st));
  }
  const Field samples = root["samples"];
  p.sampling.y0 = samples["y0"].nested(M, T);
  p.traj_local = samples["local"].nested(M, T);
  p.traj_world = samples["world"].nested(M, T);
  p.scores = root["scores"].floats(M);
  p.probs = root["probs"].floats(M);

  const Field selection = root["selection"];
  const Field kept = selection["kept"];
  std::vector<int> kept_position(M, -1);
  for (size_t i = 0, n = kept.array_size(sel.K); i < n; ++i) {
    const int candidate = kept[i].small_int(0, M - 1);
    if (kept_position[candidate] >= 0)
      kept[i].inconsistent("candidate " + std::to_string(candidate) + " is kept twice (also at [" +
                           std::to_string(kept_position[candidate]) + "])");
    kept_position[candidate] = static_cast<int>(i);
    p.selection.kept.push_back(candidate);
  }
  const Field decisions = selection["decisions"];
  decisions.array_size(M);
  for (int j = 0; j < M; ++j) {
    const Field f = decisions[static_cast<size_t>(j)];
    if (f["candidate"].integer() != j) f["candidate"].bad(std::to_string(j));
    Decision d;
    d.rank = f["rank"].small_int(-1, M - 1);
    d.kept = f["kept"].boolean();
    d.filled = f["filled"].boolean();
    d.kept_order = f["kept_order"].small_int(-1, sel.K - 1);
    d.suppressed_by = f["suppressed_by"].small_int(-1, M - 1);
    d.distance = f["distance"].number();
    p.selection.decisions.push_back(d);
  }
  check_decisions(decisions, p.selection, kept_position, sel);

  const Field truth = root["truth"];
  const Field metrics = root["metrics"];
  p.has_truth = !truth.is_null();
  if (p.has_truth != !metrics.is_null())
    fail(source + ": truth and metrics must both be null or both be present");
  if (p.has_truth) {
    if (p.sample.future.empty()) fail(source + ": truth: present although sample.future is empty");
    p.truth_local = truth["local"].pairs(T);
    p.truth_world = truth["world"].pairs(T);
    AgentMetrics& m = p.metrics;
    m.min_ade = metrics["min_ade"].number();
    m.min_fde = metrics["min_fde"].number();
    m.miss = metrics["miss"].boolean();
    m.miss_max = metrics["miss_max"].boolean();
    m.oracle_ade = metrics["oracle_ade"].number();
    m.oracle_fde = metrics["oracle_fde"].number();
    m.oracle_index = metrics["oracle_index"].small_int(-1, M - 1);
    m.rank_corr = metrics["rank_corr"].number_or_nan();
    m.regret = metrics["regret"].number();
    const Field per = metrics["per_candidate"];
    per.array_size(M);
    for (int j = 0; j < M; ++j) {
      const Field f = per[static_cast<size_t>(j)];
      m.ade_all.push_back(f["ade"].number());
      m.fde_all.push_back(f["fde"].number());
      m.psi_all.push_back(f["psi"].number());
    }
  }
  return p;
}

Prediction read_trace(const std::string& path) {
  return prediction_from_trace_json(read_file(path, kMaxTraceBytes), path);
}

}  // namespace dice
