#include "core/sampling/diffusion.h"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "core/base/common.h"
#include "core/base/rng.h"

namespace dice {

Schedule Schedule::linear(int H, double beta_1, double beta_H) {
  if (H < 1) fail("diffusion schedule: H = " + std::to_string(H) + " must be at least 1");
  for (double b : {beta_1, beta_H}) {
    if (!(b > 0.0 && b < 1.0)) {
      std::ostringstream msg;
      msg << "diffusion schedule: β = " << b << " must lie in (0, 1)";
      fail(msg.str());
    }
  }
  Schedule s;
  s.H = H;
  s.beta.assign(H + 1, 0.0);
  s.alpha.assign(H + 1, 1.0);
  s.alpha_bar.assign(H + 1, 1.0);
  for (int eta = 1; eta <= H; ++eta) {
    const double t = H == 1 ? 0.0 : double(eta - 1) / double(H - 1);
    s.beta[eta] = beta_1 + (beta_H - beta_1) * t;
    s.alpha[eta] = 1.0 - s.beta[eta];
    s.alpha_bar[eta] = s.alpha_bar[eta - 1] * s.alpha[eta];
  }
  return s;
}

static void check_step(const Schedule& s, int eta, const char* what) {
  if (eta < 0 || eta > s.H) {
    fail(std::string(what) + ": step η = " + std::to_string(eta) + " outside 0.." +
         std::to_string(s.H));
  }
}

void q_sample(float* y_eta, const float* y0, const float* eps, size_t n, const Schedule& s,
              int eta) {
  check_step(s, eta, "q_sample");
  const double a = std::sqrt(s.alpha_bar[eta]);
  const double b = std::sqrt(1.0 - s.alpha_bar[eta]);
  for (size_t i = 0; i < n; ++i) y_eta[i] = static_cast<float>(a * y0[i] + b * eps[i]);
}

SamplerKind parse_sampler(const std::string& name) {
  if (name == "ddim") return SamplerKind::ddim;
  if (name == "ddpm") return SamplerKind::ddpm;
  fail("unknown sampler '" + name + "' (valid: ddim, ddpm)");
}

const char* sampler_name(SamplerKind kind) {
  return kind == SamplerKind::ddpm ? "ddpm" : "ddim";
}

// Users choose the number of DDIM steps S = H/γ, so the message lists the S that work.
static std::string stride_error(int gamma, int H) {
  std::ostringstream msg;
  msg << "--steps: γ = " << gamma << " does not divide H = " << H
      << " (choose steps S with H/S integral:";
  const char* sep = " ";
  for (int S = 1; S <= H; ++S) {
    if (H % S == 0) {
      msg << sep << S;
      sep = ", ";
    }
  }
  msg << ")";
  return msg.str();
}

std::vector<int> sampler_steps(const Schedule& s, const SamplerConfig& c) {
  if (s.H < 1) fail("sampler: the schedule is empty (H = " + std::to_string(s.H) + ")");
  const int stride = c.kind == SamplerKind::ddpm ? 1 : c.gamma;
  if (c.kind == SamplerKind::ddim && (c.gamma < 1 || s.H % c.gamma != 0)) {
    fail(stride_error(c.gamma, s.H));
  }
  std::vector<int> steps;
  steps.reserve(s.H / stride);
  for (int eta = s.H; eta >= stride; eta -= stride) steps.push_back(eta);
  return steps;
}

SampleResult run_sampler(const Schedule& s, const SamplerConfig& c, const EpsFn& eps_fn) {
  if (c.M < 1) fail("sampler: M = " + std::to_string(c.M) + " must be at least 1");
  if (c.T < 1) fail("sampler: T = " + std::to_string(c.T) + " must be at least 1");
  if (c.eta_ddim < 0) fail("sampler: η_DDIM must be non-negative");
  if (!eps_fn) fail("sampler: no denoiser given");
  const std::vector<int> steps = sampler_steps(s, c);
  const int stride = c.kind == SamplerKind::ddpm ? 1 : c.gamma;

  const size_t per_sample = size_t(c.T) * 2;
  const size_t n = size_t(c.M) * per_sample;
  const uint64_t step_seed = c.seed ^ kStepNoiseSalt;

  SampleResult result;
  result.y0.resize(n);
  float* y = result.y0.data();  // the state y_η lives in the output buffer throughout
  for (int j = 0; j < c.M; ++j) normal_fill(y + j * per_sample, per_sample, c.seed, uint64_t(j));

  std::vector<float> eps(n), z(n);
  if (c.record_trace) result.steps.reserve(steps.size());

  for (int eta : steps) {
    const int next = eta - stride;
    const double ab = s.alpha_bar[eta];
    const double ab_next = s.alpha_bar[next];
    const double sqrt_ab = std::sqrt(ab), sqrt_1m_ab = std::sqrt(1.0 - ab);

    eps_fn(y, c.M, eta, eps.data());

    TraceStep* trace = nullptr;
    if (c.record_trace) {
      result.steps.emplace_back();
      trace = &result.steps.back();
      trace->eta = eta;
      trace->eta_next = next;
      trace->alpha_bar = ab;
      trace->alpha_bar_next = ab_next;
      trace->y.assign(y, y + n);
      trace->eps = eps;
      trace->x0.resize(n);
    }

    // Noise scale σ of this update, then whether any noise is drawn at all.
    double sigma = 0.0;
    if (c.kind == SamplerKind::ddpm) {
      if (eta > 1) {
        sigma = c.ddpm_posterior_sigma
                    ? std::sqrt((1.0 - ab_next) / (1.0 - ab) * s.beta[eta])
                    : std::sqrt(s.beta[eta]);
      }
    } else if (c.eta_ddim > 0.0) {
      sigma = c.eta_ddim * std::sqrt((1.0 - ab_next) / (1.0 - ab)) * std::sqrt(1.0 - ab / ab_next);
    }
    if (sigma > 0.0) {
      for (int j = 0; j < c.M; ++j) {
        normal_fill(z.data() + j * per_sample, per_sample, step_seed,
                    uint64_t(j) * uint64_t(s.H + 1) + uint64_t(eta));
      }
    }

    if (c.kind == SamplerKind::ddpm) {
      const double inv_sqrt_alpha = 1.0 / std::sqrt(s.alpha[eta]);
      const double eps_coef = s.beta[eta] / sqrt_1m_ab;
      for (size_t i = 0; i < n; ++i) {
        const double yi = y[i], ei = eps[i];
        if (trace) trace->x0[i] = static_cast<float>((yi - sqrt_1m_ab * ei) / sqrt_ab);
        double out = (yi - eps_coef * ei) * inv_sqrt_alpha;
        if (sigma > 0.0) out += sigma * z[i];
        y[i] = static_cast<float>(out);
      }
    } else {
      const double sqrt_ab_next = std::sqrt(ab_next);
      // Clamped at 0 because rounding in 1 − ᾱ_next − σ² can go slightly negative at η_DDIM = 1.
      const double dir = std::sqrt(std::max(0.0, 1.0 - ab_next - sigma * sigma));
      for (size_t i = 0; i < n; ++i) {
        const double ei = eps[i];
        const double x0 = (double(y[i]) - sqrt_1m_ab * ei) / sqrt_ab;
        if (trace) trace->x0[i] = static_cast<float>(x0);
        double out = sqrt_ab_next * x0 + dir * ei;
        if (sigma > 0.0) out += sigma * z[i];
        y[i] = static_cast<float>(out);
      }
    }
  }
  return result;
}

}  // namespace dice
