// Neural-network ops of the DICE model, llm.c style: plain functions over contiguous row-major
// float buffers, outputs first. Each op keeps what its backward will need (layer-norm mean and
// rstd, attention probabilities) as optional outputs, so a backward can sit beside it.
//
// Dimension letters in this file: R rows (tokens), I input width, O output width, D model
// width, F feed-forward width, B independent attention groups, Tq / Tk query / key tokens per
// group, h heads. Linear weights use PyTorch's layout [O, I].
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "core/base/rng.h"

namespace dice {

constexpr float kLayerNormEps = 1e-5f;

// out[R×O] = in[R×I] · weightᵀ + bias (bias may be null).
void linear_forward(float* out, const float* in, const float* weight, const float* bias, int R,
                    int I, int O);

// Per row: (x − mean)·rstd·gamma + beta with eps 1e-5. mean/rstd (R floats) may be null.
// out may alias in.
void layernorm_forward(float* out, float* mean, float* rstd, const float* in, const float* gamma,
                       const float* beta, int R, int D);

void relu_forward(float* out, const float* in, size_t n);
void sigmoid_forward(float* out, const float* in, size_t n);
// Softmax over each of R rows of C values; out may alias in.
void softmax_forward(float* out, const float* in, int R, int C);

// Scaled dot-product attention of already-projected q, k, v over B groups, h heads of D/h.
// q: B·Tq rows (row stride ldq), k and v: B·Tk rows (strides ldk, ldv); out: B·Tq rows × D
// (stride ldo). key_mask (B×Tk, 1 = attend) may be null. A query whose group has every key
// masked gets 0. probs (B×h×Tq×Tk, softmax weights, 0 at masked keys) may be null.
void attention_forward(float* out, int ldo, float* probs, const float* q, int ldq, const float* k,
                       int ldk, const float* v, int ldv, const uint8_t* key_mask, int B, int Tq,
                       int Tk, int D, int heads);

// What one multi-head attention call keeps for its backward (sized by the call).
struct MhaCache {
  std::vector<float> q, kv, attn, probs;  // B·Tq×D, B·Tk×2D, B·Tq×D, B×h×Tq×Tk
};

// nn.MultiheadAttention: q = query·W_qᵀ, k/v = key_value·W_{k,v}ᵀ with in_proj_weight [3D, D]
// (rows q, k, v) and in_proj_bias [3D], attention as above, then out_proj [D, D] + bias.
// out: B·Tq×D. cache may be null (a local one is used).
void mha_forward(float* out, MhaCache* cache, const float* query, const float* key_value,
                 const float* in_proj_weight, const float* in_proj_bias, const float* out_weight,
                 const float* out_bias, const uint8_t* key_mask, int B, int Tq, int Tk, int D,
                 int heads);

// out[R×D] = linear2(relu(linear1(in))); hidden (R×F, after the ReLU) may be null.
void ffn_forward(float* out, float* hidden, const float* in, const float* w1, const float* b1,
                 const float* w2, const float* b2, int R, int D, int F);

// ConcatSquashLinear (MID): out = (W x + b) ⊙ σ(G ctx + g) + B_h ctx. The gate and shift depend
// only on the context, so they are computed once (csl_context) and applied to every row.
// gate_out, shift_out: O floats; ctx: C floats; gate_weight, shift_weight: [O, C].
void csl_context(float* gate_out, float* shift_out, const float* ctx, const float* gate_weight,
                 const float* gate_bias, const float* shift_weight, int C, int O);
// out[R×O] = (in[R×I]·weightᵀ + bias) ⊙ gate + shift.
void csl_apply(float* out, const float* in, const float* weight, const float* bias,
               const float* gate, const float* shift, int R, int I, int O);

// Vaswani table: pe[p, 2i] = sin(p·10000^(−2i/D)), pe[p, 2i+1] = cos(p·10000^(−2i/D)); T×D.
void sinusoidal_pe(float* pe, int T, int D);

// Inverted dropout: identity unless training and p > 0; otherwise keeps each value with
// probability 1−p and scales it by 1/(1−p). keep_mask (n bytes) may be null.
void dropout_forward(float* out, uint8_t* keep_mask, const float* in, size_t n, double p,
                     bool training, Rng& rng);

// ---- Fast linear layers for the denoiser's hot loop ----

// A Linear weight packed once at load into column panels of kPanel outputs: panel p holds
// weight[p·kPanel + j, k] at [k·kPanel + j] (zero past O), so the microkernel streams one panel
// contiguously. Keeps the [O, I] copy for the portable path.
constexpr int kPanel = 32;
struct PackedLinear {
  int I = 0, O = 0;
  std::vector<float> panels;  // ceil(O/kPanel)·I·kPanel
  std::vector<float> weight;  // [O, I]
  std::vector<float> bias;    // O (zeros when the layer has none)
};
PackedLinear pack_linear(const float* weight, const float* bias, int I, int O);

// What to do with each output value v = (x·Wᵀ)[r, o] after the multiply, in this order:
// v += bias[o]; v *= col_scale[o]; v += col_shift[o]; v += residual[r·ldr + o]; v = max(v, 0).
// Null pointers and relu = false skip a step.
struct Epilogue {
  const float* col_scale = nullptr;
  const float* col_shift = nullptr;
  const float* residual = nullptr;
  int ldr = 0;
  bool relu = false;
};

// out[R×O] (row stride ldo) = epilogue(in[R×I] (stride ldi) · Wᵀ + b). The sum over I runs in
// index order for each output, so a row's result does not depend on R or on the other rows
// (AVX-512 path; the Eigen fallback depends on Eigen's blocking for this R).
void linear_packed(float* out, int ldo, const float* in, int ldi, int R, const PackedLinear& layer,
                   const Epilogue& epilogue = {});
bool linear_packed_uses_avx512();

}  // namespace dice
