// Counter-based random numbers: a value depends only on (seed, stream, index), never on the
// order of calls or the thread that asks. The noise of sample j is stream j, so changing M keeps
// the first samples, and traces are byte-identical for the same seed on any thread count.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>

namespace dice {

inline uint64_t splitmix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

inline uint64_t hash_key(uint64_t seed, uint64_t stream, uint64_t index) {
  return splitmix64(splitmix64(splitmix64(seed) ^ stream) ^ index);
}

// Uniform in (0, 1), 53 bits, never exactly 0.
inline double uniform01(uint64_t seed, uint64_t stream, uint64_t index) {
  return (static_cast<double>(hash_key(seed, stream, index) >> 11) + 0.5) * (1.0 / 9007199254740992.0);
}

// Standard normal values out[0..n) for (seed, stream) starting at counter `first`
// (Box–Muller on pairs; value i uses counter pair floor((first+i)/2)).
inline void normal_fill(float* out, size_t n, uint64_t seed, uint64_t stream, uint64_t first = 0) {
  for (size_t i = 0; i < n; ++i) {
    const uint64_t c = first + i;
    const uint64_t pair = c >> 1;
    const double u1 = uniform01(seed, stream, 2 * pair);
    const double u2 = uniform01(seed, stream, 2 * pair + 1);
    const double r = std::sqrt(-2.0 * std::log(u1));
    const double a = 6.283185307179586 * u2;
    out[i] = static_cast<float>((c & 1) ? r * std::sin(a) : r * std::cos(a));
  }
}

// A small sequential generator for shuffles and training (state is one integer, so it saves
// into a checkpoint exactly).
struct Rng {
  uint64_t state = 0;
  explicit Rng(uint64_t seed = 0) : state(seed) {}
  uint64_t next_u64() { state += 0x9E3779B97F4A7C15ull; return splitmix64(state); }
  double uniform() { return (static_cast<double>(next_u64() >> 11) + 0.5) * (1.0 / 9007199254740992.0); }
  // Uniform integer in [0, n).
  uint64_t below(uint64_t n) { return n ? next_u64() % n : 0; }
  double normal() {
    const double u1 = uniform(), u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
  }
};

}  // namespace dice
