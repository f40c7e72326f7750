// Dimension letters as in nn_backward.h: R rows, I in, O out, D width, F hidden, B groups,
// Tq / Tk tokens, h heads, G context groups, C context width.
// GCC 12 flags Eigen's AVX-512 packing (and, in double, its GEMM kernels) as "may be used
// uninitialized", a known false positive (GCC bug 105593); it must be silenced before the
// intrinsic headers are first included.
#ifndef __clang__  // clang has no such warning group and would warn about the pragma
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#pragma GCC diagnostic ignored "-Wuninitialized"  // the same placeholder at -O2 (sanitizer builds)

#include "core/model/nn_backward.h"

#include "core/base/common.h"

#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cmath>
#include <functional>
#include <type_traits>
#include <utility>

#ifdef __AVX512F__
#include <immintrin.h>

#include "core/model/simd.h"
#endif

namespace dice {
namespace grad {

namespace {
thread_local bool t_gemm_bf16 = false;
}
void set_gemm_bf16(bool on) { t_gemm_bf16 = on; }

namespace {
template <typename S>
using RowMat = Eigen::Matrix<S, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
template <typename S>
using Map = Eigen::Map<RowMat<S>>;
template <typename S>
using CMap = Eigen::Map<const RowMat<S>>;
template <typename S>
using RowVec = Eigen::Map<Eigen::Matrix<S, 1, Eigen::Dynamic>>;
template <typename S>
using CRowVec = Eigen::Map<const Eigen::Matrix<S, 1, Eigen::Dynamic>>;
}  // namespace

// ---------------------------------------------------------------- float GEMM

#ifdef __AVX512F__
namespace {
// The C rows a tile writes are often out of the cache (a fresh activation) or lines the other
// thread wrote last (a weight gradient it cleared): asked for before the K loop, they arrive
// while it runs.
template <int MR>
inline void prefetch_tile_rows(float* c, int ldc, int cols) {
#pragma GCC unroll 16
  for (int r = 0; r < MR; ++r) {
    prefetch_for_write(c + static_cast<size_t>(r) * ldc);
    if (cols > 16) prefetch_for_write(c + static_cast<size_t>(r) * ldc + 16);
  }
}

// A tile's MR rows of 32 columns (m0, m1: the columns there are): C = acc (+ bias), or C += that.
template <int MR>
inline void store_tile(float* c, int ldc, const __m512* acc0, const __m512* acc1, __mmask16 m0,
                       __mmask16 m1, const float* bias, bool accumulate) {
  __m512 b0 = _mm512_setzero_ps(), b1 = b0;
  if (bias) {
    b0 = _mm512_maskz_loadu_ps(m0, bias);
    b1 = _mm512_maskz_loadu_ps(m1, bias + 16);
  }
#pragma GCC unroll 16
  for (int r = 0; r < MR; ++r) {
    float* o = c + static_cast<size_t>(r) * ldc;
    __m512 v0 = acc0[r], v1 = acc1[r];
    if (bias) {
      v0 = _mm512_add_ps(v0, b0);
      v1 = _mm512_add_ps(v1, b1);
    }
    if (accumulate) {
      v0 = _mm512_add_ps(_mm512_maskz_loadu_ps(m0, o), v0);
      v1 = _mm512_add_ps(_mm512_maskz_loadu_ps(m1, o + 16), v1);
    }
    _mm512_mask_storeu_ps(o, m0, v0);
    _mm512_mask_storeu_ps(o + 16, m1, v1);
  }
}

// The training GEMMs in float: C[m×n] (row stride ldc) = or += Σ_k A(m, k)·B(k, n), with
// A(m, k) = a[m·a_rs + k·a_ks] (so Aᵀ is the same kernel with the strides swapped) and B row-major
// (ldb). One register tile is MR rows × 32 columns (2·MR zmm accumulators, as in core/model/nn.cpp)
// and each sum runs over k in index order, so every output is the same whatever the tile, the
// row count or where the buffers sit: a resumed run repeats an uninterrupted one bit for bit.
// kUnitRows: a_rs = 1 known at compile time (A read down its columns, the weight gradients), so
// the 12 broadcasts take immediate offsets instead of 12 index registers.
template <int MR, bool kUnitRows = false>
inline void gemm_tile(float* c, int ldc, const float* a, size_t a_rs, size_t a_ks, const float* b,
                      int ldb, int K, int cols, const float* bias, bool accumulate) {
  if constexpr (kUnitRows) a_rs = 1;
  prefetch_tile_rows<MR>(c, ldc, cols);
  __m512 acc0[MR], acc1[MR];
#pragma GCC unroll 16
  for (int r = 0; r < MR; ++r) {
    acc0[r] = _mm512_setzero_ps();
    acc1[r] = _mm512_setzero_ps();
  }
  const __mmask16 m0 = cols >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << cols) - 1);
  const __mmask16 m1 = cols >= 32   ? __mmask16(0xFFFF)
                       : cols <= 16 ? __mmask16(0)
                                    : __mmask16((1u << (cols - 16)) - 1);
  for (int k = 0; k < K; ++k) {
    const float* bk = b + static_cast<size_t>(k) * ldb;
    const __m512 w0 = _mm512_maskz_loadu_ps(m0, bk);
    const __m512 w1 = _mm512_maskz_loadu_ps(m1, bk + 16);
    const float* ak = a + static_cast<size_t>(k) * a_ks;
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) {
      const __m512 x = _mm512_set1_ps(ak[r * a_rs]);
      acc0[r] = _mm512_fmadd_ps(x, w0, acc0[r]);
      acc1[r] = _mm512_fmadd_ps(x, w1, acc1[r]);
    }
  }
  store_tile<MR>(c, ldc, acc0, acc1, m0, m1, bias, accumulate);
}

using GemmTile = void (*)(float*, int, const float*, size_t, size_t, const float*, int, int, int,
                          const float*, bool);
template <bool kUnitRows, int... MR>
constexpr std::array<GemmTile, sizeof...(MR)> make_tiles(std::integer_sequence<int, MR...>) {
  return {&gemm_tile<MR + 1, kUnitRows>...};
}
constexpr int kTileRows = 12, kTileCols = 32;
constexpr auto kTiles = make_tiles<false>(std::make_integer_sequence<int, kTileRows>{});
constexpr auto kTilesUnitRows = make_tiles<true>(std::make_integer_sequence<int, kTileRows>{});

// K runs in chunks of kDepth, each added into C: a chunk of B (kDepth rows) stays in L2 while
// every row block reuses it. Without the chunks a weight gradient over thousands of rows (the
// neighbour tokens) streams all of B from memory once per row block. The chunk size is a
// constant, so the sum order still depends on nothing but K.
constexpr int kDepth = 256;

// Copies B(k0 + k, n0 + j) = w[(n0 + j)·ldw + k0 + k] (k < depth, j < cols ≤ 32) into a 32-column
// panel: B is a row-major weight read transposed, 16×16 blocks through registers.
void pack_transposed_panel(float* panel, const float* w, int ldw, int k0, int depth, int n0,
                           int cols) {
  for (int k = 0; k < depth; k += 16) {
    const int kk = std::min(16, depth - k);
    const __mmask16 along_k = static_cast<__mmask16>((1u << kk) - 1);
    for (int h = 0; h < 2; ++h) {
      const int n = std::min(16, cols - 16 * h);
      __m512 r[16];
#pragma GCC unroll 16
      for (int j = 0; j < 16; ++j) {
        const float* src = w + static_cast<size_t>(n0 + 16 * h + j) * ldw + k0 + k;
        // Four lines ahead on each of the 32 rows: the hardware does not follow that many
        // streams, and inside a training step the weights come from beyond L2.
        if (j < n && k + 64 < depth) __builtin_prefetch(src + 64, 0, 3);
        r[j] = j < n ? _mm512_maskz_loadu_ps(along_k, src) : _mm512_setzero_ps();
      }
      simd::transpose16(r);
      for (int q = 0; q < kk; ++q) _mm512_storeu_ps(panel + (k + q) * kTileCols + 16 * h, r[q]);
    }
  }
}

// b_is_weight: B(k, n) = b[n·ldb + k], a row-major [N, K] weight read transposed (the forward's
// x·Wᵀ), packed straight from the weight; otherwise B is row-major [K, N] with row stride ldb.
void gemm_f32(float* c, int ldc, const float* a, size_t a_rs, size_t a_ks, const float* b, int ldb,
              int M, int N, int K, const float* bias, bool accumulate, bool b_is_weight = false) {
  // Each chunk of B is first copied into contiguous 32-column panels: the tile then streams one
  // panel instead of striding across the rows of all of B. At the training shapes, with the
  // caches cold as they are inside a training step, 1.2-1.6× (the weight gradients most).
  const bool pack = N > kTileCols || b_is_weight;
  thread_local std::vector<float> panels;
  for (int k0 = 0; k0 < K || k0 == 0; k0 += kDepth) {
    const int depth = std::min(kDepth, K - k0);
    const float* ak = a + static_cast<size_t>(k0) * a_ks;
    const float* bk = b + static_cast<size_t>(k0) * ldb;
    const bool add = accumulate || k0 > 0;
    const float* chunk_bias = k0 == 0 ? bias : nullptr;
    if (pack) {
      const int count = (N + kTileCols - 1) / kTileCols;
      float* out = ensure(panels, static_cast<size_t>(count) * depth * kTileCols);
      if (b_is_weight) {
        for (int p = 0; p < count; ++p)
          pack_transposed_panel(out + static_cast<size_t>(p) * depth * kTileCols, b, ldb, k0, depth,
                                p * kTileCols, std::min(kTileCols, N - p * kTileCols));
      } else {
        // Row by row across all panels: B's rows are read front to back, which the hardware
        // prefetcher follows (inside a training step they come from beyond L2); panel by panel,
        // 128 bytes per row at a stride, it did not.
        const int full = N / kTileCols, rest = N - full * kTileCols;
        const __mmask16 m0 = rest >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << rest) - 1);
        const __mmask16 m1 = rest <= 16 ? __mmask16(0) : __mmask16((1u << (rest - 16)) - 1);
        for (int k = 0; k < depth; ++k) {
          const float* row = bk + static_cast<size_t>(k) * ldb;
          float* dst = out + k * kTileCols;
          for (int p = 0; p < full;
               ++p, row += kTileCols, dst += static_cast<size_t>(depth) * kTileCols) {
            _mm512_storeu_ps(dst, _mm512_loadu_ps(row));
            _mm512_storeu_ps(dst + 16, _mm512_loadu_ps(row + 16));
          }
          if (rest > 0) {
            _mm512_storeu_ps(dst, _mm512_maskz_loadu_ps(m0, row));
            _mm512_storeu_ps(dst + 16, _mm512_maskz_loadu_ps(m1, row + 16));
          }
        }
      }
    }
    // Row blocks outer: a block's A rows stay in L1 while the B chunk streams from L2.
    for (int m0 = 0; m0 < M; m0 += kTileRows) {
      const int rows = std::min(kTileRows, M - m0);
      // The next block's A rows (row-major A), asked for while this block runs: inside a
      // training step they are activations last written long before, out of the caches.
      if (a_rs != 1)
        for (int r = m0 + kTileRows; r < std::min(M, m0 + 2 * kTileRows); ++r)
          for (int k = 0; k < depth; k += 16) __builtin_prefetch(ak + r * a_rs + k * a_ks, 0, 3);
      for (int n0 = 0; n0 < N; n0 += kTileCols) {
        const float* bt = pack ? panels.data() + static_cast<size_t>(n0) * depth : bk + n0;
        (a_rs == 1 ? kTilesUnitRows : kTiles)[rows - 1](
            c + static_cast<size_t>(m0) * ldc + n0, ldc, ak + m0 * a_rs, a_rs, a_ks, bt,
            pack ? kTileCols : ldb, depth, std::min(kTileCols, N - n0),
            chunk_bias ? chunk_bias + n0 : nullptr, add);
      }
    }
  }
}

// ---------------------------------------------------------------- bf16 GEMM (opt-in)

#if defined(__x86_64__) && defined(__GNUC__)
#define DICE_TRAIN_BF16 1
// Only these functions are compiled for AVX512-BF16, as in nn_bf16.cpp: they run only where
// bf16_available() said so.
#define DICE_BF16_TARGET __attribute__((target("avx512f,avx512bw,avx512bf16")))

// The same product as gemm_f32 with A and B rounded to bfloat16 (round to nearest even) and
// every product pair accumulated in float by vdpbf16ps. k runs in pairs (2kp, 2kp + 1) inside
// the kDepth chunks, a zero padding an odd count; the sums still depend on nothing but K.
// Panels hold 32-bit words, each one k pair (low half the even k) of one column.
DICE_BF16_TARGET inline __m512i interleave_bf16(__m512 even, __m512 odd) {
  const __m512i idx = _mm512_set_epi16(31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8,
                                       23, 7, 22, 6, 21, 5, 20, 4, 19, 3, 18, 2, 17, 1, 16, 0);
  return _mm512_permutexvar_epi16(idx, (__m512i)_mm512_cvtne2ps_pbh(odd, even));
}

DICE_BF16_TARGET inline __mmask16 mask16(int n) {
  return n >= 16 ? __mmask16(0xFFFF) : n <= 0 ? __mmask16(0) : __mmask16((1u << n) - 1);
}

template <int MR>
DICE_BF16_TARGET void gemm_tile_bf16(float* c, int ldc, const uint32_t* a, int a_rs, int a_ks,
                                     const uint32_t* panel, int pairs, int cols, const float* bias,
                                     bool accumulate) {
  prefetch_tile_rows<MR>(c, ldc, cols);
  __m512 acc0[MR], acc1[MR];
#pragma GCC unroll 16
  for (int r = 0; r < MR; ++r) {
    acc0[r] = _mm512_setzero_ps();
    acc1[r] = _mm512_setzero_ps();
  }
  for (int kp = 0; kp < pairs; ++kp) {
    const __m512bh w0 = (__m512bh)_mm512_loadu_si512(panel + kp * kTileCols);
    const __m512bh w1 = (__m512bh)_mm512_loadu_si512(panel + kp * kTileCols + 16);
    const uint32_t* ak = a + static_cast<size_t>(kp) * a_ks;
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) {
      const __m512bh x = (__m512bh)_mm512_set1_epi32(static_cast<int>(ak[r * a_rs]));
      acc0[r] = _mm512_dpbf16_ps(acc0[r], x, w0);
      acc1[r] = _mm512_dpbf16_ps(acc1[r], x, w1);
    }
  }
  store_tile<MR>(c, ldc, acc0, acc1, mask16(cols), mask16(cols - 16), bias, accumulate);
}

using GemmTileBf16 = void (*)(float*, int, const uint32_t*, int, int, const uint32_t*, int, int,
                              const float*, bool);
template <int... MR>
constexpr std::array<GemmTileBf16, sizeof...(MR)> make_tiles_bf16(
    std::integer_sequence<int, MR...>) {
  return {&gemm_tile_bf16<MR + 1>...};
}
constexpr auto kTilesBf16 = make_tiles_bf16(std::make_integer_sequence<int, kTileRows>{});

// Row-major weight [N, K] read transposed: panel word (kp, j) = (w[n0 + j][k0 + 2kp], … + 1).
DICE_BF16_TARGET void pack_weight_panel_bf16(uint32_t* panel, const float* w, int ldw, int k0,
                                             int depth, int n0, int cols) {
  for (int k = 0; k < depth; k += 32) {
    const int kk = std::min(32, depth - k), pairs = (kk + 1) / 2;
    const __mmask16 lo = mask16(kk), hi = mask16(kk - 16);
    for (int h = 0; h < 2; ++h) {
      const int n = std::min(16, cols - 16 * h);
      __m512 r[16];
#pragma GCC unroll 16
      for (int j = 0; j < 16; ++j) {
        if (j < n) {
          const float* src = w + static_cast<size_t>(n0 + 16 * h + j) * ldw + k0 + k;
          if (k + 96 < depth) __builtin_prefetch(src + 64, 0, 3);
          r[j] = (__m512)_mm512_cvtne2ps_pbh(_mm512_maskz_loadu_ps(hi, src + 16),
                                             _mm512_maskz_loadu_ps(lo, src));
        } else {
          r[j] = _mm512_setzero_ps();
        }
      }
      simd::transpose16(r);
      for (int q = 0; q < pairs; ++q)
        _mm512_storeu_ps(reinterpret_cast<float*>(panel + (k / 2 + q) * kTileCols + 16 * h), r[q]);
    }
  }
}

DICE_BF16_TARGET void gemm_bf16(float* c, int ldc, const float* a, size_t a_rs, size_t a_ks,
                                const float* b, int ldb, int M, int N, int K, const float* bias,
                                bool accumulate, bool b_is_weight) {
  thread_local std::vector<uint32_t> panels, apack;
  const int count = (N + kTileCols - 1) / kTileCols;
  for (int k0 = 0; k0 < K || k0 == 0; k0 += kDepth) {
    const int depth = std::min(kDepth, K - k0), pairs = (depth + 1) / 2;
    const float* ak = a + static_cast<size_t>(k0) * a_ks;
    const float* bk = b + static_cast<size_t>(k0) * ldb;
    const bool add = accumulate || k0 > 0;
    const float* chunk_bias = k0 == 0 ? bias : nullptr;
    const size_t panel_words = static_cast<size_t>(pairs) * kTileCols;
    uint32_t* out = ensure(panels, std::max<size_t>(1, count * panel_words));
    if (b_is_weight) {
      for (int p = 0; p < count; ++p)
        pack_weight_panel_bf16(out + p * panel_words, b, ldb, k0, depth, p * kTileCols,
                               std::min(kTileCols, N - p * kTileCols));
    } else {
      for (int kp = 0; kp < pairs; ++kp) {
        const float* even = bk + static_cast<size_t>(2 * kp) * ldb;
        const float* odd = 2 * kp + 1 < depth ? even + ldb : nullptr;
        // The pair two ahead is asked for now: inside a step B's rows come from beyond L2.
        const bool ahead = 2 * kp + 5 < depth;
        for (int n0 = 0; n0 < count * kTileCols; n0 += 16) {
          const __mmask16 m = mask16(N - n0);
          if (ahead && n0 < N) {
            __builtin_prefetch(even + 4 * static_cast<size_t>(ldb) + n0, 0, 3);
            __builtin_prefetch(even + 5 * static_cast<size_t>(ldb) + n0, 0, 3);
          }
          const __m512 e = _mm512_maskz_loadu_ps(m, even + n0);
          const __m512 o = odd ? _mm512_maskz_loadu_ps(m, odd + n0) : _mm512_setzero_ps();
          _mm512_storeu_si512(
              out + (n0 / kTileCols) * panel_words + kp * kTileCols + n0 % kTileCols,
              interleave_bf16(e, o));
        }
      }
    }
    // A, one row block at a time (it stays in L1 for all the panels): rows of pair words.
    uint32_t* ap = ensure(apack, static_cast<size_t>(kTileRows) * pairs);
    for (int m0 = 0; m0 < M; m0 += kTileRows) {
      const int rows = std::min(kTileRows, M - m0);
      int w_rs, w_ks;
      if (a_ks == 1) {  // row-major A: each row's k run converts in order
        w_rs = pairs, w_ks = 1;
        for (int r = 0; r < rows; ++r) {
          const float* src = ak + static_cast<size_t>(m0 + r) * a_rs;
          for (int k = 0; k < depth; k += 32) {
            const __mmask16 lo = mask16(depth - k), hi = mask16(depth - k - 16);
            const __m512i v = (__m512i)_mm512_cvtne2ps_pbh(_mm512_maskz_loadu_ps(hi, src + k + 16),
                                                           _mm512_maskz_loadu_ps(lo, src + k));
            _mm512_mask_storeu_epi32(ap + static_cast<size_t>(r) * pairs + k / 2,
                                     mask16((depth - k + 1) / 2), v);
          }
        }
      } else {  // a_rs = 1, A read down its columns: k pairs are two rows of a
        w_rs = 1, w_ks = kTileRows;
        const __mmask16 m = mask16(rows);
        for (int kp = 0; kp < pairs; ++kp) {
          const float* even = ak + static_cast<size_t>(2 * kp) * a_ks + m0;
          const __m512 e = _mm512_maskz_loadu_ps(m, even);
          const __m512 o =
              2 * kp + 1 < depth ? _mm512_maskz_loadu_ps(m, even + a_ks) : _mm512_setzero_ps();
          // Words 0 … 11 of the interleave: a 12-row block's pairs (the store stays in the row).
          _mm512_mask_storeu_epi32(ap + kp * kTileRows, mask16(kTileRows), interleave_bf16(e, o));
        }
      }
      for (int n0 = 0; n0 < N; n0 += kTileCols)
        kTilesBf16[rows - 1](c + static_cast<size_t>(m0) * ldc + n0, ldc, ap, w_rs, w_ks,
                             out + (n0 / kTileCols) * panel_words, pairs,
                             std::min(kTileCols, N - n0), chunk_bias ? chunk_bias + n0 : nullptr,
                             add);
    }
  }
}
#endif

// Every training GEMM: the float kernels, or the bf16 ones where the graph asked for them.
void gemm_train(float* c, int ldc, const float* a, size_t a_rs, size_t a_ks, const float* b,
                int ldb, int M, int N, int K, const float* bias, bool accumulate,
                bool b_is_weight = false) {
#ifdef DICE_TRAIN_BF16
  if (t_gemm_bf16 && (a_ks == 1 || a_rs == 1)) {  // (every training GEMM is one of the two)
    gemm_bf16(c, ldc, a, a_rs, a_ks, b, ldb, M, N, K, bias, accumulate, b_is_weight);
    return;
  }
#endif
  gemm_f32(c, ldc, a, a_rs, a_ks, b, ldb, M, N, K, bias, accumulate, b_is_weight);
}

}  // namespace
#endif

// ---------------------------------------------------------------- linear

template <typename S>
void linear_forward(S* out, const S* in, const S* weight, const S* bias, int R, int I, int O) {
  if (R == 0) return;
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>) {
    gemm_train(out, O, in, I, 1, weight, I, R, O, I, bias, false, true);
    return;
  }
#endif
  Map<S> y(out, R, O);
  y.noalias() = CMap<S>(in, R, I) * CMap<S>(weight, O, I).transpose();
  if (bias) y.rowwise() += CRowVec<S>(bias, O);
}

template <typename S>
void linear_backward(S* din, S* dweight, S* dbias, const S* dout, const S* in, const S* weight,
                     int R, int I, int O) {
  if (R == 0) return;
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>) {
    // din[R×I] += dout[R×O]·W[O×I]; dweight[O×I] += doutᵀ·in (A = dout read down its columns).
    if (din) gemm_train(din, I, dout, O, 1, weight, I, R, I, O, nullptr, true);
    if (dweight) gemm_train(dweight, I, dout, 1, O, in, I, O, I, R, nullptr, true);
  } else
#endif
  {
    CMap<S> dy(dout, R, O);
    if (din) Map<S>(din, R, I).noalias() += dy * CMap<S>(weight, O, I);
    if (dweight) Map<S>(dweight, O, I).noalias() += dy.transpose() * CMap<S>(in, R, I);
  }
  // An explicit row loop: Eigen's vectorised column sum peels by buffer alignment, so its
  // rounding would change with where the workspace happens to sit (and a resumed run would
  // drift from an uninterrupted one).
  if (dbias)
    for (int r = 0; r < R; ++r) {
      const S* row = dout + static_cast<size_t>(r) * O;
      for (int o = 0; o < O; ++o) dbias[o] += row[o];
    }
}

// ---------------------------------------------------------------- layernorm

namespace {
#ifdef __AVX512F__
// Float rows whose width is a multiple of 16, 16 lanes at a time; each row's sums are lane
// partials reduced in one fixed order, so a row's result depends on nothing but the row.
void layernorm_forward_avx512(float* out, float* mean, float* rstd, const float* in,
                              const float* gamma, const float* beta, int R, int D) {
  for (int r = 0; r < R; ++r) {
    const float* x = in + static_cast<size_t>(r) * D;
    float* y = out + static_cast<size_t>(r) * D;
    __m512 acc = _mm512_setzero_ps();
    for (int d = 0; d < D; d += 16) acc = _mm512_add_ps(acc, _mm512_loadu_ps(x + d));
    const float mu = _mm512_reduce_add_ps(acc) / D;
    const __m512 vmu = _mm512_set1_ps(mu);
    acc = _mm512_setzero_ps();
    for (int d = 0; d < D; d += 16) {
      const __m512 c = _mm512_sub_ps(_mm512_loadu_ps(x + d), vmu);
      acc = _mm512_fmadd_ps(c, c, acc);
    }
    const float rs = 1.0f / std::sqrt(_mm512_reduce_add_ps(acc) / D + 1e-5f);
    const __m512 vrs = _mm512_set1_ps(rs);
    for (int d = 0; d < D; d += 16) {
      const __m512 n = _mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(x + d), vmu), vrs);
      _mm512_storeu_ps(y + d, _mm512_fmadd_ps(n, _mm512_loadu_ps(gamma + d), _mm512_loadu_ps(beta + d)));
    }
    if (mean) mean[r] = mu;
    if (rstd) rstd[r] = rs;
  }
}

void layernorm_backward_avx512(float* din, float* dgamma, float* dbeta, const float* dout,
                               const float* in, const float* mean, const float* rstd,
                               const float* gamma, int R, int D) {
  for (int r = 0; r < R; ++r) {
    const float* x = in + static_cast<size_t>(r) * D;
    const float* dy = dout + static_cast<size_t>(r) * D;
    const __m512 vmu = _mm512_set1_ps(mean[r]), vrs = _mm512_set1_ps(rstd[r]);
    __m512 sg = _mm512_setzero_ps(), sgn = _mm512_setzero_ps();
    for (int d = 0; d < D; d += 16) {
      const __m512 n = _mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(x + d), vmu), vrs);
      const __m512 dyd = _mm512_loadu_ps(dy + d);
      const __m512 g = _mm512_mul_ps(dyd, _mm512_loadu_ps(gamma + d));
      sg = _mm512_add_ps(sg, g);
      sgn = _mm512_fmadd_ps(g, n, sgn);
      if (dgamma) _mm512_storeu_ps(dgamma + d, _mm512_fmadd_ps(dyd, n, _mm512_loadu_ps(dgamma + d)));
      if (dbeta) _mm512_storeu_ps(dbeta + d, _mm512_add_ps(_mm512_loadu_ps(dbeta + d), dyd));
    }
    if (!din) continue;
    const __m512 mg = _mm512_set1_ps(_mm512_reduce_add_ps(sg) / D);
    const __m512 mgn = _mm512_set1_ps(_mm512_reduce_add_ps(sgn) / D);
    float* dx = din + static_cast<size_t>(r) * D;
    for (int d = 0; d < D; d += 16) {
      const __m512 n = _mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(x + d), vmu), vrs);
      const __m512 g = _mm512_mul_ps(_mm512_loadu_ps(dy + d), _mm512_loadu_ps(gamma + d));
      const __m512 t = _mm512_sub_ps(_mm512_sub_ps(g, mg), _mm512_mul_ps(n, mgn));
      _mm512_storeu_ps(dx + d, _mm512_fmadd_ps(vrs, t, _mm512_loadu_ps(dx + d)));
    }
  }
}
#endif
}  // namespace

template <typename S>
void layernorm_forward(S* out, S* mean, S* rstd, const S* in, const S* gamma, const S* beta, int R,
                       int D) {
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>)
    if (D % 16 == 0) return layernorm_forward_avx512(out, mean, rstd, in, gamma, beta, R, D);
#endif
  for (int r = 0; r < R; ++r) {
    const S* x = in + static_cast<size_t>(r) * D;
    S* y = out + static_cast<size_t>(r) * D;
    S sum = 0;
    for (int d = 0; d < D; ++d) sum += x[d];
    const S mu = sum / D;
    S var = 0;
    for (int d = 0; d < D; ++d) var += (x[d] - mu) * (x[d] - mu);
    const S rs = S(1) / std::sqrt(var / D + S(1e-5));
    for (int d = 0; d < D; ++d) y[d] = (x[d] - mu) * rs * gamma[d] + beta[d];
    mean[r] = mu;
    rstd[r] = rs;
  }
}

template <typename S>
void layernorm_backward(S* din, S* dgamma, S* dbeta, const S* dout, const S* in, const S* mean,
                        const S* rstd, const S* gamma, int R, int D) {
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>)
    if (D % 16 == 0)
      return layernorm_backward_avx512(din, dgamma, dbeta, dout, in, mean, rstd, gamma, R, D);
#endif
  for (int r = 0; r < R; ++r) {
    const S* x = in + static_cast<size_t>(r) * D;
    const S* dy = dout + static_cast<size_t>(r) * D;
    const S mu = mean[r], rs = rstd[r];
    // With n = (x − μ)·rstd and g = dy·γ: dx = rstd·(g − mean(g) − n·mean(g·n)).
    S mean_g = 0, mean_gn = 0;
    for (int d = 0; d < D; ++d) {
      const S n = (x[d] - mu) * rs, g = dy[d] * gamma[d];
      mean_g += g;
      mean_gn += g * n;
      if (dgamma) dgamma[d] += dy[d] * n;
      if (dbeta) dbeta[d] += dy[d];
    }
    mean_g /= D;
    mean_gn /= D;
    if (!din) continue;
    S* dx = din + static_cast<size_t>(r) * D;
    for (int d = 0; d < D; ++d) {
      const S n = (x[d] - mu) * rs;
      dx[d] += rs * (dy[d] * gamma[d] - mean_g - n * mean_gn);
    }
  }
}

// ---------------------------------------------------------------- relu, dropout

template <typename S>
void relu_forward(S* out, const S* in, size_t n) {
  for (size_t i = 0; i < n; ++i) out[i] = in[i] > 0 ? in[i] : S(0);
}

template <typename S>
void relu_backward(S* din, const S* dout, const S* out, size_t n) {
  for (size_t i = 0; i < n; ++i)
    if (out[i] > 0) din[i] += dout[i];
}

void dropout_mask(uint8_t* keep, size_t n, double p, Rng& rng) {
  size_t i = 0;
#if defined(__AVX512F__) && defined(__AVX512DQ__) && defined(__AVX512BW__) && defined(__AVX512VL__)
  // Eight draws at a time, the very values rng.uniform() would return one by one (the Rng is a
  // counter: draw j hashes state + (j + 1)·γ), compared with p in the same double arithmetic.
  constexpr uint64_t kGamma = 0x9E3779B97F4A7C15ull;
  const __m512i step = _mm512_set1_epi64(static_cast<long long>(8 * kGamma));
  const __m512i gamma = _mm512_set1_epi64(static_cast<long long>(kGamma));
  const __m512i c1 = _mm512_set1_epi64(static_cast<long long>(0xBF58476D1CE4E5B9ull));
  const __m512i c2 = _mm512_set1_epi64(static_cast<long long>(0x94D049BB133111EBull));
  const __m512d half = _mm512_set1_pd(0.5), unit = _mm512_set1_pd(1.0 / 9007199254740992.0);
  const __m512d vp = _mm512_set1_pd(p);
  const __m128i one = _mm_set1_epi8(1);
  __m512i counter = _mm512_add_epi64(
      _mm512_set1_epi64(static_cast<long long>(rng.state)),
      _mm512_mullo_epi64(_mm512_setr_epi64(1, 2, 3, 4, 5, 6, 7, 8), gamma));
  for (; i + 8 <= n; i += 8) {
    __m512i z = _mm512_add_epi64(counter, gamma);  // splitmix64's own first step
    z = _mm512_mullo_epi64(_mm512_xor_si512(z, _mm512_srli_epi64(z, 30)), c1);
    z = _mm512_mullo_epi64(_mm512_xor_si512(z, _mm512_srli_epi64(z, 27)), c2);
    z = _mm512_xor_si512(z, _mm512_srli_epi64(z, 31));
    const __m512d u =
        _mm512_mul_pd(_mm512_add_pd(_mm512_cvtepu64_pd(_mm512_srli_epi64(z, 11)), half), unit);
    const __mmask8 kept = _mm512_cmp_pd_mask(u, vp, _CMP_GE_OQ);
    _mm_storel_epi64(reinterpret_cast<__m128i*>(keep + i), _mm_maskz_mov_epi8(kept, one));
    counter = _mm512_add_epi64(counter, step);
  }
  rng.state += static_cast<uint64_t>(i) * kGamma;
#endif
  for (; i < n; ++i) keep[i] = rng.uniform() >= p;
}

template <typename S>
void dropout_apply(S* out, const S* in, const uint8_t* keep, size_t n, double p) {
  if (!keep) {
    if (out != in) std::copy(in, in + n, out);
    return;
  }
  const S scale = static_cast<S>(1.0 / (1.0 - p));
  for (size_t i = 0; i < n; ++i) out[i] = keep[i] ? in[i] * scale : S(0);
}

template <typename S>
void dropout_backward(S* din, const S* dout, const uint8_t* keep, size_t n, double p) {
  if (!keep) {
    for (size_t i = 0; i < n; ++i) din[i] += dout[i];
    return;
  }
  const S scale = static_cast<S>(1.0 / (1.0 - p));
  for (size_t i = 0; i < n; ++i)
    if (keep[i]) din[i] += dout[i] * scale;
}

// ---------------------------------------------------------------- softmax cross-entropy

template <typename S>
double softmax_cross_entropy_forward(S* probs, const S* logits, const S* target, int G, int C) {
  double loss = 0;
  for (int g = 0; g < G; ++g) {
    const S* z = logits + static_cast<size_t>(g) * C;
    const S* t = target + static_cast<size_t>(g) * C;
    S* pr = probs + static_cast<size_t>(g) * C;
    S mx = z[0];
    for (int c = 1; c < C; ++c) mx = std::max(mx, z[c]);
    S sum = 0;
    for (int c = 0; c < C; ++c) sum += std::exp(z[c] - mx);
    const S log_sum = std::log(sum);
    for (int c = 0; c < C; ++c) {
      const S log_p = z[c] - mx - log_sum;
      pr[c] = std::exp(log_p);
      // log_p is finite even where the probability underflows, so 0·log 0 never appears.
      loss -= static_cast<double>(t[c]) * static_cast<double>(log_p);
    }
  }
  return loss;
}

template <typename S>
void softmax_cross_entropy_backward(S* dlogits, const S* probs, const S* target, double dloss,
                                    int G, int C) {
  for (int g = 0; g < G; ++g) {
    const S* pr = probs + static_cast<size_t>(g) * C;
    const S* t = target + static_cast<size_t>(g) * C;
    S* dz = dlogits + static_cast<size_t>(g) * C;
    S mass = 0;
    for (int c = 0; c < C; ++c) mass += t[c];
    for (int c = 0; c < C; ++c) dz[c] += static_cast<S>(dloss) * (mass * pr[c] - t[c]);
  }
}

// ---------------------------------------------------------------- pairwise ranking

namespace {
// log(1 + e^x) without overflow for large x or cancellation for very negative x.
inline double softplus(double x) { return std::max(x, 0.0) + std::log1p(std::exp(-std::abs(x))); }
inline double sigmoid(double x) {
  return x >= 0 ? 1.0 / (1.0 + std::exp(-x)) : std::exp(x) / (1.0 + std::exp(x));
}
int64_t ordered_pairs(const double* psi, int C) {
  int64_t n = 0;
  for (int j = 0; j < C; ++j)
    for (int k = 0; k < C; ++k) n += psi[j] < psi[k];
  return n;
}
}  // namespace

template <typename S>
double pairwise_rank_forward(const S* scores, const S* psi, int G, int C) {
  double total = 0;
  std::vector<double> q(C);
  for (int g = 0; g < G; ++g) {
    const S* s = scores + static_cast<size_t>(g) * C;
    for (int c = 0; c < C; ++c) q[c] = static_cast<double>(psi[static_cast<size_t>(g) * C + c]);
    const int64_t pairs = ordered_pairs(q.data(), C);
    if (pairs == 0) continue;
    double sum = 0;
    for (int j = 0; j < C; ++j)
      for (int k = 0; k < C; ++k)
        if (q[j] < q[k]) sum += softplus(-(static_cast<double>(s[j]) - static_cast<double>(s[k])));
    total += sum / static_cast<double>(pairs);
  }
  return total;
}

template <typename S>
void pairwise_rank_backward(S* dscores, const S* scores, const S* psi, double dloss, int G, int C) {
  std::vector<double> q(C), d(C);
  for (int g = 0; g < G; ++g) {
    const S* s = scores + static_cast<size_t>(g) * C;
    for (int c = 0; c < C; ++c) q[c] = static_cast<double>(psi[static_cast<size_t>(g) * C + c]);
    const int64_t pairs = ordered_pairs(q.data(), C);
    if (pairs == 0) continue;
    std::fill(d.begin(), d.end(), 0.0);
    for (int j = 0; j < C; ++j)
      for (int k = 0; k < C; ++k)
        if (q[j] < q[k]) {
          // d softplus(−(s_j − s_k)) / d s_j = −σ(s_k − s_j), and the opposite for s_k.
          const double w = sigmoid(static_cast<double>(s[k]) - static_cast<double>(s[j]));
          d[j] -= w;
          d[k] += w;
        }
    const double scale = dloss / static_cast<double>(pairs);
    S* ds = dscores + static_cast<size_t>(g) * C;
    for (int c = 0; c < C; ++c) ds[c] += static_cast<S>(scale * d[c]);
  }
}

// ---------------------------------------------------------------- attention

namespace {
// Where group b's keys and its softmax rows sit: Tk keys each, or rows [begin[b], begin[b + 1])
// of the keys when begin is given (ragged groups, no padding). Either way the probabilities of
// group b start at first(b)·h·Tq and hold h·Tq rows of count(b).
struct KeyGroups {
  const int* begin;
  int Tk;
  size_t first(int b) const {
    return begin ? static_cast<size_t>(begin[b]) : static_cast<size_t>(b) * Tk;
  }
  int count(int b) const { return begin ? begin[b + 1] - begin[b] : Tk; }
};

// The head-width inner loops: Σ a·b and y += w·x. In float with a head width that is a multiple
// of 16 they run 16 lanes wide (the dot's lanes then summed by one reduction, a fixed order);
// otherwise, and in the double twins, one element at a time.
template <typename S>
inline S head_dot(const S* a, const S* b, int dh) {
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>)
    if (dh % 16 == 0) {
      __m512 acc = _mm512_mul_ps(_mm512_loadu_ps(a), _mm512_loadu_ps(b));
      for (int d = 16; d < dh; d += 16)
        acc = _mm512_fmadd_ps(_mm512_loadu_ps(a + d), _mm512_loadu_ps(b + d), acc);
      return _mm512_reduce_add_ps(acc);
    }
#endif
  S s = 0;
  for (int d = 0; d < dh; ++d) s += a[d] * b[d];
  return s;
}

template <typename S>
inline void head_axpy(S* y, S w, const S* x, int dh) {
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>)
    if (dh % 16 == 0) {
      const __m512 ww = _mm512_set1_ps(w);
      for (int d = 0; d < dh; d += 16)
        _mm512_storeu_ps(y + d, _mm512_fmadd_ps(ww, _mm512_loadu_ps(x + d), _mm512_loadu_ps(y + d)));
      return;
    }
#endif
  for (int d = 0; d < dh; ++d) y[d] += w * x[d];
}

// out[j] = head_dot(a, rows + j·ld, dh) for j < n, bitwise: in float with a head width that is a
// multiple of 16, 16 rows at a time (simd::reduce_add16 adds the lanes as head_dot's reduction
// does); otherwise one head_dot each.
template <typename S>
inline void head_dots(S* out, const S* a, const S* rows, size_t ld, int n, int dh) {
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>)
    if (dh % 16 == 0) {
      for (int j0 = 0; j0 < n; j0 += 16)
        simd::dot_rows16<simd::LaneSum::reduce_tree>(out + j0, a, rows + j0 * ld, ld,
                                                     std::min(16, n - j0), dh);
      return;
    }
#endif
  for (int j = 0; j < n; ++j) out[j] = head_dot(a, rows + j * ld, dh);
}

// y += Σ_j w[j]·(rows + j·ld), skipping w[j] = 0, bitwise as head_axpy once per j: in float
// (head width a multiple of 16) the sums stay in registers, up to 64 columns at a time.
template <typename S>
inline void head_axpys(S* y, const S* w, const S* rows, size_t ld, int n, int dh) {
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>)
    if (dh % 16 == 0) {
      simd::weighted_row_sum(y, w, rows, ld, n, dh);
      return;
    }
#endif
  for (int j = 0; j < n; ++j)
    if (w[j] != 0) head_axpy(y, w[j], rows + j * ld, dh);
}
}  // namespace

namespace {
// pi[j] = e^(pi[j] − mx) for j < n (0 where mask says the key is masked); returns Σ_j pi[j], added
// in j order. In float the exponentials are simd::exp512's (as at inference), 16 at a time.
template <typename S>
S softmax_exponentials(S* pi, int n, S mx, const uint8_t* mask) {
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>) {
    const __m512 vmx = _mm512_set1_ps(mx);
    for (int j0 = 0; j0 < n; j0 += 16) {
      const __mmask16 m = static_cast<__mmask16>(n - j0 >= 16 ? 0xFFFFu : (1u << (n - j0)) - 1);
      const __m512 v = _mm512_sub_ps(_mm512_maskz_loadu_ps(m, pi + j0), vmx);
      _mm512_mask_storeu_ps(pi + j0, m, simd::exp512(v));
    }
    S sum = 0;
    for (int j = 0; j < n; ++j) {
      if (mask && !mask[j]) pi[j] = 0;
      sum += pi[j];
    }
    return sum;
  }
#endif
  S sum = 0;
  for (int j = 0; j < n; ++j) {
    pi[j] = (mask && !mask[j]) ? S(0) : std::exp(pi[j] - mx);
    sum += pi[j];
  }
  return sum;
}

// One query's softmax over its n keys: pi holds the scaled scores (mx the largest unmasked one)
// and becomes the probabilities; w gets the weights after dropout (keep: the query's row of the
// dropout mask, or null).
template <typename S>
void softmax_row(S* pi, S* w, int n, S mx, const uint8_t* mask, const uint8_t* keep, S keep_scale) {
  const S inv = S(1) / softmax_exponentials(pi, n, mx, mask);
  for (int j = 0; j < n; ++j) {
    pi[j] *= inv;
    w[j] = pi[j];
    if (keep) w[j] = keep[j] ? w[j] * keep_scale : S(0);
  }
}

// Its backward: dprob holds dO·v_j on entry and dP through the dropout on return; dscore =
// P ⊙ (dP − Σ_j dP·P)·scale. Column i of the key-major weight_t and dscore_t (Tq per key) gets
// the dropped weights and dscore.
template <typename S>
void softmax_row_backward(S* dprob, S* dscore, S* weight_t, S* dscore_t, int Tq, int i, const S* pi,
                          int n, const uint8_t* keep, S keep_scale, S scale) {
  S dot = 0;
  for (int j = 0; j < n; ++j) {
    const S raw = dprob[j];
    dprob[j] = 0;
    weight_t[static_cast<size_t>(j) * Tq + i] = 0;
    if (pi[j] == 0) continue;  // masked key (or a fully masked query): no gradient
    const S dropped = keep ? (keep[j] ? keep_scale : S(0)) : S(1);
    if (dropped != 0) {
      weight_t[static_cast<size_t>(j) * Tq + i] = pi[j] * dropped;
      dprob[j] = raw * dropped;
    }
    // Explicit: the same rounding whatever the compiler would contract.
    dot = std::fma(dprob[j], pi[j], dot);
  }
  for (int j = 0; j < n; ++j) {
    dscore[j] = pi[j] == 0 ? S(0) : pi[j] * (dprob[j] - dot) * scale;
    dscore_t[static_cast<size_t>(j) * Tq + i] = dscore[j];
  }
}
}  // namespace

#ifdef __AVX512F__
namespace {
// Self-attention over short groups (Tk ≤ 16 keys, head width 32: the denoiser's T_f = 12 and the
// temporal encoder's T_p + 1 = 9 tokens). The score of query i and key j is Σ_d q_i[d]·k_j[d]
// as one multiply-add chain over d, 16 keys at a time in the lanes of K's transpose, built once
// per group and head; the per-query form transposed 16 partial-sum vectors for every query.
// The softmax, dropout and weighted sums are those of attention_forward/_backward.
constexpr int kSmallWidth = 32, kSmallKeys = 16;

// kt[d·16 + j] = rows[j·ld + d] for d < 32, j < n (zero for j ≥ n).
inline void transpose_keys(float* kt, const float* rows, size_t ld, int n) {
  for (int h = 0; h < 2; ++h) {
    __m512 r[16];
#pragma GCC unroll 16
    for (int j = 0; j < 16; ++j)
      r[j] = j < n ? _mm512_loadu_ps(rows + j * ld + 16 * h) : _mm512_setzero_ps();
    simd::transpose16(r);
#pragma GCC unroll 16
    for (int d = 0; d < 16; ++d) _mm512_storeu_ps(kt + (16 * h + d) * 16, r[d]);
  }
}

// out[r][j] = Σ_d a_r[d]·kt[d·16 + j] for the 16 lanes and the rows a_r = a + r·lda, r < rows ≤ 4
// (the rest are 0), each one chain over d in order; four rows at once hide the chain's latency.
inline void dots_transposed(float* out, const float* a, size_t lda, int rows, const float* kt) {
  __m512 s[4];
  const float* ar[4];
#pragma GCC unroll 4
  for (int r = 0; r < 4; ++r) {
    ar[r] = a + static_cast<size_t>(r < rows ? r : 0) * lda;
    s[r] = _mm512_mul_ps(_mm512_set1_ps(ar[r][0]), _mm512_loadu_ps(kt));
  }
#pragma GCC unroll 31
  for (int d = 1; d < kSmallWidth; ++d) {
    const __m512 kd = _mm512_loadu_ps(kt + d * 16);
#pragma GCC unroll 4
    for (int r = 0; r < 4; ++r) s[r] = _mm512_fmadd_ps(_mm512_set1_ps(ar[r][d]), kd, s[r]);
  }
  for (int r = 0; r < rows; ++r) _mm512_storeu_ps(out + 16 * r, s[r]);
}

void small_attention_forward(float* out, int ldo, float* probs, const uint8_t* prob_keep, double p,
                             const float* q, int ldq, const float* k, int ldk, const float* v,
                             int ldv, int B, int Tq, int Tk, int heads) {
  const int dh = kSmallWidth;
  const float scale = 1.0f / std::sqrt(static_cast<float>(dh));
  const float keep_scale = static_cast<float>(1.0 / (1.0 - p));
  alignas(64) float kt[kSmallWidth * kSmallKeys];
  alignas(64) float w[kSmallKeys], scores[4 * kSmallKeys];
  const __mmask16 valid = static_cast<__mmask16>((1u << Tk) - 1);
  for (int b = 0; b < B; ++b)
    for (int hh = 0; hh < heads; ++hh) {
      transpose_keys(kt, k + static_cast<size_t>(b) * Tk * ldk + hh * dh, ldk, Tk);
      const float* q_bh = q + static_cast<size_t>(b * Tq) * ldq + hh * dh;
      for (int i = 0; i < Tq; ++i) {
        if (i % 4 == 0)
          dots_transposed(scores, q_bh + static_cast<size_t>(i) * ldq, ldq, std::min(4, Tq - i),
                          kt);
        float* oi = out + static_cast<size_t>(b * Tq + i) * ldo + hh * dh;
        const size_t row =
            static_cast<size_t>(b) * Tk * heads * Tq + static_cast<size_t>(hh * Tq + i) * Tk;
        float* pi = probs + row;
        const __m512 s =
            _mm512_mul_ps(_mm512_loadu_ps(scores + 16 * (i % 4)), _mm512_set1_ps(scale));
        _mm512_mask_storeu_ps(pi, valid, s);
        float mx = -INFINITY;
        for (int j = 0; j < Tk; ++j) mx = std::max(mx, pi[j]);
        softmax_row(pi, w, Tk, mx, static_cast<const uint8_t*>(nullptr),
                    prob_keep ? prob_keep + row : nullptr, keep_scale);
        for (int d = 0; d < dh; ++d) oi[d] = 0;
        simd::weighted_row_sum(oi, w, v + static_cast<size_t>(b) * Tk * ldv + hh * dh,
                               static_cast<size_t>(ldv), Tk, dh);
      }
    }
}

void small_attention_backward(float* dq, int lddq, float* dk, int lddk, float* dv, int lddv,
                              const float* dout, int lddo, const float* probs,
                              const uint8_t* prob_keep, double p, const float* q, int ldq,
                              const float* k, int ldk, const float* v, int ldv, int B, int Tq,
                              int Tk, int heads) {
  const int dh = kSmallWidth, n = Tk;
  const float scale = 1.0f / std::sqrt(static_cast<float>(dh));
  const float keep_scale = static_cast<float>(1.0 / (1.0 - p));
  alignas(64) float vt[kSmallWidth * kSmallKeys];
  alignas(64) float dprob[kSmallKeys], dscore[kSmallKeys], dots[4 * kSmallKeys];
  alignas(64) float weight_t[kSmallKeys * kSmallKeys], dscore_t[kSmallKeys * kSmallKeys];
  const __mmask16 valid = static_cast<__mmask16>((1u << Tk) - 1);
  for (int b = 0; b < B; ++b) {
    const size_t first = static_cast<size_t>(b) * Tk;
    const float* dout_b = dout + static_cast<size_t>(b * Tq) * lddo;
    const float* q_b = q + static_cast<size_t>(b * Tq) * ldq;
    for (int hh = 0; hh < heads; ++hh) {
      transpose_keys(vt, v + first * ldv + hh * dh, ldv, Tk);
      for (int i = 0; i < Tq; ++i) {
        const size_t row = first * heads * Tq + static_cast<size_t>(hh * Tq + i) * n;
        const float* pi = probs + row;
        const float* doi = dout_b + static_cast<size_t>(i) * lddo + hh * dh;
        float* dqi = dq + static_cast<size_t>(b * Tq + i) * lddq + hh * dh;
        if (i % 4 == 0) dots_transposed(dots, doi, lddo, std::min(4, Tq - i), vt);
        _mm512_mask_storeu_ps(dprob, valid, _mm512_loadu_ps(dots + 16 * (i % 4)));
        softmax_row_backward(dprob, dscore, weight_t, dscore_t, Tq, i, pi, n,
                             prob_keep ? prob_keep + row : nullptr, keep_scale, scale);
        simd::weighted_row_sum(dqi, dscore, k + first * ldk + hh * dh, static_cast<size_t>(ldk), n,
                               dh);
      }
      for (int j = 0; j < n; ++j) {
        simd::weighted_row_sum(dv + (first + j) * lddv + hh * dh, weight_t + j * Tq,
                               dout_b + hh * dh, static_cast<size_t>(lddo), Tq, dh);
        simd::weighted_row_sum(dk + (first + j) * lddk + hh * dh, dscore_t + j * Tq, q_b + hh * dh,
                               static_cast<size_t>(ldq), Tq, dh);
      }
    }
  }
}
}  // namespace
#endif

template <typename S>
void attention_forward(S* out, int ldo, S* probs, const uint8_t* prob_keep, double p, const S* q,
                       int ldq, const S* k, int ldk, const S* v, int ldv, const uint8_t* key_mask,
                       int B, int Tq, int Tk, int D, int heads, const int* key_begin) {
  const int dh = D / heads;
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>)
    if (!key_begin && !key_mask && dh == kSmallWidth && Tk >= 1 && Tk <= kSmallKeys &&
        Tq <= kSmallKeys)
      return small_attention_forward(out, ldo, probs, prob_keep, p, q, ldq, k, ldk, v, ldv, B, Tq,
                                     Tk, heads);
#endif
  const S scale = S(1) / std::sqrt(static_cast<S>(dh));
  const S keep_scale = static_cast<S>(1.0 / (1.0 - p));
  const KeyGroups groups{key_begin, Tk};
  thread_local std::vector<S> weight_buffer;
  for (int b = 0; b < B; ++b) {
    const size_t first = groups.first(b);
    const int n = groups.count(b);
    const uint8_t* mask = key_mask ? key_mask + first : nullptr;
    for (int hh = 0; hh < heads; ++hh) {
      for (int i = 0; i < Tq; ++i) {
        const S* qi = q + static_cast<size_t>(b * Tq + i) * ldq + hh * dh;
        S* oi = out + static_cast<size_t>(b * Tq + i) * ldo + hh * dh;
        const size_t row = first * heads * Tq + static_cast<size_t>(hh * Tq + i) * n;
        S* pi = probs + row;
        S mx = -INFINITY;
        // Every key's q·k (a masked key's is overwritten below), then the scale.
        head_dots(pi, qi, k + first * ldk + hh * dh, static_cast<size_t>(ldk), n, dh);
        for (int j = 0; j < n; ++j) {
          if (mask && !mask[j]) continue;
          pi[j] *= scale;
          mx = std::max(mx, pi[j]);
        }
        for (int d = 0; d < dh; ++d) oi[d] = 0;
        if (mx == -INFINITY) {  // no key to attend: output 0, nothing flows back
          std::fill(pi, pi + n, S(0));
          continue;
        }
        S* w = ensure(weight_buffer, static_cast<size_t>(n));
        softmax_row(pi, w, n, mx, mask, prob_keep ? prob_keep + row : nullptr, keep_scale);
        head_axpys(oi, w, v + first * ldv + hh * dh, static_cast<size_t>(ldv), n, dh);
      }
    }
  }
}

template <typename S>
void attention_backward(S* dq, int lddq, S* dk, int lddk, S* dv, int lddv, const S* dout, int lddo,
                        const S* probs, const uint8_t* prob_keep, double p, const S* q, int ldq,
                        const S* k, int ldk, const S* v, int ldv, int B, int Tq, int Tk, int D,
                        int heads, const int* key_begin) {
  const int dh = D / heads;
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>)
    if (!key_begin && dh == kSmallWidth && Tk >= 1 && Tk <= kSmallKeys && Tq <= kSmallKeys)
      return small_attention_backward(dq, lddq, dk, lddk, dv, lddv, dout, lddo, probs, prob_keep, p,
                                      q, ldq, k, ldk, v, ldv, B, Tq, Tk, heads);
#endif
  const S scale = S(1) / std::sqrt(static_cast<S>(dh));
  const S keep_scale = static_cast<S>(1.0 / (1.0 - p));
  const KeyGroups groups{key_begin, Tk};
  // Per group and head: the dV weights P' and the score gradients dS, both key-major (key j's
  // Tq values contiguous), so that after the query pass each key's dV and dK rows take their
  // sums over the queries in registers. Per element, every sum still runs over the queries in
  // order, as one loop over (query, key) pairs would take it.
  thread_local std::vector<S> dprob_buffer, dscore_buffer, weight_t_buffer, dscore_t_buffer;
  for (int b = 0; b < B; ++b) {
    const size_t first = groups.first(b);
    const int n = groups.count(b);
    S* dprob = ensure(dprob_buffer, static_cast<size_t>(std::max(n, 1)));
    S* dscore = ensure(dscore_buffer, static_cast<size_t>(std::max(n, 1)));
    const size_t pairs = static_cast<size_t>(std::max(n, 1)) * std::max(Tq, 1);
    S* weight_t = ensure(weight_t_buffer, pairs);
    S* dscore_t = ensure(dscore_t_buffer, pairs);
    const S* dout_b = dout + static_cast<size_t>(b * Tq) * lddo;
    const S* q_b = q + static_cast<size_t>(b * Tq) * ldq;
    for (int hh = 0; hh < heads; ++hh) {
      for (int i = 0; i < Tq; ++i) {
        const size_t row = first * heads * Tq + static_cast<size_t>(hh * Tq + i) * n;
        const S* pi = probs + row;
        const S* doi = dout_b + static_cast<size_t>(i) * lddo + hh * dh;
        S* dqi = dq + static_cast<size_t>(b * Tq + i) * lddq + hh * dh;
        // dP = dO·Vᵀ through the dropout mask; dV += P'ᵀ·dO with P' the dropped weights.
        head_dots(dprob, doi, v + first * ldv + hh * dh, static_cast<size_t>(ldv), n, dh);
        softmax_row_backward(dprob, dscore, weight_t, dscore_t, Tq, i, pi, n,
                             prob_keep ? prob_keep + row : nullptr, keep_scale, scale);
        head_axpys(dqi, dscore, k + first * ldk + hh * dh, static_cast<size_t>(ldk), n, dh);
      }
      for (int j = 0; j < n; ++j) {
        head_axpys(dv + (first + j) * lddv + hh * dh, weight_t + static_cast<size_t>(j) * Tq,
                   dout_b + hh * dh, static_cast<size_t>(lddo), Tq, dh);
        head_axpys(dk + (first + j) * lddk + hh * dh, dscore_t + static_cast<size_t>(j) * Tq,
                   q_b + hh * dh, static_cast<size_t>(ldq), Tq, dh);
      }
    }
  }
}

// ---------------------------------------------------------------- absorbed cross-attention

namespace {
// C[M×N] (ldc) = or += Σ_k A(m, k)·B(k, n), A(m, k) = a[m·a_rs + k·a_ks]; B(k, n) = b[k·ldb + n],
// or b[n·ldb + k] when b_is_weight. Each sum runs over k in order.
template <typename S>
void small_gemm(S* c, int ldc, const S* a, size_t a_rs, size_t a_ks, const S* b, int ldb,
                bool b_is_weight, int M, int N, int K, bool accumulate) {
  if (M == 0 || N == 0) return;
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>) {
    gemm_train(c, ldc, a, a_rs, a_ks, b, ldb, M, N, K, nullptr, accumulate, b_is_weight);
    return;
  }
#endif
  for (int m = 0; m < M; ++m)
    for (int n = 0; n < N; ++n) {
      S sum = accumulate ? c[static_cast<size_t>(m) * ldc + n] : S(0);
      for (int k = 0; k < K; ++k)
        sum += a[m * a_rs + k * a_ks] * (b_is_weight ? b[static_cast<size_t>(n) * ldb + k]
                                                     : b[static_cast<size_t>(k) * ldb + n]);
      c[static_cast<size_t>(m) * ldc + n] = sum;
    }
}

// Ragged cross-attention with the key and value projections moved to the query side (see
// mha_forward in nn_backward.h). Query row r = b·Tq + i, head h: u[r, h] = W_kᵀ q[r, h] and
// ē[r, h] = Σ_j w_j x_j are D wide (ld h·D); w are the dropped softmax weights.
template <typename S>
void absorbed_forward(S* attn, MhaSaved<S>& saved, const S* q, const S* x, const S* in_proj_weight,
                      const S* in_proj_bias, double p, int B, int Tq, int D, int heads,
                      const int* key_begin) {
  const int dh = D / heads, Rq = B * Tq, ldu = heads * D;
  const S scale = S(1) / std::sqrt(static_cast<S>(dh));
  const S keep_scale = static_cast<S>(1.0 / (1.0 - p));
  const S* w_k = in_proj_weight + static_cast<size_t>(D) * D;
  const S* w_v = w_k + static_cast<size_t>(D) * D;
  const S* b_v = in_proj_bias + 2 * D;
  S* u = ensure(saved.u, static_cast<size_t>(Rq) * ldu);
  S* ebar = ensure(saved.ebar, static_cast<size_t>(Rq) * ldu);
  S* wsum = ensure(saved.wsum, static_cast<size_t>(Rq) * heads);
  saved.bias_v = b_v;
  for (int hh = 0; hh < heads; ++hh)  // u_h = q_h·W_kh, W_kh the head's [dh×D] rows
    small_gemm(u + hh * D, ldu, q + hh * dh, D, 1, w_k + static_cast<size_t>(hh) * dh * D, D, false,
               Rq, D, dh, false);
  std::fill(ebar, ebar + static_cast<size_t>(Rq) * ldu, S(0));
  const uint8_t* keep = saved.dropout ? saved.prob_keep.data() : nullptr;
  thread_local std::vector<S> weight_buffer;
  for (int b = 0; b < B; ++b) {
    const size_t first = static_cast<size_t>(key_begin[b]);
    const int n = key_begin[b + 1] - key_begin[b];
    const S* xb = x + first * D;
    S* w = ensure(weight_buffer, static_cast<size_t>(std::max(n, 1)));
    for (int hh = 0; hh < heads; ++hh)
      for (int i = 0; i < Tq; ++i) {
        const size_t r = static_cast<size_t>(b) * Tq + i;
        const size_t row = first * heads * Tq + static_cast<size_t>(hh * Tq + i) * n;
        S* pi = saved.probs.data() + row;
        wsum[r * heads + hh] = 0;
        if (n == 0) continue;  // no key to attend: output 0, nothing flows back
        head_dots(pi, u + r * ldu + hh * D, xb, static_cast<size_t>(D), n, D);
        S mx = -INFINITY;
        for (int j = 0; j < n; ++j) {
          pi[j] *= scale;
          mx = std::max(mx, pi[j]);
        }
        softmax_row(pi, w, n, mx, static_cast<const uint8_t*>(nullptr), keep ? keep + row : nullptr,
                    keep_scale);
        S total = 0;
        for (int j = 0; j < n; ++j) total += w[j];
        wsum[r * heads + hh] = total;
        head_axpys(ebar + r * ldu + hh * D, w, xb, static_cast<size_t>(D), n, D);
      }
  }
  for (int hh = 0; hh < heads; ++hh)  // o_h = ē_h·W_vhᵀ + (Σ w)·b_vh
    small_gemm(attn + hh * dh, D, ebar + hh * D, ldu, 1, w_v + static_cast<size_t>(hh) * dh * D, D,
               true, Rq, dh, D, false);
  for (int r = 0; r < Rq; ++r)
    for (int hh = 0; hh < heads; ++hh) {
      const S ws = wsum[static_cast<size_t>(r) * heads + hh];
      S* o = attn + static_cast<size_t>(r) * D + hh * dh;
      for (int d = 0; d < dh; ++d) o[d] += ws * b_v[hh * dh + d];
    }
}

// dq = ∂/∂q (overwritten); dx += ∂/∂x; dW_k, dW_v, db_v += their parts (db_k is exactly 0).
template <typename S>
void absorbed_backward(S* dq, S* dx, S* din_proj_weight, S* din_proj_bias, const S* dattn,
                       MhaSaved<S>& saved, const S* q, const S* x, const S* in_proj_weight,
                       double p, int B, int Tq, int D, int heads, const int* key_begin) {
  const int dh = D / heads, Rq = B * Tq, ldu = heads * D;
  const S scale = S(1) / std::sqrt(static_cast<S>(dh));
  const S keep_scale = static_cast<S>(1.0 / (1.0 - p));
  const S* w_k = in_proj_weight + static_cast<size_t>(D) * D;
  const S* w_v = w_k + static_cast<size_t>(D) * D;
  const S* b_v = saved.bias_v;
  const S* u = saved.u.data();
  const S* ebar = saved.ebar.data();
  const S* wsum = saved.wsum.data();
  S* du = thread_scratch<S, kScratchAbsorbedU>(static_cast<size_t>(Rq) * ldu);
  S* debar = thread_scratch<S, kScratchAbsorbedEbar>(static_cast<size_t>(Rq) * ldu);
  for (int hh = 0; hh < heads; ++hh) {  // dē_h = do_h·W_vh; dW_vh += do_hᵀ·ē_h
    small_gemm(debar + hh * D, ldu, dattn + hh * dh, D, 1, w_v + static_cast<size_t>(hh) * dh * D,
               D, false, Rq, D, dh, false);
    if (din_proj_weight)
      small_gemm(din_proj_weight + static_cast<size_t>(2 * D + hh * dh) * D, D, dattn + hh * dh, 1,
                 D, ebar + hh * D, ldu, false, dh, D, Rq, true);
  }
  if (din_proj_bias)
    for (int r = 0; r < Rq; ++r)
      for (int hh = 0; hh < heads; ++hh) {
        const S ws = wsum[static_cast<size_t>(r) * heads + hh];
        const S* o = dattn + static_cast<size_t>(r) * D + hh * dh;
        for (int d = 0; d < dh; ++d) din_proj_bias[2 * D + hh * dh + d] += ws * o[d];
      }
  std::fill(du, du + static_cast<size_t>(Rq) * ldu, S(0));
  const uint8_t* keep = saved.dropout ? saved.prob_keep.data() : nullptr;
  // Per group: each key's weights over the group's (query, head) rows, key-major, so that its
  // dx row takes Σ_(i,h) w·dē + dS·u in registers; the (i, h) rows of dē and u are D apart.
  thread_local std::vector<S> dprob_buffer, dscore_buffer, weight_t_buffer, dscore_t_buffer;
  for (int b = 0; b < B; ++b) {
    const size_t first = static_cast<size_t>(key_begin[b]);
    const int n = key_begin[b + 1] - key_begin[b];
    if (n == 0) continue;
    const int G = Tq * heads;
    const S* xb = x + first * D;
    S* dprob = ensure(dprob_buffer, static_cast<size_t>(n));
    S* dscore = ensure(dscore_buffer, static_cast<size_t>(n));
    S* weight_t = ensure(weight_t_buffer, static_cast<size_t>(n) * G);
    S* dscore_t = ensure(dscore_t_buffer, static_cast<size_t>(n) * G);
    for (int hh = 0; hh < heads; ++hh)
      for (int i = 0; i < Tq; ++i) {
        const size_t r = static_cast<size_t>(b) * Tq + i;
        const int g = i * heads + hh;
        const size_t row = first * heads * Tq + static_cast<size_t>(hh * Tq + i) * n;
        const S* pi = saved.probs.data() + row;
        // ∂o/∂w_j = W_v x_j + b_v, so dw_j = dē·x_j + do·b_v.
        const S bias_term = head_dot(dattn + r * D + hh * dh, b_v + hh * dh, dh);
        head_dots(dprob, debar + r * ldu + hh * D, xb, static_cast<size_t>(D), n, D);
        S dot = 0;
        for (int j = 0; j < n; ++j) {
          const S raw = dprob[j] + bias_term;
          const S dropped = keep ? (keep[row + j] ? keep_scale : S(0)) : S(1);
          weight_t[static_cast<size_t>(j) * G + g] = pi[j] * dropped;
          dprob[j] = raw * dropped;
          dot = std::fma(dprob[j], pi[j], dot);
        }
        for (int j = 0; j < n; ++j) {
          dscore[j] = pi[j] * (dprob[j] - dot) * scale;
          dscore_t[static_cast<size_t>(j) * G + g] = dscore[j];
        }
        head_axpys(du + r * ldu + hh * D, dscore, xb, static_cast<size_t>(D), n, D);
      }
    const S* debar_b = debar + static_cast<size_t>(b) * Tq * ldu;
    const S* u_b = u + static_cast<size_t>(b) * Tq * ldu;
    for (int j = 0; dx && j < n; ++j) {
      S* dxj = dx + (first + j) * D;
      head_axpys(dxj, weight_t + static_cast<size_t>(j) * G, debar_b, static_cast<size_t>(D), G, D);
      head_axpys(dxj, dscore_t + static_cast<size_t>(j) * G, u_b, static_cast<size_t>(D), G, D);
    }
  }
  for (int hh = 0; hh < heads; ++hh) {  // dq_h = du_h·W_khᵀ; dW_kh += q_hᵀ·du_h
    small_gemm(dq + hh * dh, D, du + hh * D, ldu, 1, w_k + static_cast<size_t>(hh) * dh * D, D,
               true, Rq, dh, D, false);
    if (din_proj_weight)
      small_gemm(din_proj_weight + static_cast<size_t>(D + hh * dh) * D, D, q + hh * dh, 1, D,
                 du + hh * D, ldu, false, dh, D, Rq, true);
  }
}
}  // namespace

// ---------------------------------------------------------------- multi-head attention

template <typename S>
void mha_forward(S* out, MhaSaved<S>& saved, const S* query, const S* key_value,
                 const S* in_proj_weight, const S* in_proj_bias, const S* out_weight,
                 const S* out_bias, const uint8_t* key_mask, int B, int Tq, int Tk, int D,
                 int heads, double p, Rng* rng, const int* key_begin) {
  const int Rq = B * Tq, Rk = key_begin ? key_begin[B] : B * Tk;
  saved.self = key_value == nullptr;
  if (saved.self && key_begin)
    fail("mha_forward: ragged key groups (key_begin) are for cross-attention only");
  saved.absorbed = !saved.self && key_begin && !key_mask;
  if (saved.absorbed) {
    S* qb = ensure(saved.qkv, static_cast<size_t>(Rq) * D);
    linear_forward(qb, query, in_proj_weight, in_proj_bias, Rq, D, D);
    const size_t np = static_cast<size_t>(Rk) * heads * Tq;
    ensure(saved.probs, std::max<size_t>(np, 1));
    saved.dropout = rng != nullptr && p > 0;
    if (saved.dropout) dropout_mask(ensure(saved.prob_keep, std::max<size_t>(np, 1)), np, p, *rng);
    S* attn = ensure(saved.attn, static_cast<size_t>(Rq) * D);
    absorbed_forward(attn, saved, qb, key_value, in_proj_weight, in_proj_bias, p, B, Tq, D, heads,
                     key_begin);
    linear_forward(out, attn, out_weight, out_bias, Rq, D, D);
    return;
  }
  const S *q, *k, *v;
  int ldq, ldk;
  if (saved.self) {
    S* qkv = ensure(saved.qkv, static_cast<size_t>(Rq) * 3 * D);
    linear_forward(qkv, query, in_proj_weight, in_proj_bias, Rq, D, 3 * D);
    q = qkv, k = qkv + D, v = qkv + 2 * D;
    ldq = ldk = 3 * D;
  } else {
    S* qb = ensure(saved.qkv, static_cast<size_t>(Rq) * D + static_cast<size_t>(Rk) * 2 * D);
    S* kv = qb + static_cast<size_t>(Rq) * D;
    linear_forward(qb, query, in_proj_weight, in_proj_bias, Rq, D, D);
    // Rows D..3D of in_proj are the key and value projections: one GEMM gives both.
    linear_forward(kv, key_value, in_proj_weight + static_cast<size_t>(D) * D, in_proj_bias + D, Rk,
                   D, 2 * D);
    q = qb, k = kv, v = kv + D;
    ldq = D;
    ldk = 2 * D;
  }
  const size_t np = static_cast<size_t>(key_begin ? Rk : B * Tk) * heads * Tq;
  S* probs = ensure(saved.probs, std::max<size_t>(np, 1));
  saved.dropout = rng != nullptr && p > 0;
  if (saved.dropout) dropout_mask(ensure(saved.prob_keep, std::max<size_t>(np, 1)), np, p, *rng);
  S* attn = ensure(saved.attn, static_cast<size_t>(Rq) * D);
  attention_forward(attn, D, probs, saved.dropout ? saved.prob_keep.data() : nullptr, p, q, ldq, k,
                    ldk, v, ldk, key_mask, B, Tq, Tk, D, heads, key_begin);
  linear_forward(out, attn, out_weight, out_bias, Rq, D, D);
}

template <typename S>
void mha_backward(S* dquery, S* dkey_value, S* din_proj_weight, S* din_proj_bias, S* dout_weight,
                  S* dout_bias, const S* dout, MhaSaved<S>& saved, const S* query,
                  const S* key_value, const S* in_proj_weight, const S* out_weight, int B, int Tq,
                  int Tk, int D, int heads, double p, const int* key_begin) {
  const int Rq = B * Tq, Rk = key_begin ? key_begin[B] : B * Tk;
  S* dattn = thread_scratch<S, kScratchAttnOutGrad>(static_cast<size_t>(Rq) * D);
  std::fill(dattn, dattn + static_cast<size_t>(Rq) * D, S(0));
  linear_backward(dattn, dout_weight, dout_bias, dout, saved.attn.data(), out_weight, Rq, D, D);
  const uint8_t* keep = saved.dropout ? saved.prob_keep.data() : nullptr;
  if (saved.self) {
    const size_t n = static_cast<size_t>(Rq) * 3 * D;
    S* dqkv = thread_scratch<S, kScratchProjGrad>(n);
    std::fill(dqkv, dqkv + n, S(0));
    const S* qkv = saved.qkv.data();
    attention_backward(dqkv, 3 * D, dqkv + D, 3 * D, dqkv + 2 * D, 3 * D, dattn, D,
                       saved.probs.data(), keep, p, qkv, 3 * D, qkv + D, 3 * D, qkv + 2 * D, 3 * D,
                       B, Tq, Tk, D, heads);
    linear_backward(dquery, din_proj_weight, din_proj_bias, dqkv, query, in_proj_weight, Rq, D,
                    3 * D);
    return;
  }
  if (saved.absorbed) {
    S* dq = thread_scratch<S, kScratchProjGrad>(static_cast<size_t>(Rq) * D);
    absorbed_backward(dq, dkey_value, din_proj_weight, din_proj_bias, dattn, saved,
                      saved.qkv.data(), key_value, in_proj_weight, p, B, Tq, D, heads, key_begin);
    linear_backward(dquery, din_proj_weight, din_proj_bias, dq, query, in_proj_weight, Rq, D, D);
    return;
  }
  const size_t nq = static_cast<size_t>(Rq) * D, n = nq + static_cast<size_t>(Rk) * 2 * D;
  S* dq = thread_scratch<S, kScratchProjGrad>(n);
  std::fill(dq, dq + n, S(0));
  S* dkv = dq + nq;
  const S* qb = saved.qkv.data();
  const S* kv = qb + nq;
  attention_backward(dq, D, dkv, 2 * D, dkv + D, 2 * D, dattn, D, saved.probs.data(), keep, p, qb,
                     D, kv, 2 * D, kv + D, 2 * D, B, Tq, Tk, D, heads, key_begin);
  linear_backward(dquery, din_proj_weight, din_proj_bias, dq, query, in_proj_weight, Rq, D, D);
  const size_t kv_rows = static_cast<size_t>(D) * D;
  linear_backward(dkey_value, din_proj_weight ? din_proj_weight + kv_rows : nullptr,
                  din_proj_bias ? din_proj_bias + D : nullptr, dkv, key_value,
                  in_proj_weight + kv_rows, Rk, D, 2 * D);
}

// ---------------------------------------------------------------- FFN

template <typename S>
void ffn_forward(S* out, FfnSaved<S>& saved, const S* in, const S* w1, const S* b1, const S* w2,
                 const S* b2, int R, int D, int F, double p, Rng* rng) {
  const size_t n = static_cast<size_t>(R) * F;
  S* hidden = ensure(saved.hidden, n);
  linear_forward(hidden, in, w1, b1, R, D, F);
  saved.dropout = rng != nullptr && p > 0;
  if (!saved.dropout) {
    relu_forward(hidden, hidden, n);
  } else {
    // ReLU and dropout in one pass, in place, the mask drawn a cache-sized piece at a time (the
    // same draws as one dropout_mask call: a piece is a multiple of its 8-wide step). Only the
    // dropped values are kept: the backward reads its mask from them (dropped > 0 exactly where
    // the unit was kept and its ReLU open).
    constexpr size_t kPiece = 4096;
    uint8_t* keep = thread_scratch<uint8_t, kScratchDropoutMask>(kPiece);
    for (size_t i0 = 0; i0 < n; i0 += kPiece) {
      const size_t m = std::min(kPiece, n - i0);
      dropout_mask(keep, m, p, *rng);
      S* h = hidden + i0;
      relu_forward(h, h, m);
      dropout_apply(h, h, keep, m, p);
    }
  }
  linear_forward(out, hidden, w2, b2, R, F, D);
}

template <typename S>
void ffn_backward(S* din, S* dw1, S* db1, S* dw2, S* db2, const S* dout, FfnSaved<S>& saved,
                  const S* in, const S* w1, const S* w2, int R, int D, int F, double p) {
  const size_t n = static_cast<size_t>(R) * F;
  S* dh = thread_scratch<S, kScratchFfnHidden>(n);
  std::fill(dh, dh + n, S(0));
  const S* hidden = saved.hidden.data();  // after the ReLU, and the dropout when it is on
  linear_backward(dh, dw2, db2, dout, hidden, w2, R, F, D);
  const S keep_scale = static_cast<S>(1.0 / (1.0 - p));
  if (saved.dropout) {
    for (size_t i = 0; i < n; ++i) dh[i] = hidden[i] > 0 ? dh[i] * keep_scale : S(0);
  } else {
    for (size_t i = 0; i < n; ++i)
      if (!(hidden[i] > 0)) dh[i] = 0;
  }
  linear_backward(din, dw1, db1, dh, in, w1, R, D, F);
}

// ---------------------------------------------------------------- ConcatSquashLinear

template <typename S>
void csl_forward(S* out, CslSaved<S>& saved, const S* in, const S* ctx, const S* weight,
                 const S* bias, const S* gate_weight, const S* gate_bias, const S* shift_weight,
                 int G, int rows_per_group, int I, int O, int C) {
  const int R = G * rows_per_group;
  S* pre = ensure(saved.pre, static_cast<size_t>(R) * O);
  S* gate = ensure(saved.gate, static_cast<size_t>(G) * O);
  S* shift = ensure(saved.shift, static_cast<size_t>(G) * O);
  linear_forward(pre, in, weight, bias, R, I, O);
  linear_forward(gate, ctx, gate_weight, gate_bias, G, C, O);
  for (size_t i = 0; i < static_cast<size_t>(G) * O; ++i)
    gate[i] = S(1) / (S(1) + std::exp(-gate[i]));
  linear_forward(shift, ctx, shift_weight, static_cast<const S*>(nullptr), G, C, O);
  for (int r = 0; r < R; ++r) {
    const size_t g = static_cast<size_t>(r / rows_per_group) * O;
    const S* pr = pre + static_cast<size_t>(r) * O;
    S* o = out + static_cast<size_t>(r) * O;
    for (int c = 0; c < O; ++c) o[c] = pr[c] * gate[g + c] + shift[g + c];
  }
}

template <typename S>
void csl_backward(S* din, S* dctx, S* dweight, S* dbias, S* dgate_weight, S* dgate_bias,
                  S* dshift_weight, const S* dout, CslSaved<S>& saved, const S* in, const S* ctx,
                  const S* weight, const S* gate_weight, const S* shift_weight, int G,
                  int rows_per_group, int I, int O, int C) {
  const int R = G * rows_per_group;
  const size_t ng = static_cast<size_t>(G) * O;
  S* dpre = ensure(saved.dpre, static_cast<size_t>(R) * O);
  S* dgl = ensure(saved.dgate_logit, ng);
  S* dshift = ensure(saved.dshift, ng);
  std::fill(dgl, dgl + ng, S(0));
  std::fill(dshift, dshift + ng, S(0));
  const S* pre = saved.pre.data();
  const S* gate = saved.gate.data();
  for (int r = 0; r < R; ++r) {
    const size_t g = static_cast<size_t>(r / rows_per_group) * O;
    const S* dy = dout + static_cast<size_t>(r) * O;
    const S* pr = pre + static_cast<size_t>(r) * O;
    S* dp = dpre + static_cast<size_t>(r) * O;
    for (int c = 0; c < O; ++c) {
      dp[c] = dy[c] * gate[g + c];
      dgl[g + c] += dy[c] * pr[c];
      dshift[g + c] += dy[c];
    }
  }
  for (size_t i = 0; i < ng; ++i) dgl[i] *= gate[i] * (S(1) - gate[i]);
  linear_backward(dctx, dgate_weight, dgate_bias, dgl, ctx, gate_weight, G, C, O);
  linear_backward(dctx, dshift_weight, static_cast<S*>(nullptr), dshift, ctx, shift_weight, G, C,
                  O);
  linear_backward(din, dweight, dbias, dpre, in, weight, R, I, O);
}

// ---------------------------------------------------------------- embeddings

#ifdef __AVX512F__
namespace {
// The embeddings' 2-wide input layers, a block of rows at a time so that each row's sum, LN₁ and
// ReLU (forward) or ReLU mask, LN₁ and weight-gradient terms (backward) find it in L1: the
// neighbour rows are thousands per slice, and one pass per op over all of them ran from L3.
// Every value is computed as the row-at-a-time ops compute it: the sums are GEMM tiles' K = 2
// chains plus the bias, and the weight gradients add each 256-row chunk's chain into the
// gradient, as gemm_f32 does (kDepth).
constexpr int kEmbedBlock = 16;
static_assert(kDepth % kEmbedBlock == 0, "a block must not straddle a GEMM depth chunk");

// w [D×2] row-major → its two columns.
inline void split_columns(float* w0, float* w1, const float* w, int D) {
  for (int o = 0; o < D; ++o) w0[o] = w[2 * o], w1[o] = w[2 * o + 1];
}

// Rows r0 … r0 + rows − 1 of Lin_a(a) (+ Lin_b(b)) into sum.
inline void embed_input_rows(float* sum, const float* a, const float* b, const float* wa0,
                             const float* wa1, const float* ba, const float* wb0, const float* wb1,
                             const float* bb, int r0, int rows, int D) {
  for (int r = r0; r < r0 + rows; ++r) {
    const __m512 a0 = _mm512_set1_ps(a[2 * r]), a1 = _mm512_set1_ps(a[2 * r + 1]);
    __m512 b0 = a0, b1 = a1;
    if (b) b0 = _mm512_set1_ps(b[2 * r]), b1 = _mm512_set1_ps(b[2 * r + 1]);
    float* out = sum + static_cast<size_t>(r) * D;
    for (int o = 0; o < D; o += 16) {
      __m512 v = _mm512_fmadd_ps(a0, _mm512_loadu_ps(wa0 + o), _mm512_setzero_ps());
      v = _mm512_add_ps(_mm512_fmadd_ps(a1, _mm512_loadu_ps(wa1 + o), v), _mm512_loadu_ps(ba + o));
      if (b) {
        __m512 t = _mm512_fmadd_ps(b0, _mm512_loadu_ps(wb0 + o), _mm512_setzero_ps());
        t = _mm512_add_ps(_mm512_fmadd_ps(b1, _mm512_loadu_ps(wb1 + o), t),
                          _mm512_loadu_ps(bb + o));
        v = _mm512_add_ps(v, t);
      }
      _mm512_storeu_ps(out + o, v);
    }
  }
}

// chain[i·D + o] = fma(dsum[r, o], x[r, i], chain) over the block's rows (i = 0, 1); bias[o] +=
// dsum[r, o] in row order. dsum holds the block's rows only (row r0 first).
inline void embed_input_grad_rows(float* chain, float* bias, const float* dsum, const float* x,
                                  int r0, int rows, int D) {
  for (int r = r0; r < r0 + rows; ++r) {
    const __m512 x0 = _mm512_set1_ps(x[2 * r]), x1 = _mm512_set1_ps(x[2 * r + 1]);
    const float* g = dsum + static_cast<size_t>(r - r0) * D;
    for (int o = 0; o < D; o += 16) {
      const __m512 gv = _mm512_loadu_ps(g + o);
      _mm512_storeu_ps(chain + o, _mm512_fmadd_ps(gv, x0, _mm512_loadu_ps(chain + o)));
      _mm512_storeu_ps(chain + D + o, _mm512_fmadd_ps(gv, x1, _mm512_loadu_ps(chain + D + o)));
      if (bias) _mm512_storeu_ps(bias + o, _mm512_add_ps(_mm512_loadu_ps(bias + o), gv));
    }
  }
}

// dweight[o·2 + i] += chain[i·D + o]; the chain restarts from zero.
inline void add_chain(float* dweight, float* chain, int D) {
  if (dweight)
    for (int o = 0; o < D; ++o) {
      dweight[2 * o] += chain[o];
      dweight[2 * o + 1] += chain[D + o];
    }
  std::fill(chain, chain + 2 * D, 0.0f);
}
}  // namespace
#endif

template <typename S>
void embed_forward(S* out, EmbedSaved<S>& saved, const S* a, const S* b, const EmbedWeights<S>& w,
                   int R, int D) {
  const size_t n = static_cast<size_t>(R) * D;
  S* sum = ensure(saved.sum, n);
  S* act = ensure(saved.act, n);
  S* pre2 = ensure(saved.pre2, n);
  S* mean1 = ensure(saved.mean1, R);
  S* rstd1 = ensure(saved.rstd1, R);
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>)
    if (D % 16 == 0) {
      float* cols = thread_scratch<float, kScratchEmbedRows>(static_cast<size_t>(4) * D);
      split_columns(cols, cols + D, w.wa, D);
      if (w.wb) split_columns(cols + 2 * D, cols + 3 * D, w.wb, D);
      S* mean2 = ensure(saved.mean2, R);
      S* rstd2 = ensure(saved.rstd2, R);
      // kDepth rows at a time, all of the embedding: the block's rows stay in L2 from one op to
      // the next.
      for (int q0 = 0; q0 < R; q0 += kDepth) {
        const int q1 = std::min(R, q0 + kDepth);
        for (int r0 = q0; r0 < q1; r0 += kEmbedBlock) {
          const int rows = std::min(kEmbedBlock, q1 - r0);
          const size_t at = static_cast<size_t>(r0) * D, m = static_cast<size_t>(rows) * D;
          embed_input_rows(sum, a, w.wb ? b : nullptr, cols, cols + D, w.ba, cols + 2 * D,
                           cols + 3 * D, w.bb, r0, rows, D);
          layernorm_forward(act + at, mean1 + r0, rstd1 + r0, sum + at, w.g1, w.be1, rows, D);
          relu_forward(act + at, act + at, m);
        }
        const size_t at = static_cast<size_t>(q0) * D;
        linear_forward(pre2 + at, act + at, w.w2, w.b2, q1 - q0, D, D);
        layernorm_forward(out + at, mean2 + q0, rstd2 + q0, pre2 + at, w.g2, w.be2, q1 - q0, D);
      }
      return;
    }
#endif
  S* tmp = thread_scratch<S, kScratchEmbedA>(n);
  linear_forward(sum, a, w.wa, w.ba, R, 2, D);
  if (w.wb) {
    linear_forward(tmp, b, w.wb, w.bb, R, 2, D);
    for (size_t i = 0; i < n; ++i) sum[i] += tmp[i];
  }
  layernorm_forward(act, mean1, rstd1, sum, w.g1, w.be1, R, D);
  relu_forward(act, act, n);
  linear_forward(pre2, act, w.w2, w.b2, R, D, D);
  layernorm_forward(out, ensure(saved.mean2, R), ensure(saved.rstd2, R), pre2, w.g2, w.be2, R, D);
}

template <typename S>
void embed_backward(const EmbedGrads<S>& g, const S* dout, EmbedSaved<S>& saved, const S* a,
                    const S* b, const EmbedWeights<S>& w, int R, int D) {
  const size_t n = static_cast<size_t>(R) * D;
  const S* act = saved.act.data();
#ifdef __AVX512F__
  if constexpr (std::is_same_v<S, float>)
    if (D % 16 == 0) {
      // As the forward, kDepth rows at a time; each gradient still takes its terms in row order
      // (and W₂'s and the inputs' in the same kDepth chunks as over all rows at once).
      float* chains = thread_scratch<float, kScratchEmbedChains>(static_cast<size_t>(4) * D);
      float* dsum = thread_scratch<float, kScratchEmbedRows>(static_cast<size_t>(kEmbedBlock) * D);
      float* dpre = thread_scratch<float, kScratchEmbedA>(static_cast<size_t>(kDepth) * D);
      float* dact = thread_scratch<float, kScratchEmbedB>(static_cast<size_t>(kDepth) * D);
      std::fill(chains, chains + 4 * D, 0.0f);
      for (int q0 = 0; q0 < R; q0 += kDepth) {
        const int q1 = std::min(R, q0 + kDepth), qr = q1 - q0;
        const size_t at = static_cast<size_t>(q0) * D, qm = static_cast<size_t>(qr) * D;
        std::fill(dpre, dpre + qm, 0.0f);
        layernorm_backward(dpre, g.g2, g.be2, dout + at, saved.pre2.data() + at,
                           saved.mean2.data() + q0, saved.rstd2.data() + q0, w.g2, qr, D);
        std::fill(dact, dact + qm, 0.0f);
        linear_backward(dact, g.w2, g.b2, dpre, act + at, w.w2, qr, D, D);
        for (int r0 = q0; r0 < q1; r0 += kEmbedBlock) {
          const int rows = std::min(kEmbedBlock, q1 - r0);
          const size_t ra = static_cast<size_t>(r0) * D, m = static_cast<size_t>(rows) * D;
          float* da = dact + (ra - at);
          for (size_t i = 0; i < m; ++i)
            if (!(act[ra + i] > 0)) da[i] = 0;
          std::fill(dsum, dsum + m, 0.0f);
          layernorm_backward(dsum, g.g1, g.be1, da, saved.sum.data() + ra, saved.mean1.data() + r0,
                             saved.rstd1.data() + r0, w.g1, rows, D);
          embed_input_grad_rows(chains, g.ba, dsum, a, r0, rows, D);
          if (w.wb) embed_input_grad_rows(chains + 2 * D, g.bb, dsum, b, r0, rows, D);
        }
        add_chain(g.wa, chains, D);
        if (w.wb) add_chain(g.wb, chains + 2 * D, D);
      }
      return;
    }
#endif
  S* tmp = thread_scratch<S, kScratchEmbedA>(n);
  S* dact = thread_scratch<S, kScratchEmbedB>(n);
  std::fill(tmp, tmp + n, S(0));
  layernorm_backward(tmp, g.g2, g.be2, dout, saved.pre2.data(), saved.mean2.data(),
                     saved.rstd2.data(), w.g2, R, D);
  std::fill(dact, dact + n, S(0));
  linear_backward(dact, g.w2, g.b2, tmp, act, w.w2, R, D, D);
  for (size_t i = 0; i < n; ++i)
    if (!(act[i] > 0)) dact[i] = 0;
  std::fill(tmp, tmp + n, S(0));
  layernorm_backward(tmp, g.g1, g.be1, dact, saved.sum.data(), saved.mean1.data(),
                     saved.rstd1.data(), w.g1, R, D);
  linear_backward(static_cast<S*>(nullptr), g.wa, g.ba, tmp, a, w.wa, R, 2, D);
  if (w.wb) linear_backward(static_cast<S*>(nullptr), g.wb, g.bb, tmp, b, w.wb, R, 2, D);
}

// ---------------------------------------------------------------- tables and tokens

template <typename S>
void add_rows_forward(S* x, const S* table, int G, int rows, int offset, int n, int D) {
  for (int g = 0; g < G; ++g)
    for (int i = 0; i < n; ++i) {
      S* xr = x + (static_cast<size_t>(g) * rows + offset + i) * D;
      const S* t = table + static_cast<size_t>(i) * D;
      for (int d = 0; d < D; ++d) xr[d] += t[d];
    }
}

template <typename S>
void add_rows_backward(S* dtable, const S* dx, int G, int rows, int offset, int n, int D) {
  for (int g = 0; g < G; ++g)
    for (int i = 0; i < n; ++i) {
      const S* dr = dx + (static_cast<size_t>(g) * rows + offset + i) * D;
      S* t = dtable + static_cast<size_t>(i) * D;
      for (int d = 0; d < D; ++d) t[d] += dr[d];
    }
}

// ---------------------------------------------------------------- instantiations

#define DICE_GRAD_INSTANTIATE(S)                                                                   \
  template void linear_forward<S>(S*, const S*, const S*, const S*, int, int, int);                \
  template void linear_backward<S>(S*, S*, S*, const S*, const S*, const S*, int, int, int);       \
  template void layernorm_forward<S>(S*, S*, S*, const S*, const S*, const S*, int, int);          \
  template void layernorm_backward<S>(S*, S*, S*, const S*, const S*, const S*, const S*,          \
                                      const S*, int, int);                                         \
  template void relu_forward<S>(S*, const S*, size_t);                                             \
  template void relu_backward<S>(S*, const S*, const S*, size_t);                                  \
  template void dropout_apply<S>(S*, const S*, const uint8_t*, size_t, double);                    \
  template void dropout_backward<S>(S*, const S*, const uint8_t*, size_t, double);                 \
  template double softmax_cross_entropy_forward<S>(S*, const S*, const S*, int, int);              \
  template void softmax_cross_entropy_backward<S>(S*, const S*, const S*, double, int, int);       \
  template double pairwise_rank_forward<S>(const S*, const S*, int, int);                          \
  template void pairwise_rank_backward<S>(S*, const S*, const S*, double, int, int);               \
  template void attention_forward<S>(S*, int, S*, const uint8_t*, double, const S*, int, const S*, \
                                     int, const S*, int, const uint8_t*, int, int, int, int, int, \
                                     const int*);                                                 \
  template void attention_backward<S>(S*, int, S*, int, S*, int, const S*, int, const S*,          \
                                      const uint8_t*, double, const S*, int, const S*, int,        \
                                      const S*, int, int, int, int, int, int, const int*);         \
  template void mha_forward<S>(S*, MhaSaved<S>&, const S*, const S*, const S*, const S*, const S*, \
                               const S*, const uint8_t*, int, int, int, int, int, double, Rng*,   \
                               const int*);                                                       \
  template void mha_backward<S>(S*, S*, S*, S*, S*, S*, const S*, MhaSaved<S>&, const S*,          \
                                const S*, const S*, const S*, int, int, int, int, int, double,    \
                                const int*);                                                      \
  template void ffn_forward<S>(S*, FfnSaved<S>&, const S*, const S*, const S*, const S*, const S*, \
                               int, int, int, double, Rng*);                                       \
  template void ffn_backward<S>(S*, S*, S*, S*, S*, const S*, FfnSaved<S>&, const S*, const S*,    \
                                const S*, int, int, int, double);                                  \
  template void csl_forward<S>(S*, CslSaved<S>&, const S*, const S*, const S*, const S*, const S*, \
                               const S*, const S*, int, int, int, int, int);                       \
  template void csl_backward<S>(S*, S*, S*, S*, S*, S*, S*, const S*, CslSaved<S>&, const S*,      \
                                const S*, const S*, const S*, const S*, int, int, int, int, int);  \
  template void embed_forward<S>(S*, EmbedSaved<S>&, const S*, const S*, const EmbedWeights<S>&,   \
                                 int, int);                                                        \
  template void embed_backward<S>(const EmbedGrads<S>&, const S*, EmbedSaved<S>&, const S*,        \
                                  const S*, const EmbedWeights<S>&, int, int);                     \
  template void add_rows_forward<S>(S*, const S*, int, int, int, int, int);                        \
  template void add_rows_backward<S>(S*, const S*, int, int, int, int, int);

DICE_GRAD_INSTANTIATE(float)
DICE_GRAD_INSTANTIATE(double)
#undef DICE_GRAD_INSTANTIATE

}  // namespace grad
}  // namespace dice
