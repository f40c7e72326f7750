// Prediction sets (docs/predictions.md): the reader's checks, the writer, split files, and a set
// written by a model run measured as that run measured its windows.
#include <catch2/catch.hpp>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>

#include "core/base/common.h"
#include "core/base/rng.h"
#include "core/data/synthetic.h"
#include "core/io/prediction_set.h"
#include "core/sampling/evaluate.h"

using namespace dice;
using nlohmann::json;

namespace {

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

// Random windows: N windows of M samples, scores, a future, two neighbours on every other one.
std::vector<SetWindow> random_windows(int N, int M, int T_p, int T_f, uint64_t seed) {
  Rng rng(seed);
  std::vector<SetWindow> out;
  for (int n = 0; n < N; ++n) {
    SetWindow w;
    w.M = M;
    w.sample.scene_name = n % 3 == 0 ? "alpha" : "beta";
    w.sample.agent_id = 100 + n;
    w.sample.frame = 10 * n - 7;
    w.sample.dt = 0.4;
    for (int t = 0; t < T_p; ++t)
      w.sample.history.emplace_back(3 + 0.4 * t, -1 + 0.1 * t + 0.01 * n);
    for (int t = 0; t < T_f; ++t) w.sample.future.emplace_back(3 + 0.4 * (T_p + t), -1 + 0.2 * t);
    for (int m = 0; m < M; ++m)
      for (int t = 0; t < T_f; ++t) {
        w.samples_world.push_back(static_cast<float>(3 + 0.4 * (T_p + t) + 0.3 * rng.normal()));
        w.samples_world.push_back(static_cast<float>(-1 + 0.2 * t + 0.3 * rng.normal()));
      }
    for (int m = 0; m < M; ++m) w.scores.push_back(static_cast<float>(rng.normal()));
    if (n % 2 == 0)
      for (int b = 0; b < 2; ++b) {
        Neighbour nb;
        nb.id = 7 + b;
        for (int t = 0; t < T_p; ++t) {
          nb.history.emplace_back(1.0 * b + t, 2.0);
          nb.valid.push_back(t > 0 ? 1 : 0);
        }
        w.sample.neighbours.push_back(nb);
      }
    out.push_back(std::move(w));
  }
  return out;
}

// A set file's bytes with its header edited: `edit` changes the parsed header JSON (metadata and
// tensor entries); the data buffer is kept as it is, and the header length is recomputed.
std::string with_header(const std::string& bytes, const std::function<void(json&)>& edit) {
  uint64_t length = 0;
  for (int i = 7; i >= 0; --i) length = (length << 8) | static_cast<unsigned char>(bytes[i]);
  json header = json::parse(bytes.substr(8, length));
  edit(header);
  const std::string text = header.dump();
  std::string out;
  for (int i = 0; i < 8; ++i) out.push_back(static_cast<char>((text.size() >> (8 * i)) & 0xFF));
  return out + text + bytes.substr(8 + length);
}

// Overwrites the float at `flat` of tensor `name` (F32) in a set file's bytes.
std::string with_float(const std::string& bytes, const std::string& name, size_t flat, float v) {
  uint64_t length = 0;
  for (int i = 7; i >= 0; --i) length = (length << 8) | static_cast<unsigned char>(bytes[i]);
  const json header = json::parse(bytes.substr(8, length));
  const size_t at = 8 + length + header[name]["data_offsets"][0].get<size_t>() + 4 * flat;
  std::string out = bytes;
  std::memcpy(&out[at], &v, 4);
  return out;
}

std::string without_hash(const std::string& bytes) {
  return with_header(bytes, [](json& h) { h["__metadata__"].erase(kContentHashKey); });
}

}  // namespace

TEST_CASE("a prediction set written and read back holds the same windows") {
  const std::vector<SetWindow> windows = random_windows(7, 5, 8, 12, 1);
  SetWriteOptions wo;
  wo.model = "stand-in";
  const PredictionSet set = PredictionSet::from_bytes(serialize_prediction_set(windows, wo), "mem");
  REQUIRE(set.windows() == 7);
  CHECK(set.samples() == 5);
  CHECK(set.history_steps() == 8);
  CHECK(set.future_steps() == 12);
  CHECK(set.dt() == 0.4);
  CHECK(set.has_scores());
  CHECK(set.has_future());
  CHECK(set.has_neighbours());
  CHECK(set.model_name() == "stand-in");
  for (int n = 0; n < 7; ++n) {
    INFO("window " << n);
    CHECK(set.scene(n) == windows[n].sample.scene_name);
    CHECK(set.agent(n) == windows[n].sample.agent_id);
    CHECK(set.frame(n) == windows[n].sample.frame);
    const AgentSample s = set.sample(n);
    CHECK(s.history.back().x() == Approx(windows[n].sample.history.back().x()));
    CHECK(s.neighbours.size() == windows[n].sample.neighbours.size());
    const Prediction p = set.unselected_prediction(n, false);
    CHECK(p.traj_world == windows[n].samples_world);
    CHECK(p.scores == windows[n].scores);
    CHECK(p.has_truth);
  }
  SelectOptions first;
  first.selector = SelectorKind::first;
  first.K = 3;
  const Prediction p = set.prediction(2, first);
  CHECK(p.selection.kept == std::vector<int>({0, 1, 2}));
}

TEST_CASE("prediction set reader: every bad file is one line naming the field") {
  const std::string good = serialize_prediction_set(random_windows(3, 4, 8, 12, 2), {});
  const auto refusal = [](const std::string& bytes) {
    return error_of([&] { PredictionSet::from_bytes(bytes, "set.safetensors"); });
  };
  CHECK(refusal(good).empty());
  CHECK_THAT(refusal(with_header(good, [](json& h) { h["__metadata__"]["windowz"] = "3"; })),
             Catch::Contains("\"windowz\" is not a key of a prediction set"));
  CHECK_THAT(
      refusal(with_header(good, [](json& h) { h["__metadata__"]["format"] = "dice-trace"; })),
      Catch::Contains("expected \"dice-predictions\""));
  CHECK_THAT(
      refusal(with_header(without_hash(good),
                          [](json& h) {
                            h["__metadata__"]["windows"] = "1000000";
                            h["__metadata__"]["samples"] = "10000";
                          })),
      Catch::Contains("tensor \"samples\": shape [3, 4, 12, 2], expected [1000000, 10000, 12, 2]"));
  CHECK_THAT(refusal(with_header(without_hash(good),
                                 [](json& h) { h["__metadata__"]["samples"] = "04x"; })),
             Catch::Contains("metadata \"samples\": expected a decimal integer"));
  CHECK_THAT(
      refusal(with_header(without_hash(good), [](json& h) { h["__metadata__"]["dt"] = "nan"; })),
      Catch::Contains("metadata \"dt\": expected a number"));
  CHECK_THAT(
      refusal(with_header(without_hash(good), [](json& h) { h["samples"]["dtype"] = "I32"; })),
      Catch::Contains("tensor \"samples\": dtype I32, expected F32, F16 or BF16"));
  CHECK_THAT(refusal(with_header(without_hash(good), [](json& h) { h["scene"]["dtype"] = "F32"; })),
             Catch::Contains("tensor \"scene\": dtype F32, expected I32 or I64"));
  CHECK_THAT(refusal(with_header(without_hash(good),
                                 [](json& h) {
                                   h["extra"] = h["scene"];
                                   h.erase("scene");
                                 })),
             Catch::Contains("tensor \"extra\" is not a tensor of a prediction set"));
  CHECK_THAT(refusal(with_float(without_hash(good), "samples", 4 * 12 * 2 + 5, NAN)),
             Catch::Contains("samples[1][0][2][1]: NaN; every position must be finite"));
  CHECK_THAT(refusal(with_float(without_hash(good), "scores", 2, INFINITY)),
             Catch::Contains("scores[0][2]: infinite"));
  // A bit flip under the hash.
  CHECK_THAT(refusal(with_float(good, "history", 0, 123.f)),
             Catch::Contains("content hash mismatch"));
  // Integers, masks and scene indices: edited through the raw bytes of their tensors.
  const auto with_int = [&](const std::string& name, size_t flat, int64_t v, int bytes) {
    std::string out = without_hash(good);
    uint64_t length = 0;
    for (int i = 7; i >= 0; --i) length = (length << 8) | static_cast<unsigned char>(out[i]);
    const json header = json::parse(out.substr(8, length));
    const size_t at = 8 + length + header[name]["data_offsets"][0].get<size_t>() + bytes * flat;
    for (int i = 0; i < bytes; ++i)
      out[at + i] = static_cast<char>((uint64_t(v) >> (8 * i)) & 0xFF);
    return out;
  };
  CHECK_THAT(refusal(with_int("frame", 1, 1'000'000'000'001, 8)),
             Catch::Contains("frame[1]: 1000000000001 is outside ±10^12"));
  CHECK_THAT(refusal(with_int("scene", 2, 5, 4)),
             Catch::Contains("scene[2]: 5 is not an index into the 2 scenes"));
  CHECK_THAT(refusal(with_int("neighbour_valid", 3, 2, 1)),
             Catch::Contains("neighbour_valid[0][0][3]: 2, expected 0 or 1"));
  // The weights reader still takes floats only.
  CHECK_THAT(error_of([&] { parse_safetensors(good, "set.safetensors"); }),
             Catch::Contains("is not supported in a weights file"));
  // Truncated: the header's offsets pass the end of what is there.
  CHECK_THAT(refusal(good.substr(0, good.size() - 100)), Catch::Contains("set.safetensors"));
}

TEST_CASE("a set split over files reads as one, with one identity") {
  const std::vector<SetWindow> windows = random_windows(10, 4, 8, 12, 3);
  const std::string dir = "prediction_set_split";
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  SetWriteOptions wo;
  wo.windows_per_file = 4;
  const std::vector<std::string> files =
      write_prediction_set(windows, dir + "/set.safetensors", wo);
  REQUIRE(files.size() == 3);
  CHECK(files[0] == dir + "/set.part-0000.safetensors");
  const PredictionSet split = PredictionSet::open(prediction_set_paths(dir));
  REQUIRE(split.windows() == 10);
  for (int n = 0; n < 10; ++n) {
    CHECK(split.agent(n) == windows[n].sample.agent_id);
    CHECK(split.unselected_prediction(n, false).traj_world == windows[n].samples_world);
  }
  CHECK(PredictionSet::open({files[0], files[1], files[2]}).content_hash() == split.content_hash());
  CHECK(PredictionSet::open({files[1], files[0], files[2]}).content_hash() != split.content_hash());
  // Files of different sets do not mix.
  write_prediction_set(random_windows(2, 6, 8, 12, 4), dir + "/other.safetensors", {});
  CHECK_THAT(error_of([&] {
               PredictionSet::open({files[0], dir + "/other.safetensors"});
             }),
             Catch::Contains("samples 6, but"));
  std::filesystem::remove_all(dir);
}

TEST_CASE("a set written by a model run measures as that run did") {
  PedestrianSceneOptions so;
  so.seed = 4;
  so.groups = 6;
  so.steps = 60;
  const std::vector<Scene> scenes = {make_pedestrian_scene(so)};
  const DiceModel model = DiceModel::random(ModelConfig::tiny(), 11);
  WindowSpec spec;
  spec.T_p = model.config().T_p;
  spec.T_f = model.config().T_f;
  const std::vector<SampleRef> refs = enumerate_windows(scenes, spec);
  EvalOptions eo;
  eo.predict.M = 24;
  eo.predict.steps = 5;
  eo.predict.seed = 3;
  eo.predict.select.seed = 9;
  eo.Ks = {1, 6};
  eo.stride = std::max<int>(1, static_cast<int>(refs.size()) / 30);
  eo.predict.select.selector = SelectorKind::nms;
  eo.predict.select.omega = 0.5;
  for (SelectorKind k : {SelectorKind::clustering, SelectorKind::random, SelectorKind::first}) {
    SelectOptions s;
    s.selector = k;
    s.cluster_radius = 0.5;
    eo.extra_selections.push_back(s);
  }
  std::vector<SetWindow> kept(refs.size());
  std::vector<char> have(refs.size(), 0);
  eo.keep_prediction = [&](int index, const Prediction& p) {
    kept[index].M = p.options.M;
    kept[index].sample = p.sample;
    kept[index].samples_world = p.traj_world;
    kept[index].scores = p.scores;
    have[index] = 1;
  };
  const EvalResult run = evaluate(model, scenes, refs, eo);
  std::vector<SetWindow> windows;
  for (size_t i = 0; i < kept.size(); ++i)
    if (have[i]) windows.push_back(kept[i]);
  REQUIRE(windows.size() == static_cast<size_t>(run.agents));
  const PredictionSet set = PredictionSet::from_bytes(serialize_prediction_set(windows, {}), "run");

  EvalOptions so_set = eo;
  so_set.stride = 1;
  so_set.keep_prediction = nullptr;
  const EvalResult measured = evaluate_set(set, so_set);
  REQUIRE(measured.agents == run.agents);
  // The set holds the run's world samples and truth, the floats the run wrote; the run measured
  // agent-frame floats, the set measures them again from the world floats, so each window's
  // numbers agree to float rounding at the coordinates' magnitude (the random model's samples
  // reach tens of metres: ulp 2e-6 m), with the same selection decisions.
  for (size_t a = 0; a < run.per_agent.size(); ++a) {
    const AgentEval& x = run.per_agent[a];
    const AgentEval& y = measured.per_agent[a];
    INFO("window " << a << " " << x.scene << " agent " << x.agent << " frame " << x.frame);
    CHECK(y.agent == x.agent);
    CHECK(y.frame == x.frame);
    CHECK(y.select_seed == x.select_seed);
    for (size_t s = 0; s < x.at.size(); ++s)
      for (size_t k = 0; k < x.at[s].size(); ++k) {
        CHECK(std::abs(y.at[s][k].min_ade - x.at[s][k].min_ade) < 1e-4);
        CHECK(std::abs(y.at[s][k].min_fde - x.at[s][k].min_fde) < 1e-4);
        CHECK(y.at[s][k].miss == x.at[s][k].miss);
      }
    CHECK(std::abs(y.oracle_fde - x.oracle_fde) < 1e-4);
    CHECK(std::abs(y.cv_fde - x.cv_fde) < 1e-4);
    CHECK(y.oracle_rank == x.oracle_rank);
  }
  CHECK(std::abs(measured.mean_rank_corr - run.mean_rank_corr) < 1e-3);

  // What evaluation refuses on a set.
  std::vector<SetWindow> no_scores = windows;
  for (SetWindow& w : no_scores) w.scores.clear();
  const PredictionSet bare =
      PredictionSet::from_bytes(serialize_prediction_set(no_scores, {}), "bare");
  CHECK_THAT(error_of([&] { evaluate_set(bare, so_set); }),
             Catch::Contains("NMS ranks by score and this set has no tensor \"scores\""));
  std::vector<SetWindow> no_future = windows;
  for (SetWindow& w : no_future) w.sample.future.clear();
  const PredictionSet blind =
      PredictionSet::from_bytes(serialize_prediction_set(no_future, {}), "blind");
  CHECK_THAT(error_of([&] { evaluate_set(blind, so_set); }),
             Catch::Contains("no tensor \"future\""));
}
