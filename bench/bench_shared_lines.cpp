// Writes to cache lines the other core has read: the cost behind prefetch_for_write
// (core/base/common.h). An AdamW-like pass rewrites three arrays of 1.7 M floats (the stage-1
// parameters, first moments, second moments), each thread its half, as AdamW::step does. Before
// each timed pass the weights are read in one of three ways; the pass runs without and with
// prefetch_for_write 1 KB ahead of its stores. Medians of 15 passes.
// Built as the CMake target bench_shared_lines (build/bench/bench_shared_lines).
#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <vector>

#include "core/base/common.h"

namespace {

constexpr size_t kN = 1700000, kAhead = 256;
volatile float g_sink;  // keeps the reads that move lines between the caches

template <bool kPrefetch>
void update(float* w, float* m, float* v, const float* g, size_t i0, size_t i1) {
  for (size_t i = i0; i < i1; ++i) {
    if (kPrefetch && i % 16 == 0) {
      dice::prefetch_for_write(w + i + kAhead);
      dice::prefetch_for_write(m + i + kAhead);
      dice::prefetch_for_write(v + i + kAhead);
    }
    m[i] = 0.9f * m[i] + 0.1f * g[i];
    v[i] = 0.999f * v[i] + 0.001f * g[i] * g[i];
    w[i] -= 1e-4f * m[i] / (std::sqrt(v[i]) + 1e-8f);
  }
}

}  // namespace

int main() {
  std::vector<float> w(kN, 1.f), m(kN, 0.f), v(kN, 0.f), g(kN, 0.5f);
  std::vector<float> other(size_t(32) << 20, 1.f);  // 128 MB, read to push w out of the caches
  const char* before[] = {"each thread wrote its own half last", "both threads read all of w",
                          "only thread 0 read all of w"};
  std::printf("%-38s %8s %14s %14s\n", "before the pass", "threads", "plain ms", "prefetch ms");
  for (int mode = 0; mode < 3; ++mode)
    for (int threads : {2, 1}) {
      if (mode == 0 && threads == 1) continue;
      double med[2];
      for (int prefetch = 0; prefetch < 2; ++prefetch) {
        std::vector<double> ms;
        for (int round = 0; round < 15; ++round) {
          float s = 0;
          for (size_t i = 0; i < other.size(); i += 16) s += other[i];
          g_sink = s;
          if (mode > 0) {
#pragma omp parallel num_threads(mode == 1 ? 2 : 1)
            {
              float r = 0;
              for (size_t i = 0; i < kN; i += 16) r += w[i];
              g_sink = r;
            }
          }
          const auto t0 = std::chrono::steady_clock::now();
#pragma omp parallel num_threads(threads)
          {
            const int team = omp_get_num_threads(), t = omp_get_thread_num();
            const size_t i0 = kN * t / team, i1 = kN * (t + 1) / team;
            if (prefetch)
              update<true>(w.data(), m.data(), v.data(), g.data(), i0, i1);
            else
              update<false>(w.data(), m.data(), v.data(), g.data(), i0, i1);
          }
          ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() -
                                                                 t0)
                           .count());
        }
        std::sort(ms.begin(), ms.end());
        med[prefetch] = ms[ms.size() / 2];
      }
      std::printf("%-38s %8d %14.3f %14.3f\n", before[mode], threads, med[0], med[1]);
    }
}
