// Training-side ops of the DICE network: each forward keeps what its backward needs, and each
// backward sits beside it, llm.c style (outputs first: dinput, dweight, dbias, then the upstream
// gradient and the saved forward values). Templates over the scalar S, instantiated for float
// (training) and double (finite-difference gradient checks), so both precisions run one code.
//
// Gradient convention: EVERY gradient output ACCUMULATES (+=), the input gradient included, so a
// tensor read by two branches (self-attention's q and k/v, a residual stream) just receives
// both; callers zero a gradient buffer once before the backward that fills it. A null gradient
// pointer means "not wanted" (e.g. the gradient of input data).
//
// The forwards compute exactly what the inference ops of core/model/nn.h compute (same formulas,
// same masking rules); they differ in keeping their intermediates and in the per-group CSL context.
//
// Dimension letters: R rows (tokens), I input width, O output width, D model width, F hidden
// width, B attention groups, Tq / Tk query / key tokens per group, h heads, G context groups
// (CSL: G groups of R/G consecutive rows, each with its own context row of C floats).
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "core/base/common.h"  // ensure()
#include "core/base/rng.h"

namespace dice {
namespace grad {

// ---- Linear: out[R×O] = in[R×I]·Wᵀ + b (b may be null) ----
template <typename S>
void linear_forward(S* out, const S* in, const S* weight, const S* bias, int R, int I, int O);
// din[R×I] += dout·W; dweight[O×I] += doutᵀ·in; dbias[O] += Σ_r dout.
template <typename S>
void linear_backward(S* din, S* dweight, S* dbias, const S* dout, const S* in, const S* weight,
                     int R, int I, int O);

// ---- LayerNorm (eps 1e-5, biased variance); mean and rstd (R each) are required ----
template <typename S>
void layernorm_forward(S* out, S* mean, S* rstd, const S* in, const S* gamma, const S* beta, int R,
                       int D);
template <typename S>
void layernorm_backward(S* din, S* dgamma, S* dbeta, const S* dout, const S* in, const S* mean,
                        const S* rstd, const S* gamma, int R, int D);

// ---- ReLU: the backward reads the forward's output (> 0 exactly where the input was) ----
template <typename S>
void relu_forward(S* out, const S* in, size_t n);
template <typename S>
void relu_backward(S* din, const S* dout, const S* out, size_t n);

// ---- Inverted dropout with a saved keep mask ----
// Draws keep[i] = (u ≥ p) from rng. A null keep mask everywhere below means "no dropout".
void dropout_mask(uint8_t* keep, size_t n, double p, Rng& rng);
// out = in·keep/(1−p) (out may alias in); identity when keep is null.
template <typename S>
void dropout_apply(S* out, const S* in, const uint8_t* keep, size_t n, double p);
template <typename S>
void dropout_backward(S* din, const S* dout, const uint8_t* keep, size_t n, double p);

// ---- Softmax cross-entropy over G groups of C logits ----
// probs[G×C] = softmax per group; returns Σ_g −Σ_c target·log probs.
template <typename S>
double softmax_cross_entropy_forward(S* probs, const S* logits, const S* target, int G, int C);
// dlogits += dloss·((Σ_c target)·probs − target): dloss is dL/d(loss of one group).
template <typename S>
void softmax_cross_entropy_backward(S* dlogits, const S* probs, const S* target, double dloss,
                                    int G, int C);

// ---- Pairwise ranking loss (RankNet) over G groups of C scores ----
// In each group, every pair (j, k) with psi_j < psi_k (j the better candidate; ties skipped)
// costs softplus(−(s_j − s_k)) = log(1 + e^{−(s_j − s_k)}); a group's loss is the mean over its
// pairs (0 when it has none). Returns Σ_g of the group losses.
template <typename S>
double pairwise_rank_forward(const S* scores, const S* psi, int G, int C);
// dscores += dloss·∂(group loss)/∂scores; dloss is dL/d(loss of one group).
template <typename S>
void pairwise_rank_backward(S* dscores, const S* scores, const S* psi, double dloss, int G, int C);

// ---- Scaled dot-product attention over B groups, h heads of D/h ----
// As attention_forward of core/model/nn.h (masked keys weigh 0; a query with every key masked gets
// output 0 and probs 0). probs (B×h×Tq×Tk) is required: it is the softmax BEFORE dropout.
// prob_keep (same size) applies dropout to the weights; null = none.
// key_begin (B + 1 offsets, optional) makes the groups ragged: group b's keys are rows
// key_begin[b] … key_begin[b + 1] − 1 of k and v (Tk is then unused; key_mask, if given, is
// indexed by key row), and probs holds h·Tq·key_begin[B] values, group b's from
// h·Tq·key_begin[b]. The encoder passes only the valid neighbour steps this way, no padding.
template <typename S>
void attention_forward(S* out, int ldo, S* probs, const uint8_t* prob_keep, double p, const S* q,
                       int ldq, const S* k, int ldk, const S* v, int ldv, const uint8_t* key_mask,
                       int B, int Tq, int Tk, int D, int heads, const int* key_begin = nullptr);
// Masked keys and fully masked queries get zero gradients through probs = 0.
template <typename S>
void attention_backward(S* dq, int lddq, S* dk, int lddk, S* dv, int lddv, const S* dout, int lddo,
                        const S* probs, const uint8_t* prob_keep, double p, const S* q, int ldq,
                        const S* k, int ldk, const S* v, int ldv, int B, int Tq, int Tk, int D,
                        int heads, const int* key_begin = nullptr);

// The calling thread's training GEMMs round A and B to bfloat16 and accumulate in float
// (vdpbf16ps) while on; callers switch it on only where bf16_available() (core/base/precision.h).
void set_gemm_bf16(bool on);

// ---- The backward passes' thread_scratch slots (core/base/common.h) ----
// Buffers live at the same time on one thread take different slots; the training graph's layer
// backwards take the last three around the ops' own.
enum ScratchSlot : int {
  kScratchAttnOutGrad,   // mha_backward: d(attention output)
  kScratchProjGrad,      // mha_backward: dq (and dk, dv for self-attention)
  kScratchAbsorbedU,     // absorbed attention backward: du
  kScratchAbsorbedEbar,  // absorbed attention backward: dē
  kScratchFfnHidden,     // ffn_backward: d(hidden)
  kScratchEmbedA,        // embeddings: the second input's rows, d(pre-LN₂)
  kScratchEmbedB,        // embeddings: d(act)
  kScratchDropoutMask,   // ffn_forward: a piece of the dropout mask
  kScratchEmbedRows,     // embeddings: split columns (forward), a block's d(sum)
  kScratchEmbedChains,   // embeddings: the input layers' weight-gradient chains
  kScratchLayerA,        // training graph layers
  kScratchLayerB,
  kScratchLayerC,
};

// ---- Multi-head attention (nn.MultiheadAttention, in_proj [3D, D] rows q, k, v) ----
template <typename S>
struct MhaSaved {
  bool self = false, dropout = false, absorbed = false;
  std::vector<S> qkv;    // self: R×3D (one GEMM); cross: q (B·Tq×D) then kv (B·Tk×2D)
  std::vector<S> attn;   // B·Tq×D, the heads concatenated (input of out_proj)
  std::vector<S> probs;  // B×h×Tq×Tk
  std::vector<uint8_t> prob_keep;
  // Ragged cross-attention only (absorbed): per query row and head, u = W_kᵀ q (D wide), the
  // weighted key rows ē = Σ w·x (D wide) and Σ w; bias_v points at the value bias (the backward
  // is not given in_proj_bias, and the parameter outlives it).
  std::vector<S> u, ebar, wsum;
  const S* bias_v = nullptr;
  // (The backward's scratch is the thread's: thread_scratch in core/base/common.h.)
};
// key_value null = self-attention (keys are the query rows, Tk = Tq). rng null = no dropout
// on the attention weights, otherwise p. key_begin: ragged key groups, as for attention_forward
// (key_value then has key_begin[B] rows). Ragged groups without a key mask take the key and value
// projections into the queries' side (q·(W_k x) = (W_kᵀ q)·x, Σ w·(W_v x + b_v) = W_v Σ w·x +
// b_v Σ w; the key bias adds a constant to every score of a query and drops out of the softmax),
// so the work per key row is O(D) instead of O(D²): the same function, rounded differently.
template <typename S>
void mha_forward(S* out, MhaSaved<S>& saved, const S* query, const S* key_value,
                 const S* in_proj_weight, const S* in_proj_bias, const S* out_weight,
                 const S* out_bias, const uint8_t* key_mask, int B, int Tq, int Tk, int D,
                 int heads, double p, Rng* rng, const int* key_begin = nullptr);
// dquery += ∂/∂query; dkey_value += ∂/∂key_value (cross only; self puts both into dquery).
template <typename S>
void mha_backward(S* dquery, S* dkey_value, S* din_proj_weight, S* din_proj_bias, S* dout_weight,
                  S* dout_bias, const S* dout, MhaSaved<S>& saved, const S* query,
                  const S* key_value, const S* in_proj_weight, const S* out_weight, int B, int Tq,
                  int Tk, int D, int heads, double p, const int* key_begin = nullptr);

// ---- FFN = linear2(dropout(relu(linear1(x)))) ----
template <typename S>
struct FfnSaved {
  bool dropout = false;
  std::vector<S> hidden;  // R×F, the input of linear2: after the ReLU and the dropout
};
template <typename S>
void ffn_forward(S* out, FfnSaved<S>& saved, const S* in, const S* w1, const S* b1, const S* w2,
                 const S* b2, int R, int D, int F, double p, Rng* rng);
template <typename S>
void ffn_backward(S* din, S* dw1, S* db1, S* dw2, S* db2, const S* dout, FfnSaved<S>& saved,
                  const S* in, const S* w1, const S* w2, int R, int D, int F, double p);

// ---- ConcatSquashLinear with one context row per group of rows ----
// gate[G×O] = σ(ctx·Gᵀ + g), shift[G×O] = ctx·B_hᵀ (one GEMM each over the G groups), then
// out[r] = (in[r]·Wᵀ + b) ⊙ gate[r / rows_per_group] + shift[r / rows_per_group].
template <typename S>
struct CslSaved {
  std::vector<S> pre;                        // R×O, in·Wᵀ + b
  std::vector<S> gate, shift;                // G×O
  std::vector<S> dpre, dgate_logit, dshift;  // backward scratch
};
template <typename S>
void csl_forward(S* out, CslSaved<S>& saved, const S* in, const S* ctx, const S* weight,
                 const S* bias, const S* gate_weight, const S* gate_bias, const S* shift_weight,
                 int G, int rows_per_group, int I, int O, int C);
template <typename S>
void csl_backward(S* din, S* dctx, S* dweight, S* dbias, S* dgate_weight, S* dgate_bias,
                  S* dshift_weight, const S* dout, CslSaved<S>& saved, const S* in, const S* ctx,
                  const S* weight, const S* gate_weight, const S* shift_weight, int G,
                  int rows_per_group, int I, int O, int C);

// ---- Embeddings of docs/model.md ----
// Two-input: LN₂(Lin₂(ReLU(LN₁(Lin_a(a) + Lin_b(b))))) (nbr_embed, lane_embed);
// single-input (b_* null): LN₂(Lin₂(ReLU(LN₁(Lin_a(a))))) (center_embed). Inputs are 2 wide.
template <typename S>
struct EmbedWeights {
  const S *wa = nullptr, *ba = nullptr, *wb = nullptr, *bb = nullptr;
  const S *g1 = nullptr, *be1 = nullptr, *w2 = nullptr, *b2 = nullptr, *g2 = nullptr,
          *be2 = nullptr;
};
template <typename S>
struct EmbedGrads {
  S *wa = nullptr, *ba = nullptr, *wb = nullptr, *bb = nullptr;
  S *g1 = nullptr, *be1 = nullptr, *w2 = nullptr, *b2 = nullptr, *g2 = nullptr, *be2 = nullptr;
};
template <typename S>
struct EmbedSaved {
  std::vector<S> sum, mean1, rstd1, act, pre2, mean2, rstd2;  // act: after LN₁ and ReLU
};
template <typename S>
void embed_forward(S* out, EmbedSaved<S>& saved, const S* a, const S* b, const EmbedWeights<S>& w,
                   int R, int D);
// Parameter gradients only (the inputs are data).
template <typename S>
void embed_backward(const EmbedGrads<S>& g, const S* dout, EmbedSaved<S>& saved, const S* a,
                    const S* b, const EmbedWeights<S>& w, int R, int D);

// ---- Positional tables and learned tokens ----
// x[(g·rows + offset + i)·D ..] += table[i] for G groups, i < n: the sinusoidal PE (offset 0,
// n = rows), encoder.temporal_pos (n = rows) and a learned token copied in (add to zeros).
template <typename S>
void add_rows_forward(S* x, const S* table, int G, int rows, int offset, int n, int D);
// dtable[i] += Σ_g dx[g·rows + offset + i]. The gradient w.r.t. x passes through unchanged
// (a parameter-free table such as the sinusoidal PE has no backward beyond that identity).
template <typename S>
void add_rows_backward(S* dtable, const S* dx, int G, int rows, int offset, int n, int D);

}  // namespace grad
}  // namespace dice
