// A univ-size prediction set (docs/predictions.md): 24 334 windows × M = 100 samples of 12 steps
// with scores and ground truth, written to a file, then opened (mapped, every value checked, the
// content hash) and evaluated with three selections at K = 1, 5, 10, 20 on every core, as
// `dice eval --predictions` runs it. Opening is what the viewer does before it lists the windows.
// Built as the CMake target bench_predictions:
//   build/bench/bench_predictions [WINDOWS] [FILE] [keep]   (defaults 24334,
//   /tmp/dice_bench_set.safetensors; `keep` leaves the file, e.g. to time dice-view opening it)
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "core/base/common.h"
#include "core/base/rng.h"
#include "core/io/prediction_set.h"
#include "core/sampling/evaluate.h"

using namespace dice;

namespace {

double seconds_since(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

// Pedestrian-like windows: a straight walk with a turn, and M samples spread around the truth
// (σ growing along the horizon), as a trained model's samples spread.
std::vector<SetWindow> make_windows(int N, int M, int T_p, int T_f) {
  Rng rng(7);
  std::vector<SetWindow> out(static_cast<size_t>(N));
  for (int n = 0; n < N; ++n) {
    SetWindow& w = out[n];
    w.M = M;
    w.sample.scene_name = "students00" + std::to_string(1 + n % 3);
    w.sample.agent_id = n / 20;
    w.sample.frame = 10 * (n % 20);
    w.sample.dt = 0.4;
    const double heading = rng.uniform() * 6.283, speed = 0.4 + 0.4 * rng.uniform();
    const double x0 = 10 * rng.uniform(), y0 = 10 * rng.uniform();
    for (int t = 0; t < T_p; ++t)
      w.sample.history.emplace_back(x0 + speed * t * std::cos(heading),
                                    y0 + speed * t * std::sin(heading));
    const double turn = 0.05 * rng.normal();
    for (int t = 1; t <= T_f; ++t) {
      const double a = heading + turn * t, d = speed * (T_p - 1 + t);
      w.sample.future.emplace_back(x0 + d * std::cos(a), y0 + d * std::sin(a));
    }
    w.samples_world.resize(static_cast<size_t>(M) * T_f * 2);
    for (int m = 0; m < M; ++m) {
      const double bias_x = 0.3 * rng.normal(), bias_y = 0.3 * rng.normal();
      for (int t = 0; t < T_f; ++t) {
        const double f = (t + 1.0) / T_f;
        const size_t i = (static_cast<size_t>(m) * T_f + t) * 2;
        w.samples_world[i] = static_cast<float>(w.sample.future[t].x() + f * bias_x +
                                                0.05 * rng.normal());
        w.samples_world[i + 1] = static_cast<float>(w.sample.future[t].y() + f * bias_y +
                                                    0.05 * rng.normal());
      }
      w.scores.push_back(static_cast<float>(-std::hypot(bias_x, bias_y) + 0.2 * rng.normal()));
    }
  }
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    const int N = argc > 1 ? std::atoi(argv[1]) : 24334;
    const std::string path = argc > 2 ? argv[2] : "/tmp/dice_bench_set.safetensors";
    const int M = 100, T_p = 8, T_f = 12;
    auto start = std::chrono::steady_clock::now();
    {
      const std::vector<SetWindow> windows = make_windows(N, M, T_p, T_f);
      SetWriteOptions wo;
      wo.model = "bench";
      write_prediction_set(windows, path, wo);
    }
    const double write_s = seconds_since(start);
    std::printf("set: %d windows x M = %d x T_f = %d with scores, %.1f MB, written in %.1f s\n", N,
                M, T_f, std::filesystem::file_size(path) / 1e6, write_s);

    std::vector<double> open_s;
    for (int r = 0; r < 3; ++r) {
      start = std::chrono::steady_clock::now();
      const PredictionSet set = PredictionSet::open({path});
      open_s.push_back(seconds_since(start));
    }
    std::sort(open_s.begin(), open_s.end());
    std::printf("open (map, check every value, content hash), median of 3: %.2f s\n", open_s[1]);

    const PredictionSet set = PredictionSet::open({path});
    EvalOptions eo;
    eo.predict.M = M;
    eo.predict.select.selector = SelectorKind::nms;
    eo.predict.select.omega = 0.5;
    SelectOptions clustering, kmedoids;
    clustering.selector = SelectorKind::clustering;
    clustering.cluster_radius = 0.3;
    kmedoids.selector = SelectorKind::kmedoids;
    eo.extra_selections = {clustering, kmedoids};
    start = std::chrono::steady_clock::now();
    const EvalResult r = evaluate_set(set, eo);
    std::printf("evaluate (nms:0.5, clustering:0.3, kmedoids; K = 1, 5, 10, 20; %d threads): "
                "%.1f s, %.0f windows/s\n",
                r.threads, seconds_since(start), r.agents_per_second);
    for (const SelectionEval& se : r.selections)
      std::printf("  %-28s minADE20 %.3f minFDE20 %.3f\n", selection_label(se.select).c_str(),
                  se.at_k.back().min_ade, se.at_k.back().min_fde);
    if (!(argc > 3 && std::string(argv[3]) == "keep")) std::filesystem::remove(path);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_predictions: %s\n", e.what());
    return 1;
  }
}
