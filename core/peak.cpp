#include "core/peak.h"

#include <atomic>
#include <chrono>
#include <cmath>
#include <fstream>
#include <thread>
#include <vector>

#include "core/common.h"

#if defined(__AVX512F__) || defined(__FMA__)
#include <immintrin.h>
#endif

namespace dice {

namespace {

// 16 chains: with two FMA pipes of latency 4 a core needs at least 8 in flight; twice that
// also covers wider or slower cores, and 16 zmm registers still leave room for the operands.
constexpr int kChains = 16;
constexpr long kIterationsPerBurst = 1 << 14;

// Multiplier and addend are read from volatiles so the compiler can neither fold the chains
// nor prove their result; a < 1 keeps each chain bounded at b / (1 - a) instead of overflowing.
volatile float g_multiplier = 0.999999f;
volatile float g_addend = 1e-6f;
volatile float g_sink = 0;

#if defined(__AVX512F__)
constexpr int kLanes = 16;
using Vector = __m512;
inline Vector broadcast(float v) { return _mm512_set1_ps(v); }
inline Vector fma(Vector acc, Vector a, Vector b) { return _mm512_fmadd_ps(acc, a, b); }
inline Vector add(Vector x, Vector y) { return _mm512_add_ps(x, y); }
// Not _mm512_reduce_add_ps: GCC 12's version of it trips -Wuninitialized inside its own header.
inline float sum_lanes(Vector v) {
  alignas(64) float lanes[16];
  _mm512_store_ps(lanes, v);
  float total = 0;
  for (float x : lanes) total += x;
  return total;
}
constexpr const char* kKernelName = "avx512";
#elif defined(__FMA__)
constexpr int kLanes = 8;
using Vector = __m256;
inline Vector broadcast(float v) { return _mm256_set1_ps(v); }
inline Vector fma(Vector acc, Vector a, Vector b) { return _mm256_fmadd_ps(acc, a, b); }
inline Vector add(Vector x, Vector y) { return _mm256_add_ps(x, y); }
inline float sum_lanes(Vector v) {
  alignas(32) float lanes[8];
  _mm256_store_ps(lanes, v);
  float total = 0;
  for (float x : lanes) total += x;
  return total;
}
constexpr const char* kKernelName = "avx2-fma";
#else
constexpr int kLanes = 1;
using Vector = float;
inline Vector broadcast(float v) { return v; }
inline Vector fma(Vector acc, Vector a, Vector b) { return acc * a + b; }
inline Vector add(Vector x, Vector y) { return x + y; }
inline float sum_lanes(Vector v) { return v; }
constexpr const char* kKernelName = "scalar";
#endif

struct ThreadResult {
  double fmas = 0;
  double seconds = 0;
};

// Spelled out rather than looped over an array: an array of vectors may be kept in memory at
// low optimisation levels, and then the kernel measures load/store throughput instead.
ThreadResult run_chains(double seconds, const std::atomic<bool>& start) {
  const Vector a = broadcast(g_multiplier);
  const Vector b = broadcast(g_addend);
  Vector c0 = broadcast(0.0f), c1 = broadcast(0.1f), c2 = broadcast(0.2f), c3 = broadcast(0.3f);
  Vector c4 = broadcast(0.4f), c5 = broadcast(0.5f), c6 = broadcast(0.6f), c7 = broadcast(0.7f);
  Vector c8 = broadcast(0.8f), c9 = broadcast(0.9f), c10 = broadcast(1.0f), c11 = broadcast(1.1f);
  Vector c12 = broadcast(1.2f), c13 = broadcast(1.3f), c14 = broadcast(1.4f);
  Vector c15 = broadcast(1.5f);
  while (!start.load(std::memory_order_acquire)) std::this_thread::yield();

  using Clock = std::chrono::steady_clock;
  const auto begin = Clock::now();
  const auto deadline = begin + std::chrono::duration<double>(seconds);
  long bursts = 0;
  Clock::time_point now;
  do {
    for (long i = 0; i < kIterationsPerBurst; ++i) {
      c0 = fma(c0, a, b), c1 = fma(c1, a, b), c2 = fma(c2, a, b), c3 = fma(c3, a, b);
      c4 = fma(c4, a, b), c5 = fma(c5, a, b), c6 = fma(c6, a, b), c7 = fma(c7, a, b);
      c8 = fma(c8, a, b), c9 = fma(c9, a, b), c10 = fma(c10, a, b), c11 = fma(c11, a, b);
      c12 = fma(c12, a, b), c13 = fma(c13, a, b), c14 = fma(c14, a, b), c15 = fma(c15, a, b);
    }
    ++bursts;
    now = Clock::now();
  } while (now < deadline);

  const Vector total = add(add(add(add(c0, c1), add(c2, c3)), add(add(c4, c5), add(c6, c7))),
                           add(add(add(c8, c9), add(c10, c11)), add(add(c12, c13), add(c14, c15))));
  g_sink = g_sink + sum_lanes(total);

  ThreadResult result;
  result.fmas = double(bursts) * kIterationsPerBurst * kChains * kLanes;
  result.seconds = std::chrono::duration<double>(now - begin).count();
  return result;
}

}  // namespace

std::string fma_peak_kernel_name() { return kKernelName; }

double measure_fma_peak_gflops(int threads, double seconds) {
  if (threads < 1)
    fail("peak measurement: threads must be at least 1 (got " + std::to_string(threads) + ")");
  if (!(seconds > 0) || !std::isfinite(seconds))
    fail("peak measurement: seconds must be positive (got " + std::to_string(seconds) + ")");

  // A short untimed run first lifts the core out of idle clocks and wakes the wide units, which
  // on some CPUs power up only after the first vector instructions.
  {
    std::atomic<bool> go{true};
    run_chains(std::min(0.02, seconds), go);
  }

  std::atomic<bool> start{false};
  std::vector<ThreadResult> results(threads);
  std::vector<std::thread> workers;
  workers.reserve(threads);
  for (int t = 0; t < threads; ++t)
    workers.emplace_back([&, t] { results[t] = run_chains(seconds, start); });
  start.store(true, std::memory_order_release);
  for (auto& w : workers) w.join();

  // Each thread's own rate, summed: a thread that starts late does not dilute the others.
  double gflops = 0;
  for (const ThreadResult& r : results)
    if (r.seconds > 0) gflops += 2.0 * r.fmas / r.seconds * 1e-9;
  return gflops;
}

std::string cpu_model_name() {
  std::ifstream in("/proc/cpuinfo");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("model name", 0) != 0) continue;
    const size_t colon = line.find(':');
    if (colon == std::string::npos) continue;
    const size_t first = line.find_first_not_of(" \t", colon + 1);
    if (first == std::string::npos) continue;
    const size_t last = line.find_last_not_of(" \t\r");
    return line.substr(first, last - first + 1);
  }
  return "unknown";
}

}  // namespace dice
