// The diffusion process of paper §III-D/§IV-E: linear β schedule, q(y_η | y_0), the DDPM step
// (eq. 14), the DDIM step (eq. 15, stride γ, optional η_DDIM) and a sampler that records a trace
// of every step for all M samples. Shapes: M samples × T steps × 2, row-major, model units.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace dice {

struct Schedule {
  int H = 0;
  // Index 0..H; index 0 is the clean data (β_0 = 0, ᾱ_0 = 1); real steps are 1..H.
  std::vector<double> beta, alpha, alpha_bar;
  // β_η linear in η from β_1 to β_H; throws unless H ≥ 1 and 0 < β < 1 at both ends.
  static Schedule linear(int H, double beta_1, double beta_H);
};

// y_η = √ᾱ_η y_0 + √(1−ᾱ_η) ε, elementwise over n values.
void q_sample(float* y_eta, const float* y0, const float* eps, size_t n, const Schedule& s,
              int eta);

enum class SamplerKind { ddim, ddpm };
SamplerKind parse_sampler(const std::string& name);  // "ddim" | "ddpm", throws otherwise
const char* sampler_name(SamplerKind kind);

struct SamplerConfig {
  SamplerKind kind = SamplerKind::ddim;
  int gamma = 20;          // DDIM stride; must divide H. DDPM always walks every step.
  double eta_ddim = 0.0;   // DDIM stochasticity (0 = deterministic)
  uint64_t seed = 0;
  int M = 20;              // samples
  int T = 12;              // future steps
  bool record_trace = true;
  // DDPM noise scale: false = √β_η (eq. 14, the paper's choice); true = the posterior
  // σ̃_η = √((1−ᾱ_{η−1})/(1−ᾱ_η)·β_η) of Ho et al. (MID's default, flexibility 0).
  bool ddpm_posterior_sigma = false;
};

// ε̂ for all M samples at step η: y is M×T×2, eps_out M×T×2.
using EpsFn = std::function<void(const float* y, int M, int eta, float* eps_out)>;

struct TraceStep {
  int eta = 0;              // the step the denoiser was called at
  int eta_next = 0;         // the step this update moved to (0 = clean)
  double alpha_bar = 0;     // ᾱ_η
  double alpha_bar_next = 0;
  std::vector<float> y;     // y_η, M×T×2 (input of this step)
  std::vector<float> eps;   // ε̂(y_η, η, C)
  std::vector<float> x0;    // predicted x̂_0 = (y_η − √(1−ᾱ_η) ε̂)/√ᾱ_η
  // A step of another sampler (a trace in the open form, docs/trace.md): its label and its
  // free "time" (DDPM η, a DDIM stride, flow-matching t); NaN when the file gives none.
  std::string label;
  double time = NAN;
};

struct SampleResult {
  std::vector<TraceStep> steps;  // in sampling order (η decreasing); empty without a trace
  std::vector<float> y0;         // the final samples, M×T×2
};

// Salt xor-ed into the seed for per-step noise, so step noise never reuses the initial noise.
constexpr uint64_t kStepNoiseSalt = 0xD1CE5A17C0FFEE01ull;

// The steps a sampler visits: DDIM H, H−γ, …, γ; DDPM H, H−1, …, 1. Throws if γ does not divide H.
std::vector<int> sampler_steps(const Schedule& s, const SamplerConfig& c);

// Initial noise of sample j is stream j of the seed; DDPM/DDIM step noise uses stream
// (j, step), so sample j never depends on M or on the other samples.
// Initial noise: normal_fill(y + j·T·2, T·2, seed, stream = j). Step noise at step η:
// normal_fill(z + j·T·2, T·2, seed ^ kStepNoiseSalt, stream = j·(H+1) + η).
SampleResult run_sampler(const Schedule& s, const SamplerConfig& c, const EpsFn& eps_fn);

// A denoiser that takes the samples in tiles: run(k, y, S, eps_out) gives ε̂ for S ≤ tile
// consecutive samples at the k-th visited step (sampler_steps()[k]), and may be called from
// several threads at once.
struct TileEps {
  int tile = 0;
  std::function<void(int k, const float* y, int S, float* eps_out)> run;
};

// The same sampler with the tiles spread over `threads` threads: each tile walks through the
// steps on whichever thread is free, with no barrier between steps, so a thread slowed for a
// moment does not hold the other at every step. Sample j's result depends only on its own ε̂
// and noise streams: bitwise the same as the EpsFn form given the same ε̂, for any thread count.
SampleResult run_sampler(const Schedule& s, const SamplerConfig& c, const TileEps& eps_fn,
                         int threads);

}  // namespace dice
