// The DICE network (docs/model.md): a HiVT-style encoder f_ξ giving the context C, a MID-style
// transformer denoiser ε_θ(y_η, η, C), and the attention scorer g_φ. Forward only here; each
// op in core/model/nn.h has its backward beside it for training.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/base/common.h"
#include "core/base/precision.h"
#include "core/data/frames.h"
#include "core/io/safetensors.h"
#include "core/sampling/select.h"

namespace dice {

// A model config file (`--config FILE`) is a few hundred bytes; the reader takes at most this.
constexpr uint64_t kMaxConfigFileBytes = uint64_t(1) << 20;

enum class ScorerDesign { paper, residual };
const char* scorer_design_name(ScorerDesign d);
// "paper" | "residual"; throws Error naming `what` otherwise.
ScorerDesign parse_scorer_design(const std::string& name, const std::string& what);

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
  // Which scorer network (docs/model.md): the paper's eq. 9 (H = A + MLP(A), A = MHA(S)), or a
  // residual transformer block over embedded rows with set and constant-velocity features, which
  // learns where eq. 9 does not (issue 10). Absent from a config file = paper.
  ScorerDesign scorer_design = ScorerDesign::paper;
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

// The most parameters a config may ask for (1 GiB of float32; the paper's size has 1.90 M):
// checked on the product of the sizes when a config is read, before anything is allocated.
constexpr int64_t kMaxModelParameters = int64_t(1) << 28;

// β_η of the linear schedule, η in 1..H, computed in double (the denoiser's time input).
double schedule_beta(const ModelConfig& config, int eta);

// Analytic cost (2 × multiply-adds of the GEMMs and the attention) of one call, for benchmarks.
double denoiser_flops(const ModelConfig& config, int M);
double encoder_flops(const ModelConfig& config, int N, int L);  // N neighbours, L lane segments
double scorer_flops(const ModelConfig& config, int M);

// Kernel bandwidths of the residual scorer's endpoint densities, as fractions of scorer_scale
// (0.5, 1 and 2 m at the default 5 m): a few scales, since a good sample sits in a dense region
// of the set at some scale but not necessarily at a fixed one.
constexpr double kScorerDensityBandwidths[] = {0.1, 0.2, 0.4};
constexpr int kScorerDensityCount = 3;
// The residual scorer's per-candidate scalars: mean ADE and mean endpoint distance to the other
// candidates, the endpoint densities, ADE and FDE to the constant-velocity extrapolation, and
// the CV travel over the horizon.
constexpr int kScorerScalarFeatures = 2 + kScorerDensityCount + 3;

// Width of a scorer input row. Paper: 2·T_f (+ 2·T_f offsets) + d_context. Residual: 6·T_f
// (positions, offsets from the set mean, offsets from the CV extrapolation) + the scalars +
// d_context.
inline int scorer_input_width(const ModelConfig& c) {
  if (c.scorer_design == ScorerDesign::residual)
    return 6 * c.T_f + kScorerScalarFeatures + c.d_context;
  return (c.scorer_offsets ? 4 : 2) * c.T_f + c.d_context;
}

// The scorer's input rows, M × scorer_input_width (docs/model.md, "Scorer inputs"). traj: M×T_f×2
// agent-frame positions, metres; history: T_p×2 agent-frame history displacements, metres
// (ModelInput::x), read only by the residual design's constant-velocity features (may be null
// for the paper design). Float arithmetic, so training and inference build identical rows.
void scorer_input_rows(const ModelConfig& c, const float* traj, int M, const float* context,
                       const float* history, float* rows);

// Scratch buffers of one denoiser thread, sized for one tile of samples (so never by M); each
// thread keeps its own (thread_local in model.cpp), so the step loop allocates nothing after
// the first call.
struct DenoiserWorkspace;

// Per-step state of the denoiser for one context (DiceModel::plan_denoise).
class DenoisePlan {
 public:
  DenoisePlan();
  ~DenoisePlan();
  DenoisePlan(DenoisePlan&&) noexcept;
  DenoisePlan& operator=(DenoisePlan&&) noexcept;
  int steps() const;

 private:
  friend class DiceModel;
  struct Data;
  std::unique_ptr<Data> data_;
};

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
  // The selection settings the file records (metadata "dice_selection"), chosen on validation
  // for this file's scorer; none for a file without them (then SelectionSettings{} applies).
  // Training writes a new file without them: an ω chosen for other weights is not a choice.
  const std::optional<SelectionSettings>& selection_defaults() const { return selection_; }
  // Recorded by the next save(); std::nullopt removes them.
  void set_selection_defaults(std::optional<SelectionSettings> settings) {
    selection_ = std::move(settings);
  }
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
  // The denoiser of one agent across a sampler's steps: plan_denoise computes each step's CSL
  // gates once, then denoise_tile runs S ≤ denoise_tile_samples() samples at the plan's k-th η
  // on the calling thread, from any number of threads at once. A sample's ε̂ is bitwise what
  // denoise() gives it when the tiles start at multiples of denoise_tile_samples().
  static int denoise_tile_samples();
  DenoisePlan plan_denoise(const float* context, const std::vector<int>& etas,
                           Precision precision = Precision::fp32) const;
  void denoise_tile(const DenoisePlan& plan, int k, const float* y, int S, float* eps_out) const;
  // Raw scores Ŝ (M floats, softmax not applied) for M candidates; traj is M×T_f×2 agent-frame
  // positions in metres, history the agent's T_p×2 history displacements (ModelInput::x.data()),
  // which the residual design needs and the paper design ignores (null allowed there).
  void score(const float* traj, int M, const float* context, const float* history,
             float* scores_out) const;
  // The paper design only (no history): fails for the residual design.
  void score(const float* traj, int M, const float* context, float* scores_out) const;
  // score() that also returns the scorer's attention weights, scorer_heads() × M × M row-major:
  // entry [h][i][j] is the softmax weight candidate i's query puts on candidate j in head h, so
  // every row sums to 1. Scores are identical to score()'s. attention_out may be null.
  void score_with_attention(const float* traj, int M, const float* context, const float* history,
                            float* scores_out, std::vector<float>* attention_out) const;
  int scorer_heads() const { return config_.scorer_heads; }

 private:
  ModelConfig config_;
  TensorFile weights_;
  std::optional<SelectionSettings> selection_;
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace dice
