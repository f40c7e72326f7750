// The machine's floating-point ceiling, measured rather than looked up, so benchmarks can report
// how close a kernel comes to what this CPU can actually do.
#pragma once

#include <string>

namespace dice {

// fp32 FMA throughput in GFLOP/s (2 flops per lane per FMA) of `threads` threads running
// independent FMA chains at the widest vector width this build targets (AVX-512, AVX2+FMA or
// scalar) for about `seconds`. Throws Error when threads < 1 or seconds <= 0.
double measure_fma_peak_gflops(int threads, double seconds = 0.2);

// BF16 dot-product throughput in GFLOP/s of `threads` threads running independent vdpbf16ps
// chains (32 products and 32 sums per instruction): the ceiling of `--precision bf16`. Throws
// Error where bf16_available() (precision.h) is false, and as measure_fma_peak_gflops.
double measure_bf16_peak_gflops(int threads, double seconds = 0.2);

// The widest FMA path compiled in: "avx512", "avx2-fma" or "scalar".
std::string fma_peak_kernel_name();

// "model name" from /proc/cpuinfo, "unknown" where it is not available.
std::string cpu_model_name();

}  // namespace dice
