// Dimension letters as in nn.h: R rows, I in, O out, D width, F hidden, B groups, Tq/Tk tokens.
// GCC 12 reports its own _mm512_undefined_ps() placeholder inside AVX-512 intrinsics (ours and
// Eigen's GEMM packing) as "may be used uninitialized", a known false positive (GCC bug 105593).
// It must be silenced before the intrinsic headers are first included.
#ifndef __clang__  // clang has no such warning group and would warn about the pragma
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#pragma GCC diagnostic ignored "-Wuninitialized"

#include "core/model/nn.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <utility>

#include "core/base/common.h"

#ifdef __AVX512F__
#include <immintrin.h>

#include "core/model/simd.h"
#endif

namespace dice {

namespace {
using RowMajor = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Strided = Eigen::Map<RowMajor, Eigen::Unaligned, Eigen::OuterStride<>>;
using CStrided = Eigen::Map<const RowMajor, Eigen::Unaligned, Eigen::OuterStride<>>;
}  // namespace

void linear_forward(float* out, const float* in, const float* weight, const float* bias, int R,
                    int I, int O) {
  MatMap y(out, R, O);
  CMatMap x(in, R, I);
  CMatMap w(weight, O, I);
  y.noalias() = x * w.transpose();
  if (bias) y.rowwise() += Eigen::Map<const Eigen::RowVectorXf>(bias, O);
}

namespace {
// Sums with 16 independent partial sums, so the compiler vectorises the loop without
// -ffast-math (a single running sum would be a serial dependency chain).
inline float sum16(const float* x, int n) {
  float acc[16] = {0};
  int i = 0;
  for (; i + 16 <= n; i += 16)
    for (int l = 0; l < 16; ++l) acc[l] += x[i + l];
  float s = 0;
  for (; i < n; ++i) s += x[i];
  for (int l = 0; l < 16; ++l) s += acc[l];
  return s;
}
inline float sq_dev16(const float* x, float mu, int n) {
  float acc[16] = {0};
  int i = 0;
  for (; i + 16 <= n; i += 16)
    for (int l = 0; l < 16; ++l) acc[l] += (x[i + l] - mu) * (x[i + l] - mu);
  float s = 0;
  for (; i < n; ++i) s += (x[i] - mu) * (x[i] - mu);
  for (int l = 0; l < 16; ++l) s += acc[l];
  return s;
}
// Dot product with 16 partial sums (vectorised, see sum16).
inline float dot16(const float* a, const float* b, int n) {
  float acc[16] = {0};
  int i = 0;
  for (; i + 16 <= n; i += 16)
    for (int l = 0; l < 16; ++l) acc[l] += a[i + l] * b[i + l];
  float s = 0;
  for (; i < n; ++i) s += a[i] * b[i];
  for (int l = 0; l < 16; ++l) s += acc[l];
  return s;
}
}  // namespace

void relu_forward(float* out, const float* in, size_t n) {
  for (size_t i = 0; i < n; ++i) out[i] = in[i] > 0 ? in[i] : 0.0f;
}

void sigmoid_forward(float* out, const float* in, size_t n) {
  for (size_t i = 0; i < n; ++i) out[i] = 1.0f / (1.0f + std::exp(-in[i]));
}

void softmax_forward(float* out, const float* in, int R, int C) {
  for (int r = 0; r < R; ++r) {
    const float* x = in + static_cast<size_t>(r) * C;
    float* y = out + static_cast<size_t>(r) * C;
    float mx = -INFINITY;
    for (int c = 0; c < C; ++c) mx = std::max(mx, x[c]);
    float sum = 0;
    for (int c = 0; c < C; ++c) {
      y[c] = std::exp(x[c] - mx);
      sum += y[c];
    }
    const float inv = 1.0f / sum;
    for (int c = 0; c < C; ++c) y[c] *= inv;
  }
}

#ifdef __AVX512F__
namespace {
using simd::exp512;
using simd::transpose16;

// Attention for short groups (Tq, Tk ≤ 16, head width a multiple of 16), the denoiser's 12×12
// case. Queries sit in the vector lanes: the scores against key j are one vector over the
// queries, so the softmax over keys is elementwise across Tk vectors and needs no horizontal
// reduction, and the Tk score vectors are independent (no FMA latency chain).
// Tk is a template parameter so the Tk score vectors live in registers. The queries reach the
// lanes by a 16×16 register transpose per 16 head columns, and each query's weighted sum reads
// the Tk value rows from registers loaded once per head: every sum is taken in the same order
// as by one scalar loop over d, then j, so results do not depend on this layout.
template <int Tk>
void attention_small(float* out, int ldo, float* probs, const float* q, int ldq, const float* k,
                     int ldk, const float* v, int ldv, const uint8_t* key_mask, int B, int Tq,
                     int D, int heads) {
  const int dh = D / heads;
  const __m512 scale = _mm512_set1_ps(1.0f / std::sqrt(static_cast<float>(dh)));
  alignas(64) float pt[16 * 16];  // softmax weights transposed: pt[j·16 + i] = p_ij
  // Two 16-column value blocks in registers at a time while they fit beside the accumulators.
  constexpr bool kPairs = Tk <= 12;
  for (int b = 0; b < B; ++b) {
    const uint8_t* mask = key_mask ? key_mask + static_cast<size_t>(b) * Tk : nullptr;
    bool any_key = !mask;
    for (int j = 0; mask && j < Tk; ++j) any_key |= mask[j] != 0;
    for (int hh = 0; hh < heads; ++hh) {
      if (!any_key) {  // every key masked: no information flows, the output stays 0
        for (int i = 0; i < Tq; ++i) {
          float* oi = out + static_cast<size_t>(b * Tq + i) * ldo + hh * dh;
          std::fill(oi, oi + dh, 0.0f);
          if (probs)
            std::fill_n(probs + ((static_cast<size_t>(b) * heads + hh) * Tq + i) * Tk, Tk, 0.0f);
        }
        continue;
      }
      __m512 s[Tk];
#pragma GCC unroll 16
      for (int j = 0; j < Tk; ++j) s[j] = _mm512_setzero_ps();
      for (int c0 = 0; c0 < dh; c0 += 16) {
        __m512 qt[16];  // after the transpose qt[d] = (q_0[c0 + d], …, q_{Tq−1}[c0 + d], 0, …)
#pragma GCC unroll 16
        for (int i = 0; i < 16; ++i)
          qt[i] = i < Tq ? _mm512_loadu_ps(q + static_cast<size_t>(b * Tq + i) * ldq + hh * dh + c0)
                         : _mm512_setzero_ps();
        transpose16(qt);
#pragma GCC unroll 16
        for (int d = 0; d < 16; ++d)
#pragma GCC unroll 16
          for (int j = 0; j < Tk; ++j)
            s[j] = _mm512_fmadd_ps(
                _mm512_set1_ps(k[static_cast<size_t>(b * Tk + j) * ldk + hh * dh + c0 + d]), qt[d],
                s[j]);
      }
      __m512 mx = _mm512_set1_ps(-INFINITY);
#pragma GCC unroll 16
      for (int j = 0; j < Tk; ++j) {
        if (mask && !mask[j]) continue;
        s[j] = _mm512_mul_ps(s[j], scale);
        mx = _mm512_max_ps(mx, s[j]);
      }
      __m512 sum = _mm512_setzero_ps();
#pragma GCC unroll 16
      for (int j = 0; j < Tk; ++j) {
        s[j] = (mask && !mask[j]) ? _mm512_setzero_ps() : exp512(_mm512_sub_ps(s[j], mx));
        sum = _mm512_add_ps(sum, s[j]);
      }
      const __m512 inv = _mm512_div_ps(_mm512_set1_ps(1.0f), sum);
#pragma GCC unroll 16
      for (int j = 0; j < Tk; ++j) _mm512_store_ps(pt + j * 16, _mm512_mul_ps(s[j], inv));
      if (probs)
        for (int i = 0; i < Tq; ++i) {
          float* pi = probs + ((static_cast<size_t>(b) * heads + hh) * Tq + i) * Tk;
          for (int j = 0; j < Tk; ++j) pi[j] = pt[j * 16 + i];
        }
      const float* vh = v + static_cast<size_t>(b * Tk) * ldv + hh * dh;
      float* oh = out + static_cast<size_t>(b * Tq) * ldo + hh * dh;
      int c = 0;
      for (; kPairs && c + 32 <= dh; c += 32) {
        __m512 v0[Tk], v1[Tk];
#pragma GCC unroll 16
        for (int j = 0; j < Tk; ++j) {
          v0[j] = _mm512_loadu_ps(vh + static_cast<size_t>(j) * ldv + c);
          v1[j] = _mm512_loadu_ps(vh + static_cast<size_t>(j) * ldv + c + 16);
        }
        for (int i = 0; i < Tq; ++i) {
          __m512 a0 = _mm512_setzero_ps(), a1 = _mm512_setzero_ps();
#pragma GCC unroll 16
          for (int j = 0; j < Tk; ++j) {
            const __m512 p = _mm512_set1_ps(pt[j * 16 + i]);
            a0 = _mm512_fmadd_ps(p, v0[j], a0);
            a1 = _mm512_fmadd_ps(p, v1[j], a1);
          }
          _mm512_storeu_ps(oh + static_cast<size_t>(i) * ldo + c, a0);
          _mm512_storeu_ps(oh + static_cast<size_t>(i) * ldo + c + 16, a1);
        }
      }
      for (; c < dh; c += 16) {
        __m512 v0[Tk];
#pragma GCC unroll 16
        for (int j = 0; j < Tk; ++j) v0[j] = _mm512_loadu_ps(vh + static_cast<size_t>(j) * ldv + c);
        for (int i = 0; i < Tq; ++i) {
          __m512 a0 = _mm512_setzero_ps();
#pragma GCC unroll 16
          for (int j = 0; j < Tk; ++j)
            a0 = _mm512_fmadd_ps(_mm512_set1_ps(pt[j * 16 + i]), v0[j], a0);
          _mm512_storeu_ps(oh + static_cast<size_t>(i) * ldo + c, a0);
        }
      }
    }
  }
}
using AttentionKernel = void (*)(float*, int, float*, const float*, int, const float*, int,
                                 const float*, int, const uint8_t*, int, int, int, int);
template <int... T>
constexpr std::array<AttentionKernel, sizeof...(T)> make_attention(
    std::integer_sequence<int, T...>) {
  return {&attention_small<T + 1>...};
}
constexpr auto kAttention = make_attention(std::make_integer_sequence<int, 16>{});
}  // namespace
#endif

#ifdef __AVX512F__
namespace {
// Layer norm of up to 16 rows at once (D a multiple of 16), bitwise as the one-row loop below:
// each row's 16 lane partials accumulate in the same order, a register transpose puts row r's
// partials in lane r, and the lanes are added in sum16's order (0 + lane 0 + lane 1 + …).
// kFull: exactly 16 rows, so the per-row guards compile away.
template <bool kFull>
void layernorm_rows16(float* out, float* mean, float* rstd, const float* in, const float* gamma,
                      const float* beta, int rows, int D) {
  if (kFull) rows = 16;
  const auto row = [&](int r) { return in + static_cast<size_t>(r) * D; };
  const __m512 zero = _mm512_setzero_ps(), width = _mm512_set1_ps(static_cast<float>(D));
  __m512 acc[16];
#pragma GCC unroll 16
  for (int r = 0; r < 16; ++r) acc[r] = zero;
  for (int c = 0; c < D; c += 16)
#pragma GCC unroll 16
    for (int r = 0; r < 16; ++r)
      if (kFull || r < rows) acc[r] = _mm512_add_ps(acc[r], _mm512_loadu_ps(row(r) + c));
  const __m512 mu = _mm512_div_ps(simd::add_lanes_in_order16(acc), width);
  alignas(64) float mu_lane[16];
  _mm512_store_ps(mu_lane, mu);
#pragma GCC unroll 16
  for (int r = 0; r < 16; ++r) acc[r] = zero;
  for (int c = 0; c < D; c += 16)
#pragma GCC unroll 16
    for (int r = 0; r < 16; ++r)
      if (kFull || r < rows) {
        const __m512 t = _mm512_sub_ps(_mm512_loadu_ps(row(r) + c), _mm512_set1_ps(mu_lane[r]));
        acc[r] = _mm512_fmadd_ps(t, t, acc[r]);
      }
  const __m512 rs = _mm512_div_ps(
      _mm512_set1_ps(1.0f),
      _mm512_sqrt_ps(_mm512_add_ps(_mm512_div_ps(simd::add_lanes_in_order16(acc), width),
                                   _mm512_set1_ps(kLayerNormEps))));
  alignas(64) float rs_lane[16];
  _mm512_store_ps(rs_lane, rs);
  const __mmask16 valid = kFull ? __mmask16(0xFFFF) : static_cast<__mmask16>((1u << rows) - 1);
  if (mean) _mm512_mask_storeu_ps(mean, valid, mu);
  if (rstd) _mm512_mask_storeu_ps(rstd, valid, rs);
  for (int r = 0; r < rows; ++r) {
    const __m512 m = _mm512_set1_ps(mu_lane[r]), s = _mm512_set1_ps(rs_lane[r]);
    const float* x = row(r);
    float* y = out + static_cast<size_t>(r) * D;
#pragma GCC unroll 8
    for (int c = 0; c < D; c += 16)
      _mm512_storeu_ps(y + c,
                       _mm512_fmadd_ps(_mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(x + c), m), s),
                                       _mm512_loadu_ps(gamma + c), _mm512_loadu_ps(beta + c)));
  }
}
}  // namespace
#endif

void layernorm_forward(float* out, float* mean, float* rstd, const float* in, const float* gamma,
                       const float* beta, int R, int D) {
  int r = 0;
#ifdef __AVX512F__
  // In place (out == in) is safe: every statistic is read before a row is written.
  if (D % 16 == 0)
    for (; r < R; r += 16)
      (R - r >= 16 ? layernorm_rows16<true> : layernorm_rows16<false>)(
          out + static_cast<size_t>(r) * D, mean ? mean + r : nullptr, rstd ? rstd + r : nullptr,
          in + static_cast<size_t>(r) * D, gamma, beta, std::min(16, R - r), D);
#endif
  for (; r < R; ++r) {
    const float* x = in + static_cast<size_t>(r) * D;
    float* y = out + static_cast<size_t>(r) * D;
    const float mu = sum16(x, D) / D;
    const float rs = 1.0f / std::sqrt(sq_dev16(x, mu, D) / D + kLayerNormEps);
    for (int d = 0; d < D; ++d) y[d] = (x[d] - mu) * rs * gamma[d] + beta[d];
    if (mean) mean[r] = mu;
    if (rstd) rstd[r] = rs;
  }
}

void attention_forward(float* out, int ldo, float* probs, const float* q, int ldq, const float* k,
                       int ldk, const float* v, int ldv, const uint8_t* key_mask, int B, int Tq,
                       int Tk, int D, int heads) {
  const int dh = D / heads;
#ifdef __AVX512F__
  if (Tk >= 1 && Tk <= 16 && Tq <= 16 && dh % 16 == 0 && dh <= 512)
    return kAttention[Tk - 1](out, ldo, probs, q, ldq, k, ldk, v, ldv, key_mask, B, Tq, D, heads);
#endif
  const float scale = 1.0f / std::sqrt(static_cast<float>(dh));
  // The denoiser calls this with Tk = T_f (12): a stack buffer keeps its loop allocation-free.
  constexpr int kStack = 64;
  float stack_scores[kStack];
  thread_local std::vector<float> heap_scores;
  float* scores = stack_scores;
  if (Tk > kStack) {
    if (static_cast<int>(heap_scores.size()) < Tk) heap_scores.resize(Tk);
    scores = heap_scores.data();
  }
  for (int b = 0; b < B; ++b) {
    const uint8_t* mask = key_mask ? key_mask + static_cast<size_t>(b) * Tk : nullptr;
    for (int hh = 0; hh < heads; ++hh) {
      for (int i = 0; i < Tq; ++i) {
        const float* qi = q + static_cast<size_t>(b * Tq + i) * ldq + hh * dh;
        float* oi = out + static_cast<size_t>(b * Tq + i) * ldo + hh * dh;
        float* pi = probs ? probs + ((static_cast<size_t>(b) * heads + hh) * Tq + i) * Tk : nullptr;
        float mx = -INFINITY;
#ifdef __AVX512F__
        if (dh % 16 == 0) {
          const float* kb = k + static_cast<size_t>(b * Tk) * ldk + hh * dh;
          // dot16's sums (the lanes in order), 16 keys at a time.
          for (int j0 = 0; j0 < Tk; j0 += 16)
            simd::dot_rows16<simd::LaneSum::in_order>(
                scores + j0, qi, kb + static_cast<size_t>(j0) * ldk, static_cast<size_t>(ldk),
                std::min(16, Tk - j0), dh);
          for (int j = 0; j < Tk; ++j) {
            if (mask && !mask[j]) continue;
            scores[j] *= scale;
            mx = std::max(mx, scores[j]);
          }
        } else
#endif
          for (int j = 0; j < Tk; ++j) {
            if (mask && !mask[j]) continue;
            const float* kj = k + static_cast<size_t>(b * Tk + j) * ldk + hh * dh;
            scores[j] = dot16(qi, kj, dh) * scale;
            mx = std::max(mx, scores[j]);
          }
        for (int d = 0; d < dh; ++d) oi[d] = 0;
        if (mx == -INFINITY) {  // every key masked: no information flows, the output stays 0
          if (pi) std::fill(pi, pi + Tk, 0.0f);
          continue;
        }
        float sum = 0;
        for (int j = 0; j < Tk; ++j) {
          if (mask && !mask[j]) {
            scores[j] = 0;
            continue;
          }
          scores[j] = std::exp(scores[j] - mx);
          sum += scores[j];
        }
        const float inv = 1.0f / sum;
        for (int j = 0; j < Tk; ++j) {
          scores[j] *= inv;
          if (pi) pi[j] = scores[j];
        }
        const float* vh = v + static_cast<size_t>(b * Tk) * ldv + hh * dh;
#ifdef __AVX512F__
        if (dh % 16 == 0) {
          // The weighted sum in registers (oi is 0 here), the same adds as the loop below.
          simd::weighted_row_sum(oi, scores, vh, static_cast<size_t>(ldv), Tk, dh);
          continue;
        }
#endif
        for (int j = 0; j < Tk; ++j) {
          const float p = scores[j];
          if (p == 0) continue;
          const float* vj = vh + static_cast<size_t>(j) * ldv;
          for (int d = 0; d < dh; ++d) oi[d] += p * vj[d];
        }
      }
    }
  }
}

void mha_forward(float* out, MhaCache* cache, const float* query, const float* key_value,
                 const float* in_proj_weight, const float* in_proj_bias, const float* out_weight,
                 const float* out_bias, const uint8_t* key_mask, int B, int Tq, int Tk, int D,
                 int heads) {
  thread_local MhaCache local;  // reused: the scorer's M × M calls would page-fault afresh
  MhaCache& c = cache ? *cache : local;
  const size_t nq = static_cast<size_t>(B) * Tq, nk = static_cast<size_t>(B) * Tk;
  c.q.resize(nq * D);
  c.kv.resize(nk * 2 * D);
  c.attn.resize(nq * D);
  c.probs.resize(static_cast<size_t>(B) * heads * Tq * Tk);
  linear_forward(c.q.data(), query, in_proj_weight, in_proj_bias, static_cast<int>(nq), D, D);
  if (nk == 0) {
    // No keys at all (a scene without lanes): every query has only masked keys, so its
    // attention is 0. Skipping the key GEMM also keeps pointer arithmetic off the empty
    // buffer's null data().
    std::fill(c.attn.begin(), c.attn.end(), 0.0f);
  } else {
    // Rows D..3D of in_proj are the key and value projections: one GEMM gives both.
    linear_forward(c.kv.data(), key_value, in_proj_weight + static_cast<size_t>(D) * D,
                   in_proj_bias + D, static_cast<int>(nk), D, 2 * D);
    attention_forward(c.attn.data(), D, c.probs.data(), c.q.data(), D, c.kv.data(), 2 * D,
                      c.kv.data() + D, 2 * D, key_mask, B, Tq, Tk, D, heads);
  }
  linear_forward(out, c.attn.data(), out_weight, out_bias, static_cast<int>(nq), D, D);
}

void ffn_forward(float* out, float* hidden, const float* in, const float* w1, const float* b1,
                 const float* w2, const float* b2, int R, int D, int F) {
  thread_local std::vector<float> local;
  if (!hidden) hidden = ensure(local, static_cast<size_t>(R) * F);
  linear_forward(hidden, in, w1, b1, R, D, F);
  relu_forward(hidden, hidden, static_cast<size_t>(R) * F);
  linear_forward(out, hidden, w2, b2, R, F, D);
}

void csl_context(float* gate_out, float* shift_out, const float* ctx, const float* gate_weight,
                 const float* gate_bias, const float* shift_weight, int C, int O) {
  // One context row: plain dot products (no GEMM machinery, no temporaries).
  for (int o = 0; o < O; ++o) {
    const float* g = gate_weight + static_cast<size_t>(o) * C;
    const float* b = shift_weight + static_cast<size_t>(o) * C;
    float acc_g[16] = {0}, acc_b[16] = {0};
    int c = 0;
    for (; c + 16 <= C; c += 16)
      for (int l = 0; l < 16; ++l) {
        acc_g[l] += g[c + l] * ctx[c + l];
        acc_b[l] += b[c + l] * ctx[c + l];
      }
    float sg = gate_bias ? gate_bias[o] : 0.0f, sb = 0;
    for (; c < C; ++c) {
      sg += g[c] * ctx[c];
      sb += b[c] * ctx[c];
    }
    for (int l = 0; l < 16; ++l) {
      sg += acc_g[l];
      sb += acc_b[l];
    }
    gate_out[o] = 1.0f / (1.0f + std::exp(-sg));
    shift_out[o] = sb;
  }
}

void csl_apply(float* out, const float* in, const float* weight, const float* bias,
               const float* gate, const float* shift, int R, int I, int O) {
  linear_forward(out, in, weight, bias, R, I, O);
  MatMap y(out, R, O);
  y.array().rowwise() *= Eigen::Map<const Eigen::RowVectorXf>(gate, O).array();
  y.rowwise() += Eigen::Map<const Eigen::RowVectorXf>(shift, O);
}

void sinusoidal_pe(float* pe, int T, int D) {
  for (int p = 0; p < T; ++p) {
    for (int i = 0; 2 * i < D; ++i) {
      const double freq = std::pow(10000.0, -2.0 * i / D);
      pe[static_cast<size_t>(p) * D + 2 * i] = static_cast<float>(std::sin(p * freq));
      if (2 * i + 1 < D)
        pe[static_cast<size_t>(p) * D + 2 * i + 1] = static_cast<float>(std::cos(p * freq));
    }
  }
}

void dropout_forward(float* out, uint8_t* keep_mask, const float* in, size_t n, double p,
                     bool training, Rng& rng) {
  if (!training || p <= 0) {
    if (out != in) std::memmove(out, in, n * sizeof(float));
    if (keep_mask) std::fill(keep_mask, keep_mask + n, uint8_t{1});
    return;
  }
  const float scale = static_cast<float>(1.0 / (1.0 - p));
  for (size_t i = 0; i < n; ++i) {
    const bool keep = rng.uniform() >= p;
    if (keep_mask) keep_mask[i] = keep;
    out[i] = keep ? in[i] * scale : 0.0f;
  }
}

// ---- packed linear ----

PackedLinear pack_linear(const float* weight, const float* bias, int I, int O) {
  PackedLinear layer;
  layer.I = I;
  layer.O = O;
  const int panels = (O + kPanel - 1) / kPanel;
  layer.panels.assign(static_cast<size_t>(panels) * I * kPanel, 0.0f);
  for (int p = 0; p < panels; ++p)
    for (int k = 0; k < I; ++k)
      for (int j = 0; j < kPanel && p * kPanel + j < O; ++j)
        layer.panels[(static_cast<size_t>(p) * I + k) * kPanel + j] =
            weight[static_cast<size_t>(p * kPanel + j) * I + k];
  layer.weight.assign(weight, weight + static_cast<size_t>(O) * I);
  layer.bias.assign(O, 0.0f);
  if (bias) std::copy(bias, bias + O, layer.bias.begin());
  return layer;
}

namespace {

#ifdef __AVX512F__
// MR rows × one 32-column panel: 2·MR zmm accumulators (24 at MR = 12, leaving room for the two
// weight vectors and the broadcast), K in index order.
template <int MR>
inline void microkernel(float* out, int ldo, const float* in, int ldi, const float* panel, int K,
                        int col0, int cols, const PackedLinear& layer, const Epilogue& ep) {
  __m512 acc0[MR], acc1[MR];
#pragma GCC unroll 16
  for (int r = 0; r < MR; ++r) {
    acc0[r] = _mm512_setzero_ps();
    acc1[r] = _mm512_setzero_ps();
  }
  for (int k = 0; k < K; ++k) {
    const __m512 w0 = _mm512_loadu_ps(panel + k * kPanel);
    const __m512 w1 = _mm512_loadu_ps(panel + k * kPanel + 16);
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) {
      const __m512 a = _mm512_set1_ps(in[static_cast<size_t>(r) * ldi + k]);
      acc0[r] = _mm512_fmadd_ps(a, w0, acc0[r]);
      acc1[r] = _mm512_fmadd_ps(a, w1, acc1[r]);
    }
  }
  const __mmask16 m0 = cols >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << cols) - 1);
  const __mmask16 m1 = cols >= 32   ? __mmask16(0xFFFF)
                       : cols <= 16 ? __mmask16(0)
                                    : __mmask16((1u << (cols - 16)) - 1);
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
    float* o = out + static_cast<size_t>(r) * ldo + col0;
    _mm512_mask_storeu_ps(o, m0, v0);
    _mm512_mask_storeu_ps(o + 16, m1, v1);
  }
}

using Kernel = void (*)(float*, int, const float*, int, const float*, int, int, int,
                        const PackedLinear&, const Epilogue&);
template <int... MR>
constexpr std::array<Kernel, sizeof...(MR)> make_kernels(std::integer_sequence<int, MR...>) {
  return {&microkernel<MR + 1>...};
}
constexpr int kRows = 12;
constexpr auto kKernels = make_kernels(std::make_integer_sequence<int, kRows>{});

void linear_avx512(float* out, int ldo, const float* in, int ldi, int R, const PackedLinear& layer,
                   const Epilogue& ep) {
  const int panels = (layer.O + kPanel - 1) / kPanel;
  for (int r0 = 0; r0 < R; r0 += kRows) {
    const int rows = std::min(kRows, R - r0);
    Epilogue e = ep;
    if (e.residual) e.residual += static_cast<size_t>(r0) * e.ldr;
    // Rows outer, panels inner: the kRows×I slice of the input stays in L1 while the packed
    // weights (≤ 256 KiB at the paper size) stream from L2.
    for (int p = 0; p < panels; ++p) {
      const int col0 = p * kPanel;
      kKernels[rows - 1](out + static_cast<size_t>(r0) * ldo, ldo,
                         in + static_cast<size_t>(r0) * ldi, ldi,
                         layer.panels.data() + static_cast<size_t>(p) * layer.I * kPanel, layer.I,
                         col0, std::min(kPanel, layer.O - col0), layer, e);
    }
  }
}
#endif

[[maybe_unused]] void linear_eigen(float* out, int ldo, const float* in, int ldi, int R,
                                   const PackedLinear& layer, const Epilogue& ep) {
  Strided y(out, R, layer.O, Eigen::OuterStride<>(ldo));
  CStrided x(in, R, layer.I, Eigen::OuterStride<>(ldi));
  CMatMap w(layer.weight.data(), layer.O, layer.I);
  y.noalias() = x * w.transpose();
  for (int r = 0; r < R; ++r) {
    float* o = out + static_cast<size_t>(r) * ldo;
    const float* res = ep.residual ? ep.residual + static_cast<size_t>(r) * ep.ldr : nullptr;
    for (int c = 0; c < layer.O; ++c) {
      float v = o[c] + layer.bias[c];
      if (ep.col_scale) v *= ep.col_scale[c];
      if (ep.col_shift) v += ep.col_shift[c];
      if (res) v += res[c];
      if (ep.relu) v = std::max(v, 0.0f);
      o[c] = v;
    }
  }
}

}  // namespace

void linear_packed(float* out, int ldo, const float* in, int ldi, int R, const PackedLinear& layer,
                   const Epilogue& epilogue) {
  if (R <= 0) return;
#ifdef __AVX512F__
  linear_avx512(out, ldo, in, ldi, R, layer, epilogue);
#else
  linear_eigen(out, ldo, in, ldi, R, layer, epilogue);
#endif
}

bool linear_packed_uses_avx512() {
#ifdef __AVX512F__
  return true;
#else
  return false;
#endif
}

}  // namespace dice
