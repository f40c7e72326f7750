// The DICE network (docs/model.md): a HiVT-style encoder f_ξ giving the context C, a MID-style
// transformer denoiser ε_θ(y_η, η, C), and the attention scorer g_φ. Forward only here; each
// op in core/model/nn.h has its backward beside it for training.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "core/base/common.h"
#include "core/base/precision.h"
#include "core/data/frames.h"
#include "core/io/safetensors.h"

namespace dice {

// A model config file (`--config FILE`) is a few hundred bytes; the reader takes at most this.
constexpr uint64_t kMaxConfigFileBytes = uint64_t(1) << 20;

struct ModelConfig {
  // data
  int T_p = 8, T_f = 12;
  double dt = 0.4;
  double data_scale = 1.0;         // y (metres per step) is divided by this before diffusion
  double neighbour_radius = 10.0;  // metres, at the current step
  // encoder
  int d_context = 128;             // d_c
  int enc_heads = 4;
  int enc_ffn = 512;
  int enc_temporal_layers = 2;
  bool use_map = false;            // one agent–lane attention layer
  // denoiser
  int d_model = 128;
  int heads = 4;
  int ffn = 512;
  int layers = 5;
  std::vector<int> head_widths = {64, 32};  // CSL heads d_model → 64 → 32 → 2
  // scorer
  int scorer_d = 128;
  int scorer_heads = 4;
  int scorer_ffn = 512;
  double scorer_scale = 5.0;       // scorer inputs: agent-frame positions (metres) / this
  // Not in the paper (eq. 6 feeds s_j = τ̂_j ⊕ C): also feed each candidate's offset from the
  // mean of the M candidates, so the scorer sees where a sample lies in the set directly.
  bool scorer_offsets = false;
  // diffusion
  int H = 200;
  double beta_1 = 1e-4, beta_H = 0.05;
  // training
  double dropout = 0.1;
  double lambda = 1.5;   // ψ = ADE + λ·FDE
  double tau = 1.0;      // scorer target softmax(−ψ/τ)
  std::string name = "dice";

  std::string to_json_text() const;
  // Throws Error naming the field when a value is missing, of the wrong type or out of range.
  static ModelConfig from_json_text(const std::string& text, const std::string& source_name);
  static ModelConfig paper();  // d 128, 5 layers, FFN 512 (the paper's size)
  static ModelConfig tiny();   // small widths for tests and the bundled default
};

// One parameter tensor: PyTorch-style name, shape ([out, in] for Linear weights), meaning.
struct ParamSpec {
  std::string name;
  std::vector<int64_t> shape;
  std::string meaning;
  enum class Init { xavier, zeros, ones, normal002 } init = Init::xavier;
};

std::vector<ParamSpec> param_specs(const ModelConfig& config);

// β_η of the linear schedule, η in 1..H, computed in double (the denoiser's time input).
double schedule_beta(const ModelConfig& config, int eta);

// Analytic cost (2 × multiply-adds of the GEMMs and the attention) of one call, for benchmarks.
double denoiser_flops(const ModelConfig& config, int M);
double encoder_flops(const ModelConfig& config, int N, int L);  // N neighbours, L lane segments
double scorer_flops(const ModelConfig& config, int M);

// Width of a scorer input row: 2·T_f (+ 2·T_f offsets) + d_context.
inline int scorer_input_width(const ModelConfig& c) {
  return (c.scorer_offsets ? 4 : 2) * c.T_f + c.d_context;
}

// The scorer's input rows, M × scorer_input_width: [τ̂_j/scale, (τ̂_j − mean τ̂)/scale if
// scorer_offsets, C]. Float arithmetic, then converted, so training (S = float) and inference
// build identical rows.
template <class S>
void scorer_input_rows(const ModelConfig& c, const float* traj, int M, const float* context,
                       S* rows) {
  const int T2 = 2 * c.T_f, in = scorer_input_width(c);
  const float inv = static_cast<float>(1.0 / c.scorer_scale);
  std::vector<float> mean(c.scorer_offsets ? T2 : 0, 0.f);
  if (c.scorer_offsets && M > 0) {
    for (int j = 0; j < M; ++j)
      for (int i = 0; i < T2; ++i) mean[i] += traj[static_cast<size_t>(j) * T2 + i];
    for (float& m : mean) m /= static_cast<float>(M);
  }
  for (int j = 0; j < M; ++j) {
    S* row = rows + static_cast<size_t>(j) * in;
    const float* t = traj + static_cast<size_t>(j) * T2;
    int o = 0;
    for (int i = 0; i < T2; ++i) row[o++] = static_cast<S>(t[i] * inv);
    if (c.scorer_offsets)
      for (int i = 0; i < T2; ++i) row[o++] = static_cast<S>((t[i] - mean[i]) * inv);
    for (int i = 0; i < c.d_context; ++i) row[o++] = static_cast<S>(context[i]);
  }
}

// Scratch buffers of one denoiser thread, sized for one tile of samples (so never by M); each
// thread keeps its own (thread_local in model.cpp), so the step loop allocates nothing after
// the first call.
struct DenoiserWorkspace;

class DiceModel {
 public:
  // Strict validation of every tensor; errors start with source_name (the file, when loaded).
  DiceModel(const ModelConfig& config, TensorFile weights,
            const std::string& source_name = "weights");
  ~DiceModel();
  DiceModel(DiceModel&&) noexcept;
  DiceModel& operator=(DiceModel&&) noexcept;

  static DiceModel load(const std::string& path);  // errors say which file and what to re-run
  // A model from a container already read (its "format" and "dice_config" metadata checked).
  static DiceModel from_tensor_file(TensorFile file, const std::string& source);
  static DiceModel random(const ModelConfig& config, uint64_t seed);
  void save(const std::string& path) const;

  const ModelConfig& config() const { return config_; }
  const TensorFile& weights() const { return weights_; }
  // True when the file this model was loaded from carried a content hash and it matched.
  bool content_hash_verified() const { return weights_.content_hash_verified; }

  // Context C (d_context floats) for one agent.
  void encode(const ModelInput& input, float* context_out) const;
  // ε̂ for M samples at step η: y and eps_out are M×T_f×2 in model units (y / data_scale).
  // `threads` splits the samples; results do not depend on it. Precision::bf16 runs the
  // transformer layers' GEMMs in BF16 (weights converted on the first such call, then kept);
  // where bf16_available() is false it runs fp32 (callers report that: precision.h).
  void denoise(const float* y, int M, int eta, const float* context, float* eps_out,
               int threads = 1, Precision precision = Precision::fp32) const;
  // Raw scores Ŝ (M floats, softmax not applied) for M candidates; traj is M×T_f×2 agent-frame
  // positions in metres.
  void score(const float* traj, int M, const float* context, float* scores_out) const;

 private:
  ModelConfig config_;
  TensorFile weights_;
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace dice
