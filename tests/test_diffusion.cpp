#include <catch2/catch.hpp>

// GCC 12 reports false (maybe-)uninitialized warnings inside its own AVX-512 intrinsics when
// Eigen's kernels are inlined with -march=native (GCC bug 105593); this file is not affected.
#pragma GCC diagnostic push
#ifndef __clang__  // clang has no such warning group and would warn about the pragma
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <Eigen/Dense>
#pragma GCC diagnostic pop
#include <cmath>
#include <string>
#include <vector>

#include "core/base/common.h"
#include "core/sampling/diffusion.h"
#include "core/base/rng.h"

using namespace dice;

namespace {

// MID's endpoints with DICE's H (DESIGN.md): ᾱ_200 ≈ 0.006.
Schedule mid_schedule() { return Schedule::linear(200, 1e-4, 0.05); }

constexpr int kT = 3;            // future steps of the toy target
constexpr int kD = 2 * kT;       // values per sample
using VecD = Eigen::Matrix<double, kD, 1>;
using MatDD = Eigen::Matrix<double, kD, kD>;

// A full-covariance Gaussian target: variances from 0.16 to 1.3, correlations up to ~0.7, so a
// sampler that mixed up coordinates, signs or scales would show.
struct GaussianTarget {
  VecD mu;
  MatDD sigma;
  explicit GaussianTarget(const VecD& mean, const MatDD& cov) : mu(mean), sigma(cov) {}
  GaussianTarget() {
    mu << 0.8, -0.4, 1.5, 0.2, -1.0, 0.6;
    MatDD L = MatDD::Zero();
    L.diagonal() << 1.0, 0.7, 0.5, 0.9, 0.4, 0.6;
    L(1, 0) = 0.3; L(2, 0) = -0.2; L(2, 1) = 0.25; L(3, 1) = 0.5; L(4, 2) = -0.3;
    L(5, 0) = 0.2; L(5, 3) = 0.4; L(4, 3) = 0.1;
    sigma = L * L.transpose();
  }
};

// The optimal ε-predictor for y_0 ~ N(μ, Σ): E[ε | y_η] = √(1−ᾱ) Σ_η⁻¹ (y_η − √ᾱ μ) with
// Σ_η = ᾱ Σ + (1−ᾱ) I. As an affine map ε̂ = E_η y + e_η, precomputed for every η.
struct OptimalEps {
  std::vector<MatDD> gain;
  std::vector<VecD> offset;
  OptimalEps(const Schedule& s, const GaussianTarget& g) : gain(s.H + 1), offset(s.H + 1) {
    for (int eta = 1; eta <= s.H; ++eta) {
      const double ab = s.alpha_bar[eta];
      const MatDD cov = ab * g.sigma + (1 - ab) * MatDD::Identity();
      gain[eta] = std::sqrt(1 - ab) * cov.ldlt().solve(MatDD::Identity());
      offset[eta] = -gain[eta] * (std::sqrt(ab) * g.mu);
    }
  }
  // Row by row with fixed-size products (6 values per sample; no dynamic GEMM needed).
  EpsFn fn() const {
    return [this](const float* y, int M, int eta, float* eps_out) {
      for (int j = 0; j < M; ++j) {
        const VecD row = Eigen::Map<const Eigen::Matrix<float, kD, 1>>(y + j * kD).cast<double>();
        const VecD eps = gain[eta] * row + offset[eta];
        for (int i = 0; i < kD; ++i) eps_out[j * kD + i] = static_cast<float>(eps(i));
      }
    };
  }
};

struct Moments {
  VecD mean;
  MatDD cov;
};

// The exact mean and covariance the sampler produces with the optimal predictor: every update is
// affine in y plus independent Gaussian noise, so moments propagate in closed form. Written in
// matrix form, independently of the element loop in run_sampler.
Moments propagate(const Schedule& s, const SamplerConfig& c, const OptimalEps& opt,
                  Moments m) {
  for (int eta : sampler_steps(s, c)) {
    const int next = c.kind == SamplerKind::ddpm ? eta - 1 : eta - c.gamma;
    const double ab = s.alpha_bar[eta], ab_next = s.alpha_bar[next];
    const MatDD I = MatDD::Identity();
    const MatDD& E = opt.gain[eta];
    const VecD& e = opt.offset[eta];
    MatDD A;
    VecD b;
    double sigma = 0;
    if (c.kind == SamplerKind::ddpm) {
      const double k = s.beta[eta] / std::sqrt(1 - ab);
      A = (I - k * E) / std::sqrt(s.alpha[eta]);
      b = -k * e / std::sqrt(s.alpha[eta]);
      if (eta > 1) {
        sigma = c.ddpm_posterior_sigma ? std::sqrt((1 - ab_next) / (1 - ab) * s.beta[eta])
                                       : std::sqrt(s.beta[eta]);
      }
    } else {
      sigma = c.eta_ddim * std::sqrt((1 - ab_next) / (1 - ab) * (1 - ab / ab_next));
      const double dir = std::sqrt(std::max(0.0, 1 - ab_next - sigma * sigma));
      const double r = std::sqrt(ab_next / ab);
      A = r * (I - std::sqrt(1 - ab) * E) + dir * E;
      b = -r * std::sqrt(1 - ab) * e + dir * e;
    }
    m.mean = A * m.mean + b;
    m.cov = A * m.cov * A.transpose() + sigma * sigma * I;
  }
  return m;
}

Moments sample_moments(const std::vector<float>& y0, int M) {
  Moments m{VecD::Zero(), MatDD::Zero()};
  for (int j = 0; j < M; ++j) m.mean += Eigen::Map<const Eigen::Matrix<float, kD, 1>>(
                                            y0.data() + j * kD).cast<double>();
  m.mean /= M;
  for (int j = 0; j < M; ++j) {
    const VecD d =
        Eigen::Map<const Eigen::Matrix<float, kD, 1>>(y0.data() + j * kD).cast<double>() - m.mean;
    m.cov += d * d.transpose();
  }
  m.cov /= double(M - 1);
  return m;
}

template <typename Derived>
double max_abs(const Eigen::MatrixBase<Derived>& v) {
  return v.cwiseAbs().maxCoeff();
}

// Largest |sample − expected| in units of its Gaussian standard error: SE(mean_i) = √(C_ii/M),
// SE(C_ij) = √((C_ii C_jj + C_ij²)/M). Returns the worst of means and covariance entries.
double worst_z(const Moments& sample, const Moments& expected, int M) {
  double worst = 0;
  for (int i = 0; i < kD; ++i) {
    const double se = std::sqrt(expected.cov(i, i) / M);
    worst = std::max(worst, std::abs(sample.mean(i) - expected.mean(i)) / se);
    for (int j = 0; j < kD; ++j) {
      const double cij = expected.cov(i, j);
      const double se_c = std::sqrt((expected.cov(i, i) * expected.cov(j, j) + cij * cij) / M);
      worst = std::max(worst, std::abs(sample.cov(i, j) - cij) / se_c);
    }
  }
  return worst;
}

struct GaussianRun {
  Moments sample, from_unit_noise, from_true_prior;
};

GaussianRun run_gaussian(const SamplerConfig& c, const GaussianTarget& g = GaussianTarget()) {
  const Schedule s = mid_schedule();
  const OptimalEps opt(s, g);
  const SampleResult r = run_sampler(s, c, opt.fn());
  GaussianRun out;
  out.sample = sample_moments(r.y0, c.M);
  // What the sampler really starts from: N(0, I).
  out.from_unit_noise = propagate(s, c, opt, {VecD::Zero(), MatDD::Identity()});
  // What it should start from: q(y_H) = N(√ᾱ_H μ, Σ_H). The gap between the two is the prior
  // mismatch; the gap between this one and (μ, Σ) is pure discretisation error.
  const double abH = s.alpha_bar[s.H];
  out.from_true_prior = propagate(
      s, c, opt, {std::sqrt(abH) * g.mu, abH * g.sigma + (1 - abH) * MatDD::Identity()});
  return out;
}


SamplerConfig gaussian_config(SamplerKind kind, int gamma) {
  SamplerConfig c;
  c.kind = kind;
  c.gamma = gamma;
  c.T = kT;
  c.M = 20000;
  c.seed = 11;
  c.record_trace = false;
  return c;
}

// |sample − target| ≤ 5 standard errors + a bias allowance, per mean entry and covariance entry.
void require_matches_target(const GaussianRun& r, const GaussianTarget& g, int M,
                            double mean_bias, double cov_bias) {
  for (int i = 0; i < kD; ++i) {
    CAPTURE(i, r.sample.mean(i), g.mu(i));
    REQUIRE(std::abs(r.sample.mean(i) - g.mu(i)) <= 5 * std::sqrt(g.sigma(i, i) / M) + mean_bias);
    for (int j = 0; j < kD; ++j) {
      const double sij = g.sigma(i, j);
      const double se = std::sqrt((g.sigma(i, i) * g.sigma(j, j) + sij * sij) / M);
      CAPTURE(j, r.sample.cov(i, j), g.sigma(i, j));
      REQUIRE(std::abs(r.sample.cov(i, j) - g.sigma(i, j)) <= 5 * se + cov_bias);
    }
  }
}

}  // namespace

// The key correctness test: with the optimal ε-predictor of a Gaussian target, the samplers must
// reproduce that Gaussian. Two checks per sampler:
//  (1) implementation: sample moments vs the exact moments of the same algorithm (propagated in
//      closed form from y_H ~ N(0, I)). Samples are exactly Gaussian, so each of the 6 means and
//      36 covariance entries has z ~ N(0, 1); |z| < 5 fails with probability < 6e-7 each, < 2e-5
//      over the 42 (the seed is fixed, so the run itself is deterministic). Measured worst |z|:
//      2.2 (DDPM), 2.0 (DDIM γ=20), 2.0 (DDIM γ=1), 1.5 (DDIM γ=20, η_DDIM=1).
//  (2) target: sample moments vs (μ, Σ), allowing 5 standard errors (M = 20000: ≤ 0.04 on a mean,
//      ≤ 0.09 on a covariance entry) plus the algorithm's own bias, measured exactly by (1)'s
//      propagation and split into prior mismatch (ᾱ_200 = 0.006 ≠ 0, yet y_H ~ N(0, I)) and
//      discretisation (the same propagation started from the true q(y_H)):
//        sampler            mean bias  cov bias   of which discretisation (cov)
//        DDPM σ = √β         0.0031     0.0026     0.0026
//        DDPM σ = σ̃          0.0031     0.031      0.031
//        DDIM γ = 1          0.062      0.015      0.013
//        DDIM γ = 20         0.052      0.24       0.24
//      The mean bias is all prior mismatch: the reverse SDE forgets y_H (its mean error shrinks to
//      ≈ ᾱ_H Σ μ), the deterministic DDIM map carries it through (≈ √ᾱ_H Σ^½ μ). The 10-step DDIM
//      shrinks variances by 20–40 % (its Euler steps in λ = √((1−ᾱ)/ᾱ) over-contract near
//      λ → 0; see the diagonal test below, which checks the closed form). Allowances are the
//      measured biases with about 1.5× margin.
TEST_CASE("samplers with the optimal predictor reproduce a Gaussian target") {
  const GaussianTarget g;
  struct Case {
    const char* name;
    SamplerConfig config;
    double mean_bias, cov_bias;     // allowances against (μ, Σ)
    double max_discretisation_cov;  // bound on the exact discretisation error alone
  };
  std::vector<Case> cases;
  cases.push_back({"DDPM sigma = sqrt(beta)", gaussian_config(SamplerKind::ddpm, 1), 0.005, 0.005,
                   0.004});
  SamplerConfig posterior = gaussian_config(SamplerKind::ddpm, 1);
  posterior.ddpm_posterior_sigma = true;
  cases.push_back({"DDPM posterior sigma", posterior, 0.005, 0.045, 0.04});
  cases.push_back({"DDIM gamma = 1", gaussian_config(SamplerKind::ddim, 1), 0.09, 0.025, 0.02});
  cases.push_back({"DDIM gamma = 20", gaussian_config(SamplerKind::ddim, 20), 0.08, 0.35, 0.3});
  SamplerConfig stochastic = gaussian_config(SamplerKind::ddim, 20);
  stochastic.eta_ddim = 1.0;
  cases.push_back({"DDIM gamma = 20, eta_DDIM = 1", stochastic, 0.005, 0.55, 0.5});

  for (const Case& k : cases) {
    SECTION(k.name) {
      const GaussianRun r = run_gaussian(k.config, g);
      REQUIRE(worst_z(r.sample, r.from_unit_noise, k.config.M) < 5.0);
      REQUIRE(max_abs(r.from_true_prior.mean - g.mu) < 1e-9);  // the mean ODE/SDE is exact
      REQUIRE(max_abs(r.from_true_prior.cov - g.sigma) < k.max_discretisation_cov);
      require_matches_target(r, g, k.config.M, k.mean_bias, k.cov_bias);
    }
  }
}

// An independent derivation of DDIM's discretisation error. For a diagonal target each
// coordinate is a 1-D Gaussian N(m, s²); in x̄ = y/√ᾱ and λ = √((1−ᾱ)/ᾱ) the optimal predictor is
// ε̂ = λ(x̄ − m)/(s² + λ²) and a DDIM step is one Euler step
// x̄' − m = (x̄ − m)(1 − (λ − λ')λ/(s² + λ²)).
// From y_H ~ N(0, 1), x̄_H ~ N(0, 1/ᾱ_H), so the output is N(m(1 − r), r²/ᾱ_H) with r the product
// of the step factors. This checks the sampler against a formula with no matrices in it.
TEST_CASE("10-step DDIM variance shrinkage matches the scalar Euler analysis") {
  VecD mean, var;
  mean << 0.5, -1.0, 0.0, 2.0, 0.3, -0.2;
  var << 0.05, 0.16, 0.5, 1.0, 1.3, 2.0;
  const GaussianTarget g(mean, MatDD(var.asDiagonal()));
  SamplerConfig c = gaussian_config(SamplerKind::ddim, 20);
  const GaussianRun r = run_gaussian(c, g);
  const Schedule s = mid_schedule();
  auto lambda = [&](int eta) { return std::sqrt((1 - s.alpha_bar[eta]) / s.alpha_bar[eta]); };
  for (int i = 0; i < kD; ++i) {
    double ratio = 1;
    for (int eta = s.H; eta > 0; eta -= c.gamma) {
      const double l = lambda(eta), l_next = lambda(eta - c.gamma);
      ratio *= 1 - (l - l_next) * l / (var(i) + l * l);
    }
    const double expect_mean = mean(i) * (1 - ratio);
    const double expect_var = ratio * ratio / s.alpha_bar[s.H];
    CAPTURE(i, var(i), expect_var, r.sample.cov(i, i));
    REQUIRE(std::abs(r.from_unit_noise.mean(i) - expect_mean) < 1e-9);
    REQUIRE(std::abs(r.from_unit_noise.cov(i, i) - expect_var) < 1e-9);
    REQUIRE(std::abs(r.sample.mean(i) - expect_mean) < 5 * std::sqrt(expect_var / c.M));
    REQUIRE(std::abs(r.sample.cov(i, i) - expect_var) < 5 * expect_var * std::sqrt(2.0 / c.M));
    REQUIRE(expect_var < 0.85 * var(i));  // the shrinkage is real, not a rounding effect
  }
}

TEST_CASE("DDIM with gamma = 1 and eta_DDIM = 1 is DDPM with the posterior sigma") {
  // Both use the same initial and step noise streams and algebraically equal updates.
  const GaussianTarget g;
  const Schedule s = mid_schedule();
  const OptimalEps opt(s, g);
  SamplerConfig ddim = gaussian_config(SamplerKind::ddim, 1);
  ddim.M = 50;
  ddim.eta_ddim = 1.0;
  SamplerConfig ddpm = ddim;
  ddpm.kind = SamplerKind::ddpm;
  ddpm.ddpm_posterior_sigma = true;
  const SampleResult a = run_sampler(s, ddim, opt.fn());
  const SampleResult b = run_sampler(s, ddpm, opt.fn());
  for (size_t i = 0; i < a.y0.size(); ++i) REQUIRE(a.y0[i] == Approx(b.y0[i]).margin(1e-4));
}

TEST_CASE("schedule: padding at index 0, linear betas, cumulative alpha_bar") {
  const Schedule s = mid_schedule();
  REQUIRE(s.H == 200);
  REQUIRE(s.beta.size() == 201);
  REQUIRE(s.beta[0] == 0.0);
  REQUIRE(s.alpha[0] == 1.0);
  REQUIRE(s.alpha_bar[0] == 1.0);
  REQUIRE(s.beta[1] == Approx(1e-4).epsilon(1e-12));
  REQUIRE(s.beta[200] == Approx(0.05).epsilon(1e-12));
  REQUIRE(s.beta[101] - s.beta[100] == Approx((0.05 - 1e-4) / 199).epsilon(1e-9));
  double product = 1;
  for (int eta = 1; eta <= 200; ++eta) {
    REQUIRE(s.alpha[eta] == 1 - s.beta[eta]);
    product *= s.alpha[eta];
    REQUIRE(s.alpha_bar[eta] == Approx(product).epsilon(1e-12));
  }
  REQUIRE(s.alpha_bar[200] == Approx(0.0061).margin(5e-5));  // peers.md §1.5
  // MID's own H = 100 gives ᾱ_100 = 0.0782 (peers.md §1.5)
  REQUIRE(Schedule::linear(100, 1e-4, 0.05).alpha_bar[100] == Approx(0.0782).margin(5e-5));
  const Schedule one = Schedule::linear(1, 0.3, 0.3);
  REQUIRE(one.alpha_bar[1] == Approx(0.7));
  REQUIRE_THROWS_AS(Schedule::linear(0, 1e-4, 0.05), Error);
  REQUIRE_THROWS_AS(Schedule::linear(10, 0.0, 0.05), Error);
  REQUIRE_THROWS_AS(Schedule::linear(10, 1e-4, 1.0), Error);
  REQUIRE_THROWS_AS(Schedule::linear(10, -1e-4, 0.5), Error);
}

TEST_CASE("q_sample mixes data and noise by sqrt(alpha_bar)") {
  const Schedule s = mid_schedule();
  const float y0[2] = {1.0f, -2.0f}, eps[2] = {0.5f, 0.25f};
  float out[2];
  q_sample(out, y0, eps, 2, s, 100);
  const double a = std::sqrt(s.alpha_bar[100]), b = std::sqrt(1 - s.alpha_bar[100]);
  REQUIRE(out[0] == Approx(a * 1.0 + b * 0.5));
  REQUIRE(out[1] == Approx(a * -2.0 + b * 0.25));
  q_sample(out, y0, eps, 2, s, 0);  // η = 0 is the clean data
  REQUIRE(out[0] == 1.0f);
  REQUIRE_THROWS_AS(q_sample(out, y0, eps, 2, s, 201), Error);
}

TEST_CASE("sampler_steps lists the visited steps") {
  const Schedule s = mid_schedule();
  SamplerConfig c;
  c.gamma = 20;
  REQUIRE(sampler_steps(s, c) == std::vector<int>{200, 180, 160, 140, 120, 100, 80, 60, 40, 20});
  c.gamma = 200;
  REQUIRE(sampler_steps(s, c) == std::vector<int>{200});
  c.gamma = 1;
  const std::vector<int> every = sampler_steps(s, c);
  REQUIRE(every.size() == 200);
  REQUIRE(every.front() == 200);
  REQUIRE(every.back() == 1);
  c.kind = SamplerKind::ddpm;
  c.gamma = 7;  // DDPM walks every step whatever the stride
  REQUIRE(sampler_steps(s, c) == every);
}

TEST_CASE("a DDIM stride that does not divide H is refused with a helpful message") {
  const Schedule s = mid_schedule();
  SamplerConfig c;
  c.gamma = 7;
  try {
    sampler_steps(s, c);
    FAIL("expected an error");
  } catch (const Error& e) {
    const std::string what = e.what();
    REQUIRE(what.find("γ = 7") != std::string::npos);
    REQUIRE(what.find("H = 200") != std::string::npos);
    REQUIRE(what.find("1, 2, 4, 5, 8, 10, 20, 25, 40, 50, 100, 200") != std::string::npos);
  }
  for (int bad : {0, -20, 400, 3}) {
    c.gamma = bad;
    REQUIRE_THROWS_AS(sampler_steps(s, c), Error);
    REQUIRE_THROWS_AS(run_sampler(s, c, [](const float*, int, int, float*) {}), Error);
  }
}

namespace {

// The exact noise ε of y_η = √ᾱ y0 + √(1−ᾱ) ε for a known y0: the perfect denoiser.
EpsFn oracle_for(const Schedule& s, const std::vector<float>& y0) {
  return [&s, &y0](const float* y, int M, int eta, float* eps_out) {
    const double a = std::sqrt(s.alpha_bar[eta]), b = std::sqrt(1 - s.alpha_bar[eta]);
    for (size_t i = 0; i < size_t(M) * y0.size(); ++i) eps_out[i] = float((y[i] - a * y0[i]) / b);
  };
}

}  // namespace

TEST_CASE("DDIM with the exact noise recovers the data in one step and in ten") {
  const Schedule s = mid_schedule();
  const std::vector<float> y0 = {0.3f, -0.1f, 0.6f, 0.05f, 1.2f, -0.7f};
  SamplerConfig c;
  c.M = 1;
  c.T = 3;
  c.seed = 5;
  c.gamma = 200;  // one step: H → 0
  const SampleResult one = run_sampler(s, c, oracle_for(s, y0));
  REQUIRE(one.steps.size() == 1);
  // The sampler's y_H is q_sample of y0 with the oracle's ε.
  std::vector<float> eps(6), y_H(6);
  oracle_for(s, y0)(one.steps[0].y.data(), 1, 200, eps.data());
  q_sample(y_H.data(), y0.data(), eps.data(), 6, s, 200);
  for (int i = 0; i < 6; ++i) {
    REQUIRE(y_H[i] == Approx(one.steps[0].y[i]).margin(1e-5));
    REQUIRE(one.y0[i] == Approx(y0[i]).margin(1e-5));
    REQUIRE(one.steps[0].x0[i] == Approx(y0[i]).margin(1e-5));
  }
  c.gamma = 20;  // the exact-noise trajectory stays on the line through y0, so every x̂0 is y0
  const SampleResult ten = run_sampler(s, c, oracle_for(s, y0));
  REQUIRE(ten.steps.size() == 10);
  for (const TraceStep& st : ten.steps)
    for (int i = 0; i < 6; ++i) REQUIRE(st.x0[i] == Approx(y0[i]).margin(1e-4));
  for (int i = 0; i < 6; ++i) REQUIRE(ten.y0[i] == Approx(y0[i]).margin(1e-4));
}

namespace {

// A nonlinear per-sample predictor, so tests of stream independence are not helped by linearity.
void toy_eps(const float* y, int M, int eta, float* eps_out) {
  for (int i = 0; i < M * 24; ++i) eps_out[i] = float(std::tanh(y[i]) * (0.5 + eta * 1e-3));
}

}  // namespace

TEST_CASE("the trace records every step with full shapes") {
  const Schedule s = mid_schedule();
  SamplerConfig c;
  c.M = 5;
  c.T = 12;
  c.seed = 3;
  const SampleResult r = run_sampler(s, c, toy_eps);
  const size_t n = 5 * 12 * 2;
  REQUIRE(r.y0.size() == n);
  REQUIRE(r.steps.size() == 10);
  for (size_t k = 0; k < r.steps.size(); ++k) {
    const TraceStep& st = r.steps[k];
    REQUIRE(st.eta == 200 - 20 * int(k));
    REQUIRE(st.eta_next == st.eta - 20);
    REQUIRE(st.alpha_bar == s.alpha_bar[st.eta]);
    REQUIRE(st.alpha_bar_next == s.alpha_bar[st.eta_next]);
    REQUIRE(st.y.size() == n);
    REQUIRE(st.eps.size() == n);
    REQUIRE(st.x0.size() == n);
    std::vector<float> eps(n);
    toy_eps(st.y.data(), 5, st.eta, eps.data());
    REQUIRE(st.eps == eps);
    for (size_t i = 0; i < n; ++i) {
      const double x0 =
          (st.y[i] - std::sqrt(1 - st.alpha_bar) * st.eps[i]) / std::sqrt(st.alpha_bar);
      REQUIRE(st.x0[i] == Approx(x0).margin(1e-4));
    }
    if (k + 1 < r.steps.size()) {
      // y of the next step is this step's update (deterministic DDIM)
      for (size_t i = 0; i < n; ++i) {
        const double next = std::sqrt(st.alpha_bar_next) * st.x0[i] +
                            std::sqrt(1 - st.alpha_bar_next) * st.eps[i];
        REQUIRE(r.steps[k + 1].y[i] == Approx(next).margin(1e-4));
      }
    }
  }
  REQUIRE(r.steps.back().eta_next == 0);
  REQUIRE(r.steps.back().x0 == r.y0);  // the last update returns x̂0
  // Initial noise of sample j is stream j of the seed
  std::vector<float> noise(24);
  normal_fill(noise.data(), 24, 3, 2);
  REQUIRE(std::vector<float>(r.steps[0].y.begin() + 48, r.steps[0].y.begin() + 72) == noise);

  c.record_trace = false;
  const SampleResult bare = run_sampler(s, c, toy_eps);
  REQUIRE(bare.steps.empty());
  REQUIRE(bare.y0 == r.y0);
  c.kind = SamplerKind::ddpm;
  c.record_trace = true;
  const SampleResult ddpm = run_sampler(s, c, toy_eps);
  REQUIRE(ddpm.steps.size() == 200);
  REQUIRE(ddpm.steps.back().eta == 1);
  REQUIRE(ddpm.steps.back().eta_next == 0);
}

TEST_CASE("sampling is deterministic and sample j does not depend on M") {
  const Schedule s = mid_schedule();
  for (SamplerKind kind : {SamplerKind::ddim, SamplerKind::ddpm}) {
    for (double eta_ddim : {0.0, 0.7}) {
      SamplerConfig c;
      c.kind = kind;
      c.eta_ddim = eta_ddim;
      c.seed = 99;
      c.M = 3;
      c.record_trace = false;
      const SampleResult small = run_sampler(s, c, toy_eps);
      REQUIRE(run_sampler(s, c, toy_eps).y0 == small.y0);
      c.M = 8;
      const SampleResult large = run_sampler(s, c, toy_eps);
      REQUIRE(std::vector<float>(large.y0.begin(), large.y0.begin() + 3 * 24) == small.y0);
      c.seed = 100;
      REQUIRE(run_sampler(s, c, toy_eps).y0 != large.y0);
    }
  }
}

TEST_CASE("the tiled sampler gives the one-call sampler's bits for any tile and thread count") {
  const Schedule s = mid_schedule();
  for (SamplerKind kind : {SamplerKind::ddim, SamplerKind::ddpm}) {
    for (double eta_ddim : {0.0, 0.7}) {
      for (int M : {1, 7, 23}) {
        SamplerConfig c;
        c.kind = kind;
        c.gamma = kind == SamplerKind::ddpm ? 1 : 20;
        c.eta_ddim = eta_ddim;
        c.seed = 5;
        c.M = M;
        const SampleResult whole = run_sampler(s, c, toy_eps);
        const std::vector<int> steps = sampler_steps(s, c);
        for (int tile : {1, 4, 10})
          for (int threads : {1, 2, 3}) {
            TileEps tiled;
            tiled.tile = tile;
            tiled.run = [&](int k, const float* y, int S, float* eps) {
              REQUIRE(S >= 1);
              REQUIRE(S <= tile);
              toy_eps(y, S, steps[k], eps);
            };
            const SampleResult r = run_sampler(s, c, tiled, threads);
            REQUIRE(r.y0 == whole.y0);
            REQUIRE(r.steps.size() == whole.steps.size());
            for (size_t k = 0; k < r.steps.size(); ++k) {
              REQUIRE(r.steps[k].eta == whole.steps[k].eta);
              REQUIRE(r.steps[k].eta_next == whole.steps[k].eta_next);
              REQUIRE(r.steps[k].y == whole.steps[k].y);
              REQUIRE(r.steps[k].eps == whole.steps[k].eps);
              REQUIRE(r.steps[k].x0 == whole.steps[k].x0);
            }
          }
      }
    }
  }
}

TEST_CASE("the tiled sampler passes a denoiser's error on instead of hanging") {
  const Schedule s = mid_schedule();
  SamplerConfig c;
  c.M = 30;
  for (int threads : {1, 2, 4}) {
    TileEps failing;
    failing.tile = 4;
    failing.run = [](int k, const float* y, int S, float* eps) {
      if (k == 3) fail("denoiser broke at step 3");
      toy_eps(y, S, 100, eps);
    };
    REQUIRE_THROWS_WITH(run_sampler(s, c, failing, threads), "denoiser broke at step 3");
  }
  TileEps none;
  none.tile = 4;
  REQUIRE_THROWS_AS(run_sampler(s, c, none, 2), Error);
  none.run = [](int, const float*, int, float*) {};
  none.tile = 0;
  REQUIRE_THROWS_AS(run_sampler(s, c, none, 2), Error);
  none.tile = 4;
  REQUIRE_THROWS_AS(run_sampler(s, c, none, 0), Error);
}

TEST_CASE("stochastic samplers differ from the deterministic one, invalid configs throw") {
  const Schedule s = mid_schedule();
  SamplerConfig c;
  c.M = 2;
  const std::vector<float> det = run_sampler(s, c, toy_eps).y0;
  c.eta_ddim = 0.5;
  REQUIRE(run_sampler(s, c, toy_eps).y0 != det);
  c.eta_ddim = -1;
  REQUIRE_THROWS_AS(run_sampler(s, c, toy_eps), Error);
  c.eta_ddim = 0;
  c.M = 0;
  REQUIRE_THROWS_AS(run_sampler(s, c, toy_eps), Error);
  c.M = 2;
  c.T = 0;
  REQUIRE_THROWS_AS(run_sampler(s, c, toy_eps), Error);
  REQUIRE(parse_sampler("ddpm") == SamplerKind::ddpm);
  REQUIRE(parse_sampler("ddim") == SamplerKind::ddim);
  REQUIRE(std::string(sampler_name(SamplerKind::ddpm)) == "ddpm");
  try {
    parse_sampler("euler");
    FAIL("expected an error");
  } catch (const Error& e) {
    REQUIRE(std::string(e.what()).find("ddim, ddpm") != std::string::npos);
  }
}
