// AVX-512 helpers shared by the inference (nn.cpp) and training (nn_backward.cpp) kernels.
// Include only under #ifdef __AVX512F__, after <immintrin.h>.
#pragma once

#include <immintrin.h>

namespace dice::simd {

// In-register transpose of a 16×16 block: r[i] holds row i before, column i after.
inline void transpose16(__m512* r) {
  __m512 t[16];
  for (int i = 0; i < 16; i += 2) {
    t[i] = _mm512_unpacklo_ps(r[i], r[i + 1]);
    t[i + 1] = _mm512_unpackhi_ps(r[i], r[i + 1]);
  }
  for (int i = 0; i < 16; i += 4) {
    const __m512d a = _mm512_castps_pd(t[i]), b = _mm512_castps_pd(t[i + 1]),
                  c = _mm512_castps_pd(t[i + 2]), d = _mm512_castps_pd(t[i + 3]);
    r[i] = _mm512_castpd_ps(_mm512_unpacklo_pd(a, c));
    r[i + 1] = _mm512_castpd_ps(_mm512_unpackhi_pd(a, c));
    r[i + 2] = _mm512_castpd_ps(_mm512_unpacklo_pd(b, d));
    r[i + 3] = _mm512_castpd_ps(_mm512_unpackhi_pd(b, d));
  }
  for (int i = 0; i < 16; i += 8)
    for (int k = 0; k < 4; ++k) {
      t[i + k] = _mm512_shuffle_f32x4(r[i + k], r[i + k + 4], 0x88);
      t[i + k + 4] = _mm512_shuffle_f32x4(r[i + k], r[i + k + 4], 0xdd);
    }
  for (int k = 0; k < 8; ++k) {
    r[k] = _mm512_shuffle_f32x4(t[k], t[k + 8], 0x88);
    r[k + 8] = _mm512_shuffle_f32x4(t[k], t[k + 8], 0xdd);
  }
}

// Lane j of the result is 0 + v[j][0] + v[j][1] + … + v[j][15], added in that order (the order
// of a scalar loop over 16 lane partials, as nn.cpp's sum16 and dot16 take them), for 16
// vectors at once: v is transposed, then its rows are added in sequence. Destroys v.
inline __m512 add_lanes_in_order16(__m512* v) {
  transpose16(v);
  __m512 sum = _mm512_setzero_ps();
#pragma GCC unroll 16
  for (int l = 0; l < 16; ++l) sum = _mm512_add_ps(sum, v[l]);
  return sum;
}

// Lane j of the result is _mm512_reduce_add_ps(v[j]) for 16 vectors at once, bitwise: v is
// transposed, then the lanes are added in the pairs GCC's reduction adds them (halves of 8,
// then 4, then lanes 0 + 2 and 1 + 3, then those two). Destroys v.
inline __m512 reduce_add16(__m512* v) {
  transpose16(v);
  __m512 b[8];
  for (int l = 0; l < 8; ++l) b[l] = _mm512_add_ps(v[l + 8], v[l]);
  __m512 c[4];
  for (int l = 0; l < 4; ++l) c[l] = _mm512_add_ps(b[l + 4], b[l]);
  return _mm512_add_ps(_mm512_add_ps(c[0], c[2]), _mm512_add_ps(c[1], c[3]));
}

// How dot_rows16 adds each row's 16 lane partials: in sequence, or in
// _mm512_reduce_add_ps's pairs.
enum class LaneSum { in_order, reduce_tree };

// out[j] = Σ_d a[d]·rows[j·ld + d] for j < n ≤ 16 (dh a multiple of 16), 16 rows at once: each
// row's 16 lane partials accumulate over the 16-column blocks in order (the first block a
// product), then the lanes are added as kSum says. Bitwise the same as one such dot product
// per row.
template <LaneSum kSum>
inline void dot_rows16(float* out, const float* a, const float* rows, size_t ld, int n, int dh) {
  __m512 acc[16];
  const __m512 a0 = _mm512_loadu_ps(a);
#pragma GCC unroll 16
  for (int j = 0; j < 16; ++j)
    acc[j] = j < n ? _mm512_mul_ps(a0, _mm512_loadu_ps(rows + j * ld)) : _mm512_setzero_ps();
  for (int d = 16; d < dh; d += 16) {
    const __m512 ad = _mm512_loadu_ps(a + d);
#pragma GCC unroll 16
    for (int j = 0; j < 16; ++j)
      if (j < n) acc[j] = _mm512_fmadd_ps(ad, _mm512_loadu_ps(rows + j * ld + d), acc[j]);
  }
  const __m512 sum = kSum == LaneSum::in_order ? add_lanes_in_order16(acc) : reduce_add16(acc);
  _mm512_mask_storeu_ps(out, static_cast<__mmask16>((1u << n) - 1), sum);
}

// y[0, dh) += Σ_j w[j]·rows[j·ld + (0, dh)] for j < n in order, skipping w[j] = 0 (dh a
// multiple of 16): each output takes one fused multiply-add per key, as a loop of y += w·row
// would, while the sums stay in registers, up to 64 columns at a time.
inline void weighted_row_sum(float* y, const float* w, const float* rows, size_t ld, int n,
                             int dh) {
  for (int c0 = 0; c0 < dh; c0 += 64) {
    const int blocks = dh - c0 >= 64 ? 4 : (dh - c0) / 16;
    __m512 acc[4];
    for (int u = 0; u < 4; ++u)
      acc[u] = u < blocks ? _mm512_loadu_ps(y + c0 + 16 * u) : _mm512_setzero_ps();
    for (int j = 0; j < n; ++j) {
      if (w[j] == 0) continue;
      const __m512 wj = _mm512_set1_ps(w[j]);
      const float* x = rows + j * ld + c0;
#pragma GCC unroll 4
      for (int u = 0; u < 4; ++u)
        if (u < blocks) acc[u] = _mm512_fmadd_ps(wj, _mm512_loadu_ps(x + 16 * u), acc[u]);
    }
    for (int u = 0; u < blocks; ++u) _mm512_storeu_ps(y + c0 + 16 * u, acc[u]);
  }
}

// e^x for 16 lanes: x = n·ln2 + r with |r| ≤ ln2/2 (two-part ln2), degree-6 Taylor for e^r,
// then scale by 2^n. Relative error about 2e-7 (within 2 ulp); inputs below −87 give 0. The
// inference softmax (nn.cpp) and the training graphs' (nn_backward.cpp) both use it.
inline __m512 exp512(__m512 x) {
  const __m512 lo = _mm512_set1_ps(-87.0f), hi = _mm512_set1_ps(88.0f);
  const __mmask16 underflow = _mm512_cmp_ps_mask(x, lo, _CMP_LT_OQ);
  x = _mm512_min_ps(_mm512_max_ps(x, lo), hi);
  const __m512 n = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)),
                                        _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693359375f), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(-2.12194440e-4f), r);
  __m512 p = _mm512_set1_ps(1.0f / 720);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 120));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 24));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 6));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(0.5f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  return _mm512_maskz_mov_ps(static_cast<__mmask16>(~underflow), _mm512_scalef_ps(p, n));
}

}  // namespace dice::simd
