#include "core/train/optim.h"

#include <omp.h>

#include <algorithm>
#include <cmath>

#include "core/base/common.h"

namespace dice {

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
#pragma omp parallel for schedule(static) num_threads(threads_)
  for (size_t k = 0; k < params_.size(); ++k) {
    const ParamRef& p = params_[k];
    for (size_t c = 0; c * kChunk < p.size; ++c) {
      double sq = 0;
      for (size_t i = c * kChunk; i < std::min(p.size, (c + 1) * kChunk); ++i)
        sq += double(p.grad[i]) * p.grad[i];
      chunk_sq_[chunk_begin_[k] + c] = sq;
    }
  }
  double sq = 0;
  for (double c : chunk_sq_) sq += c;
  const double norm = std::sqrt(sq);
  if (config_.clip_norm > 0 && norm > config_.clip_norm) {
    const float s = static_cast<float>(config_.clip_norm / (norm + 1e-12));
#pragma omp parallel num_threads(threads_)
    {
      const int team = omp_get_num_threads(), t = omp_get_thread_num();
      for (const ParamRef& p : params_)
        for (size_t i = p.size * t / team; i < p.size * (t + 1) / team; ++i) p.grad[i] *= s;
    }
  }
  return norm;
}

void AdamW::step(double lr) {
  ++t_;
  const double b1 = config_.beta1, b2 = config_.beta2;
  const double c1 = 1.0 - std::pow(b1, double(t_)), c2 = 1.0 - std::pow(b2, double(t_));
#pragma omp parallel num_threads(threads_)
  {
    const int team = omp_get_num_threads(), t = omp_get_thread_num();
    for (size_t k = 0; k < params_.size(); ++k) {
      const ParamRef& p = params_[k];
      float* m = m_[k].data();
      float* v = v_[k].data();
      const double decay = p.decay ? lr * config_.weight_decay : 0.0;
      const size_t i0 = p.size * t / team, i1 = p.size * (t + 1) / team;
      for (size_t i = i0; i < i1; ++i) {
        const double g = p.grad[i];
        m[i] = static_cast<float>(b1 * m[i] + (1 - b1) * g);
        v[i] = static_cast<float>(b2 * v[i] + (1 - b2) * g * g);
        const double update = (m[i] / c1) / (std::sqrt(v[i] / c2) + config_.eps);
        // decoupled decay: shrink the weight itself, not the gradient
        p.value[i] = static_cast<float>(p.value[i] * (1.0 - decay) - lr * update);
      }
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
