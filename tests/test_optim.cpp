#include <catch2/catch.hpp>
#include <cmath>
#include <string>
#include <vector>

#include "core/train/optim.h"

using namespace dice;

TEST_CASE("AdamW minimises a quadratic and decays only what it should") {
  std::vector<float> w = {3.f, -2.f}, gw(2), b = {1.5f}, gb(1);
  AdamWConfig c;
  c.lr = 0.05;
  c.weight_decay = 0.0;
  AdamW opt(c, {{"w", w.data(), gw.data(), 2, true}, {"b", b.data(), gb.data(), 1, false}});
  for (int i = 0; i < 500; ++i) {
    // f = (w0 − 1)² + (w1 + 1)² + b²
    gw[0] = 2 * (w[0] - 1);
    gw[1] = 2 * (w[1] + 1);
    gb[0] = 2 * b[0];
    opt.step(c.lr);
  }
  REQUIRE(std::abs(w[0] - 1) < 1e-2);
  REQUIRE(std::abs(w[1] + 1) < 1e-2);
  REQUIRE(std::abs(b[0]) < 1e-2);
}

TEST_CASE("decoupled weight decay shrinks weights with zero gradient, not biases") {
  std::vector<float> w = {1.f}, gw = {0.f}, b = {1.f}, gb = {0.f};
  AdamWConfig c;
  c.weight_decay = 0.1;
  AdamW opt(c, {{"w", w.data(), gw.data(), 1, true}, {"b", b.data(), gb.data(), 1, false}});
  opt.step(0.5);
  REQUIRE(w[0] == Approx(1.0 - 0.5 * 0.1));
  REQUIRE(b[0] == 1.f);
}

TEST_CASE("a weight decay of lr·wd ≈ 5e-8 per step follows the exact AdamW, not float rounding") {
  // Float weights cannot hold 1 − 5e-8 as a factor (it rounds to 1 or to 1 − 2⁻²⁴): the decay
  // must ride along with the update. Against AdamW in double over 3000 steps, at the default
  // lr·wd (5e-8) and at one below half a float step (2e-8).
  for (double lr : {5e-4, 2e-4}) {
    std::vector<float> w = {0.6f, -0.8f, 0.9f}, g(3);
    std::vector<double> wd(w.begin(), w.end()), m(3, 0), v(3, 0);
    AdamWConfig c;
    c.weight_decay = 1e-4;
    AdamW opt(c, {{"w", w.data(), g.data(), 3, true}});
    for (int t = 1; t <= 3000; ++t) {
      for (int i = 0; i < 3; ++i) g[i] = static_cast<float>(1e-3 * std::sin(0.7 * t + i));
      opt.step(lr);
      const double c1 = 1 - std::pow(c.beta1, t), c2 = 1 - std::pow(c.beta2, t);
      for (int i = 0; i < 3; ++i) {
        m[i] = c.beta1 * m[i] + (1 - c.beta1) * g[i];
        v[i] = c.beta2 * v[i] + (1 - c.beta2) * double(g[i]) * g[i];
        wd[i] = wd[i] * (1 - lr * c.weight_decay) -
                lr * (m[i] / c1) / (std::sqrt(v[i] / c2) + c.eps);
      }
    }
    for (int i = 0; i < 3; ++i) REQUIRE(std::abs(w[i] - wd[i]) < 1e-5);
  }
}

TEST_CASE("clipping bounds the global norm, state round-trips") {
  std::vector<float> w = {0.f, 0.f}, g = {3.f, 4.f};
  AdamWConfig c;
  c.clip_norm = 1.0;
  AdamW opt(c, {{"w", w.data(), g.data(), 2, true}});
  REQUIRE(opt.clip_gradients() == Approx(5.0));
  REQUIRE(std::hypot(g[0], g[1]) == Approx(1.0));
  opt.step(0.01);
  TensorFile f;
  opt.save_state(f);
  std::vector<float> w2 = w, g2 = g;
  AdamW restored(c, {{"w", w2.data(), g2.data(), 2, true}});
  restored.load_state(f, "mem");
  REQUIRE(restored.steps_taken() == 1);
  opt.step(0.01);
  restored.step(0.01);
  REQUIRE(w == w2);
}

TEST_CASE("learning-rate schedule warms up then follows a cosine") {
  REQUIRE(scheduled_lr(1.0, 0, 10, 110) == Approx(0.1));
  REQUIRE(scheduled_lr(1.0, 9, 10, 110) == Approx(1.0));
  REQUIRE(scheduled_lr(1.0, 60, 10, 110) == Approx(0.01 + 0.99 * 0.5));
  REQUIRE(scheduled_lr(1.0, 110, 10, 110) == Approx(0.01));
}

TEST_CASE("the clip norm is the chunked sum written out, for 1 to 3 threads") {
  // Chunks of 4096 per tensor, lane i % 8 of each chunk accumulated by fma in order, lanes then
  // chunks added in order. Sizes give runs of four whole chunks (summed four at once), a lone
  // chunk and ragged ends.
  const size_t sizes[] = {4096 * 9 + 5, 4096 * 4, 3, 4096 * 2 + 100};
  std::vector<std::vector<float>> w, g;
  for (size_t n : sizes) {
    w.emplace_back(n, 0.f);
    g.emplace_back(n);
    // Lanes of very different sizes, so that any other order of the lane sums rounds otherwise.
    for (size_t i = 0; i < n; ++i)
      g.back()[i] = std::sin(0.013f * i + n) * (1 + (i % 97)) * std::pow(10.0f, float(i % 8) - 4);
  }
  double want_sq = 0;
  for (const auto& x : g)
    for (size_t c0 = 0; c0 < x.size(); c0 += 4096) {
      double lane[8] = {0, 0, 0, 0, 0, 0, 0, 0};
      for (size_t i = c0; i < std::min(x.size(), c0 + 4096); ++i)
        lane[(i - c0) % 8] = std::fma(double(x[i]), double(x[i]), lane[(i - c0) % 8]);
      double chunk = 0;
      for (double l : lane) chunk += l;
      want_sq += chunk;
    }
  for (int threads : {1, 2, 3}) {
    std::vector<ParamRef> refs;
    for (size_t k = 0; k < g.size(); ++k)
      refs.push_back({"t" + std::to_string(k), w[k].data(), g[k].data(), sizes[k], true});
    AdamWConfig c;
    c.clip_norm = 0;  // measure only
    AdamW opt(c, refs);
    opt.set_threads(threads);
    REQUIRE(opt.clip_gradients() == std::sqrt(want_sq));
  }
}

TEST_CASE("AdamW with 2 threads clips and updates every element exactly as with 1") {
  // Odd sizes so the thread shares split inside tensors and leave uneven remainders.
  // 9001 spans three of clip_gradients' norm chunks.
  const size_t sizes[] = {1, 7, 9001};
  std::vector<double> norms[2];
  std::vector<std::vector<float>> w[2], g[2];
  std::vector<float> all1, all2;
  for (int run = 0; run < 2; ++run) {
    std::vector<ParamRef> refs;
    for (size_t k = 0; k < 3; ++k) {
      w[run].emplace_back(sizes[k]);
      g[run].emplace_back(sizes[k]);
    }
    for (size_t k = 0; k < 3; ++k)
      refs.push_back(
          {"t" + std::to_string(k), w[run][k].data(), g[run][k].data(), sizes[k], k != 1});
    AdamWConfig c;
    c.weight_decay = 0.01;
    AdamW opt(c, refs);
    opt.set_threads(run == 0 ? 1 : 2);
    for (size_t k = 0; k < 3; ++k)
      for (size_t i = 0; i < sizes[k]; ++i) w[run][k][i] = std::sin(0.37f * (i + 11 * k));
    for (int step = 0; step < 5; ++step) {
      for (size_t k = 0; k < 3; ++k)
        for (size_t i = 0; i < sizes[k]; ++i)
          g[run][k][i] = std::cos(0.91f * (i + 3 * k + step)) * w[run][k][i];
      norms[run].push_back(opt.clip_gradients());
      opt.step(1e-2);
      opt.zero_grad();
      for (size_t k = 0; k < 3; ++k)
        for (float x : g[run][k]) REQUIRE(x == 0.f);
    }
    for (size_t k = 0; k < 3; ++k)
      (run == 0 ? all1 : all2)
          .insert((run == 0 ? all1 : all2).end(), w[run][k].begin(), w[run][k].end());
  }
  REQUIRE(all1 == all2);
  REQUIRE(norms[0] == norms[1]);
  REQUIRE(norms[0][0] > 1.0);  // above the default clip norm: the scaling ran
  REQUIRE(w[0][2][500] != std::sin(0.37f * (500 + 22)));  // the steps did move the weights
}

TEST_CASE("clip_step_zero is clip_gradients, step and zero_grad, bit for bit") {
  // Gradients large enough to clip on some steps and small enough not to on others.
  const size_t sizes[] = {3, 17, 9001};
  for (int threads : {1, 2}) {
    std::vector<std::vector<float>> w[2], g[2];
    std::vector<double> norms[2];
    std::vector<AdamW> opts;
    for (int run = 0; run < 2; ++run) {
      std::vector<ParamRef> refs;
      for (size_t k = 0; k < 3; ++k) {
        w[run].emplace_back(sizes[k]);
        g[run].emplace_back(sizes[k]);
        for (size_t i = 0; i < sizes[k]; ++i) w[run][k][i] = std::sin(0.37f * (i + 11 * k));
      }
      for (size_t k = 0; k < 3; ++k)
        refs.push_back(
            {"t" + std::to_string(k), w[run][k].data(), g[run][k].data(), sizes[k], k != 1});
      AdamWConfig c;
      c.weight_decay = 0.01;
      c.clip_norm = 5.0;
      opts.emplace_back(c, refs);
      opts.back().set_threads(threads);
    }
    int clipped = 0;
    for (int step = 0; step < 6; ++step) {
      const float scale = step % 2 ? 0.01f : 1.0f;  // norm ~0.4 or ~40
      for (int run = 0; run < 2; ++run)
        for (size_t k = 0; k < 3; ++k)
          for (size_t i = 0; i < sizes[k]; ++i)
            g[run][k][i] = scale * std::cos(0.91f * (i + 3 * k + step)) * (1 + w[run][k][i]);
      norms[0].push_back(opts[0].clip_gradients());
      opts[0].step(1e-2);
      opts[0].zero_grad();
      norms[1].push_back(opts[1].clip_step_zero(1e-2));
      clipped += norms[1].back() > 5.0;
      for (size_t k = 0; k < 3; ++k) {
        REQUIRE(w[0][k] == w[1][k]);
        for (float x : g[1][k]) REQUIRE(x == 0.f);
      }
    }
    REQUIRE(norms[0] == norms[1]);
    REQUIRE(clipped == 3);
  }
}
