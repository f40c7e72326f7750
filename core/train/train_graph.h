// Training graphs: the DICE network's forward over a whole batch with everything its backward
// needs kept, and the backward, so both training stages (paper §III-F) run on hand-written
// gradients. The inference path (core/model/model.h) stays the fast one; tests check that the two
// forwards agree.
//
// Letters: B agents in the batch, M candidates per agent (stage 2), T = T_f, N neighbours
// (only their valid steps are packed, as ragged key groups), D widths as in docs/model.md.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "core/base/precision.h"
#include "core/base/rng.h"
#include "core/data/frames.h"
#include "core/io/safetensors.h"
#include "core/model/model.h"
#include "core/train/optim.h"

namespace dice {

// Mutable parameters and their gradients in param_specs order.
struct ParamSet {
  ModelConfig config;
  std::vector<ParamSpec> specs;
  std::vector<std::vector<float>> values, grads;

  static ParamSet from_model(const DiceModel& model);
  static ParamSet from_tensors(const ModelConfig& config, const TensorFile& file,
                               const std::string& source_name);
  TensorFile to_tensor_file() const;  // config in metadata, loadable by DiceModel
  DiceModel to_model() const;
  int index(const std::string& name) const;  // throws Error for an unknown name
  float* value(const std::string& name);
  float* grad(const std::string& name);
  void zero_grads();
  // ParamRefs of every tensor whose name starts with one of the prefixes ("encoder.",
  // "denoiser.", "scorer."). decay is false for biases, norms and learned tokens.
  std::vector<ParamRef> refs(const std::vector<std::string>& prefixes);
};

// Stage 1: B agents, one noised future each.
struct DenoiserBatch {
  std::vector<const ModelInput*> inputs;  // B agents (agent frame, metres; the graph scales)
  std::vector<float> y0;                  // B×T×2 clean future displacements / data_scale
  std::vector<int> eta;                   // B steps in 1..H
  std::vector<float> eps;                 // B×T×2 the noise ε drawn for y_η
  // Speed augmentation: B factors (empty = none). The graph reads every coordinate of agent b's
  // input (history, neighbours, lanes) × speed[b]; y0 must already hold the scaled future.
  std::vector<float> speed;
};

// Forward FLOPs the stage-1 graph spends on one agent (a backward costs about twice that):
// the encoder and one denoiser pass of T_f tokens. Only the valid neighbour steps count, and the
// agent–agent (and agent–lane) attention is the absorbed form of grad::mha_forward, O(d_c) per
// key row where DiceModel's encoder (encoder_flops) spends O(d_c²).
double stage1_forward_flops(const ModelConfig& config, const ModelInput& input);

// gemm_precision bf16: every GEMM of a training step (forward and backward) rounds its two
// operands to bfloat16 and accumulates in float (vdpbf16ps), about twice the float rate; the
// rest (norms, softmax, activations, the optimiser, the parameters themselves) stays float, and
// forward() (validation) runs fp32. Throws Error where bf16_available() (core/base/precision.h)
// is false. (Stage 2 has no such option: its cross-entropy gradient sums to 0 over each agent's
// candidates, which share most of their input, and bf16 rounding of that shared part does not
// cancel: in tests the scorer's bf16 gradients were as far from the true ones as they are long.)
class DenoiserTrainGraph {
 public:
  explicit DenoiserTrainGraph(const ModelConfig& config, int threads = 1,
                              Precision gemm_precision = Precision::fp32);
  ~DenoiserTrainGraph();
  // ε-MSE of eq. 11 (mean over B·T·2) with y_η = √ᾱ y0 + √(1−ᾱ) ε. Adds dLoss/dθ into
  // params.grads (encoder and denoiser tensors; with more than one thread the sums are those of
  // per-thread buffers only when params.grads starts at zero, as a training step has it).
  // Dropout is on when training.
  double forward_backward(ParamSet& params, const DenoiserBatch& batch, bool training, Rng& rng);
  // Loss only (validation): no dropout, no gradients.
  double forward(const ParamSet& params, const DenoiserBatch& batch);
  // ε̂ of the last forward (B×T×2), for tests against DiceModel::denoise.
  const std::vector<float>& last_eps_hat() const;
  const std::vector<float>& last_context() const;  // B×d_c

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Stage 2: B agents with M candidates each, on the frozen stage-1 model.
struct ScorerBatch {
  int B = 0, M = 0;
  std::vector<float> context;  // B×d_c encoder outputs
  std::vector<float> traj;     // B×M×T×2 agent-frame positions, metres
  std::vector<float> target;   // B×M target distribution, each row sums to 1
  std::vector<float> psi;      // B×M ψ_j = ADE + λ·FDE (the rank loss; may be empty for CE)
  std::vector<float> history;  // B×T_p×2 history displacements (the residual design's CV)
};

// The stage-2 objective (docs/model.md, "Scorer loss"): the paper's cross-entropy against
// softmax(−ψ/τ) (eq. 13), or RankNet over the ψ-ordered pairs of each agent's candidates.
enum class ScorerLoss { ce, rank };
const char* scorer_loss_name(ScorerLoss l);
ScorerLoss parse_scorer_loss(
    const std::string& name);  // "ce" | "rank", else Error naming --scorer-loss

class ScorerTrainGraph {
 public:
  explicit ScorerTrainGraph(const ModelConfig& config, int threads = 1,
                            ScorerLoss loss = ScorerLoss::ce);
  ~ScorerTrainGraph();
  // Mean over agents of the loss: CE −Σ_j target_j log softmax(Ŝ)_j (eq. 13), or the mean
  // pairwise RankNet loss. Adds gradients into the scorer tensors only.
  double forward_backward(ParamSet& params, const ScorerBatch& batch, bool training, Rng& rng);
  double forward(const ParamSet& params, const ScorerBatch& batch);
  const std::vector<float>& last_scores() const;  // B×M raw scores

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Double-precision twins of the two graphs: the same code instantiated for double, with
// parameters (and gradients, added into when non-null; sized like `values`) in double. For
// finite-difference gradient checks, where float rounding would swamp the differences. Dropout
// is off unless dropout_rng is given; then it is on with masks drawn from a copy of it, so every
// call with the same generator state uses the same masks.
double denoiser_loss_f64(const ModelConfig& config, const std::vector<std::vector<double>>& values,
                         const DenoiserBatch& batch, std::vector<std::vector<double>>* grads,
                         const Rng* dropout_rng = nullptr);
double scorer_loss_f64(const ModelConfig& config, const std::vector<std::vector<double>>& values,
                       const ScorerBatch& batch, std::vector<std::vector<double>>* grads,
                       const Rng* dropout_rng = nullptr, ScorerLoss loss = ScorerLoss::ce);

// The scorer's training target for one agent: softmax(−ψ/τ) over its M candidates, with
// ψ_j = ADE_j + λ·FDE_j against the ground truth (traj M×T×2, truth T×2, metres).
std::vector<float> scorer_target(const float* traj, int M, int T, const float* truth,
                                 double lambda, double tau);

}  // namespace dice
