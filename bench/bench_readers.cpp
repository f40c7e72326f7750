// How long the strict readers take on 100 MB files: a scene (many synthetic pedestrians) and a
// trace (one prediction of the tiny model at M = 5000 with every step recorded), each parsed
// from memory three times; the median in seconds and MB/s. The JSON parser is linear in its
// input (core/io/json_strict.cpp); a quadratic one took minutes on files a hundredth this size.
// Built as the CMake target bench_readers (build/bench/bench_readers).
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <string>
#include <vector>

#include "core/base/common.h"
#include "core/data/dataset.h"
#include "core/data/scene.h"
#include "core/data/synthetic.h"
#include "core/io/trace_io.h"
#include "core/model/model.h"
#include "core/sampling/predict.h"

namespace {

template <typename Fn>
double median_seconds(Fn&& fn) {
  std::vector<double> seconds;
  for (int r = 0; r < 3; ++r) {
    const auto start = std::chrono::steady_clock::now();
    fn();
    seconds.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  }
  std::sort(seconds.begin(), seconds.end());
  return seconds[1];
}

void row(const char* what, size_t bytes, double seconds) {
  std::printf("%-52s %8.1f MB %8.2f s %8.1f MB/s\n", what, bytes / 1e6, seconds,
              bytes / 1e6 / seconds);
}

}  // namespace

int main() {
  // A scene of ≥ 100 MB: the same synthetic crowd copied under new ids until it is that large.
  dice::PedestrianSceneOptions po;
  po.groups = 200;
  po.steps = 2000;
  const dice::Scene crowd = dice::make_pedestrian_scene(po);
  dice::Scene scene = crowd;
  int64_t next_id = 1000000;
  while (dice::scene_to_json_text(scene).size() < 100000000) {
    for (dice::AgentTrack track : crowd.agents) {
      track.id = next_id++;
      scene.agents.push_back(std::move(track));
    }
  }
  const std::string scene_text = dice::scene_to_json_text(scene);
  const double scene_s = median_seconds([&] { (void)dice::parse_scene_json(scene_text, "bench"); });

  // A trace of ≥ 100 MB.
  const dice::DiceModel model =
      dice::DiceModel::load(std::string(DICE_SOURCE_DIR) + "/assets/models/tiny.safetensors");
  const dice::AgentSample agent = dice::make_bench_agent(model.config().T_p, model.config().T_f,
                                                         model.config().dt, 8);
  dice::PredictOptions o;
  o.M = 5000;
  o.steps = 10;
  o.record_trace = true;
  o.select.K = 20;
  const std::string trace_text = dice::prediction_to_trace_json(dice::predict(model, agent, o));
  const double trace_s =
      median_seconds([&] { (void)dice::prediction_from_trace_json(trace_text, "bench"); });

  std::printf("%-52s %11s %10s %13s\n", "reader (median of 3, from memory)", "size", "time", "rate");
  row("scene JSON (parse_scene_json)", scene_text.size(), scene_s);
  row("trace JSON, M = 5000 (prediction_from_trace_json)", trace_text.size(), trace_s);
  return 0;
}
