// GCC 12 reports its own _mm512_undefined_* placeholders inside AVX-512 intrinsics as "may be
// used uninitialized" (GCC bug 105593); silenced before the intrinsic headers, as in nn.cpp.
#ifndef __clang__  // clang has no such warning group and would warn about the pragma
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#pragma GCC diagnostic ignored "-Wuninitialized"

#include "core/model/nn_bf16.h"

#include <algorithm>
#include <array>
#include <cstring>
#include <utility>

#include "core/base/common.h"

#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
#define DICE_HAVE_BF16_KERNELS 1
// Only these functions are compiled for AVX512-BF16 (not the whole file: inline library code
// instantiated here could then be picked by the linker for callers on any CPU).
#define DICE_BF16_TARGET __attribute__((target("avx512f,avx512bw,avx512bf16")))
#endif

namespace dice {

uint16_t float_to_bf16(float v) {
  uint32_t u;
  std::memcpy(&u, &v, sizeof u);
  if ((u & 0x7FFFFFFFu) > 0x7F800000u) return static_cast<uint16_t>((u >> 16) | 0x0040u);
  u += 0x7FFFu + ((u >> 16) & 1u);
  return static_cast<uint16_t>(u >> 16);
}

float bf16_to_float(uint16_t v) {
  const uint32_t u = static_cast<uint32_t>(v) << 16;
  float f;
  std::memcpy(&f, &u, sizeof f);
  return f;
}

PackedLinearBf16 pack_linear_bf16(const float* weight, const float* bias, int I, int O) {
  PackedLinearBf16 layer;
  layer.I = I;
  layer.O = O;
  const int panels = (O + kPanel - 1) / kPanel, pairs = bf16_row_width(I) / 2;
  layer.panels.assign(static_cast<size_t>(panels) * pairs * kPanel * 2, 0);
  for (int p = 0; p < panels; ++p)
    for (int kk = 0; kk < pairs; ++kk)
      for (int j = 0; j < kPanel && p * kPanel + j < O; ++j)
        for (int h = 0; h < 2 && 2 * kk + h < I; ++h)
          layer.panels[((static_cast<size_t>(p) * pairs + kk) * kPanel + j) * 2 + h] =
              float_to_bf16(weight[static_cast<size_t>(p * kPanel + j) * I + 2 * kk + h]);
  layer.bias.assign(O, 0.0f);
  if (bias) std::copy(bias, bias + O, layer.bias.begin());
  return layer;
}

#ifdef DICE_HAVE_BF16_KERNELS
namespace {

DICE_BF16_TARGET inline __mmask16 lane_mask(int n) {
  return n >= 16 ? __mmask16(0xFFFF) : n <= 0 ? __mmask16(0) : __mmask16((1u << n) - 1);
}

// MR rows × one 32-column panel, as nn.cpp's fp32 microkernel: 2·MR zmm accumulators, each
// vdpbf16ps adding one input pair's two products to 16 outputs.
template <int MR, bool kBf16Out>
DICE_BF16_TARGET void microkernel(void* out_v, int ldo, const uint16_t* in, int ldi,
                                  const uint16_t* panel, int pairs, int col0, int cols,
                                  const PackedLinearBf16& layer, const Epilogue& ep) {
  __m512 acc0[MR], acc1[MR];
#pragma GCC unroll 16
  for (int r = 0; r < MR; ++r) {
    acc0[r] = _mm512_setzero_ps();
    acc1[r] = _mm512_setzero_ps();
  }
  for (int kk = 0; kk < pairs; ++kk) {
    const __m512bh w0 = (__m512bh)_mm512_loadu_si512(panel + kk * 2 * kPanel);
    const __m512bh w1 = (__m512bh)_mm512_loadu_si512(panel + kk * 2 * kPanel + kPanel);
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) {
      uint32_t pair;
      std::memcpy(&pair, in + static_cast<size_t>(r) * ldi + 2 * kk, sizeof pair);
      const __m512bh a = (__m512bh)_mm512_set1_epi32(static_cast<int>(pair));
      acc0[r] = _mm512_dpbf16_ps(acc0[r], a, w0);
      acc1[r] = _mm512_dpbf16_ps(acc1[r], a, w1);
    }
  }
  const __mmask16 m0 = lane_mask(cols), m1 = lane_mask(cols - 16);
  const float* bias = layer.bias.data() + col0;
  const __m512 b0 = _mm512_maskz_loadu_ps(m0, bias), b1 = _mm512_maskz_loadu_ps(m1, bias + 16);
  __m512 s0 = _mm512_set1_ps(1.0f), s1 = s0, t0 = _mm512_setzero_ps(), t1 = t0;
  if (ep.col_scale) {
    s0 = _mm512_maskz_loadu_ps(m0, ep.col_scale + col0);
    s1 = _mm512_maskz_loadu_ps(m1, ep.col_scale + col0 + 16);
  }
  if (ep.col_shift) {
    t0 = _mm512_maskz_loadu_ps(m0, ep.col_shift + col0);
    t1 = _mm512_maskz_loadu_ps(m1, ep.col_shift + col0 + 16);
  }
  // A bf16 row also carries the zero that pads an odd O to a pair: the lane past the last
  // output computes exactly 0 (zero weights, masked-out bias), so it is stored with the rest.
  const int stored = std::min(kPanel, bf16_row_width(layer.O) - col0);
  const __mmask32 m_bf16 = stored >= 32 ? __mmask32(0xFFFFFFFFu) : __mmask32((1u << stored) - 1);
  const __m512 zero = _mm512_setzero_ps();
#pragma GCC unroll 16
  for (int r = 0; r < MR; ++r) {
    __m512 v0 = _mm512_add_ps(acc0[r], b0), v1 = _mm512_add_ps(acc1[r], b1);
    if (ep.col_scale) {
      v0 = _mm512_mul_ps(v0, s0);
      v1 = _mm512_mul_ps(v1, s1);
    }
    if (ep.col_shift) {
      v0 = _mm512_add_ps(v0, t0);
      v1 = _mm512_add_ps(v1, t1);
    }
    if (ep.residual) {
      const float* res = ep.residual + static_cast<size_t>(r) * ep.ldr + col0;
      v0 = _mm512_add_ps(v0, _mm512_maskz_loadu_ps(m0, res));
      v1 = _mm512_add_ps(v1, _mm512_maskz_loadu_ps(m1, res + 16));
    }
    if (ep.relu) {
      v0 = _mm512_max_ps(v0, zero);
      v1 = _mm512_max_ps(v1, zero);
    }
    if constexpr (kBf16Out) {
      uint16_t* o = static_cast<uint16_t*>(out_v) + static_cast<size_t>(r) * ldo + col0;
      _mm512_mask_storeu_epi16(o, m_bf16, (__m512i)_mm512_cvtne2ps_pbh(v1, v0));
    } else {
      float* o = static_cast<float*>(out_v) + static_cast<size_t>(r) * ldo + col0;
      _mm512_mask_storeu_ps(o, m0, v0);
      _mm512_mask_storeu_ps(o + 16, m1, v1);
    }
  }
}

using Kernel = void (*)(void*, int, const uint16_t*, int, const uint16_t*, int, int, int,
                        const PackedLinearBf16&, const Epilogue&);
template <bool kBf16Out, int... MR>
constexpr std::array<Kernel, sizeof...(MR)> make_kernels(std::integer_sequence<int, MR...>) {
  return {&microkernel<MR + 1, kBf16Out>...};
}
constexpr int kRows = 12;
constexpr auto kKernels = make_kernels<false>(std::make_integer_sequence<int, kRows>{});
constexpr auto kKernelsBf16Out = make_kernels<true>(std::make_integer_sequence<int, kRows>{});

template <bool kBf16Out>
void linear_bf16(void* out, size_t out_elem, int ldo, const uint16_t* in, int ldi, int R,
                 const PackedLinearBf16& layer, const Epilogue& ep) {
  if (!bf16_available()) fail("internal: a BF16 kernel was called on a CPU without AVX512-BF16");
  const auto& kernels = kBf16Out ? kKernelsBf16Out : kKernels;
  const int panels = (layer.O + kPanel - 1) / kPanel, pairs = bf16_row_width(layer.I) / 2;
  const size_t panel_size = static_cast<size_t>(pairs) * kPanel * 2;
  for (int r0 = 0; r0 < R; r0 += kRows) {
    const int rows = std::min(kRows, R - r0);
    Epilogue e = ep;
    if (e.residual) e.residual += static_cast<size_t>(r0) * e.ldr;
    char* o = static_cast<char*>(out) + static_cast<size_t>(r0) * ldo * out_elem;
    // Rows outer, panels inner, as in the fp32 path: the input rows stay in L1.
    for (int p = 0; p < panels; ++p) {
      const int col0 = p * kPanel;
      kernels[rows - 1](o, ldo, in + static_cast<size_t>(r0) * ldi, ldi,
                        layer.panels.data() + p * panel_size, pairs, col0,
                        std::min(kPanel, layer.O - col0), layer, e);
    }
  }
}

DICE_BF16_TARGET void to_bf16_rows_avx512(uint16_t* out, int ldo, const float* in, int ldi, int R,
                                          int I) {
  const int W = bf16_row_width(I);
  if (I % 32 == 0 && ldi == I && ldo == I) {  // one flat run of whole vectors (the denoiser's)
    const size_t n = static_cast<size_t>(R) * I;
    for (size_t c = 0; c < n; c += 32)
      _mm512_storeu_si512(out + c, (__m512i)_mm512_cvtne2ps_pbh(_mm512_loadu_ps(in + c + 16),
                                                                _mm512_loadu_ps(in + c)));
    return;
  }
  for (int r = 0; r < R; ++r) {
    const float* src = in + static_cast<size_t>(r) * ldi;
    uint16_t* dst = out + static_cast<size_t>(r) * ldo;
    for (int c = 0; c < W; c += 32) {
      const __m512 lo = _mm512_maskz_loadu_ps(lane_mask(I - c), src + c);
      const __m512 hi = _mm512_maskz_loadu_ps(lane_mask(I - c - 16), src + c + 16);
      const int n = std::min(32, W - c);
      const __mmask32 m = n >= 32 ? __mmask32(0xFFFFFFFFu) : __mmask32((1u << n) - 1);
      _mm512_mask_storeu_epi16(dst + c, m, (__m512i)_mm512_cvtne2ps_pbh(hi, lo));
    }
  }
}

}  // namespace
#endif

void to_bf16_rows(uint16_t* out, int ldo, const float* in, int ldi, int R, int I) {
#ifdef DICE_HAVE_BF16_KERNELS
  if (bf16_available()) return to_bf16_rows_avx512(out, ldo, in, ldi, R, I);
#endif
  for (int r = 0; r < R; ++r) {
    for (int c = 0; c < I; ++c)
      out[static_cast<size_t>(r) * ldo + c] = float_to_bf16(in[static_cast<size_t>(r) * ldi + c]);
    if (I % 2) out[static_cast<size_t>(r) * ldo + I] = 0;
  }
}

void linear_packed_bf16(float* out, int ldo, const uint16_t* in, int ldi, int R,
                        const PackedLinearBf16& layer, const Epilogue& epilogue) {
  if (R <= 0) return;
#ifdef DICE_HAVE_BF16_KERNELS
  linear_bf16<false>(out, sizeof(float), ldo, in, ldi, R, layer, epilogue);
#else
  fail("internal: this build has no BF16 kernels");
#endif
}

void linear_packed_bf16_to_bf16(uint16_t* out, int ldo, const uint16_t* in, int ldi, int R,
                                const PackedLinearBf16& layer, const Epilogue& epilogue) {
  if (R <= 0) return;
#ifdef DICE_HAVE_BF16_KERNELS
  linear_bf16<true>(out, sizeof(uint16_t), ldo, in, ldi, R, layer, epilogue);
#else
  fail("internal: this build has no BF16 kernels");
#endif
}

}  // namespace dice
