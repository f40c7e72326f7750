// Denoiser benchmark at the paper's size: ms per denoise() call and GFLOP/s for M samples and
// 1 or 2 threads, medians over many repeats, plus a count of heap allocations after warm-up.
// Built as the CMake target bench_denoiser (build/bench/bench_denoiser). By hand:
//   g++ -std=c++17 -O3 -march=native -fopenmp -I. -I/usr/include/eigen3
//     bench/bench_denoiser.cpp build/core/libdice_core.a -o build/bench_denoiser
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <new>
#include <vector>

#include "core/base/rng.h"
#include "core/data/frames.h"
#include "core/data/synthetic.h"
#include "core/model/model.h"
#include "core/model/nn.h"
#include "core/model/nn_bf16.h"
#include "core/train/optim.h"
#include "core/train/train_graph.h"

static std::atomic<long> g_allocations{0};

using Clock = std::chrono::steady_clock;
static double ms_between(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}
// Sorts v; its middle value.
static double median_of(std::vector<double>& v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

// Process CPU time (all threads): on a shared machine it counts only the time this process
// actually ran, so CPU-ms / threads estimates the wall time on a quiet machine (with
// OMP_WAIT_POLICY=passive, so idle workers do not spin it up).
static double cpu_ms() {
  timespec t;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
}
void* operator new(std::size_t n) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  if (void* p = std::malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }

int main(int argc, char** argv) {
  dice::keep_freed_memory();
  const int repeats = argc > 1 ? std::atoi(argv[1]) : 41;
  const dice::ModelConfig config = dice::ModelConfig::paper();
  const dice::DiceModel model = dice::DiceModel::random(config, 1);
  std::vector<float> context(config.d_context);
  dice::normal_fill(context.data(), context.size(), 7, 0);
  std::printf("avx512 kernel: %s\n", dice::linear_packed_uses_avx512() ? "yes" : "no");
  // quiet-ms = CPU-ms / threads and quiet-GFLOP/s from it: the estimate for an idle machine.
  std::vector<dice::Precision> precisions = {dice::Precision::fp32};
  if (dice::bf16_available()) precisions.push_back(dice::Precision::bf16);
  std::printf("%6s %8s %5s %10s %10s %10s %12s %12s %10s %12s\n", "M", "threads", "prec",
              "ms median", "ms min", "GFLOP/s", "allocs/call", "cpu-ms/call", "quiet-ms",
              "quiet-GFLOP/s");
  for (int M : {20, 100, 500}) {
    std::vector<float> y(static_cast<size_t>(M) * config.T_f * 2), eps(y.size());
    dice::normal_fill(y.data(), y.size(), 3, 0);
    for (int threads : {1, 2})
      for (dice::Precision precision : precisions) {
        for (int w = 0; w < 3; ++w)
          model.denoise(y.data(), M, 100, context.data(), eps.data(), threads, precision);

        std::vector<double> ms, cpu;
        ms.reserve(repeats);
        cpu.reserve(repeats);
        const long before = g_allocations.load();
        for (int r = 0; r < repeats; ++r) {
          const auto t0 = std::chrono::steady_clock::now();
          const double c0 = cpu_ms();
          model.denoise(y.data(), M, 1 + r % config.H, context.data(), eps.data(), threads,
                        precision);
          cpu.push_back(cpu_ms() - c0);
          ms.push_back(
              std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0)
                  .count());
        }
        const double allocs = double(g_allocations.load() - before) / repeats;
        std::sort(ms.begin(), ms.end());
        std::sort(cpu.begin(), cpu.end());
        const double med = ms[ms.size() / 2], cpu_med = cpu[cpu.size() / 2];
        const double flops = dice::denoiser_flops(config, M);
        std::printf("%6d %8d %5s %10.3f %10.3f %10.1f %12.2f %12.3f %10.3f %12.1f\n", M, threads,
                    dice::precision_name(precision), med, ms[0], flops / med * 1e-6, allocs,
                    cpu_med, cpu_med / threads, flops / cpu_med * 1e-6 * threads);
      }
  }
  // The packed linear alone on one tile (120 rows), best of many runs.
  for (auto [I, O] :
       {std::pair{128, 384}, std::pair{128, 128}, std::pair{128, 512}, std::pair{512, 128}}) {
    const int R = 120;
    std::vector<float> w(static_cast<size_t>(O) * I), x(static_cast<size_t>(R) * I), out(R * O);
    dice::normal_fill(w.data(), w.size(), 1, 1);
    dice::normal_fill(x.data(), x.size(), 1, 2);
    const dice::PackedLinear layer = dice::pack_linear(w.data(), nullptr, I, O);
    double best = 1e9;
    for (int r = 0; r < 2000; ++r) {
      const auto t0 = std::chrono::steady_clock::now();
      dice::linear_packed(out.data(), O, x.data(), I, R, layer);
      best = std::min(best,
                      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    }
    std::printf("linear_packed %d×%d·%d×%d: best %.1f GFLOP/s\n", R, I, I, O,
                2.0 * R * I * O / best * 1e-9);
    if (!dice::bf16_available()) continue;
    std::vector<uint16_t> xb(static_cast<size_t>(R) * I);
    dice::to_bf16_rows(xb.data(), I, x.data(), I, R, I);
    const dice::PackedLinearBf16 layer_bf16 = dice::pack_linear_bf16(w.data(), nullptr, I, O);
    best = 1e9;
    for (int r = 0; r < 2000; ++r) {
      const auto t0 = std::chrono::steady_clock::now();
      dice::linear_packed_bf16(out.data(), O, xb.data(), I, R, layer_bf16);
      best = std::min(best,
                      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    }
    std::printf("linear_packed_bf16 %d×%d·%d×%d: best %.1f GFLOP/s\n", R, I, I, O,
                2.0 * R * I * O / best * 1e-9);
  }
  std::printf("GFLOP per call at M=100: %.3f\n", dice::denoiser_flops(config, 100) * 1e-9);

  // Training steps (forward, backward, clip, AdamW) on 32 copies of one agent with 8 neighbours:
  // heap allocations per step once the workspaces have grown (the first two steps).
  const dice::AgentSample sample = dice::make_bench_agent(config.T_p, config.T_f, config.dt, 8);
  const dice::ModelInput input =
      dice::make_model_input(sample, dice::make_agent_frame(sample.history));
  const int B = 32, T = config.T_f, Ms = 100;
  for (bool stage1 : {true, false})
    for (int threads : {1, 2}) {
      dice::ParamSet params = dice::ParamSet::from_model(model);
      dice::AdamW opt(dice::AdamWConfig{},
                      params.refs(stage1 ? std::vector<std::string>{"encoder.", "denoiser."}
                                         : std::vector<std::string>{"scorer."}));
      opt.set_threads(threads);
      dice::Rng rng(7);
      dice::DenoiserBatch db;
      dice::ScorerBatch sb;
      db.inputs.assign(B, &input);
      db.y0.assign(static_cast<size_t>(B) * T * 2, 0.1f);
      db.eps.resize(db.y0.size());
      dice::normal_fill(db.eps.data(), db.eps.size(), 7, 0);
      for (int b = 0; b < B; ++b) db.eta.push_back(1 + (b * 37) % config.H);
      sb.B = B;
      sb.M = Ms;
      sb.context.assign(static_cast<size_t>(B) * config.d_context, 0.1f);
      sb.traj.resize(static_cast<size_t>(B) * Ms * T * 2);
      dice::normal_fill(sb.traj.data(), sb.traj.size(), 8, 0);
      sb.target.assign(static_cast<size_t>(B) * Ms, 1.0f / Ms);
      for (int b = 0; b < B; ++b)
        sb.history.insert(sb.history.end(), input.x.data(), input.x.data() + config.T_p * 2);
      dice::DenoiserTrainGraph dgraph(config, threads);
      dice::ScorerTrainGraph sgraph(config, threads);
      long before = 0;
      const int steps = 22;
      // Each part of the step timed where it runs, after the others (the optimiser then finds
      // the caches as a backward left them, unlike the passes timed alone below).
      std::vector<double> part[4];
      for (auto& v : part) v.reserve(steps);  // so the timing itself allocates nothing
      for (int step = 0; step < steps; ++step) {
        if (step == 2) before = g_allocations.load();
        const auto t0 = Clock::now();
        if (stage1)
          dgraph.forward_backward(params, db, true, rng);
        else
          sgraph.forward_backward(params, sb, true, rng);
        const auto t1 = Clock::now();
        opt.clip_gradients();
        const auto t2 = Clock::now();
        opt.step(1e-4);
        const auto t3 = Clock::now();
        opt.zero_grad();
        const auto t4 = Clock::now();
        if (step < 2) continue;
        part[0].push_back(ms_between(t0, t1));
        part[1].push_back(ms_between(t1, t2));
        part[2].push_back(ms_between(t2, t3));
        part[3].push_back(ms_between(t3, t4));
      }
      const double allocs = double(g_allocations.load() - before) / (steps - 2);
      std::printf(
          "training step, stage %d, %d thread(s): %.2f heap allocations per step; in the step "
          "(medians of %zu): forward+backward %.2f ms, clip %.3f ms, AdamW %.3f ms, zero_grad "
          "%.3f ms\n",
          stage1 ? 1 : 2, threads, allocs, part[0].size(), median_of(part[0]),
          median_of(part[1]), median_of(part[2]), median_of(part[3]));
    }

  // The optimiser's passes over the stage-1 tensors alone (medians of 40): they stream the
  // parameters, gradients and both moments, so they are bound by memory bandwidth (and run
  // from warmer caches than inside a step, above).
  for (int threads : {1, 2}) {
    dice::ParamSet params = dice::ParamSet::from_model(model);
    dice::AdamW opt(dice::AdamWConfig{}, params.refs({"encoder.", "denoiser."}));
    opt.set_threads(threads);
    std::vector<double> clip, step, zero;
    for (int i = 0; i < 40; ++i) {
      for (auto& g : params.grads) std::fill(g.begin(), g.end(), 0.01f * (i + 1));
      const auto t0 = Clock::now();
      opt.clip_gradients();
      const auto t1 = Clock::now();
      opt.step(1e-4);
      const auto t2 = Clock::now();
      opt.zero_grad();
      const auto t3 = Clock::now();
      clip.push_back(ms_between(t0, t1));
      step.push_back(ms_between(t1, t2));
      zero.push_back(ms_between(t2, t3));
    }
    std::printf(
        "optimiser, stage 1, %d thread(s): clip %.3f ms, AdamW %.3f ms, zero_grad %.3f ms\n",
        threads, median_of(clip), median_of(step), median_of(zero));
  }
}
