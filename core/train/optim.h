// AdamW (Loshchilov & Hutter: decoupled weight decay), global-norm gradient clipping and the
// learning-rate schedule, over flat float buffers so it needs nothing from the model.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/io/safetensors.h"

namespace dice {

struct ParamRef {
  std::string name;
  float* value = nullptr;
  float* grad = nullptr;
  size_t size = 0;
  bool decay = true;  // weight matrices decay; biases, norms and learned tokens do not
};

struct AdamWConfig {
  double lr = 5e-4;
  double beta1 = 0.9, beta2 = 0.999, eps = 1e-8;
  double weight_decay = 1e-4;
  double clip_norm = 1.0;  // ≤ 0: no clipping
};

// Linear warm-up for `warmup` steps, then cosine from lr down to lr·final_fraction at `total`.
double scheduled_lr(double lr, int64_t step, int64_t warmup, int64_t total,
                    double final_fraction = 0.01);

class AdamW {
 public:
  AdamW(const AdamWConfig& config, std::vector<ParamRef> params);

  // Scales all gradients so their global L2 norm is at most clip_norm; returns the norm before.
  double clip_gradients();
  void step(double lr);
  void zero_grad();
  // clip_gradients(), step(lr) and zero_grad() with one pass over the gradients after the norm's
  // (bitwise the same weights, moments and norm); returns the norm before clipping.
  double clip_step_zero(double lr);
  // Threads for clip_gradients, step and zero_grad: elementwise work is split into contiguous
  // shares and the norm into fixed chunks summed in order, so results are bitwise the same for
  // any count.
  void set_threads(int threads) { threads_ = threads < 1 ? 1 : threads; }
  int64_t steps_taken() const { return t_; }
  const std::vector<ParamRef>& params() const { return params_; }

  // Moments as tensors "adam.m.<name>" / "adam.v.<name>" plus the step count in metadata, so a
  // checkpoint restores the optimiser exactly.
  void save_state(TensorFile& out) const;
  void load_state(const TensorFile& in, const std::string& source_name);

 private:
  double gradient_norm();
  float clip_scale(double norm) const;  // 1 when the norm is within clip_norm (or no clip)
  void update(double lr, float grad_scale, bool clear_grads);

  AdamWConfig config_;
  std::vector<ParamRef> params_;
  std::vector<std::vector<float>> m_, v_;
  int64_t t_ = 0;
  int threads_ = 1;
  std::vector<size_t> chunk_begin_;  // clip_gradients' scratch, grown once
  std::vector<double> chunk_sq_;
};

}  // namespace dice
