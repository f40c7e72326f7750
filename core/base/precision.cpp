#include "core/base/precision.h"

#include <atomic>
#include <cstdlib>
#include <cstring>

#include "core/base/common.h"

namespace dice {

const char* precision_name(Precision precision) {
  return precision == Precision::bf16 ? "bf16" : "fp32";
}

Precision parse_precision(const std::string& text, const std::string& flag) {
  if (text == "fp32") return Precision::fp32;
  if (text == "bf16") return Precision::bf16;
  fail(flag + ": unknown precision '" + printable(text, 40) + "' (valid: fp32, bf16)");
}

bool cpu_has_avx512_bf16() {
#if defined(__x86_64__) && defined(__GNUC__)
  // __builtin_cpu_supports checks the OS-enabled state (XCR0) for the AVX-512 features, so a
  // kernel that does not save zmm registers reads as "no".
  static const bool has = [] {
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
           __builtin_cpu_supports("avx512bf16");
  }();
  return has;
#else
  return false;
#endif
}

namespace {

bool disabled_by_environment() {
  static const bool disabled = [] {
    const char* v = std::getenv("DICE_DISABLE_BF16");
    return v && *v && std::strcmp(v, "0") != 0;
  }();
  return disabled;
}

std::atomic<bool> g_disabled{false};

}  // namespace

bool bf16_available() {
  return cpu_has_avx512_bf16() && !disabled_by_environment() &&
         !g_disabled.load(std::memory_order_relaxed);
}

void set_bf16_disabled(bool disabled) { g_disabled.store(disabled, std::memory_order_relaxed); }

Precision effective_precision(Precision requested) {
  return requested == Precision::bf16 && !bf16_available() ? Precision::fp32 : requested;
}

std::string precision_fallback_note(Precision requested) {
  if (effective_precision(requested) == requested) return "";
  const char* why = cpu_has_avx512_bf16() ? "BF16 is switched off (DICE_DISABLE_BF16)"
                                          : "this CPU lacks AVX512-BF16 (vdpbf16ps)";
  return std::string("--precision bf16: ") + why + "; falls back to fp32";
}

}  // namespace dice
