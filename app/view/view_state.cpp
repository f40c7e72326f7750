#include "app/view/view_state.h"

#include <limits>
#include <nlohmann/json.hpp>
#include <type_traits>

#include "core/base/common.h"
#include "app/view/view_logic.h"
#include "core/io/json_strict.h"
#include "core/base/precision.h"
#include "core/sampling/predict.h"
#include "core/sampling/select.h"

namespace dice::view {

namespace {
// A view state is a few kilobytes; anything near this is not one.
constexpr uint64_t kMaxViewStateBytes = uint64_t(16) << 20;
}  // namespace
namespace {

using nlohmann::json;

constexpr int kStateVersion = 1;

// Reads `key` into `value` when present; a value of the wrong type names its field.
// Integers must be JSON integers within T's range: nlohmann's get<int>() of 1.9e19 (or of any
// float) is a float-to-int conversion, undefined behaviour when out of range (a fuzz finding).
template <class T>
void read(const json& object, const char* section, const char* key, T& value) {
  if (!object.is_object() || !object.contains(key)) return;
  const json& v = object.at(key);
  const auto wrong = [&](const std::string& expected) {
    fail(std::string("view state: ") + section + (*section ? "." : "") + key + ": expected " + expected +
         ", found " + json_snippet(v, 40));
  };
  if constexpr (std::is_same_v<T, bool>) {
    if (!v.is_boolean()) wrong("true or false");
    value = v.get<bool>();
  } else if constexpr (std::is_integral_v<T> && std::is_signed_v<T>) {
    value = static_cast<T>(json_integer(v, std::string("view state: ") + section +
                                               (*section ? "." : "") + key,
                                        std::numeric_limits<T>::min(), std::numeric_limits<T>::max()));
  } else if constexpr (std::is_integral_v<T>) {  // the 64-bit seed: any non-negative integer
    if (!v.is_number_unsigned() && !(v.is_number_integer() && v.get<int64_t>() >= 0))
      wrong("an integer in [0, " + std::to_string(std::numeric_limits<T>::max()) + "]");
    value = static_cast<T>(v.get<uint64_t>());
  } else if constexpr (std::is_floating_point_v<T>) {
    if (!v.is_number()) wrong("a number");
    value = static_cast<T>(v.get<double>());
  } else {
    if (!v.is_string()) wrong("a string");
    value = v.get<T>();
  }
}

const json& section(const json& root, const char* name) {
  static const json empty = json::object();
  return root.contains(name) ? root.at(name) : empty;
}

json knobs_to_json(const Knobs& k) {
  return {{"M", k.M},
          {"steps", k.steps},
          {"sampler", k.sampler},
          {"seed", k.seed},
          {"K", k.K},
          {"selector", k.selector},
          {"omega", k.omega},
          {"radius", k.radius},
          {"medoid_temperature", k.medoid_temperature},
          {"precision", k.precision}};
}

void knobs_from_json(const json& k, const char* name, Knobs& out) {
  read(k, name, "M", out.M);
  read(k, name, "steps", out.steps);
  read(k, name, "sampler", out.sampler);
  read(k, name, "seed", out.seed);
  read(k, name, "K", out.K);
  read(k, name, "selector", out.selector);
  read(k, name, "omega", out.omega);
  read(k, name, "radius", out.radius);
  read(k, name, "medoid_temperature", out.medoid_temperature);  // absent before k-medoids
  read(k, name, "precision", out.precision);
  parse_precision(out.precision, std::string("view state: ") + name + ".precision");
  check_knobs(out, std::string("view state: ") + name);
}

}  // namespace

void check_knobs(const Knobs& k, const std::string& where) {
  if (k.M < 1 || k.M > kMaxSamples)
    fail(where + ".M: " + std::to_string(k.M) + " is not in [1, " + std::to_string(kMaxSamples) +
         "]");
  if (k.K < 1 || k.K > kMaxSamples)
    fail(where + ".K: " + std::to_string(k.K) + " is not in [1, " + std::to_string(kMaxSamples) +
         "]");
  if (k.steps < 1 || k.steps > 1000000)
    fail(where + ".steps: " + std::to_string(k.steps) + " is not in [1, 1000000]");
  checked_omega(k.omega, where + ".omega");
  checked_cluster_radius(k.radius, where + ".radius");
  if (k.medoid_temperature != 0)
    checked_medoid_temperature(k.medoid_temperature, where + ".medoid_temperature");
  parse_selector(k.selector);
}

json state_to_json(const ViewState& s) {
  json j;
  j["version"] = kStateVersion;
  j["camera"] = {{"frame", s.camera.frame},
                 {"fit", s.camera.fit},
                 {"centre_x", s.camera.centre_x},
                 {"centre_y", s.camera.centre_y},
                 {"pixels_per_metre", s.camera.pixels_per_metre}};
  j["timeline"] = {{"position", s.position}, {"x0", s.x0},           {"ghost", s.ghost},
                   {"follow", s.follow},     {"playing", s.playing}, {"loop", s.loop},
                   {"speed", s.speed}};
  j["highlight"] = s.highlight;
  j["edit_mode"] = s.edit;
  j["colour_by_score"] = s.colour_by_score;
  j["colour_scale"] = s.colour_scale;
  j["density_of"] = s.density_of;
  j["attention_head"] = s.attention_head;
  const Layers& l = s.layers;
  j["layers"] = {
      {"lanes", l.lanes},           {"neighbours", l.neighbours}, {"history", l.history},
      {"truth", l.truth},           {"samples", l.samples},       {"kept", l.kept},
      {"suppressed", l.suppressed}, {"omega", l.omega},           {"colour_bar", l.colour_bar},
      {"legend", l.legend},         {"density", l.density},       {"attention", l.attention}};
  j["knobs"] = knobs_to_json(s.knobs);
  j["compare"] = {{"on", s.compare.on},
                  {"model", path_to_json(s.compare.model)},
                  {"trace", path_to_json(s.compare.trace)},
                  {"predictions", path_to_json(s.compare.predictions)},
                  {"knobs", knobs_to_json(s.compare.knobs)}};
  const Panels& p = s.panels;
  j["panels"] = {{"open", p.open},
                 {"timeline", p.timeline},
                 {"scorer", p.scorer},
                 {"failures", p.failures},
                 {"export", p.export_panel}};
  if (s.source.recorded) {
    const SourceState& src = s.source;
    json o = {{"model", path_to_json(src.model)}, {"index", src.index}};
    if (!src.trace.empty()) o["trace"] = path_to_json(src.trace);
    if (!src.predictions.empty()) o["predictions"] = path_to_json(src.predictions);
    if (!src.scene.empty()) {
      o["scene"] = path_to_json(src.scene);
    } else {
      o["data_dir"] = path_to_json(src.data_dir);
      o["fold"] = src.fold;
      o["split"] = src.split;
    }
    if (src.agent >= 0) o["agent"] = src.agent;
    // The edited window travels inside the state as a scene object, readable on its own.
    if (!src.edited_scene.empty())
      o["edited_scene"] = parse_json_strict(src.edited_scene, "the edited scene");
    j["source"] = o;
  }
  return j;
}

ViewState state_from_json(const json& root) {
  if (!root.is_object()) fail("view state: expected a JSON object");
  ViewState s;
  int version = kStateVersion;
  read(root, "", "version", version);
  if (version > kStateVersion)
    fail("view state: version " + std::to_string(version) + " is newer than this viewer (" +
         std::to_string(kStateVersion) + ")");
  const json& c = section(root, "camera");
  read(c, "camera", "frame", s.camera.frame);
  if (s.camera.frame != "world" && s.camera.frame != "agent")
    fail("view state: camera.frame must be world or agent, not '" + s.camera.frame + "'");
  read(c, "camera", "fit", s.camera.fit);
  read(c, "camera", "centre_x", s.camera.centre_x);
  read(c, "camera", "centre_y", s.camera.centre_y);
  read(c, "camera", "pixels_per_metre", s.camera.pixels_per_metre);
  if (!(s.camera.pixels_per_metre > 0)) s.camera.pixels_per_metre = 40;
  const json& t = section(root, "timeline");
  read(t, "timeline", "position", s.position);
  read(t, "timeline", "x0", s.x0);
  read(t, "timeline", "ghost", s.ghost);
  read(t, "timeline", "follow", s.follow);
  read(t, "timeline", "playing", s.playing);
  read(t, "timeline", "loop", s.loop);
  read(t, "timeline", "speed", s.speed);
  read(root, "", "highlight", s.highlight);
  read(root, "", "edit_mode", s.edit);
  read(root, "", "colour_by_score", s.colour_by_score);
  read(root, "", "colour_scale", s.colour_scale);
  try {
    s.colour_scale = colour_scale_name(parse_colour_scale(s.colour_scale));
  } catch (const Error& e) {
    fail(std::string("view state: ") + e.what());
  }
  read(root, "", "density_of", s.density_of);
  if (s.density_of != "endpoints" && s.density_of != "samples")
    fail("view state: density_of must be endpoints or samples, not '" +
         printable(s.density_of, 40) + "'");
  read(root, "", "attention_head", s.attention_head);
  if (s.attention_head < -1 || s.attention_head > 1024)
    fail("view state: attention_head must be −1 (the mean) or a head index, not " +
         std::to_string(s.attention_head));
  const json& l = section(root, "layers");
  read(l, "layers", "lanes", s.layers.lanes);
  read(l, "layers", "neighbours", s.layers.neighbours);
  read(l, "layers", "history", s.layers.history);
  read(l, "layers", "truth", s.layers.truth);
  read(l, "layers", "samples", s.layers.samples);
  read(l, "layers", "kept", s.layers.kept);
  read(l, "layers", "suppressed", s.layers.suppressed);
  read(l, "layers", "omega", s.layers.omega);
  read(l, "layers", "colour_bar", s.layers.colour_bar);
  read(l, "layers", "legend", s.layers.legend);
  read(l, "layers", "density", s.layers.density);
  read(l, "layers", "attention", s.layers.attention);
  knobs_from_json(section(root, "knobs"), "knobs", s.knobs);
  const json& cmp = section(root, "compare");
  read(cmp, "compare", "on", s.compare.on);
  read(cmp, "compare", "model", s.compare.model);
  s.compare.model = path_from_json(s.compare.model, "view state: compare.model");
  read(cmp, "compare", "trace", s.compare.trace);
  s.compare.trace = path_from_json(s.compare.trace, "view state: compare.trace");
  read(cmp, "compare", "predictions", s.compare.predictions);  // absent before prediction sets
  s.compare.predictions = path_from_json(s.compare.predictions, "view state: compare.predictions");
  knobs_from_json(section(cmp, "knobs"), "compare.knobs", s.compare.knobs);
  const json& p = section(root, "panels");
  read(p, "panels", "open", s.panels.open);
  read(p, "panels", "timeline", s.panels.timeline);
  read(p, "panels", "scorer", s.panels.scorer);
  read(p, "panels", "failures", s.panels.failures);
  read(p, "panels", "export", s.panels.export_panel);
  if (root.contains("source")) {
    const json& src = root.at("source");
    if (!src.is_object()) fail("view state: source: expected an object");
    SourceState& o = s.source;
    o.recorded = true;
    read(src, "source", "trace", o.trace);
    read(src, "source", "predictions", o.predictions);  // absent before prediction sets
    read(src, "source", "model", o.model);
    read(src, "source", "scene", o.scene);
    read(src, "source", "data_dir", o.data_dir);
    o.trace = path_from_json(o.trace, "view state: source.trace");
    o.predictions = path_from_json(o.predictions, "view state: source.predictions");
    o.model = path_from_json(o.model, "view state: source.model");
    o.scene = path_from_json(o.scene, "view state: source.scene");
    o.data_dir = path_from_json(o.data_dir, "view state: source.data_dir");
    read(src, "source", "fold", o.fold);
    read(src, "source", "split", o.split);
    read(src, "source", "index", o.index);
    read(src, "source", "agent", o.agent);
    if (o.index < 0) fail("view state: source.index must be ≥ 0, not " + std::to_string(o.index));
    if (!o.trace.empty() && !o.predictions.empty())
      fail("view state: source: a trace or a prediction set, not both");
    if (o.model.empty() && o.trace.empty() && o.predictions.empty())
      fail(
          "view state: source.model: expected the weights file's path (or a source.trace or "
          "source.predictions)");
    if (o.trace.empty() && o.predictions.empty() && o.scene.empty() && o.data_dir.empty() &&
        !src.contains("fold"))
      fail("view state: source: expected a scene, or a data_dir with fold and split");
    if (src.contains("edited_scene")) {
      if (!src.at("edited_scene").is_object())
        fail("view state: source.edited_scene: expected a scene object");
      o.edited_scene = src.at("edited_scene").dump();
    }
  }
  return s;
}

void save_state(const ViewState& state, const std::string& path) {
  write_file_atomic(path, state_to_json(state).dump(2) + "\n");
}

ViewState load_state(const std::string& path) {
  const json root = parse_json_strict(read_file(path, kMaxViewStateBytes), path);
  try {
    return state_from_json(root);
  } catch (const Error& e) {
    fail(path + ": " + e.what());
  }
}

}  // namespace dice::view
