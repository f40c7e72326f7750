// The arithmetic the denoiser's matrix products run in, and whether this CPU can run BF16 at
// all. A binary built for one machine may run on another, so BF16 support is a run-time fact
// (cpuid), not a compile-time one.
#pragma once

#include <string>

namespace dice {

// fp32: every product in float (the default, and the reference). bf16: the denoiser's
// transformer GEMMs take bfloat16 weights and activations and accumulate in float.
enum class Precision { fp32, bf16 };

const char* precision_name(Precision precision);  // "fp32" | "bf16"
// Throws Error naming `flag` and the accepted values for anything else.
Precision parse_precision(const std::string& text, const std::string& flag = "--precision");

// The CPU has AVX512-BF16 (vdpbf16ps) and the OS saves the AVX-512 state.
bool cpu_has_avx512_bf16();

// BF16 kernels may run: the CPU has them and they are not switched off, either by the
// environment (DICE_DISABLE_BF16 set to anything but "" or "0", read once) or by
// set_bf16_disabled(true). The switch exists so the fp32 fallback is exercised, by tests and by
// users comparing, on CPUs that do have BF16.
bool bf16_available();
void set_bf16_disabled(bool disabled);

// What will run for `requested`: bf16 falls back to fp32 where bf16_available() is false.
Precision effective_precision(Precision requested);
// The one-line note a command prints when that fallback happens ("" when it does not).
std::string precision_fallback_note(Precision requested);

}  // namespace dice
