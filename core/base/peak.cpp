#include "core/base/peak.h"

#include <atomic>
#include <chrono>
#include <cmath>
#include <fstream>
#include <thread>
#include <vector>

#include "core/base/common.h"
#include "core/base/precision.h"

#if defined(__AVX512F__) || defined(__FMA__) || (defined(__x86_64__) && defined(__GNUC__))
#include <immintrin.h>
#endif

namespace dice {

namespace {

// The chains must stay in registers, two of which hold the operands. AVX-512 has 32 vector
// registers, so 16 chains fit; AVX2 and SSE have 16, so 12. Both are above the 8 that two FMA
// pipes of latency 4 need in flight, leaving room for wider or slower cores.
#if defined(__AVX512F__)
#define DICE_EXTRA_CHAINS(X) X(12) X(13) X(14) X(15)
constexpr int kChains = 16;
#else
#define DICE_EXTRA_CHAINS(X)
constexpr int kChains = 12;
#endif
// Spelled out by macro rather than looped over an array: an array of vectors may be kept in
// memory at low optimisation levels, and then the kernel measures loads and stores instead.
#define DICE_CHAINS(X) \
  X(0) X(1) X(2) X(3) X(4) X(5) X(6) X(7) X(8) X(9) X(10) X(11) DICE_EXTRA_CHAINS(X)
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
inline void clear_upper_state() {}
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
// Dirty upper halves of zmm registers left by earlier AVX-512 code (the C library's, say) can
// give VEX-encoded instructions false dependencies; clear them before the timed loop.
inline void clear_upper_state() { _mm256_zeroupper(); }
constexpr const char* kKernelName = "avx2-fma";
#else
constexpr int kLanes = 1;
using Vector = float;
inline Vector broadcast(float v) { return v; }
inline Vector fma(Vector acc, Vector a, Vector b) { return acc * a + b; }
inline Vector add(Vector x, Vector y) { return x + y; }
inline float sum_lanes(Vector v) { return v; }
inline void clear_upper_state() {}
constexpr const char* kKernelName = "scalar";
#endif

struct ThreadResult {
  double flops = 0;
  double seconds = 0;
};

ThreadResult run_chains(double seconds, const std::atomic<bool>& start) {
  while (!start.load(std::memory_order_acquire)) std::this_thread::yield();
  clear_upper_state();
  const Vector a = broadcast(g_multiplier);
  const Vector b = broadcast(g_addend);
#define DICE_DECLARE_CHAIN(i) Vector c##i = broadcast(0.1f * i);
  DICE_CHAINS(DICE_DECLARE_CHAIN)
#undef DICE_DECLARE_CHAIN

  using Clock = std::chrono::steady_clock;
  const auto begin = Clock::now();
  const auto deadline = begin + std::chrono::duration<double>(seconds);
  long bursts = 0;
  Clock::time_point now;
  do {
    for (long i = 0; i < kIterationsPerBurst; ++i) {
#define DICE_STEP_CHAIN(i) c##i = fma(c##i, a, b);
      DICE_CHAINS(DICE_STEP_CHAIN)
#undef DICE_STEP_CHAIN
    }
    ++bursts;
    now = Clock::now();
  } while (now < deadline);

  Vector total = broadcast(0.0f);
#define DICE_ADD_CHAIN(i) total = add(total, c##i);
  DICE_CHAINS(DICE_ADD_CHAIN)
#undef DICE_ADD_CHAIN
  g_sink = g_sink + sum_lanes(total);

  ThreadResult result;
  result.flops = 2.0 * double(bursts) * kIterationsPerBurst * kChains * kLanes;
  result.seconds = std::chrono::duration<double>(now - begin).count();
  return result;
}

#if defined(__x86_64__) && defined(__GNUC__)
// vdpbf16ps chains: compiled for AVX512-BF16 whatever the build targets, called only where the
// CPU has it. 16 chains, as for AVX-512 FMAs: the instruction's latency and pipes are alike.
#define DICE_BF16_CHAINS(X) \
  X(0) X(1) X(2) X(3) X(4) X(5) X(6) X(7) X(8) X(9) X(10) X(11) X(12) X(13) X(14) X(15)
__attribute__((target("avx512f,avx512bw,avx512bf16"))) ThreadResult run_bf16_chains(
    double seconds, const std::atomic<bool>& start) {
  while (!start.load(std::memory_order_acquire)) std::this_thread::yield();
  // Tiny products (about 1e-12 per step) keep the sums far from overflow for any duration.
  const __m512 af = _mm512_set1_ps(g_addend), bf = _mm512_set1_ps(g_addend);
  const __m512bh a = _mm512_cvtne2ps_pbh(af, af), b = _mm512_cvtne2ps_pbh(bf, bf);
#define DICE_DECLARE_CHAIN(i) __m512 c##i = _mm512_set1_ps(0.1f * i);
  DICE_BF16_CHAINS(DICE_DECLARE_CHAIN)
#undef DICE_DECLARE_CHAIN
  using Clock = std::chrono::steady_clock;
  const auto begin = Clock::now();
  const auto deadline = begin + std::chrono::duration<double>(seconds);
  long bursts = 0;
  Clock::time_point now;
  do {
    for (long i = 0; i < kIterationsPerBurst; ++i) {
#define DICE_STEP_CHAIN(i) c##i = _mm512_dpbf16_ps(c##i, a, b);
      DICE_BF16_CHAINS(DICE_STEP_CHAIN)
#undef DICE_STEP_CHAIN
    }
    ++bursts;
    now = Clock::now();
  } while (now < deadline);
  __m512 total = _mm512_setzero_ps();
#define DICE_ADD_CHAIN(i) total = _mm512_add_ps(total, c##i);
  DICE_BF16_CHAINS(DICE_ADD_CHAIN)
#undef DICE_ADD_CHAIN
  alignas(64) float lanes[16];
  _mm512_store_ps(lanes, total);
  float sum = 0;
  for (float x : lanes) sum += x;
  g_sink = g_sink + sum;
  ThreadResult result;
  result.flops = 64.0 * double(bursts) * kIterationsPerBurst * 16;  // 32 pairs: 64 flops
  result.seconds = std::chrono::duration<double>(now - begin).count();
  return result;
}
#endif

template <class Chains>
double measure_peak(int threads, double seconds, Chains chains) {
  if (threads < 1)
    fail("peak measurement: threads must be at least 1 (got " + std::to_string(threads) + ")");
  if (!(seconds > 0) || !std::isfinite(seconds))
    fail("peak measurement: seconds must be positive (got " + std::to_string(seconds) + ")");

  // A short untimed run first lifts the core out of idle clocks and wakes the wide units, which
  // on some CPUs power up only after the first vector instructions.
  {
    std::atomic<bool> go{true};
    chains(std::min(0.02, seconds), go);
  }

  std::atomic<bool> start{false};
  std::vector<ThreadResult> results(threads);
  std::vector<std::thread> workers;
  workers.reserve(threads);
  for (int t = 0; t < threads; ++t)
    workers.emplace_back([&, t] { results[t] = chains(seconds, start); });
  start.store(true, std::memory_order_release);
  for (auto& w : workers) w.join();

  // Each thread's own rate, summed: a thread that starts late does not dilute the others.
  double gflops = 0;
  for (const ThreadResult& r : results)
    if (r.seconds > 0) gflops += r.flops / r.seconds * 1e-9;
  return gflops;
}

}  // namespace

std::string fma_peak_kernel_name() { return kKernelName; }

double measure_fma_peak_gflops(int threads, double seconds) {
  return measure_peak(threads, seconds, run_chains);
}

double measure_bf16_peak_gflops(int threads, double seconds) {
  if (!bf16_available())
    fail("bf16 peak measurement: BF16 is not available (no AVX512-BF16, or DICE_DISABLE_BF16)");
#if defined(__x86_64__) && defined(__GNUC__)
  return measure_peak(threads, seconds, run_bf16_chains);
#else
  return 0;
#endif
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
