// Denoiser benchmark at the paper's size: ms per denoise() call and GFLOP/s for M samples and
// 1 or 2 threads, medians over many repeats, plus a count of heap allocations after warm-up.
// Build by hand from the repository root after building dice_core in build/:
//   g++ -std=c++17 -O3 -march=native -fopenmp -I. -I/usr/include/eigen3 \
//     bench/bench_denoiser.cpp build/core/libdice_core.a -o build/bench_denoiser
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <new>
#include <vector>

#include "core/model.h"
#include "core/nn.h"
#include "core/rng.h"

static std::atomic<long> g_allocations{0};
void* operator new(std::size_t n) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  if (void* p = std::malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }

int main(int argc, char** argv) {
  const int repeats = argc > 1 ? std::atoi(argv[1]) : 41;
  const dice::ModelConfig config = dice::ModelConfig::paper();
  const dice::DiceModel model = dice::DiceModel::random(config, 1);
  std::vector<float> context(config.d_context);
  dice::normal_fill(context.data(), context.size(), 7, 0);
  std::printf("avx512 kernel: %s\n", dice::linear_packed_uses_avx512() ? "yes" : "no");
  std::printf("%6s %8s %10s %10s %10s %12s\n", "M", "threads", "ms median", "ms min", "GFLOP/s",
              "allocs/call");
  for (int M : {20, 100, 500}) {
    std::vector<float> y(static_cast<size_t>(M) * config.T_f * 2), eps(y.size());
    dice::normal_fill(y.data(), y.size(), 3, 0);
    for (int threads : {1, 2}) {
      for (int w = 0; w < 3; ++w) model.denoise(y.data(), M, 100, context.data(), eps.data(), threads);

      std::vector<double> ms;
      ms.reserve(repeats);
      const long before = g_allocations.load();
      for (int r = 0; r < repeats; ++r) {
        const auto t0 = std::chrono::steady_clock::now();
        model.denoise(y.data(), M, 1 + r % config.H, context.data(), eps.data(), threads);
        ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
      }
      const double allocs = double(g_allocations.load() - before) / repeats;
      std::sort(ms.begin(), ms.end());
      const double med = ms[ms.size() / 2];
      std::printf("%6d %8d %10.3f %10.3f %10.1f %12.2f\n", M, threads, med, ms[0],
                  dice::denoiser_flops(config, M) / med * 1e-6, allocs);
    }
  }
  std::printf("GFLOP per call at M=100: %.3f\n", dice::denoiser_flops(config, 100) * 1e-9);
}
