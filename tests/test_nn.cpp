// Each nn op against a naive double-precision reference on odd sizes.
// Letters: R rows, I in, O out, D width, B groups, Tq/Tk tokens per group, h heads.
// GCC 12 flags its own _mm512_reduce_add_ps (used below) as reading an uninitialised value, a
// false positive (GCC bug 105593) that must be silenced before the intrinsic headers load.
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <catch2/catch.hpp>
#include <cmath>
#include <vector>

#include "core/model/nn.h"
#include "core/base/rng.h"

using namespace dice;

namespace {

std::vector<float> randn(size_t n, uint64_t stream, float scale = 1.0f) {
  std::vector<float> v(n);
  normal_fill(v.data(), n, 42, stream);
  for (float& x : v) x *= scale;
  return v;
}

std::vector<double> naive_linear(const std::vector<float>& x, const std::vector<float>& w,
                                 const float* b, int R, int I, int O) {
  std::vector<double> y(static_cast<size_t>(R) * O);
  for (int r = 0; r < R; ++r)
    for (int o = 0; o < O; ++o) {
      double s = b ? b[o] : 0.0;
      for (int i = 0; i < I; ++i) s += double(x[r * I + i]) * w[o * I + i];
      y[r * O + o] = s;
    }
  return y;
}

template <class A, class B>
void require_close(const A& got, const B& want, double tol) {
  REQUIRE(got.size() == want.size());
  for (size_t i = 0; i < got.size(); ++i) {
    INFO("index " << i);
    REQUIRE(std::abs(double(got[i]) - double(want[i])) <= tol * (1 + std::abs(double(want[i]))));
  }
}

// Reference attention with explicit masks; fully masked queries give 0.
std::vector<double> naive_attention(const std::vector<float>& q, const std::vector<float>& k,
                                    const std::vector<float>& v, const std::vector<uint8_t>* mask,
                                    int B, int Tq, int Tk, int D, int h,
                                    std::vector<double>* probs = nullptr) {
  const int dh = D / h;
  std::vector<double> out(static_cast<size_t>(B) * Tq * D, 0.0);
  if (probs) probs->assign(static_cast<size_t>(B) * h * Tq * Tk, 0.0);
  for (int b = 0; b < B; ++b)
    for (int hh = 0; hh < h; ++hh)
      for (int i = 0; i < Tq; ++i) {
        std::vector<double> s(Tk, -INFINITY);
        double mx = -INFINITY;
        for (int j = 0; j < Tk; ++j) {
          if (mask && !(*mask)[b * Tk + j]) continue;
          double d = 0;
          for (int c = 0; c < dh; ++c)
            d += double(q[(b * Tq + i) * D + hh * dh + c]) * k[(b * Tk + j) * D + hh * dh + c];
          s[j] = d / std::sqrt(double(dh));
          mx = std::max(mx, s[j]);
        }
        if (mx == -INFINITY) continue;
        double sum = 0;
        for (int j = 0; j < Tk; ++j) sum += (s[j] == -INFINITY) ? 0 : std::exp(s[j] - mx);
        for (int j = 0; j < Tk; ++j) {
          const double p = (s[j] == -INFINITY) ? 0 : std::exp(s[j] - mx) / sum;
          if (probs) (*probs)[((b * h + hh) * Tq + i) * Tk + j] = p;
          for (int c = 0; c < dh; ++c)
            out[(b * Tq + i) * D + hh * dh + c] += p * v[(b * Tk + j) * D + hh * dh + c];
        }
      }
  return out;
}

}  // namespace

TEST_CASE("linear_forward matches the naive product on odd sizes") {
  for (auto [R, I, O] : {std::tuple{7, 13, 5}, std::tuple{1, 2, 3}, std::tuple{19, 33, 17}}) {
    const auto x = randn(R * I, 1), w = randn(O * I, 2), b = randn(O, 3);
    std::vector<float> y(R * O);
    linear_forward(y.data(), x.data(), w.data(), b.data(), R, I, O);
    require_close(y, naive_linear(x, w, b.data(), R, I, O), 1e-5);
    linear_forward(y.data(), x.data(), w.data(), nullptr, R, I, O);
    require_close(y, naive_linear(x, w, nullptr, R, I, O), 1e-5);
  }
}

TEST_CASE("layernorm_forward normalises each row with eps 1e-5 and keeps mean and rstd") {
  const int R = 5, D = 37;
  auto x = randn(R * D, 4, 3.0f);
  for (int d = 0; d < D; ++d) x[2 * D + d] = 1.5f;  // a constant row: variance 0, eps matters
  const auto g = randn(D, 5), b = randn(D, 6);
  std::vector<float> y(R * D), mean(R), rstd(R);
  layernorm_forward(y.data(), mean.data(), rstd.data(), x.data(), g.data(), b.data(), R, D);
  std::vector<double> want(R * D), want_mean(R), want_rstd(R);
  for (int r = 0; r < R; ++r) {
    double mu = 0, var = 0;
    for (int d = 0; d < D; ++d) mu += x[r * D + d];
    mu /= D;
    for (int d = 0; d < D; ++d) var += (x[r * D + d] - mu) * (x[r * D + d] - mu);
    var /= D;
    const double rs = 1 / std::sqrt(var + 1e-5);
    want_mean[r] = mu;
    want_rstd[r] = rs;
    for (int d = 0; d < D; ++d) want[r * D + d] = (x[r * D + d] - mu) * rs * g[d] + b[d];
  }
  require_close(y, want, 1e-4);
  require_close(mean, want_mean, 1e-5);
  require_close(rstd, want_rstd, 1e-4);
  layernorm_forward(x.data(), nullptr, nullptr, x.data(), g.data(), b.data(), R, D);  // in place
  require_close(x, want, 1e-4);
}

TEST_CASE("relu, sigmoid and softmax are elementwise / row-wise as defined") {
  const auto x = randn(3 * 11, 7, 4.0f);
  std::vector<float> y(x.size());
  relu_forward(y.data(), x.data(), x.size());
  for (size_t i = 0; i < x.size(); ++i) REQUIRE(y[i] == (x[i] > 0 ? x[i] : 0.0f));
  sigmoid_forward(y.data(), x.data(), x.size());
  for (size_t i = 0; i < x.size(); ++i) REQUIRE(y[i] == Approx(1 / (1 + std::exp(-double(x[i])))));
  softmax_forward(y.data(), x.data(), 3, 11);
  for (int r = 0; r < 3; ++r) {
    double mx = -INFINITY, sum = 0;
    for (int c = 0; c < 11; ++c) mx = std::max(mx, double(x[r * 11 + c]));
    for (int c = 0; c < 11; ++c) sum += std::exp(x[r * 11 + c] - mx);
    for (int c = 0; c < 11; ++c)
      REQUIRE(y[r * 11 + c] == Approx(std::exp(x[r * 11 + c] - mx) / sum).epsilon(1e-5));
  }
}

TEST_CASE("attention_forward matches the reference with masks, incl. fully masked groups") {
  // (B, Tq, Tk, D, h): short groups with head width 16/32 take the vector path, the others the
  // generic one; both must agree with the reference.
  for (auto [B, Tq, Tk, D, h] :
       {std::tuple{3, 5, 7, 32, 2}, std::tuple{4, 12, 12, 64, 2}, std::tuple{3, 4, 19, 12, 3},
        std::tuple{2, 1, 16, 16, 1}, std::tuple{3, 3, 5, 15, 5}}) {
    INFO("B " << B << " Tq " << Tq << " Tk " << Tk << " D " << D << " h " << h);
    const auto q = randn(B * Tq * D, 10), k = randn(B * Tk * D, 11), v = randn(B * Tk * D, 12);
    std::vector<uint8_t> mask(B * Tk);
    for (int i = 0; i < B * Tk; ++i) mask[i] = (i * 7 + 3) % 5 != 0;
    for (int j = 0; j < Tk; ++j) mask[1 * Tk + j] = 0;  // group 1: every key masked
    std::vector<float> out(B * Tq * D, 99.0f), probs(B * h * Tq * Tk);
    std::vector<double> want_probs;
    attention_forward(out.data(), D, probs.data(), q.data(), D, k.data(), D, v.data(), D,
                      mask.data(), B, Tq, Tk, D, h);
    require_close(out, naive_attention(q, k, v, &mask, B, Tq, Tk, D, h, &want_probs), 1e-5);
    require_close(probs, want_probs, 1e-5);
    for (int i = 0; i < Tq * D; ++i) REQUIRE(out[Tq * D + i] == 0.0f);
    attention_forward(out.data(), D, nullptr, q.data(), D, k.data(), D, v.data(), D, nullptr, B, Tq,
                      Tk, D, h);
    require_close(out, naive_attention(q, k, v, nullptr, B, Tq, Tk, D, h), 1e-5);
  }
}

TEST_CASE("attention_forward reads strided q/k/v (one QKV buffer) and writes a strided output") {
  const int B = 2, T = 6, D = 32, h = 2, ld = 3 * D;
  const auto qkv = randn(B * T * ld, 13);
  std::vector<float> q(B * T * D), k(B * T * D), v(B * T * D);
  for (int r = 0; r < B * T; ++r)
    for (int c = 0; c < D; ++c) {
      q[r * D + c] = qkv[r * ld + c];
      k[r * D + c] = qkv[r * ld + D + c];
      v[r * D + c] = qkv[r * ld + 2 * D + c];
    }
  std::vector<float> out(B * T * (D + 5));
  attention_forward(out.data(), D + 5, nullptr, qkv.data(), ld, qkv.data() + D, ld,
                    qkv.data() + 2 * D, ld, nullptr, B, T, T, D, h);
  const auto want = naive_attention(q, k, v, nullptr, B, T, T, D, h);
  for (int r = 0; r < B * T; ++r)
    for (int c = 0; c < D; ++c)
      REQUIRE(out[r * (D + 5) + c] == Approx(want[r * D + c]).margin(1e-5));
}

TEST_CASE("mha_forward is in_proj, attention, out_proj") {
  const int B = 3, Tq = 2, Tk = 5, D = 12, h = 3;
  const auto query = randn(B * Tq * D, 20), kv = randn(B * Tk * D, 21);
  const auto w_in = randn(3 * D * D, 22, 0.3f), b_in = randn(3 * D, 23);
  const auto w_out = randn(D * D, 24, 0.3f), b_out = randn(D, 25);
  std::vector<uint8_t> mask(B * Tk, 1);
  mask[2] = 0;
  for (int j = 0; j < Tk; ++j) mask[2 * Tk + j] = 0;  // group 2 fully masked → out_proj bias
  std::vector<float> out(B * Tq * D);
  mha_forward(out.data(), nullptr, query.data(), kv.data(), w_in.data(), b_in.data(), w_out.data(),
              b_out.data(), mask.data(), B, Tq, Tk, D, h);
  auto part = [&](int which, const std::vector<float>& x, int R) {
    std::vector<float> w(w_in.begin() + which * D * D, w_in.begin() + (which + 1) * D * D);
    const auto y = naive_linear(x, w, b_in.data() + which * D, R, D, D);
    return std::vector<float>(y.begin(), y.end());
  };
  const auto a = naive_attention(part(0, query, B * Tq), part(1, kv, B * Tk), part(2, kv, B * Tk),
                                 &mask, B, Tq, Tk, D, h);
  const auto want =
      naive_linear(std::vector<float>(a.begin(), a.end()), w_out, b_out.data(), B * Tq, D, D);
  require_close(out, want, 1e-4);
  for (int i = 0; i < Tq * D; ++i) REQUIRE(out[2 * Tq * D + i] == Approx(b_out[i % D]));
}

TEST_CASE("ffn_forward is linear, relu, linear") {
  const int R = 5, D = 9, F = 14;
  const auto x = randn(R * D, 30), w1 = randn(F * D, 31), b1 = randn(F, 32), w2 = randn(D * F, 33),
             b2 = randn(D, 34);
  std::vector<float> out(R * D), hidden(R * F);
  ffn_forward(out.data(), hidden.data(), x.data(), w1.data(), b1.data(), w2.data(), b2.data(), R, D,
              F);
  auto h = naive_linear(x, w1, b1.data(), R, D, F);
  for (double& v : h) v = std::max(v, 0.0);
  require_close(hidden, h, 1e-5);
  require_close(out, naive_linear(std::vector<float>(h.begin(), h.end()), w2, b2.data(), R, F, D),
                1e-4);
}

TEST_CASE("ConcatSquashLinear: (W x + b) * sigmoid(G ctx + g) + B_h ctx") {
  const int R = 6, I = 3, O = 7, C = 19;
  const auto x = randn(R * I, 40), w = randn(O * I, 41), b = randn(O, 42), ctx = randn(C, 43),
             gw = randn(O * C, 44, 0.3f), gb = randn(O, 45), hw = randn(O * C, 46, 0.3f);
  std::vector<float> gate(O), shift(O), out(R * O);
  csl_context(gate.data(), shift.data(), ctx.data(), gw.data(), gb.data(), hw.data(), C, O);
  csl_apply(out.data(), x.data(), w.data(), b.data(), gate.data(), shift.data(), R, I, O);
  const auto main = naive_linear(x, w, b.data(), R, I, O);
  const auto g = naive_linear(ctx, gw, gb.data(), 1, C, O);
  const auto s = naive_linear(ctx, hw, nullptr, 1, C, O);
  std::vector<double> want(R * O);
  for (int r = 0; r < R; ++r)
    for (int o = 0; o < O; ++o) want[r * O + o] = main[r * O + o] / (1 + std::exp(-g[o])) + s[o];
  require_close(out, want, 1e-5);
}

TEST_CASE("sinusoidal positional encoding follows Vaswani's table") {
  const int T = 12, D = 10;
  std::vector<float> pe(T * D);
  sinusoidal_pe(pe.data(), T, D);
  for (int p = 0; p < T; ++p)
    for (int i = 0; 2 * i < D; ++i) {
      const double a = p * std::pow(10000.0, -2.0 * i / D);
      REQUIRE(pe[p * D + 2 * i] == Approx(std::sin(a)).margin(1e-6));
      REQUIRE(pe[p * D + 2 * i + 1] == Approx(std::cos(a)).margin(1e-6));
    }
  REQUIRE(pe[0] == 0.0f);
  REQUIRE(pe[1] == 1.0f);
}

TEST_CASE("dropout is the identity at inference and inverted Bernoulli in training") {
  const auto x = randn(4000, 50);
  std::vector<float> y(x.size());
  std::vector<uint8_t> keep(x.size());
  Rng rng(1);
  dropout_forward(y.data(), keep.data(), x.data(), x.size(), 0.5, false, rng);
  REQUIRE(y == x);
  dropout_forward(y.data(), keep.data(), x.data(), x.size(), 0.25, true, rng);
  size_t kept = 0;
  for (size_t i = 0; i < x.size(); ++i) {
    kept += keep[i];
    REQUIRE(y[i] == Approx(keep[i] ? x[i] / 0.75 : 0.0));
  }
  REQUIRE(kept > 2800);
  REQUIRE(kept < 3200);
  Rng a(9), b(9);
  std::vector<float> ya(x.size()), yb(x.size());
  dropout_forward(ya.data(), nullptr, x.data(), x.size(), 0.1, true, a);
  dropout_forward(yb.data(), nullptr, x.data(), x.size(), 0.1, true, b);
  REQUIRE(ya == yb);
}

TEST_CASE("linear_packed matches the naive product for odd sizes and every epilogue step") {
  for (int I : {1, 2, 3, 17, 130})
    for (int O : {1, 2, 5, 31, 32, 33, 65})
      for (int R : {1, 5, 12, 13, 25}) {
        INFO("R " << R << " I " << I << " O " << O);
        const auto x = randn(R * (I + 3), 60 + I), w = randn(O * I, 61 + O), b = randn(O, 62);
        const auto scale = randn(O, 63), shift = randn(O, 64), res = randn(R * (O + 1), 65);
        Epilogue ep;
        ep.col_scale = scale.data();
        ep.col_shift = shift.data();
        ep.residual = res.data();
        ep.ldr = O + 1;
        ep.relu = (O % 2) == 1;
        const PackedLinear layer = pack_linear(w.data(), b.data(), I, O);
        std::vector<float> out(R * (O + 2), -7.0f);
        linear_packed(out.data(), O + 2, x.data(), I + 3, R, layer, ep);
        std::vector<float> xc(R * I);
        for (int r = 0; r < R; ++r)
          for (int i = 0; i < I; ++i) xc[r * I + i] = x[r * (I + 3) + i];
        const auto lin = naive_linear(xc, w, b.data(), R, I, O);
        for (int r = 0; r < R; ++r) {
          for (int o = 0; o < O; ++o) {
            double v = lin[r * O + o] * scale[o] + shift[o] + res[r * (O + 1) + o];
            if (ep.relu) v = std::max(v, 0.0);
            REQUIRE(out[r * (O + 2) + o] == Approx(v).epsilon(1e-4).margin(1e-4));
          }
          REQUIRE(out[r * (O + 2) + O] == -7.0f);  // the padding columns stay untouched
          REQUIRE(out[r * (O + 2) + O + 1] == -7.0f);
        }
        std::vector<float> plain(R * O);
        linear_packed(plain.data(), O, xc.data(), I, R, layer);
        require_close(plain, lin, 1e-4);
      }
}

TEST_CASE("linear_packed gives each row the same bits whatever the other rows are") {
  if (!linear_packed_uses_avx512()) return;  // the Eigen fallback blocks by R
  const int R = 29, I = 128, O = 96;
  const auto x = randn(R * I, 70), w = randn(O * I, 71), b = randn(O, 72);
  const PackedLinear layer = pack_linear(w.data(), b.data(), I, O);
  std::vector<float> all(R * O), one(O);
  linear_packed(all.data(), O, x.data(), I, R, layer);
  for (int r = 0; r < R; ++r) {
    linear_packed(one.data(), O, x.data() + r * I, I, 1, layer);
    for (int o = 0; o < O; ++o) REQUIRE(one[o] == all[r * O + o]);
  }
}

#ifdef __AVX512F__
#include <immintrin.h>

#include "core/model/simd.h"

TEST_CASE("simd::reduce_add16 adds each vector's lanes exactly as _mm512_reduce_add_ps") {
  // The training attention's 16-key dot products rely on it to keep head_dot's rounding; values
  // over 40 binades make any other order of the adds show.
  Rng rng(5);
  for (int trial = 0; trial < 2000; ++trial) {
    alignas(64) float m[16][16];
    for (auto& row : m)
      for (float& x : row)
        x = static_cast<float>((rng.uniform() - 0.5) * std::exp2(40 * rng.uniform() - 20));
    __m512 v[16];
    float expected[16];
    for (int j = 0; j < 16; ++j) {
      v[j] = _mm512_load_ps(m[j]);
      expected[j] = _mm512_reduce_add_ps(v[j]);
    }
    alignas(64) float got[16];
    _mm512_store_ps(got, simd::reduce_add16(v));
    for (int j = 0; j < 16; ++j) REQUIRE(got[j] == expected[j]);
  }
}
#endif
