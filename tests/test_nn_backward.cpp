// Backward ops against central finite differences, in double precision (the ops are templates;
// the double instantiation runs the same code as the float one used for training), plus the
// float training forwards against the inference ops of core/model/nn.h.
//
// Each check contracts the op's output with a fixed random weight w (loss = Σ w·out) and
// compares the backward (dout = w) with (loss(x + h) − loss(x − h)) / 2h for every input entry.
// Tolerance: with h = 1e-5 in double, truncation error is O(h²·|f'''|) ≈ 1e-10 and rounding
// O(1e-16/h) ≈ 1e-11, so a correct gradient agrees to ~1e-9; 1e-6 relative (to the larger of
// |numeric|, |analytic| and 1e-3) leaves room for ReLU kinks' curvature yet catches any
// wrong term, which is O(1).
//
// Letters: R rows, I in, O out, D width, F hidden, B groups, Tq / Tk tokens, G context groups.
#ifndef __clang__  // clang has no such warning group and would warn about the pragma
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // Eigen + AVX-512, GCC bug 105593
#endif
#pragma GCC diagnostic ignored "-Wuninitialized"       // the same, at -O2
#include <algorithm>
#include <array>
#include <catch2/catch.hpp>
#include <cmath>
#include <functional>
#include <vector>

#include "core/base/precision.h"
#include "core/base/rng.h"
#include "core/model/nn.h"
#include "core/model/nn_backward.h"
#include "core/model/nn_bf16.h"

using namespace dice;

namespace {

using Vec = std::vector<double>;

Vec randv(size_t n, uint64_t stream, double scale = 1.0) {
  std::vector<float> f(n);
  normal_fill(f.data(), n, 11, stream);
  Vec v(n);
  for (size_t i = 0; i < n; ++i) v[i] = f[i] * scale;
  return v;
}

std::vector<float> tof(const Vec& v) { return std::vector<float>(v.begin(), v.end()); }

// Ragged key groups (group b: count[b] rows of packed from begin[b]) laid out padded to Tk rows
// each, with the padding masked: the form the ragged attention must equal.
void pad_ragged(Vec& padded, std::vector<uint8_t>& mask, const Vec& packed,
                const std::vector<int>& count, const std::vector<int>& begin, int Tk, int D) {
  const int B = static_cast<int>(count.size());
  padded.assign(static_cast<size_t>(B) * Tk * D, 0.0);
  mask.assign(static_cast<size_t>(B) * Tk, 0);
  for (int b = 0; b < B; ++b)
    for (int j = 0; j < count[b]; ++j) {
      mask[b * Tk + j] = 1;
      std::copy_n(packed.data() + (begin[b] + j) * D, D, padded.data() + (b * Tk + j) * D);
    }
}

double dot(const Vec& a, const double* b) {
  double s = 0;
  for (size_t i = 0; i < a.size(); ++i) s += a[i] * b[i];
  return s;
}

struct Wrt {
  const char* name;
  Vec* x;
  Vec analytic;
};

// Largest relative error over every entry of every input.
double max_rel_error(const std::function<double()>& loss, std::vector<Wrt> wrt, double h = 1e-5) {
  double worst = 0;
  for (Wrt& w : wrt) {
    REQUIRE(w.analytic.size() == w.x->size());
    for (size_t i = 0; i < w.x->size(); ++i) {
      const double keep = (*w.x)[i];
      (*w.x)[i] = keep + h;
      const double up = loss();
      (*w.x)[i] = keep - h;
      const double down = loss();
      (*w.x)[i] = keep;
      const double numeric = (up - down) / (2 * h);
      const double err = std::abs(numeric - w.analytic[i]) /
                         std::max({std::abs(numeric), std::abs(w.analytic[i]), 1e-3});
      if (err > worst) {
        worst = err;
        if (err > 1e-6)
          WARN(w.name << "[" << i << "]: numeric " << numeric << " analytic " << w.analytic[i]);
      }
    }
  }
  return worst;
}

constexpr double kTol = 1e-6;

}  // namespace

TEST_CASE("linear_backward matches finite differences", "[grad]") {
  const int R = 5, I = 3, O = 7;
  Vec x = randv(R * I, 1), W = randv(O * I, 2), b = randv(O, 3), w = randv(R * O, 4);
  auto loss = [&] {
    Vec out(R * O);
    grad::linear_forward(out.data(), x.data(), W.data(), b.data(), R, I, O);
    return dot(w, out.data());
  };
  Vec dx(R * I, 0.5), dW(O * I, 0), db(O, 0);  // dx starts non-zero: the backward must add
  grad::linear_backward(dx.data(), dW.data(), db.data(), w.data(), x.data(), W.data(), R, I, O);
  for (double& v : dx) v -= 0.5;
  REQUIRE(max_rel_error(loss, {{"x", &x, dx}, {"W", &W, dW}, {"b", &b, db}}) < kTol);
}

TEST_CASE("bf16 training GEMMs: bf16-rounded operands' products, summed in float", "[grad]") {
  if (!bf16_available()) {
    WARN("this CPU has no AVX512-BF16 (or DICE_DISABLE_BF16 is set): bf16 GEMMs not tested");
    return;
  }
  const auto bf = [](float v) { return static_cast<double>(bf16_to_float(float_to_bf16(v))); };
  // (R, I, O): odd K on every side (I, and R for the weight gradient), R past one 256-row K
  // chunk, O neither a multiple of the 32-column panel nor of the 12-row tile.
  const int shapes[][3] = {{1, 2, 5}, {13, 33, 70}, {300, 128, 32}, {29, 512, 128}, {257, 7, 40}};
  for (const auto& shape : shapes) {
    const int R = shape[0], I = shape[1], O = shape[2];
    INFO("R " << R << " I " << I << " O " << O);
    const auto x = tof(randv(static_cast<size_t>(R) * I, 20)), W = tof(randv(O * I, 21)),
               b = tof(randv(O, 22)), dy = tof(randv(static_cast<size_t>(R) * O, 23));
    const auto dx0 = tof(randv(static_cast<size_t>(R) * I, 24)), dW0 = tof(randv(O * I, 25));
    std::vector<float> y(static_cast<size_t>(R) * O), dx = dx0, dW = dW0, db(O, 0.0f);
    grad::set_gemm_bf16(true);
    grad::linear_forward(y.data(), x.data(), W.data(), b.data(), R, I, O);
    grad::linear_backward(dx.data(), dW.data(), db.data(), dy.data(), x.data(), W.data(), R, I, O);
    grad::set_gemm_bf16(false);
    // Each result against Σ of the rounded operands' products in double. A float sum of n terms
    // is within n·2⁻²⁴·Σ|terms| of it; a product of unrounded operands, a pair out of step or a
    // K chunk lost is off by far more. The largest gap to the unrounded float product must show
    // that bf16 ran at all.
    double worst = 0, rounding = 0;
    const auto check = [&](float got, double init,
                           const std::vector<std::pair<double, double>>& terms) {
      double sum = init, mag = std::abs(init), exact = init;
      for (const auto& t : terms) {
        sum += bf(static_cast<float>(t.first)) * bf(static_cast<float>(t.second));
        mag += std::abs(t.first * t.second);
        exact += t.first * t.second;
      }
      const double bound = (terms.size() + 2) * std::ldexp(1.0, -24) * mag;
      worst = std::max(worst, std::abs(got - sum) / bound);
      rounding = std::max(rounding, std::abs(got - exact) / bound);
    };
    std::vector<std::pair<double, double>> terms;
    for (int r = 0; r < R; ++r)
      for (int o = 0; o < O; ++o) {
        terms.clear();
        for (int i = 0; i < I; ++i) terms.push_back({x[r * I + i], W[o * I + i]});
        check(y[static_cast<size_t>(r) * O + o], b[o], terms);
      }
    for (int r = 0; r < R; ++r)
      for (int i = 0; i < I; ++i) {
        terms.clear();
        for (int o = 0; o < O; ++o)
          terms.push_back({dy[static_cast<size_t>(r) * O + o], W[o * I + i]});
        check(dx[static_cast<size_t>(r) * I + i], dx0[static_cast<size_t>(r) * I + i], terms);
      }
    for (int o = 0; o < O; ++o)
      for (int i = 0; i < I; ++i) {
        terms.clear();
        for (int r = 0; r < R; ++r)
          terms.push_back({dy[static_cast<size_t>(r) * O + o], x[static_cast<size_t>(r) * I + i]});
        check(dW[o * I + i], dW0[o * I + i], terms);
      }
    REQUIRE(worst <= 1.0);
    REQUIRE(rounding > 1.0);
    // The bias gradient is a plain float sum of dout, bf16 or not.
    for (int o = 0; o < O; ++o) {
      float sum = 0;
      for (int r = 0; r < R; ++r) sum += dy[static_cast<size_t>(r) * O + o];
      REQUIRE(db[o] == sum);
    }
  }
}

TEST_CASE("layernorm_backward matches finite differences", "[grad]") {
  const int R = 3, D = 7;
  Vec x = randv(R * D, 5, 2.0), g = randv(D, 6), be = randv(D, 7), w = randv(R * D, 8);
  Vec mean(R), rstd(R);
  auto loss = [&] {
    Vec out(R * D);
    grad::layernorm_forward(out.data(), mean.data(), rstd.data(), x.data(), g.data(), be.data(), R,
                            D);
    return dot(w, out.data());
  };
  loss();
  Vec dx(R * D, 0), dg(D, 0), dbe(D, 0);
  grad::layernorm_backward(dx.data(), dg.data(), dbe.data(), w.data(), x.data(), mean.data(),
                           rstd.data(), g.data(), R, D);
  REQUIRE(max_rel_error(loss, {{"x", &x, dx}, {"gamma", &g, dg}, {"beta", &be, dbe}}) < kTol);
}

TEST_CASE("dropout_mask draws exactly what rng.uniform() >= p draws, and leaves the same state") {
  for (size_t n : {0, 5, 8, 37, 1000}) {
    Rng vec(123), ref(123);
    std::vector<uint8_t> keep(n, 7);
    grad::dropout_mask(keep.data(), n, 0.3, vec);
    for (size_t i = 0; i < n; ++i) REQUIRE(keep[i] == (ref.uniform() >= 0.3 ? 1 : 0));
    REQUIRE(vec.state == ref.state);
  }
}

TEST_CASE("relu and dropout backward match finite differences", "[grad]") {
  const size_t n = 11;
  Vec x = randv(n, 9), w = randv(n, 10);
  std::vector<uint8_t> keep(n);
  Rng rng(3);
  grad::dropout_mask(keep.data(), n, 0.4, rng);
  REQUIRE(std::count(keep.begin(), keep.end(), 0) > 0);
  REQUIRE(std::count(keep.begin(), keep.end(), 1) > 0);
  auto loss = [&] {
    Vec r(n), d(n);
    grad::relu_forward(r.data(), x.data(), n);
    grad::dropout_apply(d.data(), r.data(), keep.data(), n, 0.4);
    return dot(w, d.data());
  };
  Vec r(n), dd(n, 0), dx(n, 0);
  grad::relu_forward(r.data(), x.data(), n);
  grad::dropout_backward(dd.data(), w.data(), keep.data(), n, 0.4);
  grad::relu_backward(dx.data(), dd.data(), r.data(), n);
  REQUIRE(max_rel_error(loss, {{"x", &x, dx}}) < kTol);
  // Without a mask dropout is the identity both ways.
  Vec same(n), back(n, 0);
  grad::dropout_apply(same.data(), x.data(), static_cast<const uint8_t*>(nullptr), n, 0.4);
  grad::dropout_backward(back.data(), w.data(), static_cast<const uint8_t*>(nullptr), n, 0.4);
  REQUIRE(same == x);
  REQUIRE(back == w);
}

TEST_CASE("softmax cross-entropy backward matches finite differences", "[grad]") {
  const int G = 3, C = 5;
  Vec z = randv(G * C, 11, 2.0);
  Vec t(G * C);
  for (int g = 0; g < G; ++g) {
    double s = 0;
    for (int c = 0; c < C; ++c) s += (t[g * C + c] = std::exp(0.5 * z[(g * C + c + 3) % (G * C)]));
    // The last group's target is left unnormalised (mass ≠ 1) to exercise the general form.
    if (g < G - 1)
      for (int c = 0; c < C; ++c) t[g * C + c] /= s;
  }
  const double dloss = 0.7;
  auto loss = [&] {
    Vec p(G * C);
    return dloss * grad::softmax_cross_entropy_forward(p.data(), z.data(), t.data(), G, C);
  };
  Vec p(G * C), dz(G * C, 0);
  grad::softmax_cross_entropy_forward(p.data(), z.data(), t.data(), G, C);
  grad::softmax_cross_entropy_backward(dz.data(), p.data(), t.data(), dloss, G, C);
  REQUIRE(max_rel_error(loss, {{"logits", &z, dz}}) < kTol);
}

TEST_CASE("pairwise rank (RankNet) loss: value and backward against finite differences", "[grad]") {
  const int G = 3, C = 6;
  Vec z = randv(G * C, 12, 3.0);
  Vec psi = randv(G * C, 13);
  psi[2] = psi[4];                                   // a tie: that pair is skipped
  for (int c = 0; c < C; ++c) psi[2 * C + c] = 1.0;  // a group of ties only: no pairs, loss 0
  // Value: the first group by hand.
  double want = 0;
  int pairs = 0;
  for (int j = 0; j < C; ++j)
    for (int k = 0; k < C; ++k)
      if (psi[j] < psi[k]) want += std::log1p(std::exp(z[k] - z[j])), ++pairs;
  REQUIRE(pairs == C * (C - 1) / 2 - 1);
  REQUIRE(grad::pairwise_rank_forward(z.data(), psi.data(), 1, C) == Approx(want / pairs));
  REQUIRE(grad::pairwise_rank_forward(z.data() + 2 * C, psi.data() + 2 * C, 1, C) == 0.0);
  // Scores ordered as ψ (better = higher) cost less than the reverse order.
  Vec good(C), bad(C), q(C);
  for (int c = 0; c < C; ++c) q[c] = c, good[c] = -3.0 * c, bad[c] = 3.0 * c;
  REQUIRE(grad::pairwise_rank_forward(good.data(), q.data(), 1, C) <
          0.1 * grad::pairwise_rank_forward(bad.data(), q.data(), 1, C));
  const double dloss = 0.7;
  auto loss = [&] { return dloss * grad::pairwise_rank_forward(z.data(), psi.data(), G, C); };
  Vec dz(G * C, 0);
  grad::pairwise_rank_backward(dz.data(), z.data(), psi.data(), dloss, G, C);
  for (int c = 0; c < C; ++c) REQUIRE(dz[2 * C + c] == 0.0);
  REQUIRE(max_rel_error(loss, {{"scores", &z, dz}}) < kTol);
}

TEST_CASE("attention_backward matches finite differences with masks, strides and dropout",
          "[grad]") {
  const int B = 3, Tq = 2, Tk = 5, D = 6, heads = 2, ld = D + 3;  // strided rows
  Vec q = randv(B * Tq * ld, 12), k = randv(B * Tk * ld, 13), v = randv(B * Tk * ld, 14);
  Vec w = randv(B * Tq * D, 15);
  std::vector<uint8_t> mask(B * Tk, 1);
  mask[1] = mask[3] = 0;                          // group 0: two keys masked
  for (int j = 0; j < Tk; ++j) mask[Tk + j] = 0;  // group 1: every key masked
  const size_t np = static_cast<size_t>(B) * heads * Tq * Tk;
  const double p = 0.3;
  for (bool dropout : {false, true}) {
    std::vector<uint8_t> keep(np, 1);
    Rng rng(7);
    if (dropout) grad::dropout_mask(keep.data(), np, p, rng);
    const uint8_t* kp = dropout ? keep.data() : nullptr;
    Vec probs(np);
    auto loss = [&] {
      Vec out(B * Tq * D);
      grad::attention_forward(out.data(), D, probs.data(), kp, p, q.data(), ld, k.data(), ld,
                              v.data(), ld, mask.data(), B, Tq, Tk, D, heads);
      return dot(w, out.data());
    };
    loss();
    Vec dq(q.size(), 0), dk(k.size(), 0), dv(v.size(), 0);
    grad::attention_backward(dq.data(), ld, dk.data(), ld, dv.data(), ld, w.data(), D, probs.data(),
                             kp, p, q.data(), ld, k.data(), ld, v.data(), ld, B, Tq, Tk, D, heads);
    REQUIRE(max_rel_error(loss, {{"q", &q, dq}, {"k", &k, dk}, {"v", &v, dv}}) < kTol);
    // The fully masked group passes no gradient at all; masked keys get none either.
    for (int i = 0; i < Tq * ld; ++i) REQUIRE(dq[Tq * ld + i] == 0);
    for (int i = 0; i < Tk * ld; ++i) REQUIRE(dk[Tk * ld + i] == 0);
    for (int i = 0; i < ld; ++i) REQUIRE(dv[1 * ld + i] == 0);
  }
}

TEST_CASE("mha_backward (self and cross, key mask, dropout) matches finite differences", "[grad]") {
  const int B = 2, Tq = 3, Tk = 4, D = 6, heads = 3;
  Vec Win = randv(3 * D * D, 20, 0.5), bin = randv(3 * D, 21), Wo = randv(D * D, 22, 0.5),
      bo = randv(D, 23);
  std::vector<uint8_t> mask(B * Tk, 1);
  mask[2] = 0;
  for (int j = 0; j < Tk; ++j) mask[Tk + j] = 0;  // second group fully masked
  for (bool self : {true, false}) {
    const int tk = self ? Tq : Tk;
    Vec query = randv(B * Tq * D, 24), kv = randv(B * tk * D, 25), w = randv(B * Tq * D, 26);
    const uint64_t seed = 9;
    grad::MhaSaved<double> saved;
    auto loss = [&] {
      Rng rng(seed);  // the same dropout mask at every evaluation
      Vec out(B * Tq * D);
      grad::mha_forward(out.data(), saved, query.data(), self ? nullptr : kv.data(), Win.data(),
                        bin.data(), Wo.data(), bo.data(), self ? nullptr : mask.data(), B, Tq, tk,
                        D, heads, 0.25, &rng);
      return dot(w, out.data());
    };
    loss();
    REQUIRE(saved.dropout);
    Vec dq(query.size(), 0), dkv(kv.size(), 0), dWin(Win.size(), 0), dbin(bin.size(), 0),
        dWo(Wo.size(), 0), dbo(bo.size(), 0);
    grad::mha_backward(dq.data(), self ? nullptr : dkv.data(), dWin.data(), dbin.data(), dWo.data(),
                       dbo.data(), w.data(), saved, query.data(), self ? nullptr : kv.data(),
                       Win.data(), Wo.data(), B, Tq, tk, D, heads, 0.25);
    std::vector<Wrt> wrt = {{"query", &query, dq},
                            {"in_proj_weight", &Win, dWin},
                            {"in_proj_bias", &bin, dbin},
                            {"out_weight", &Wo, dWo},
                            {"out_bias", &bo, dbo}};
    if (!self) wrt.push_back({"key_value", &kv, dkv});
    REQUIRE(max_rel_error(loss, wrt) < kTol);
  }
}

TEST_CASE("float self-attention of short groups (head width 32) matches the double form",
          "[grad]") {
  // Groups of at most 16 keys with 32-wide heads (the denoiser's 12 tokens, the temporal
  // encoder's 9) take their own float kernel: scores as one chain over the head width, the
  // softmax's exponentials 16 at a time. Against the double code, with dropout on the weights.
  for (int T : {1, 9, 12, 16}) {
    const int B = 3, heads = 2, D = 64, ld = 3 * D;
    const Vec qkv = randv(B * T * ld, 100 + T), dout = randv(B * T * D, 120 + T);
    const size_t np = static_cast<size_t>(B) * heads * T * T;
    std::vector<uint8_t> keep(np);
    Rng rng(7);
    grad::dropout_mask(keep.data(), np, 0.25, rng);
    Vec out_d(B * T * D), probs_d(np), dqkv_d(qkv.size(), 0.0);
    grad::attention_forward(out_d.data(), D, probs_d.data(), keep.data(), 0.25, qkv.data(), ld,
                            qkv.data() + D, ld, qkv.data() + 2 * D, ld, nullptr, B, T, T, D, heads);
    grad::attention_backward(dqkv_d.data(), ld, dqkv_d.data() + D, ld, dqkv_d.data() + 2 * D, ld,
                             dout.data(), D, probs_d.data(), keep.data(), 0.25, qkv.data(), ld,
                             qkv.data() + D, ld, qkv.data() + 2 * D, ld, B, T, T, D, heads);
    const auto qkv_f = tof(qkv), dout_f = tof(dout);
    std::vector<float> out_f(B * T * D), probs_f(np), dqkv_f(qkv.size(), 0.f);
    grad::attention_forward(out_f.data(), D, probs_f.data(), keep.data(), 0.25, qkv_f.data(), ld,
                            qkv_f.data() + D, ld, qkv_f.data() + 2 * D, ld, nullptr, B, T, T, D,
                            heads);
    grad::attention_backward(dqkv_f.data(), ld, dqkv_f.data() + D, ld, dqkv_f.data() + 2 * D, ld,
                             dout_f.data(), D, probs_f.data(), keep.data(), 0.25, qkv_f.data(), ld,
                             qkv_f.data() + D, ld, qkv_f.data() + 2 * D, ld, B, T, T, D, heads);
    auto close = [](double f, double d) { return std::abs(f - d) <= 2e-5 * (1 + std::abs(d)); };
    for (size_t i = 0; i < np; ++i) REQUIRE(close(probs_f[i], probs_d[i]));
    for (size_t i = 0; i < out_f.size(); ++i) REQUIRE(close(out_f[i], out_d[i]));
    for (size_t i = 0; i < dqkv_f.size(); ++i) REQUIRE(close(dqkv_f[i], dqkv_d[i]));
  }
}

TEST_CASE("the training softmax's exponentials are within 3 ulp of e^x", "[grad]") {
  // simd::exp512 (the inference softmax's) over [-104, 0] (in float builds with AVX-512;
  // elsewhere the softmax takes std::exp). Probed through a one-key-per-lane softmax: a group
  // whose scores are {x, 0} gives weights e^x / (1 + e^x) and 1 / (1 + e^x).
  Rng rng(3);
  std::vector<float> probs(2);
  double worst = 0;
  for (int i = 0; i < 20000; ++i) {
    const float x = i < 5 ? std::array<float, 5>{0.f, -0.f, -104.f, -1e-30f, -87.f}[i]
                          : static_cast<float>(-104.0 * rng.uniform());
    // Scores s = q·k / √dh with dh = 32: q = (x√32, 0, …), k0 = e_0, k1 = 0 give {x, 0}.
    std::vector<float> qkv(2 * 96, 0.f), out(32);
    qkv[0] = x * std::sqrt(32.f);
    qkv[32] = 1;  // key 0
    grad::attention_forward(out.data(), 32, probs.data(), nullptr, 0.0, qkv.data(), 96,
                            qkv.data() + 32, 96, qkv.data() + 64, 96, nullptr, 1, 1, 2, 32, 1);
    const float score = qkv[0] * (1.0f / std::sqrt(32.f));  // the kernel's float score
    const double e = std::exp(static_cast<double>(score));
    const double p0 = e / (1 + e), p1 = 1 / (1 + e);
    if (p0 > 1e-37)
      worst = std::max(worst, std::abs(probs[0] - p0) / p0);
    else
      REQUIRE(std::abs(probs[0] - p0) < 2e-38);  // below e^−87: 0
    worst = std::max(worst, std::abs(probs[1] - p1) / p1);
  }
  REQUIRE(worst < 3e-7);  // the exponential's 2e-7 and the division's rounding
}

TEST_CASE("ragged key groups give the padded, masked attention's values and gradients",
          "[grad]") {
  // Group sizes 3, 0 and 2 (the empty one attends to nothing) against the same keys padded to
  // Tk = 3 with the padding masked; then a finite-difference check of ragged cross-attention.
  const int B = 3, Tq = 2, Tk = 3, D = 6, heads = 2;
  const std::vector<int> count = {3, 0, 2}, begin = {0, 3, 3, 5};
  const int rows = begin[B];
  Vec q = randv(B * Tq * D, 40), packed = randv(rows * D, 41), w = randv(B * Tq * D, 42);
  Vec padded;
  std::vector<uint8_t> mask;
  pad_ragged(padded, mask, packed, count, begin, Tk, D);
  Vec out_pad(B * Tq * D), out_rag(B * Tq * D), probs_pad(B * heads * Tq * Tk),
      probs_rag(rows * heads * Tq);
  grad::attention_forward(out_pad.data(), D, probs_pad.data(), nullptr, 0.0, q.data(), D,
                          padded.data(), D, padded.data(), D, mask.data(), B, Tq, Tk, D, heads);
  grad::attention_forward(out_rag.data(), D, probs_rag.data(), nullptr, 0.0, q.data(), D,
                          packed.data(), D, packed.data(), D, nullptr, B, Tq, 0, D, heads,
                          begin.data());
  REQUIRE(out_rag == out_pad);
  Vec dq_pad(q.size(), 0), dk_pad(padded.size(), 0), dv_pad(padded.size(), 0);
  Vec dq_rag(q.size(), 0), dk_rag(packed.size(), 0), dv_rag(packed.size(), 0);
  grad::attention_backward(dq_pad.data(), D, dk_pad.data(), D, dv_pad.data(), D, w.data(), D,
                           probs_pad.data(), nullptr, 0.0, q.data(), D, padded.data(), D,
                           padded.data(), D, B, Tq, Tk, D, heads);
  grad::attention_backward(dq_rag.data(), D, dk_rag.data(), D, dv_rag.data(), D, w.data(), D,
                           probs_rag.data(), nullptr, 0.0, q.data(), D, packed.data(), D,
                           packed.data(), D, B, Tq, 0, D, heads, begin.data());
  REQUIRE(dq_rag == dq_pad);
  for (int b = 0; b < B; ++b)
    for (int j = 0; j < count[b]; ++j)
      for (int d = 0; d < D; ++d) {
        REQUIRE(dk_rag[(begin[b] + j) * D + d] == dk_pad[(b * Tk + j) * D + d]);
        REQUIRE(dv_rag[(begin[b] + j) * D + d] == dv_pad[(b * Tk + j) * D + d]);
      }
  for (int i = 0; i < Tq * D; ++i) REQUIRE(dq_rag[Tq * D + i] == 0);  // the empty group

  Vec Win = randv(3 * D * D, 43, 0.5), bin = randv(3 * D, 44), Wo = randv(D * D, 45, 0.5),
      bo = randv(D, 46);
  grad::MhaSaved<double> saved;
  auto loss = [&] {
    Rng rng(5);  // the same dropout mask at every evaluation
    Vec out(B * Tq * D);
    grad::mha_forward(out.data(), saved, q.data(), packed.data(), Win.data(), bin.data(),
                      Wo.data(), bo.data(), nullptr, B, Tq, 0, D, heads, 0.25, &rng,
                      begin.data());
    return dot(w, out.data());
  };
  loss();
  REQUIRE(saved.probs.size() >= static_cast<size_t>(rows * heads * Tq));
  Vec dq(q.size(), 0), dkv(packed.size(), 0), dWin(Win.size(), 0), dbin(bin.size(), 0),
      dWo(Wo.size(), 0), dbo(bo.size(), 0);
  grad::mha_backward(dq.data(), dkv.data(), dWin.data(), dbin.data(), dWo.data(), dbo.data(),
                     w.data(), saved, q.data(), packed.data(), Win.data(), Wo.data(), B, Tq, 0, D,
                     heads, 0.25, begin.data());
  REQUIRE(max_rel_error(loss, {{"query", &q, dq},
                               {"key_value", &packed, dkv},
                               {"in_proj_weight", &Win, dWin},
                               {"in_proj_bias", &bin, dbin},
                               {"out_weight", &Wo, dWo},
                               {"out_bias", &bo, dbo}}) < kTol);
}

TEST_CASE("ragged cross-attention (absorbed projections) equals the padded, masked one", "[grad]") {
  // Ragged groups without a key mask run with W_k and W_v moved to the query side; the padded,
  // masked form projects every key. The same function: values and every gradient agree to
  // rounding, and the key bias, which only shifts each query's scores, gets no gradient.
  const int B = 4, Tq = 2, Tk = 5, D = 8, heads = 2;
  const std::vector<int> count = {5, 0, 2, 1}, begin = {0, 5, 5, 7, 8};
  const int rows = begin[B];
  Vec q = randv(B * Tq * D, 60), packed = randv(rows * D, 61), w = randv(B * Tq * D, 62);
  Vec Win = randv(3 * D * D, 63, 0.5), bin = randv(3 * D, 64), Wo = randv(D * D, 65, 0.5),
      bo = randv(D, 66);
  Vec padded;
  std::vector<uint8_t> mask;
  pad_ragged(padded, mask, packed, count, begin, Tk, D);
  grad::MhaSaved<double> rag, pad;
  Vec out_rag(B * Tq * D), out_pad(B * Tq * D);
  grad::mha_forward(out_rag.data(), rag, q.data(), packed.data(), Win.data(), bin.data(), Wo.data(),
                    bo.data(), nullptr, B, Tq, 0, D, heads, 0.0, nullptr, begin.data());
  grad::mha_forward(out_pad.data(), pad, q.data(), padded.data(), Win.data(), bin.data(), Wo.data(),
                    bo.data(), mask.data(), B, Tq, Tk, D, heads, 0.0, nullptr);
  REQUIRE(rag.absorbed);
  REQUIRE_FALSE(pad.absorbed);
  auto near = [](double a, double b) { return std::abs(a - b) <= 1e-12 * (1 + std::abs(b)); };
  for (size_t i = 0; i < out_rag.size(); ++i) REQUIRE(near(out_rag[i], out_pad[i]));
  for (int i = 0; i < Tq * D; ++i) REQUIRE(out_rag[Tq * D + i] == bo[i % D]);  // the empty group
  Vec dq_r(q.size(), 0), dkv_r(packed.size(), 0), dWin_r(Win.size(), 0), dbin_r(bin.size(), 0),
      dWo_r(Wo.size(), 0), dbo_r(bo.size(), 0);
  Vec dq_p(q.size(), 0), dkv_p(padded.size(), 0), dWin_p(Win.size(), 0), dbin_p(bin.size(), 0),
      dWo_p(Wo.size(), 0), dbo_p(bo.size(), 0);
  grad::mha_backward(dq_r.data(), dkv_r.data(), dWin_r.data(), dbin_r.data(), dWo_r.data(),
                     dbo_r.data(), w.data(), rag, q.data(), packed.data(), Win.data(), Wo.data(), B,
                     Tq, 0, D, heads, 0.0, begin.data());
  grad::mha_backward(dq_p.data(), dkv_p.data(), dWin_p.data(), dbin_p.data(), dWo_p.data(),
                     dbo_p.data(), w.data(), pad, q.data(), padded.data(), Win.data(), Wo.data(), B,
                     Tq, Tk, D, heads, 0.0);
  for (size_t i = 0; i < dq_r.size(); ++i) REQUIRE(near(dq_r[i], dq_p[i]));
  for (size_t i = 0; i < dWin_r.size(); ++i) REQUIRE(near(dWin_r[i], dWin_p[i]));
  for (size_t i = 0; i < dWo_r.size(); ++i) REQUIRE(near(dWo_r[i], dWo_p[i]));
  for (size_t i = 0; i < dbo_r.size(); ++i) REQUIRE(near(dbo_r[i], dbo_p[i]));
  for (int i = 0; i < 3 * D; ++i) {
    if (i >= D && i < 2 * D) {
      REQUIRE(dbin_r[i] == 0);
      REQUIRE(std::abs(dbin_p[i]) < 1e-12);
    } else {
      REQUIRE(near(dbin_r[i], dbin_p[i]));
    }
  }
  for (int b = 0; b < B; ++b)
    for (int j = 0; j < count[b]; ++j)
      for (int d = 0; d < D; ++d)
        REQUIRE(near(dkv_r[(begin[b] + j) * D + d], dkv_p[(b * Tk + j) * D + d]));
}

TEST_CASE("float embeddings, a block of rows at a time, give the layer-by-layer ops' bits",
          "[grad]") {
  // embed_forward / embed_backward run the 2-wide input layers, LN₁ and ReLU a few rows at a
  // time; composed from the public ops over all rows at once they must give the same bits, across
  // a 256-row depth chunk of the weight-gradient sums and with one input or two.
  const int R = 300, D = 32;
  auto f = [](size_t n, uint64_t stream, double scale = 1.0) {
    return tof(randv(n, stream, scale));
  };
  const auto a = f(R * 2, 70), b = f(R * 2, 71), dout = f(R * D, 72);
  const auto wa = f(D * 2, 73), ba = f(D, 74), wb = f(D * 2, 75), bb = f(D, 76), g1 = f(D, 77),
             be1 = f(D, 78), w2 = f(D * D, 79, 0.3), b2 = f(D, 80), g2 = f(D, 81), be2 = f(D, 82);
  for (bool two : {true, false}) {
    grad::EmbedWeights<float> w{wa.data(),  ba.data(), nullptr,   nullptr,   g1.data(),
                                be1.data(), w2.data(), b2.data(), g2.data(), be2.data()};
    if (two) w.wb = wb.data(), w.bb = bb.data();
    std::vector<float> out(R * D);
    grad::EmbedSaved<float> saved;
    grad::embed_forward(out.data(), saved, a.data(), two ? b.data() : nullptr, w, R, D);
    // The reference, op by op over all rows.
    std::vector<float> sum(R * D), tmp(R * D), act(R * D), pre2(R * D), ref(R * D), m1(R), s1(R),
        m2(R), s2(R);
    grad::linear_forward(sum.data(), a.data(), wa.data(), ba.data(), R, 2, D);
    if (two) {
      grad::linear_forward(tmp.data(), b.data(), wb.data(), bb.data(), R, 2, D);
      for (int i = 0; i < R * D; ++i) sum[i] += tmp[i];
    }
    grad::layernorm_forward(act.data(), m1.data(), s1.data(), sum.data(), g1.data(), be1.data(), R,
                            D);
    grad::relu_forward(act.data(), act.data(), act.size());
    grad::linear_forward(pre2.data(), act.data(), w2.data(), b2.data(), R, D, D);
    grad::layernorm_forward(ref.data(), m2.data(), s2.data(), pre2.data(), g2.data(), be2.data(), R,
                            D);
    REQUIRE(out == ref);
    REQUIRE(saved.sum == sum);
    REQUIRE(saved.act == act);

    // Gradients start from non-zero values, as a slice after another tensor's terms would.
    auto start = [&](size_t n, uint64_t s) { return f(n, s, 0.01); };
    std::vector<float> gwa = start(D * 2, 90), gba = start(D, 91), gwb = start(D * 2, 92),
                       gbb = start(D, 93), gg1 = start(D, 94), gbe1 = start(D, 95),
                       gw2 = start(D * D, 96), gb2 = start(D, 97), gg2 = start(D, 98),
                       gbe2 = start(D, 99);
    auto r_wa = gwa, r_ba = gba, r_wb = gwb, r_bb = gbb, r_g1 = gg1, r_be1 = gbe1, r_w2 = gw2,
         r_b2 = gb2, r_g2 = gg2, r_be2 = gbe2;
    grad::EmbedGrads<float> g{gwa.data(),  gba.data(), nullptr,    nullptr,    gg1.data(),
                              gbe1.data(), gw2.data(), gb2.data(), gg2.data(), gbe2.data()};
    if (two) g.wb = gwb.data(), g.bb = gbb.data();
    grad::embed_backward(g, dout.data(), saved, a.data(), two ? b.data() : nullptr, w, R, D);
    std::vector<float> d2(R * D, 0.f), dact(R * D, 0.f), d1(R * D, 0.f);
    grad::layernorm_backward(d2.data(), r_g2.data(), r_be2.data(), dout.data(), pre2.data(),
                             m2.data(), s2.data(), g2.data(), R, D);
    grad::linear_backward(dact.data(), r_w2.data(), r_b2.data(), d2.data(), act.data(), w2.data(),
                          R, D, D);
    for (int i = 0; i < R * D; ++i)
      if (!(act[i] > 0)) dact[i] = 0;
    grad::layernorm_backward(d1.data(), r_g1.data(), r_be1.data(), dact.data(), sum.data(),
                             m1.data(), s1.data(), g1.data(), R, D);
    grad::linear_backward(static_cast<float*>(nullptr), r_wa.data(), r_ba.data(), d1.data(),
                          a.data(), wa.data(), R, 2, D);
    if (two)
      grad::linear_backward(static_cast<float*>(nullptr), r_wb.data(), r_bb.data(), d1.data(),
                            b.data(), wb.data(), R, 2, D);
    REQUIRE(gwa == r_wa);
    REQUIRE(gba == r_ba);
    REQUIRE(gwb == r_wb);
    REQUIRE(gbb == r_bb);
    REQUIRE(gg1 == r_g1);
    REQUIRE(gbe1 == r_be1);
    REQUIRE(gw2 == r_w2);
    REQUIRE(gb2 == r_b2);
    REQUIRE(gg2 == r_g2);
    REQUIRE(gbe2 == r_be2);
  }
}

TEST_CASE("ffn_backward (with dropout inside) matches finite differences", "[grad]") {
  const int R = 5, D = 4, F = 9;
  Vec x = randv(R * D, 30), w1 = randv(F * D, 31), b1 = randv(F, 32), w2 = randv(D * F, 33),
      b2 = randv(D, 34), w = randv(R * D, 35);
  grad::FfnSaved<double> saved;
  auto loss = [&] {
    Rng rng(4);
    Vec out(R * D);
    grad::ffn_forward(out.data(), saved, x.data(), w1.data(), b1.data(), w2.data(), b2.data(), R, D,
                      F, 0.3, &rng);
    return dot(w, out.data());
  };
  loss();
  Vec dx(x.size(), 0), dw1(w1.size(), 0), db1(F, 0), dw2(w2.size(), 0), db2(D, 0);
  grad::ffn_backward(dx.data(), dw1.data(), db1.data(), dw2.data(), db2.data(), w.data(), saved,
                     x.data(), w1.data(), w2.data(), R, D, F, 0.3);
  REQUIRE(
      max_rel_error(
          loss,
          {{"x", &x, dx}, {"w1", &w1, dw1}, {"b1", &b1, db1}, {"w2", &w2, dw2}, {"b2", &b2, db2}}) <
      kTol);
}

TEST_CASE("ConcatSquashLinear with per-group context matches finite differences", "[grad]") {
  const int G = 3, rows = 4, I = 3, O = 5, C = 7, R = G * rows;
  Vec x = randv(R * I, 40), ctx = randv(G * C, 41), W = randv(O * I, 42), b = randv(O, 43),
      Gw = randv(O * C, 44), gb = randv(O, 45), Bw = randv(O * C, 46), w = randv(R * O, 47);
  grad::CslSaved<double> saved;
  auto loss = [&] {
    Vec out(R * O);
    grad::csl_forward(out.data(), saved, x.data(), ctx.data(), W.data(), b.data(), Gw.data(),
                      gb.data(), Bw.data(), G, rows, I, O, C);
    return dot(w, out.data());
  };
  loss();
  Vec dx(x.size(), 0), dctx(ctx.size(), 0), dW(W.size(), 0), db(O, 0), dGw(Gw.size(), 0), dgb(O, 0),
      dBw(Bw.size(), 0);
  grad::csl_backward(dx.data(), dctx.data(), dW.data(), db.data(), dGw.data(), dgb.data(),
                     dBw.data(), w.data(), saved, x.data(), ctx.data(), W.data(), Gw.data(),
                     Bw.data(), G, rows, I, O, C);
  REQUIRE(max_rel_error(loss, {{"x", &x, dx},
                               {"ctx", &ctx, dctx},
                               {"W", &W, dW},
                               {"b", &b, db},
                               {"gate_w", &Gw, dGw},
                               {"gate_b", &gb, dgb},
                               {"shift_w", &Bw, dBw}}) < kTol);
}

TEST_CASE("embedding backward (two-input and single-input) matches finite differences", "[grad]") {
  const int R = 5, D = 6;
  Vec a = randv(R * 2, 50), bb = randv(R * 2, 51);
  Vec wa = randv(D * 2, 52), ba = randv(D, 53), wb = randv(D * 2, 54), bbias = randv(D, 55),
      g1 = randv(D, 56), be1 = randv(D, 57), w2 = randv(D * D, 58), b2 = randv(D, 59),
      g2 = randv(D, 60), be2 = randv(D, 61), w = randv(R * D, 62);
  for (bool two : {true, false}) {
    grad::EmbedWeights<double> W;
    W.wa = wa.data(), W.ba = ba.data(), W.g1 = g1.data(), W.be1 = be1.data(), W.w2 = w2.data(),
    W.b2 = b2.data(), W.g2 = g2.data(), W.be2 = be2.data();
    if (two) W.wb = wb.data(), W.bb = bbias.data();
    grad::EmbedSaved<double> saved;
    auto loss = [&] {
      Vec out(R * D);
      grad::embed_forward(out.data(), saved, a.data(), two ? bb.data() : nullptr, W, R, D);
      return dot(w, out.data());
    };
    loss();
    Vec dwa(wa.size(), 0), dba(D, 0), dwb(wb.size(), 0), dbb(D, 0), dg1(D, 0), dbe1(D, 0),
        dw2(w2.size(), 0), db2(D, 0), dg2(D, 0), dbe2(D, 0);
    grad::EmbedGrads<double> g;
    g.wa = dwa.data(), g.ba = dba.data(), g.g1 = dg1.data(), g.be1 = dbe1.data(), g.w2 = dw2.data(),
    g.b2 = db2.data(), g.g2 = dg2.data(), g.be2 = dbe2.data();
    if (two) g.wb = dwb.data(), g.bb = dbb.data();
    grad::embed_backward(g, w.data(), saved, a.data(), two ? bb.data() : nullptr, W, R, D);
    std::vector<Wrt> wrt = {{"wa", &wa, dwa},    {"ba", &ba, dba},   {"g1", &g1, dg1},
                            {"be1", &be1, dbe1}, {"w2", &w2, dw2},   {"b2", &b2, db2},
                            {"g2", &g2, dg2},    {"be2", &be2, dbe2}};
    if (two) {
      wrt.push_back({"wb", &wb, dwb});
      wrt.push_back({"bb", &bbias, dbb});
    }
    REQUIRE(max_rel_error(loss, wrt) < kTol);
  }
}

TEST_CASE("learned tokens and positional tables: add_rows backward sums over groups", "[grad]") {
  const int G = 3, rows = 4, offset = 1, n = 2, D = 3;
  Vec x = randv(G * rows * D, 70), table = randv(n * D, 71), w = randv(G * rows * D, 72);
  auto loss = [&] {
    Vec y = x;
    grad::add_rows_forward(y.data(), table.data(), G, rows, offset, n, D);
    return dot(w, y.data());
  };
  Vec dtable(table.size(), 0);
  grad::add_rows_backward(dtable.data(), w.data(), G, rows, offset, n, D);
  // The table's contribution to x is the identity, so d/dx = w.
  REQUIRE(max_rel_error(loss, {{"table", &table, dtable}, {"x", &x, w}}) < kTol);
}

TEST_CASE("training forwards in float equal the inference ops", "[grad]") {
  const int B = 3, Tq = 4, Tk = 5, D = 8, heads = 2, F = 12;
  const auto q = tof(randv(B * Tq * D, 80)), kv = tof(randv(B * Tk * D, 81));
  const auto Win = tof(randv(3 * D * D, 82, 0.4)), bin = tof(randv(3 * D, 83)),
             Wo = tof(randv(D * D, 84, 0.4)), bo = tof(randv(D, 85));
  std::vector<uint8_t> mask(B * Tk, 1);
  mask[3] = 0;
  for (int j = 0; j < Tk; ++j) mask[2 * Tk + j] = 0;
  auto close = [](const std::vector<float>& a, const std::vector<float>& b) {
    REQUIRE(a.size() == b.size());
    for (size_t i = 0; i < a.size(); ++i)
      REQUIRE(std::abs(a[i] - b[i]) <= 2e-6f * (1 + std::abs(b[i])));
  };
  for (bool self : {true, false}) {
    const int tk = self ? Tq : Tk;
    std::vector<float> ref(B * Tq * D), mine(B * Tq * D);
    mha_forward(ref.data(), nullptr, q.data(), self ? q.data() : kv.data(), Win.data(), bin.data(),
                Wo.data(), bo.data(), self ? nullptr : mask.data(), B, Tq, tk, D, heads);
    grad::MhaSaved<float> saved;
    grad::mha_forward(mine.data(), saved, q.data(), self ? nullptr : kv.data(), Win.data(),
                      bin.data(), Wo.data(), bo.data(), self ? nullptr : mask.data(), B, Tq, tk, D,
                      heads, 0.5, static_cast<Rng*>(nullptr));
    close(mine, ref);
  }
  {
    const int R = B * Tq;
    const auto w1 = tof(randv(F * D, 86)), b1 = tof(randv(F, 87)), w2 = tof(randv(D * F, 88)),
               b2 = tof(randv(D, 89)), g = tof(randv(D, 90)), be = tof(randv(D, 91));
    std::vector<float> ref(R * D), mine(R * D), mean(R), rstd(R);
    ffn_forward(ref.data(), nullptr, q.data(), w1.data(), b1.data(), w2.data(), b2.data(), R, D, F);
    grad::FfnSaved<float> saved;
    grad::ffn_forward(mine.data(), saved, q.data(), w1.data(), b1.data(), w2.data(), b2.data(), R,
                      D, F, 0.5, static_cast<Rng*>(nullptr));
    close(mine, ref);
    layernorm_forward(ref.data(), nullptr, nullptr, q.data(), g.data(), be.data(), R, D);
    grad::layernorm_forward(mine.data(), mean.data(), rstd.data(), q.data(), g.data(), be.data(), R,
                            D);
    close(mine, ref);
  }
  {
    // Per-group CSL: group g equals csl_context + csl_apply with context row g.
    const int G = 3, rows = 4, I = 5, O = 6, C = 7;
    const auto x = tof(randv(G * rows * I, 92)), ctx = tof(randv(G * C, 93)),
               W = tof(randv(O * I, 94)), b = tof(randv(O, 95)), Gw = tof(randv(O * C, 96)),
               gb = tof(randv(O, 97)), Bw = tof(randv(O * C, 98));
    std::vector<float> mine(G * rows * O), ref(G * rows * O), gate(O), shift(O);
    grad::CslSaved<float> saved;
    grad::csl_forward(mine.data(), saved, x.data(), ctx.data(), W.data(), b.data(), Gw.data(),
                      gb.data(), Bw.data(), G, rows, I, O, C);
    for (int g = 0; g < G; ++g) {
      csl_context(gate.data(), shift.data(), ctx.data() + g * C, Gw.data(), gb.data(), Bw.data(), C,
                  O);
      csl_apply(ref.data() + g * rows * O, x.data() + g * rows * I, W.data(), b.data(), gate.data(),
                shift.data(), rows, I, O);
    }
    close(mine, ref);
  }
}
