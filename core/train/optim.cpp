// GCC 12 flags the AVX-512 intrinsics' undefined-source placeholders as "may be used
// uninitialized", a known false positive (GCC bug 105593; see core/model/nn_backward.cpp).
#ifndef __clang__
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#pragma GCC diagnostic ignored "-Wuninitialized"
#include "core/train/optim.h"

#include <omp.h>

#include <algorithm>
#include <cmath>

#ifdef __AVX512F__
#include <immintrin.h>
#endif

#include "core/base/common.h"

namespace dice {

namespace {

// Σ x² in double over 8 lanes (lane i % 8 of the buffer), the lanes then added in order: the
// order depends on nothing but n, and the vector sum no longer waits on one add chain.
double sum_of_squares(const float* x, size_t n) {
  double lane[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  size_t i = 0;
#ifdef __AVX512F__
  __m512d acc = _mm512_setzero_pd();
  for (; i + 8 <= n; i += 8) {
    const __m512d v = _mm512_cvtps_pd(_mm256_loadu_ps(x + i));
    acc = _mm512_fmadd_pd(v, v, acc);
  }
  _mm512_storeu_pd(lane, acc);
#endif
  for (; i < n; ++i) lane[i % 8] = std::fma(double(x[i]), double(x[i]), lane[i % 8]);
  double sum = 0;
  for (double l : lane) sum += l;
  return sum;
}

// sum_of_squares of four consecutive n-element blocks of x (n a multiple of 8) into out[0..3],
// each with its own accumulator in sum_of_squares' order: the same four values, computed at once.
void sum_of_squares4(double* out, const float* x, size_t n) {
#ifdef __AVX512F__
  __m512d acc[4] = {_mm512_setzero_pd(), _mm512_setzero_pd(), _mm512_setzero_pd(),
                    _mm512_setzero_pd()};
  for (size_t i = 0; i + 8 <= n; i += 8)
#pragma GCC unroll 4
    for (int b = 0; b < 4; ++b) {
      const __m512d v = _mm512_cvtps_pd(_mm256_loadu_ps(x + b * n + i));
      acc[b] = _mm512_fmadd_pd(v, v, acc[b]);
    }
  for (int b = 0; b < 4; ++b) {
    double lane[8];
    _mm512_storeu_pd(lane, acc[b]);
    double sum = 0;
    for (double l : lane) sum += l;
    out[b] = sum;
  }
#else
  for (int b = 0; b < 4; ++b) out[b] = sum_of_squares(x + b * n, n);
#endif
}

// How far ahead of its stores a streaming pass asks for lines in a writable state (1 KB).
constexpr size_t kWriteAhead = 256;

struct AdamWFactors {
  float beta1, one_minus_beta1, beta2, one_minus_beta2, inv_c1, inv_sqrt_c2, eps, lr, decay;
};

// m ← β₁m + (1−β₁)g; v ← β₂v + (1−β₂)g²; w ← w − (decay·w + lr·(m/c₁)/(√v/√c₂ + ε)), in float,
// 16 elements at a time with the tail masked: every element gets the same instructions whatever
// its position, so a thread's share changes nothing. The decay (lr·wd, about 5e-8) joins the
// update before the one subtraction from w: as a factor (1 − decay) it would round to 1 or to
// 1 − 2⁻²⁴, switching the decay off or doubling it.
// grad_scale ≠ 1: g is first multiplied by it, as clip_gradients would have scaled it in place;
// clear_grad: g is left 0, as zero_grad would leave it (one pass instead of three).
void adamw_update(float* w, float* m, float* v, float* g, size_t n, const AdamWFactors& f,
                  float grad_scale = 1.0f, bool clear_grad = false) {
#ifdef __AVX512F__
  const bool scaled = grad_scale != 1.0f;
  const __m512 gs = _mm512_set1_ps(grad_scale);
  const __m512 b1 = _mm512_set1_ps(f.beta1), a1 = _mm512_set1_ps(f.one_minus_beta1);
  const __m512 b2 = _mm512_set1_ps(f.beta2), a2 = _mm512_set1_ps(f.one_minus_beta2);
  const __m512 ic1 = _mm512_set1_ps(f.inv_c1), isc2 = _mm512_set1_ps(f.inv_sqrt_c2);
  const __m512 eps = _mm512_set1_ps(f.eps), lr = _mm512_set1_ps(f.lr);
  const __m512 decay = _mm512_set1_ps(f.decay);
  for (size_t i = 0; i < n; i += 16) {
    // One line of each stream per iteration, kWriteAhead floats ahead of the stores.
    if (i + kWriteAhead < n) {
      prefetch_for_write(w + i + kWriteAhead);
      prefetch_for_write(m + i + kWriteAhead);
      prefetch_for_write(v + i + kWriteAhead);
      if (clear_grad) prefetch_for_write(g + i + kWriteAhead);
    }
    const __mmask16 k = n - i >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (n - i)) - 1);
    __m512 gi = _mm512_maskz_loadu_ps(k, g + i);
    if (scaled) gi = _mm512_mul_ps(gi, gs);
    if (clear_grad) _mm512_mask_storeu_ps(g + i, k, _mm512_setzero_ps());
    const __m512 mi = _mm512_fmadd_ps(b1, _mm512_maskz_loadu_ps(k, m + i), _mm512_mul_ps(a1, gi));
    const __m512 vi = _mm512_fmadd_ps(b2, _mm512_maskz_loadu_ps(k, v + i),
                                      _mm512_mul_ps(a2, _mm512_mul_ps(gi, gi)));
    const __m512 denom = _mm512_fmadd_ps(_mm512_sqrt_ps(vi), isc2, eps);
    const __m512 update = _mm512_div_ps(_mm512_mul_ps(mi, ic1), denom);
    const __m512 wold = _mm512_maskz_loadu_ps(k, w + i);
    const __m512 wi = _mm512_sub_ps(wold, _mm512_fmadd_ps(decay, wold, _mm512_mul_ps(lr, update)));
    _mm512_mask_storeu_ps(m + i, k, mi);
    _mm512_mask_storeu_ps(v + i, k, vi);
    _mm512_mask_storeu_ps(w + i, k, wi);
  }
#else
  for (size_t i = 0; i < n; ++i) {
    const float gi = grad_scale != 1.0f ? g[i] * grad_scale : g[i];
    if (clear_grad) g[i] = 0.0f;
    m[i] = std::fma(f.beta1, m[i], f.one_minus_beta1 * gi);
    v[i] = std::fma(f.beta2, v[i], f.one_minus_beta2 * (gi * gi));
    const float update = (m[i] * f.inv_c1) / std::fma(std::sqrt(v[i]), f.inv_sqrt_c2, f.eps);
    w[i] = w[i] - std::fma(f.decay, w[i], f.lr * update);
  }
#endif
}

}  // namespace

double scheduled_lr(double lr, int64_t step, int64_t warmup, int64_t total, double final_fraction) {
  if (warmup > 0 && step < warmup) return lr * double(step + 1) / double(warmup);
  if (total <= warmup) return lr;
  const double progress = std::min(1.0, double(step - warmup) / double(total - warmup));
  const double cosine = 0.5 * (1.0 + std::cos(3.141592653589793 * progress));
  return lr * (final_fraction + (1.0 - final_fraction) * cosine);
}

AdamW::AdamW(const AdamWConfig& config, std::vector<ParamRef> params)
    : config_(config), params_(std::move(params)) {
  for (const ParamRef& p : params_) {
    m_.emplace_back(p.size, 0.f);
    v_.emplace_back(p.size, 0.f);
  }
}

double AdamW::clip_gradients() {
  const double norm = gradient_norm();
  const float s = clip_scale(norm);
  if (s != 1.0f) {
#pragma omp parallel num_threads(threads_)
    {
      const int team = omp_get_num_threads(), t = omp_get_thread_num();
      for (const ParamRef& p : params_)
        for (size_t i = p.size * t / team; i < p.size * (t + 1) / team; ++i) p.grad[i] *= s;
    }
  }
  return norm;
}

float AdamW::clip_scale(double norm) const {
  return config_.clip_norm > 0 && norm > config_.clip_norm
             ? static_cast<float>(config_.clip_norm / (norm + 1e-12))
             : 1.0f;
}

double AdamW::gradient_norm() {
  // The squared norm as partial sums over fixed chunks of each tensor, added in chunk order:
  // the chunks do not depend on the thread count, so neither does the norm, to the last bit.
  constexpr size_t kChunk = 4096;
  chunk_begin_.clear();
  size_t chunks = 0;
  for (const ParamRef& p : params_) {
    chunk_begin_.push_back(chunks);
    chunks += (p.size + kChunk - 1) / kChunk;
  }
  chunk_sq_.assign(chunks, 0.0);
  // Each thread takes the same share of every tensor's chunks, about the share of its elements
  // the training graph's reduction last wrote on that thread (so the lines are mostly local),
  // and sums four chunks at once: four independent add chains instead of one.
#pragma omp parallel num_threads(threads_)
  {
    const int team = omp_get_num_threads(), t = omp_get_thread_num();
    for (size_t k = 0; k < params_.size(); ++k) {
      const ParamRef& p = params_[k];
      const size_t n_chunks = (p.size + kChunk - 1) / kChunk;
      const size_t c0 = n_chunks * t / team, c1 = n_chunks * (t + 1) / team;
      double* out = chunk_sq_.data() + chunk_begin_[k];
      size_t c = c0;
      for (; c + 4 <= c1 && (c + 4) * kChunk <= p.size; c += 4)
        sum_of_squares4(out + c, p.grad + c * kChunk, kChunk);
      for (; c < c1; ++c)
        out[c] = sum_of_squares(p.grad + c * kChunk, std::min(kChunk, p.size - c * kChunk));
    }
  }
  double sq = 0;
  for (double c : chunk_sq_) sq += c;
  return std::sqrt(sq);
}

void AdamW::step(double lr) { update(lr, 1.0f, false); }

double AdamW::clip_step_zero(double lr) {
  const double norm = gradient_norm();
  update(lr, clip_scale(norm), true);
  return norm;
}

void AdamW::update(double lr, float grad_scale, bool clear_grads) {
  ++t_;
  const double b1 = config_.beta1, b2 = config_.beta2;
  const double c1 = 1.0 - std::pow(b1, double(t_)), c2 = 1.0 - std::pow(b2, double(t_));
  AdamWFactors f;
  f.beta1 = static_cast<float>(b1);
  f.one_minus_beta1 = static_cast<float>(1 - b1);
  f.beta2 = static_cast<float>(b2);
  f.one_minus_beta2 = static_cast<float>(1 - b2);
  f.inv_c1 = static_cast<float>(1 / c1);
  f.inv_sqrt_c2 = static_cast<float>(1 / std::sqrt(c2));
  f.eps = static_cast<float>(config_.eps);
  f.lr = static_cast<float>(lr);
#pragma omp parallel num_threads(threads_)
  {
    const int team = omp_get_num_threads(), t = omp_get_thread_num();
    for (size_t k = 0; k < params_.size(); ++k) {
      const ParamRef& p = params_[k];
      AdamWFactors fk = f;
      fk.decay = static_cast<float>(p.decay ? lr * config_.weight_decay : 0.0);
      const size_t i0 = p.size * t / team, i1 = p.size * (t + 1) / team;
      adamw_update(p.value + i0, m_[k].data() + i0, v_[k].data() + i0, p.grad + i0, i1 - i0, fk,
                   grad_scale, clear_grads);
    }
  }
}

void AdamW::zero_grad() {
#pragma omp parallel num_threads(threads_)
  {
    const int team = omp_get_num_threads(), t = omp_get_thread_num();
    for (const ParamRef& p : params_)
      std::fill(p.grad + p.size * t / team, p.grad + p.size * (t + 1) / team, 0.f);
  }
}

void AdamW::save_state(TensorFile& out) const {
  for (size_t k = 0; k < params_.size(); ++k) {
    const ParamRef& p = params_[k];
    Tensor m, v;
    m.shape = v.shape = {static_cast<int64_t>(p.size)};
    m.data = m_[k];
    v.data = v_[k];
    out.tensors["adam.m." + p.name] = std::move(m);
    out.tensors["adam.v." + p.name] = std::move(v);
  }
  out.metadata["adam_steps"] = std::to_string(t_);
}

void AdamW::load_state(const TensorFile& in, const std::string& source) {
  for (size_t k = 0; k < params_.size(); ++k) {
    const ParamRef& p = params_[k];
    for (const char* which : {"m", "v"}) {
      const std::string name = std::string("adam.") + which + "." + p.name;
      auto it = in.tensors.find(name);
      if (it == in.tensors.end())
        fail(source + ": checkpoint has no optimiser tensor " + name +
             "; it was not written by this training stage (start without --resume)");
      if (it->second.data.size() != p.size)
        fail(source + ": optimiser tensor " + name + " has " +
             std::to_string(it->second.data.size()) + " values, expected " +
             std::to_string(p.size));
      // A second moment below zero would make the update √v NaN on the first resumed step.
      if (which[0] == 'v')
        for (size_t i = 0; i < it->second.data.size(); ++i)
          if (it->second.data[i] < 0)
            fail(source + ": optimiser tensor " + name + " has a negative second moment at " +
                 std::to_string(i) + "; the checkpoint is damaged (start without --resume)");
      (which[0] == 'm' ? m_[k] : v_[k]) = it->second.data;
    }
  }
  auto it = in.metadata.find("adam_steps");
  if (it == in.metadata.end()) fail(source + ": checkpoint metadata has no adam_steps");
  const std::string& digits = it->second;
  if (digits.empty() || digits.size() > 15 ||
      digits.find_first_not_of("0123456789") != std::string::npos)
    fail(source +
         ": checkpoint metadata adam_steps: expected a step count (0 to 10^15 - 1), found \"" +
         printable(digits, 40) + "\"");
  t_ = std::stoll(digits);
}

}  // namespace dice
