#include "core/sampling/diffusion.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <exception>
#include <mutex>
#include <sstream>
#include <thread>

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

namespace {

// One visited step's constants: everything the update of a sample needs besides its values.
struct StepPlan {
  int eta = 0, next = 0;
  double ab = 0, ab_next = 0, sqrt_ab = 0, sqrt_1m_ab = 0;
  double sigma = 0;  // noise scale of this update (0: no noise drawn)
  // DDPM: 1/√α_η and β_η/√(1−ᾱ_η); DDIM: √ᾱ_next and the direction coefficient.
  double a = 0, b = 0;
};

void check_sampler(const SamplerConfig& c) {
  if (c.M < 1) fail("sampler: M = " + std::to_string(c.M) + " must be at least 1");
  if (c.T < 1) fail("sampler: T = " + std::to_string(c.T) + " must be at least 1");
  if (c.eta_ddim < 0) fail("sampler: η_DDIM must be non-negative");
}

std::vector<StepPlan> plan_steps(const Schedule& s, const SamplerConfig& c) {
  const std::vector<int> steps = sampler_steps(s, c);
  const int stride = c.kind == SamplerKind::ddpm ? 1 : c.gamma;
  std::vector<StepPlan> plans;
  for (int eta : steps) {
    StepPlan p;
    p.eta = eta;
    p.next = eta - stride;
    p.ab = s.alpha_bar[eta];
    p.ab_next = s.alpha_bar[p.next];
    p.sqrt_ab = std::sqrt(p.ab);
    p.sqrt_1m_ab = std::sqrt(1.0 - p.ab);
    const double ab = p.ab, ab_next = p.ab_next;
    if (c.kind == SamplerKind::ddpm) {
      if (eta > 1) {
        p.sigma = c.ddpm_posterior_sigma ? std::sqrt((1.0 - ab_next) / (1.0 - ab) * s.beta[eta])
                                         : std::sqrt(s.beta[eta]);
      }
      p.a = 1.0 / std::sqrt(s.alpha[eta]);
      p.b = s.beta[eta] / p.sqrt_1m_ab;
    } else {
      if (c.eta_ddim > 0.0)
        p.sigma =
            c.eta_ddim * std::sqrt((1.0 - ab_next) / (1.0 - ab)) * std::sqrt(1.0 - ab / ab_next);
      p.a = std::sqrt(ab_next);
      // Clamped at 0 because rounding in 1 − ᾱ_next − σ² can go slightly negative at η_DDIM = 1.
      p.b = std::sqrt(std::max(0.0, 1.0 - ab_next - p.sigma * p.sigma));
    }
    plans.push_back(p);
  }
  return plans;
}

// Samples [j0, j1) of y (in place) through one step, given their ε̂; z is scratch for their
// noise (indexed like y). x0, when given, receives x̂_0 (indexed like y). Each sample's values
// depend only on its own ε̂ and noise stream, so any split of the samples gives the same bits.
void update_samples(const StepPlan& p, const SamplerConfig& c, const Schedule& s, float* y,
                    const float* eps, float* z, float* x0_out, int j0, int j1) {
  const size_t per_sample = size_t(c.T) * 2;
  if (p.sigma > 0.0) {
    const uint64_t step_seed = c.seed ^ kStepNoiseSalt;
    for (int j = j0; j < j1; ++j)
      normal_fill(z + j * per_sample, per_sample, step_seed,
                  uint64_t(j) * uint64_t(s.H + 1) + uint64_t(p.eta));
  }
  const size_t i0 = size_t(j0) * per_sample, i1 = size_t(j1) * per_sample;
  if (c.kind == SamplerKind::ddpm) {
    for (size_t i = i0; i < i1; ++i) {
      const double yi = y[i], ei = eps[i];
      if (x0_out) x0_out[i] = static_cast<float>((yi - p.sqrt_1m_ab * ei) / p.sqrt_ab);
      double out = (yi - p.b * ei) * p.a;
      if (p.sigma > 0.0) out += p.sigma * z[i];
      y[i] = static_cast<float>(out);
    }
  } else {
    for (size_t i = i0; i < i1; ++i) {
      const double ei = eps[i];
      const double x0 = (double(y[i]) - p.sqrt_1m_ab * ei) / p.sqrt_ab;
      if (x0_out) x0_out[i] = static_cast<float>(x0);
      double out = p.a * x0 + p.b * ei;
      if (p.sigma > 0.0) out += p.sigma * z[i];
      y[i] = static_cast<float>(out);
    }
  }
}

void initial_noise(float* y, const SamplerConfig& c) {
  const size_t per_sample = size_t(c.T) * 2;
  for (int j = 0; j < c.M; ++j) normal_fill(y + j * per_sample, per_sample, c.seed, uint64_t(j));
}

TraceStep trace_header(const StepPlan& p) {
  TraceStep t;
  t.eta = p.eta;
  t.eta_next = p.next;
  t.alpha_bar = p.ab;
  t.alpha_bar_next = p.ab_next;
  return t;
}

}  // namespace

SampleResult run_sampler(const Schedule& s, const SamplerConfig& c, const EpsFn& eps_fn) {
  check_sampler(c);
  if (!eps_fn) fail("sampler: no denoiser given");
  // The tiled sampler with one tile of all M samples on the calling thread: one call per step.
  const std::vector<int> steps = sampler_steps(s, c);
  TileEps whole;
  whole.tile = c.M;
  whole.run = [&](int k, const float* y, int S, float* eps) { eps_fn(y, S, steps[k], eps); };
  return run_sampler(s, c, whole, 1);
}

SampleResult run_sampler(const Schedule& s, const SamplerConfig& c, const TileEps& eps_fn,
                         int threads) {
  check_sampler(c);
  if (!eps_fn.run) fail("sampler: no denoiser given");
  if (eps_fn.tile < 1) fail("sampler: tile of " + std::to_string(eps_fn.tile) + " samples");
  if (threads < 1) fail("sampler: thread count must be ≥ 1 (got " + std::to_string(threads) + ")");
  const std::vector<StepPlan> plans = plan_steps(s, c);
  const size_t per_sample = size_t(c.T) * 2, n = size_t(c.M) * per_sample;
  const int steps = static_cast<int>(plans.size());
  const int tiles = (c.M + eps_fn.tile - 1) / eps_fn.tile;

  SampleResult result;
  result.y0.resize(n);
  float* y = result.y0.data();
  initial_noise(y, c);
  std::vector<float> eps(n), z(n);
  if (c.record_trace) {
    result.steps.reserve(plans.size());
    for (const StepPlan& p : plans) {
      result.steps.push_back(trace_header(p));
      TraceStep& trace = result.steps.back();
      trace.y.resize(n);
      trace.eps.resize(n);
      trace.x0.resize(n);
    }
  }

  // Work items in step-major order: (step k, tile t) is item k·tiles + t. Items are handed out
  // in that order; an item waits only for its own tile's previous step, which was handed out
  // `tiles` items earlier, so threads never meet at a barrier between steps. Tiles touch
  // disjoint samples of y, eps and z.
  std::vector<std::atomic<int>> done(tiles);  // steps finished per tile
  for (auto& d : done) d.store(0, std::memory_order_relaxed);
  std::atomic<int> next_item{0};
  std::atomic<bool> failed{false};
  std::exception_ptr error;
  std::mutex error_mutex;
  const int items = steps * tiles;
  const int team = std::max(1, std::min(threads, tiles));
#pragma omp parallel num_threads(team)
  for (;;) {
    const int item = next_item.fetch_add(1, std::memory_order_relaxed);
    if (item >= items) break;
    const int k = item / tiles, t = item % tiles;
    for (int spins = 0; done[t].load(std::memory_order_acquire) < k;) {
      if (failed.load(std::memory_order_relaxed)) break;
      if (++spins > 64) std::this_thread::yield();
    }
    if (failed.load(std::memory_order_relaxed)) break;
    const int j0 = t * eps_fn.tile, j1 = std::min(c.M, j0 + eps_fn.tile);
    const size_t i0 = size_t(j0) * per_sample, i1 = size_t(j1) * per_sample;
    try {
      eps_fn.run(k, y + i0, j1 - j0, eps.data() + i0);
      float* x0 = nullptr;
      if (c.record_trace) {
        TraceStep& trace = result.steps[k];
        std::copy(y + i0, y + i1, trace.y.begin() + i0);
        std::copy(eps.begin() + i0, eps.begin() + i1, trace.eps.begin() + i0);
        x0 = trace.x0.data();
      }
      update_samples(plans[k], c, s, y, eps.data(), z.data(), x0, j0, j1);
    } catch (...) {
      std::lock_guard<std::mutex> lock(error_mutex);
      if (!error) error = std::current_exception();
      failed.store(true, std::memory_order_relaxed);
      break;
    }
    done[t].store(k + 1, std::memory_order_release);
  }
  if (error) std::rethrow_exception(error);
  return result;
}

}  // namespace dice
