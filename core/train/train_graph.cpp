// Training graphs (core/train/train_graph.h): the stage-1 network (encoder + denoiser) and the
// stage-2 scorer over a whole batch, forward with everything saved, then the backward into the
// parameter gradients. Templated over the scalar S so the double instantiation can serve
// finite-difference gradient checks of the very code that trains.
//
// Letters: B agents (Bs in one thread's slice), T = T_f, T_p history steps, N / L neighbours /
// lanes padded to the slice maximum, dc context width, D denoiser width, F FFN width, M
// candidates, d scorer width.
#ifndef __clang__  // clang has no such warning group and would warn about the pragma
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // Eigen + AVX-512, GCC bug 105593
#endif
#pragma GCC diagnostic ignored "-Wuninitialized"        // the same, at -O2

#include "core/train/train_graph.h"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <map>
#include <type_traits>

#include "core/model/nn_backward.h"
#include "core/sampling/diffusion.h"
#include "core/sampling/metrics.h"

namespace dice {


// ---------------------------------------------------------------- ParamSet

ParamSet ParamSet::from_model(const DiceModel& model) {
  ParamSet p;
  p.config = model.config();
  p.specs = param_specs(p.config);
  for (const ParamSpec& s : p.specs) {
    const std::vector<float>& data = model.weights().tensors.at(s.name).data;
    p.values.push_back(data);
    p.grads.emplace_back(data.size(), 0.0f);
  }
  return p;
}

ParamSet ParamSet::from_tensors(const ModelConfig& config, const TensorFile& file,
                                const std::string& source_name) {
  TensorFile tensors = file;
  tensors.metadata.clear();
  // The model's constructor is the one strict check of names, shapes and values.
  return from_model(DiceModel(config, std::move(tensors), source_name));
}

TensorFile ParamSet::to_tensor_file() const {
  TensorFile f;
  for (size_t i = 0; i < specs.size(); ++i)
    f.tensors[specs[i].name] = Tensor{specs[i].shape, values[i]};
  f.metadata["format"] = "dice-model-v1";
  f.metadata["dice_config"] = config.to_json_text();
  return f;
}

DiceModel ParamSet::to_model() const {
  TensorFile f = to_tensor_file();
  f.metadata.clear();
  return DiceModel(config, std::move(f), "training parameters");
}

int ParamSet::index(const std::string& name) const {
  for (size_t i = 0; i < specs.size(); ++i)
    if (specs[i].name == name) return static_cast<int>(i);
  fail("parameters of model \"" + config.name + "\" have no tensor " + name);
}

float* ParamSet::value(const std::string& name) { return values[index(name)].data(); }
float* ParamSet::grad(const std::string& name) { return grads[index(name)].data(); }

void ParamSet::zero_grads() {
  for (auto& g : grads) std::fill(g.begin(), g.end(), 0.0f);
}

std::vector<ParamRef> ParamSet::refs(const std::vector<std::string>& prefixes) {
  std::vector<ParamRef> out;
  for (size_t i = 0; i < specs.size(); ++i) {
    const std::string& name = specs[i].name;
    bool wanted = false;
    for (const std::string& p : prefixes) wanted = wanted || name.compare(0, p.size(), p) == 0;
    if (!wanted) continue;
    // Only the xavier-initialised matrices decay: biases, norms and learned tokens do not.
    out.push_back({name, values[i].data(), grads[i].data(), values[i].size(),
                   specs[i].init == ParamSpec::Init::xavier});
  }
  return out;
}

// ---------------------------------------------------------------- tensor indices

namespace {

struct BlockIdx {  // pre-LN encoder block or post-LN denoiser layer
  int n1w, n1b, in_w, in_b, out_w, out_b, n2w, n2b, l1w, l1b, l2w, l2b;
};
struct CslIdx {
  int w, b, gw, gb, bw;
};
struct EmbedIdx {
  int wa, ba, wb = -1, bb = -1, g1, be1, w2, b2, g2, be2;
};

// Every tensor the graphs read, resolved once by name so a step never builds a string.
struct NetIndex {
  EmbedIdx center, nbr, lane;
  BlockIdx aa, al;
  std::vector<BlockIdx> temporal, denoiser;
  int cls = 0, tpos = 0, tnw = 0, tnb = 0;
  CslIdx c1, c3, c4, cout;
  // paper scorer
  int qw = -1, qb = -1, kw = -1, kb = -1, vw = -1, vb = -1, ow = -1, ob = -1, m0w = -1, m0b = -1,
      m2w = -1, m2b = -1, dw = -1, db = -1;
  // residual scorer
  BlockIdx sblock{};
  int sew = -1, seb = -1, snw = -1, snb = -1, shw = -1, shb = -1;

  explicit NetIndex(const ModelConfig& c) {
    std::map<std::string, int> at;
    const auto specs = param_specs(c);
    for (size_t i = 0; i < specs.size(); ++i) at[specs[i].name] = static_cast<int>(i);
    auto I = [&](const std::string& n) { return at.at(n); };
    auto block = [&](const std::string& p, const std::string& attn) {
      return BlockIdx{I(p + ".norm1.weight"),
                      I(p + ".norm1.bias"),
                      I(p + "." + attn + ".in_proj_weight"),
                      I(p + "." + attn + ".in_proj_bias"),
                      I(p + "." + attn + ".out_proj.weight"),
                      I(p + "." + attn + ".out_proj.bias"),
                      I(p + ".norm2.weight"),
                      I(p + ".norm2.bias"),
                      I(p + ".linear1.weight"),
                      I(p + ".linear1.bias"),
                      I(p + ".linear2.weight"),
                      I(p + ".linear2.bias")};
    };
    auto csl = [&](const std::string& p) {
      return CslIdx{I(p + "._layer.weight"), I(p + "._layer.bias"), I(p + "._hyper_gate.weight"),
                    I(p + "._hyper_gate.bias"), I(p + "._hyper_bias.weight")};
    };
    auto two_input = [&](const std::string& p, const std::string& a, const std::string& b) {
      return EmbedIdx{I(p + "." + a + ".weight"), I(p + "." + a + ".bias"),
                      I(p + "." + b + ".weight"), I(p + "." + b + ".bias"),
                      I(p + ".out.0.weight"),     I(p + ".out.0.bias"),
                      I(p + ".out.2.weight"),     I(p + ".out.2.bias"),
                      I(p + ".out.3.weight"),     I(p + ".out.3.bias")};
    };
    const std::string ce = "encoder.center_embed";
    center = EmbedIdx{I(ce + ".0.weight"),
                      I(ce + ".0.bias"),
                      -1,
                      -1,
                      I(ce + ".1.weight"),
                      I(ce + ".1.bias"),
                      I(ce + ".3.weight"),
                      I(ce + ".3.bias"),
                      I(ce + ".4.weight"),
                      I(ce + ".4.bias")};
    nbr = two_input("encoder.nbr_embed", "disp", "rel");
    aa = block("encoder.aa", "attn");
    cls = I("encoder.cls_token");
    tpos = I("encoder.temporal_pos");
    for (int l = 0; l < c.enc_temporal_layers; ++l)
      temporal.push_back(block("encoder.temporal.layers." + std::to_string(l), "self_attn"));
    tnw = I("encoder.temporal_norm.weight");
    tnb = I("encoder.temporal_norm.bias");
    if (c.use_map) {
      lane = two_input("encoder.lane_embed", "vec", "rel");
      al = block("encoder.al", "attn");
    }
    c1 = csl("denoiser.concat1");
    for (int l = 0; l < c.layers; ++l)
      denoiser.push_back(block("denoiser.transformer.layers." + std::to_string(l), "self_attn"));
    c3 = csl("denoiser.concat3");
    c4 = csl("denoiser.concat4");
    cout = csl("denoiser.linear");
    if (c.scorer_design == ScorerDesign::residual) {
      sew = I("scorer.embed.weight"), seb = I("scorer.embed.bias");
      sblock = block("scorer.block", "attn");
      snw = I("scorer.norm.weight"), snb = I("scorer.norm.bias");
      shw = I("scorer.head.weight"), shb = I("scorer.head.bias");
      return;
    }
    qw = I("scorer.attn.q_proj.weight"), qb = I("scorer.attn.q_proj.bias");
    kw = I("scorer.attn.k_proj.weight"), kb = I("scorer.attn.k_proj.bias");
    vw = I("scorer.attn.v_proj.weight"), vb = I("scorer.attn.v_proj.bias");
    ow = I("scorer.attn.out_proj.weight"), ob = I("scorer.attn.out_proj.bias");
    m0w = I("scorer.mlp.0.weight"), m0b = I("scorer.mlp.0.bias");
    m2w = I("scorer.mlp.2.weight"), m2b = I("scorer.mlp.2.bias");
    dw = I("scorer.down.weight"), db = I("scorer.down.bias");
  }
};

// Parameter values and (optional) gradient buffers by spec index.
template <typename S>
struct Params {
  std::vector<const S*> v;
  std::vector<S*> g;  // empty: forward only
  const S* operator()(int i) const { return v[i]; }
  S* d(int i) const { return g.empty() ? nullptr : g[i]; }
};

template <typename S>
grad::EmbedWeights<S> embed_weights(const Params<S>& P, const EmbedIdx& e) {
  grad::EmbedWeights<S> w;
  w.wa = P(e.wa), w.ba = P(e.ba);
  if (e.wb >= 0) w.wb = P(e.wb), w.bb = P(e.bb);
  w.g1 = P(e.g1), w.be1 = P(e.be1), w.w2 = P(e.w2), w.b2 = P(e.b2), w.g2 = P(e.g2),
  w.be2 = P(e.be2);
  return w;
}

template <typename S>
grad::EmbedGrads<S> embed_grads(const Params<S>& P, const EmbedIdx& e) {
  grad::EmbedGrads<S> g;
  g.wa = P.d(e.wa), g.ba = P.d(e.ba);
  if (e.wb >= 0) g.wb = P.d(e.wb), g.bb = P.d(e.bb);
  g.g1 = P.d(e.g1), g.be1 = P.d(e.be1), g.w2 = P.d(e.w2), g.b2 = P.d(e.b2), g.g2 = P.d(e.g2),
  g.be2 = P.d(e.be2);
  return g;
}

template <typename S>
void zero(std::vector<S>& v, size_t n) {
  S* data = ensure(v, n);  // before reading v.data(): ensure may reallocate
  std::fill(data, data + n, S(0));
}

// Draws a keep mask when dropout is on; returns it (null = no dropout).
inline const uint8_t* maybe_mask(std::vector<uint8_t>& keep, size_t n, double p, Rng* rng) {
  if (!rng || p <= 0) return nullptr;
  grad::dropout_mask(ensure(keep, n), n, p, *rng);
  return keep.data();
}

// ---------------------------------------------------------------- pre-LN block (encoder)

// x ← x + drop(MHA(LN1 x, keys)); x ← x + drop(FFN(LN2 x)). kv null: self-attention on LN1 x.
template <typename S>
struct PreLnBlock {
  int R = 0, B = 0, Tq = 0, Tk = 0, d = 0, heads = 0, f = 0;
  const S* kv = nullptr;
  const int* key_begin = nullptr;
  const uint8_t *keep_attn = nullptr, *keep_ffn = nullptr;
  std::vector<S> x_in, ln1, mean1, rstd1, delta, x_mid, ln2, mean2, rstd2;
  std::vector<uint8_t> keep_a, keep_f;
  grad::MhaSaved<S> mha;
  grad::FfnSaved<S> ffn;

  void forward(S* x, const S* keys, const uint8_t* mask, int B_, int Tq_, int Tk_, int d_,
               int heads_, int f_, const Params<S>& P, const BlockIdx& ix, double p, Rng* rng,
               const int* key_begin_ = nullptr) {
    B = B_, Tq = Tq_, Tk = Tk_, d = d_, heads = heads_, f = f_, R = B * Tq, kv = keys;
    key_begin = key_begin_;
    const size_t n = static_cast<size_t>(R) * d;
    std::copy(x, x + n, ensure(x_in, n));
    grad::layernorm_forward(ensure(ln1, n), ensure(mean1, R), ensure(rstd1, R), x_in.data(),
                            P(ix.n1w), P(ix.n1b), R, d);
    grad::mha_forward(ensure(delta, n), mha, ln1.data(), kv, P(ix.in_w), P(ix.in_b), P(ix.out_w),
                      P(ix.out_b), mask, B, Tq, kv ? Tk : Tq, d, heads, p, rng, key_begin);
    keep_attn = maybe_mask(keep_a, n, p, rng);
    grad::dropout_apply(delta.data(), delta.data(), keep_attn, n, p);
    S* mid = ensure(x_mid, n);
    for (size_t i = 0; i < n; ++i) mid[i] = x_in[i] + delta[i];
    ffn_sublayer_forward(P, ix, p, rng);
    for (size_t i = 0; i < n; ++i) x[i] = mid[i] + delta[i];
  }

  // delta = drop(FFN(LN2 x_mid)) for the R rows of x_mid.
  void ffn_sublayer_forward(const Params<S>& P, const BlockIdx& ix, double p, Rng* rng) {
    const size_t n = static_cast<size_t>(R) * d;
    grad::layernorm_forward(ensure(ln2, n), ensure(mean2, R), ensure(rstd2, R), x_mid.data(),
                            P(ix.n2w), P(ix.n2b), R, d);
    grad::ffn_forward(delta.data(), ffn, ln2.data(), P(ix.l1w), P(ix.l1b), P(ix.l2w), P(ix.l2b), R,
                      d, f, p, rng);
    keep_ffn = maybe_mask(keep_f, n, p, rng);
    grad::dropout_apply(delta.data(), delta.data(), keep_ffn, n, p);
  }

  // The R query rows' way back through the FFN sublayer and the attention's dropout: dx holds
  // the gradient of the block's output on entry and that of x_mid on return; dattn gets the
  // gradient of the attention's output, and dq comes back zeroed for its input gradient.
  void backward_to_attention(S* dx, S* dattn, S* dq, const Params<S>& P, const BlockIdx& ix,
                             double p) {
    const size_t n = static_cast<size_t>(R) * d;
    std::fill(dattn, dattn + n, S(0));
    grad::dropout_backward(dattn, dx, keep_ffn, n, p);
    std::fill(dq, dq + n, S(0));
    grad::ffn_backward(dq, P.d(ix.l1w), P.d(ix.l1b), P.d(ix.l2w), P.d(ix.l2b), dattn, ffn,
                       ln2.data(), P(ix.l1w), P(ix.l2w), R, d, f, p);
    grad::layernorm_backward(dx, P.d(ix.n2w), P.d(ix.n2b), dq, x_mid.data(), mean2.data(),
                             rstd2.data(), P(ix.n2w), R, d);
    std::fill(dattn, dattn + n, S(0));
    grad::dropout_backward(dattn, dx, keep_attn, n, p);
    std::fill(dq, dq + n, S(0));
  }

  // dx: gradient of the block output on entry, of its input on return. dkv += key gradient.
  void backward(S* dx, S* dkv, const Params<S>& P, const BlockIdx& ix, double p) {
    const size_t n = static_cast<size_t>(R) * d;
    S* dtmp = thread_scratch<S, grad::kScratchLayerA>(n);
    S* dln = thread_scratch<S, grad::kScratchLayerB>(n);
    backward_to_attention(dx, dtmp, dln, P, ix, p);
    grad::mha_backward(dln, dkv, P.d(ix.in_w), P.d(ix.in_b), P.d(ix.out_w), P.d(ix.out_b), dtmp,
                       mha, ln1.data(), kv, P(ix.in_w), P(ix.out_w), B, Tq, kv ? Tk : Tq, d, heads,
                       p, key_begin);
    grad::layernorm_backward(dx, P.d(ix.n1w), P.d(ix.n1b), dln, x_in.data(), mean1.data(),
                             rstd1.data(), P(ix.n1w), R, d);
  }

  // The block when only row query_row of each of B groups of Tg rows is read afterwards (the
  // temporal encoder's last layer feeds nothing but its cls token on): that row is the only
  // query, and LN1 of all Tg rows are its keys, in the ragged (absorbed) cross-attention. The
  // same function for that row as the self-attention block, at about a ninth of the work; on
  // return x holds the output in the query rows, the other rows as they came in.
  int Tg = 0, query_row = 0;
  std::vector<int> group_begin;
  std::vector<S> q_ln, dkeys;

  void forward_query_row(S* x, int B_, int Tg_, int query_row_, int d_, int heads_, int f_,
                         const Params<S>& P, const BlockIdx& ix, double p, Rng* rng) {
    B = B_, Tq = 1, Tk = Tg = Tg_, query_row = query_row_, d = d_, heads = heads_, f = f_, R = B;
    const size_t rows = static_cast<size_t>(B) * Tg, n = static_cast<size_t>(B) * d;
    std::copy(x, x + rows * d, ensure(x_in, rows * d));
    grad::layernorm_forward(ensure(ln1, rows * d), ensure(mean1, rows), ensure(rstd1, rows),
                            x_in.data(), P(ix.n1w), P(ix.n1b), static_cast<int>(rows), d);
    kv = ln1.data();
    int* begin = ensure(group_begin, static_cast<size_t>(B) + 1);
    S* q = ensure(q_ln, n);
    for (int g = 0; g <= B; ++g) begin[g] = g * Tg;
    for (int g = 0; g < B; ++g)
      std::copy_n(ln1.data() + (static_cast<size_t>(g) * Tg + query_row) * d, d,
                  q + static_cast<size_t>(g) * d);
    key_begin = group_begin.data();
    grad::mha_forward(ensure(delta, n), mha, q, kv, P(ix.in_w), P(ix.in_b), P(ix.out_w),
                      P(ix.out_b), nullptr, B, 1, Tg, d, heads, p, rng, key_begin);
    keep_attn = maybe_mask(keep_a, n, p, rng);
    grad::dropout_apply(delta.data(), delta.data(), keep_attn, n, p);
    S* mid = ensure(x_mid, n);
    for (int g = 0; g < B; ++g) {
      const S* in = x_in.data() + (static_cast<size_t>(g) * Tg + query_row) * d;
      for (int i = 0; i < d; ++i) mid[g * d + i] = in[i] + delta[static_cast<size_t>(g) * d + i];
    }
    ffn_sublayer_forward(P, ix, p, rng);
    for (int g = 0; g < B; ++g) {
      S* out = x + (static_cast<size_t>(g) * Tg + query_row) * d;
      for (int i = 0; i < d; ++i) out[i] = mid[g * d + i] + delta[static_cast<size_t>(g) * d + i];
    }
  }

  // dx (B·Tg rows): the output's gradient in the query rows on entry (the others are not read),
  // the input's gradient in every row on return.
  void backward_query_row(S* dx, const Params<S>& P, const BlockIdx& ix, double p) {
    const size_t rows = static_cast<size_t>(B) * Tg, n = static_cast<size_t>(B) * d;
    S* dmid = thread_scratch<S, grad::kScratchLayerA>(n);
    S* dtmp = thread_scratch<S, grad::kScratchLayerB>(n);
    S* dln = thread_scratch<S, grad::kScratchLayerC>(n);
    for (int g = 0; g < B; ++g)
      std::copy_n(dx + (static_cast<size_t>(g) * Tg + query_row) * d, d,
                  dmid + static_cast<size_t>(g) * d);
    backward_to_attention(dmid, dtmp, dln, P, ix, p);
    zero(dkeys, rows * d);
    grad::mha_backward(dln, dkeys.data(), P.d(ix.in_w), P.d(ix.in_b), P.d(ix.out_w), P.d(ix.out_b),
                       dtmp, mha, q_ln.data(), kv, P(ix.in_w), P(ix.out_w), B, 1, Tg, d, heads, p,
                       key_begin);
    // The query row's LN1 output is both the query and a key; its residual path skips LN1.
    std::fill(dx, dx + rows * d, S(0));
    for (int g = 0; g < B; ++g) {
      S* dk = dkeys.data() + (static_cast<size_t>(g) * Tg + query_row) * d;
      S* dr = dx + (static_cast<size_t>(g) * Tg + query_row) * d;
      for (int i = 0; i < d; ++i) {
        dk[i] += dln[static_cast<size_t>(g) * d + i];
        dr[i] = dmid[static_cast<size_t>(g) * d + i];
      }
    }
    grad::layernorm_backward(dx, P.d(ix.n1w), P.d(ix.n1b), dkeys.data(), x_in.data(), mean1.data(),
                             rstd1.data(), P(ix.n1w), static_cast<int>(rows), d);
  }
};

// ---------------------------------------------------------------- post-LN layer (denoiser)

// x ← LN1(x + drop(SA(x))); x ← LN2(x + drop(FFN(x))), attention within groups of T tokens.
template <typename S>
struct PostLnLayer {
  int R = 0, B = 0, T = 0, d = 0, heads = 0, f = 0;
  const uint8_t *keep_attn = nullptr, *keep_ffn = nullptr;
  std::vector<S> x_in, s1, mean1, rstd1, x1, s2, mean2, rstd2, delta;
  std::vector<uint8_t> keep_a, keep_f;
  grad::MhaSaved<S> mha;
  grad::FfnSaved<S> ffn;

  void forward(S* x, int B_, int T_, int d_, int heads_, int f_, const Params<S>& P,
               const BlockIdx& ix, double p, Rng* rng) {
    B = B_, T = T_, d = d_, heads = heads_, f = f_, R = B * T;
    const size_t n = static_cast<size_t>(R) * d;
    std::copy(x, x + n, ensure(x_in, n));
    grad::mha_forward(ensure(delta, n), mha, x_in.data(), static_cast<const S*>(nullptr),
                      P(ix.in_w), P(ix.in_b), P(ix.out_w), P(ix.out_b), nullptr, B, T, T, d, heads,
                      p, rng);
    keep_attn = maybe_mask(keep_a, n, p, rng);
    grad::dropout_apply(delta.data(), delta.data(), keep_attn, n, p);
    S* a = ensure(s1, n);
    for (size_t i = 0; i < n; ++i) a[i] = x_in[i] + delta[i];
    grad::layernorm_forward(ensure(x1, n), ensure(mean1, R), ensure(rstd1, R), a, P(ix.n1w),
                            P(ix.n1b), R, d);
    grad::ffn_forward(delta.data(), ffn, x1.data(), P(ix.l1w), P(ix.l1b), P(ix.l2w), P(ix.l2b), R,
                      d, f, p, rng);
    keep_ffn = maybe_mask(keep_f, n, p, rng);
    grad::dropout_apply(delta.data(), delta.data(), keep_ffn, n, p);
    S* b = ensure(s2, n);
    for (size_t i = 0; i < n; ++i) b[i] = x1[i] + delta[i];
    grad::layernorm_forward(x, ensure(mean2, R), ensure(rstd2, R), b, P(ix.n2w), P(ix.n2b), R, d);
  }

  void backward(S* dx, const Params<S>& P, const BlockIdx& ix, double p) {
    const size_t n = static_cast<size_t>(R) * d;
    S* ds = thread_scratch<S, grad::kScratchLayerA>(n);
    S* dtmp = thread_scratch<S, grad::kScratchLayerB>(n);
    S* dx1 = thread_scratch<S, grad::kScratchLayerC>(n);
    std::fill(ds, ds + n, S(0));
    grad::layernorm_backward(ds, P.d(ix.n2w), P.d(ix.n2b), dx, s2.data(), mean2.data(),
                             rstd2.data(), P(ix.n2w), R, d);
    std::copy(ds, ds + n, dx1);
    std::fill(dtmp, dtmp + n, S(0));
    grad::dropout_backward(dtmp, ds, keep_ffn, n, p);
    grad::ffn_backward(dx1, P.d(ix.l1w), P.d(ix.l1b), P.d(ix.l2w), P.d(ix.l2b), dtmp, ffn,
                       x1.data(), P(ix.l1w), P(ix.l2w), R, d, f, p);
    std::fill(ds, ds + n, S(0));
    grad::layernorm_backward(ds, P.d(ix.n1w), P.d(ix.n1b), dx1, s1.data(), mean1.data(),
                             rstd1.data(), P(ix.n1w), R, d);
    std::copy(ds, ds + n, dx);
    std::fill(dtmp, dtmp + n, S(0));
    grad::dropout_backward(dtmp, ds, keep_attn, n, p);
    grad::mha_backward(dx, static_cast<S*>(nullptr), P.d(ix.in_w), P.d(ix.in_b), P.d(ix.out_w),
                       P.d(ix.out_b), dtmp, mha, x_in.data(), static_cast<const S*>(nullptr),
                       P(ix.in_w), P(ix.out_w), B, T, T, d, heads, p);
  }
};

template <typename S>
struct CslOp {
  grad::CslSaved<S> saved;
  void forward(S* out, const S* in, const S* ctx, int G, int rows, int I, int O, int C,
               const Params<S>& P, const CslIdx& ix) {
    grad::csl_forward(out, saved, in, ctx, P(ix.w), P(ix.b), P(ix.gw), P(ix.gb), P(ix.bw), G, rows,
                      I, O, C);
  }
  void backward(S* din, S* dctx, const S* dout, const S* in, const S* ctx, int G, int rows, int I,
                int O, int C, const Params<S>& P, const CslIdx& ix) {
    grad::csl_backward(din, dctx, P.d(ix.w), P.d(ix.b), P.d(ix.gw), P.d(ix.gb), P.d(ix.bw), dout,
                       saved, in, ctx, P(ix.w), P(ix.gw), P(ix.bw), G, rows, I, O, C);
  }
};

// ---------------------------------------------------------------- stage 1 on one slice

inline float agent_speed(const DenoiserBatch& batch, int b) {
  return batch.speed.empty() ? 1.0f : batch.speed[static_cast<size_t>(b)];
}

template <typename S>
struct DenoiserSlice {
  int Bs = 0;
  size_t nrows = 0, lrows = 0;  // valid neighbour steps and lanes of the slice, packed
  std::vector<S> xs, nd, nr, lv, lr, cemb, nemb, lemb, xa, tok, cls_in, cls_mean, cls_rstd, C, ctx,
      y, h, x, h3, h4, eps_hat, eps;
  // Query group g's keys are rows nbr_begin[g] … nbr_begin[g + 1] − 1 (g = b·T_p + t: the
  // neighbours valid at step t of agent b, in neighbour order); lanes likewise per agent.
  std::vector<int> nbr_begin, lane_begin;
  std::vector<uint8_t> keep_pe;
  const uint8_t* pe_keep = nullptr;
  grad::EmbedSaved<S> center, nbr, lane;
  PreLnBlock<S> aa, al;
  std::vector<PreLnBlock<S>> temporal;
  std::vector<PostLnLayer<S>> layers;
  CslOp<S> c1, c3, c4, co;
  std::vector<S> deps, dh4, dh3, dx, dh, dctx, dC, dcls, dtok, dxa, dnemb, dlemb;

  // Returns Σ (ε̂ − ε)² over the slice.
  double forward(const ModelConfig& c, const NetIndex& ix, const Params<S>& P,
                 const Schedule& sched, const std::vector<S>& pe, const DenoiserBatch& batch,
                 int b0, int b1, double p, Rng* rng) {
    Bs = b1 - b0;
    const int Tp = c.T_p, T = c.T_f, dc = c.d_context, D = c.d_model, Cw = 3 + dc;
    const double scale = 1.0 / c.data_scale;
    temporal.resize(c.enc_temporal_layers);
    layers.resize(c.layers);

    // Encoder inputs: history steps as Bs·T_p rows; the neighbour steps valid at step t of
    // agent b as one contiguous key group (only those: a masked key weighs 0 and gets no
    // gradient, so leaving the invalid ones out changes nothing but the work, about half).
    const int Rc = Bs * Tp;
    ensure(xs, static_cast<size_t>(Rc) * 2);
    int* nb = ensure(nbr_begin, static_cast<size_t>(Rc) + 1);
    nrows = 0;
    for (int b = 0; b < Bs; ++b) {
      const ModelInput& in = *batch.inputs[b0 + b];
      for (int t = 0; t < Tp; ++t) {
        nb[b * Tp + t] = static_cast<int>(nrows);
        for (int n = 0; n < in.N; ++n) nrows += in.nbr_valid[static_cast<size_t>(n) * Tp + t] != 0;
      }
    }
    nb[Rc] = static_cast<int>(nrows);
    ensure(nd, std::max<size_t>(nrows * 2, 1));
    ensure(nr, std::max<size_t>(nrows * 2, 1));
    for (int b = 0; b < Bs; ++b) {
      const ModelInput& in = *batch.inputs[b0 + b];
      const float sf = agent_speed(batch, b0 + b);
      // × the agent's speed factor in float first: what a scaled copy of the input would hold.
      auto read = [&](float v) { return static_cast<S>(static_cast<float>(v * sf) * scale); };
      for (int t = 0; t < Tp; ++t)
        for (int k = 0; k < 2; ++k)
          xs[(static_cast<size_t>(b) * Tp + t) * 2 + k] = read(in.x(t, k));
      for (int t = 0; t < Tp; ++t) {
        size_t row = static_cast<size_t>(nb[b * Tp + t]);
        for (int n = 0; n < in.N; ++n) {
          if (!in.nbr_valid[static_cast<size_t>(n) * Tp + t]) continue;
          for (int k = 0; k < 2; ++k) {
            nd[row * 2 + k] = read(in.nbr_disp(n * Tp + t, k));
            nr[row * 2 + k] = read(in.nbr_rel(n * Tp + t, k));
          }
          ++row;
        }
      }
    }
    grad::embed_forward(ensure(cemb, static_cast<size_t>(Rc) * dc), center, xs.data(),
                        static_cast<const S*>(nullptr), embed_weights(P, ix.center), Rc, dc);
    // Non-null even with no neighbour anywhere: a null key pointer would mean self-attention.
    ensure(nemb, std::max<size_t>(nrows * dc, 1));
    if (nrows > 0)
      grad::embed_forward(nemb.data(), nbr, nd.data(), nr.data(), embed_weights(P, ix.nbr),
                          static_cast<int>(nrows), dc);
    std::copy(cemb.data(), cemb.data() + static_cast<size_t>(Rc) * dc,
              ensure(xa, static_cast<size_t>(Rc) * dc));
    aa.forward(xa.data(), nemb.data(), nullptr, Rc, 1, 0, dc, c.enc_heads, c.enc_ffn, P, ix.aa, p,
               rng, nbr_begin.data());

    // Temporal transformer: Bs groups of [c_0 … c_{T_p−1}, cls] plus the learned positions.
    const int Tt = Tp + 1;
    zero(tok, static_cast<size_t>(Bs) * Tt * dc);
    for (int b = 0; b < Bs; ++b)
      std::copy_n(xa.data() + static_cast<size_t>(b) * Tp * dc, static_cast<size_t>(Tp) * dc,
                  tok.data() + static_cast<size_t>(b) * Tt * dc);
    grad::add_rows_forward(tok.data(), P(ix.cls), Bs, Tt, Tp, 1, dc);
    grad::add_rows_forward(tok.data(), P(ix.tpos), Bs, Tt, 0, Tt, dc);
    for (int l = 0; l + 1 < c.enc_temporal_layers; ++l)
      temporal[l].forward(tok.data(), nullptr, nullptr, Bs, Tt, Tt, dc, c.enc_heads, c.enc_ffn, P,
                          ix.temporal[l], p, rng);
    if (c.enc_temporal_layers > 0)  // only the cls token is read after the last layer
      temporal.back().forward_query_row(tok.data(), Bs, Tt, Tp, dc, c.enc_heads, c.enc_ffn, P,
                                        ix.temporal.back(), p, rng);
    ensure(cls_in, static_cast<size_t>(Bs) * dc);
    for (int b = 0; b < Bs; ++b)
      std::copy_n(tok.data() + (static_cast<size_t>(b) * Tt + Tp) * dc, dc,
                  cls_in.data() + static_cast<size_t>(b) * dc);
    grad::layernorm_forward(ensure(C, static_cast<size_t>(Bs) * dc), ensure(cls_mean, Bs),
                            ensure(cls_rstd, Bs), cls_in.data(), P(ix.tnw), P(ix.tnb), Bs, dc);

    if (c.use_map) {
      int* lb = ensure(lane_begin, static_cast<size_t>(Bs) + 1);
      lrows = 0;
      for (int b = 0; b < Bs; ++b) {
        lb[b] = static_cast<int>(lrows);
        lrows += static_cast<size_t>(batch.inputs[b0 + b]->L);
      }
      lb[Bs] = static_cast<int>(lrows);
      ensure(lv, std::max<size_t>(lrows * 2, 1));
      ensure(lr, std::max<size_t>(lrows * 2, 1));
      for (int b = 0; b < Bs; ++b) {
        const ModelInput& in = *batch.inputs[b0 + b];
        const float sf = agent_speed(batch, b0 + b);
        auto read = [&](float v) { return static_cast<S>(static_cast<float>(v * sf) * scale); };
        for (int l = 0; l < in.L; ++l) {
          const size_t row = static_cast<size_t>(lb[b]) + l;
          for (int k = 0; k < 2; ++k) {
            lv[row * 2 + k] = read(in.lane_vec(l, k));
            lr[row * 2 + k] = read(in.lane_rel(l, k));
          }
        }
      }
      ensure(lemb, std::max<size_t>(lrows * dc, 1));
      if (lrows > 0)
        grad::embed_forward(lemb.data(), lane, lv.data(), lr.data(), embed_weights(P, ix.lane),
                            static_cast<int>(lrows), dc);
      al.forward(C.data(), lemb.data(), nullptr, Bs, 1, 0, dc, c.enc_heads, c.enc_ffn, P, ix.al, p,
                 rng, lane_begin.data());
    }

    // Denoiser on Bs·T token rows; each agent's ctx = [β_η, sin β_η, cos β_η, C_b].
    ensure(ctx, static_cast<size_t>(Bs) * Cw);
    ensure(y, static_cast<size_t>(Bs) * T * 2);
    ensure(eps, static_cast<size_t>(Bs) * T * 2);
    for (int b = 0; b < Bs; ++b) {
      const int eta = batch.eta[b0 + b];
      const double beta = schedule_beta(c, eta);
      S* row = ctx.data() + static_cast<size_t>(b) * Cw;
      row[0] = static_cast<S>(beta);
      row[1] = static_cast<S>(std::sin(beta));
      row[2] = static_cast<S>(std::cos(beta));
      std::copy_n(C.data() + static_cast<size_t>(b) * dc, dc, row + 3);
      // q_sample in double, as core/sampling/diffusion.cpp does.
      const double a = std::sqrt(sched.alpha_bar[eta]), s = std::sqrt(1.0 - sched.alpha_bar[eta]);
      for (int i = 0; i < 2 * T; ++i) {
        const size_t k = (static_cast<size_t>(b0 + b)) * T * 2 + i;
        y[static_cast<size_t>(b) * T * 2 + i] = static_cast<S>(a * batch.y0[k] + s * batch.eps[k]);
        eps[static_cast<size_t>(b) * T * 2 + i] = static_cast<S>(batch.eps[k]);
      }
    }
    const int R = Bs * T, w0 = c.head_widths[0], w1 = c.head_widths[1];
    ensure(h, static_cast<size_t>(R) * D);
    c1.forward(h.data(), y.data(), ctx.data(), Bs, T, 2, D, Cw, P, ix.c1);
    grad::add_rows_forward(h.data(), pe.data(), Bs, T, 0, T, D);
    pe_keep = maybe_mask(keep_pe, static_cast<size_t>(R) * D, p, rng);
    grad::dropout_apply(ensure(x, static_cast<size_t>(R) * D), h.data(), pe_keep,
                        static_cast<size_t>(R) * D, p);
    for (int l = 0; l < c.layers; ++l)
      layers[l].forward(x.data(), Bs, T, D, c.heads, c.ffn, P, ix.denoiser[l], p, rng);
    c3.forward(ensure(h3, static_cast<size_t>(R) * w0), x.data(), ctx.data(), Bs, T, D, w0, Cw, P,
               ix.c3);
    c4.forward(ensure(h4, static_cast<size_t>(R) * w1), h3.data(), ctx.data(), Bs, T, w0, w1, Cw, P,
               ix.c4);
    co.forward(ensure(eps_hat, static_cast<size_t>(R) * 2), h4.data(), ctx.data(), Bs, T, w1, 2, Cw,
               P, ix.cout);
    double sq = 0;
    for (size_t i = 0; i < static_cast<size_t>(R) * 2; ++i) {
      const double e = static_cast<double>(eps_hat[i]) - static_cast<double>(eps[i]);
      sq += e * e;
    }
    return sq;
  }

  // dloss_dsq: d(loss)/d(Σ (ε̂ − ε)²), i.e. 1 / (B·T·2) for the mean over the whole batch.
  void backward(const ModelConfig& c, const NetIndex& ix, const Params<S>& P, double dloss_dsq,
                double p) {
    const int Tp = c.T_p, T = c.T_f, dc = c.d_context, D = c.d_model, Cw = 3 + dc;
    const int R = Bs * T, w0 = c.head_widths[0], w1 = c.head_widths[1];
    ensure(deps, static_cast<size_t>(R) * 2);
    for (size_t i = 0; i < static_cast<size_t>(R) * 2; ++i)
      deps[i] = static_cast<S>(2 * dloss_dsq) * (eps_hat[i] - eps[i]);
    zero(dctx, static_cast<size_t>(Bs) * Cw);
    zero(dh4, static_cast<size_t>(R) * w1);
    co.backward(dh4.data(), dctx.data(), deps.data(), h4.data(), ctx.data(), Bs, T, w1, 2, Cw, P,
                ix.cout);
    zero(dh3, static_cast<size_t>(R) * w0);
    c4.backward(dh3.data(), dctx.data(), dh4.data(), h3.data(), ctx.data(), Bs, T, w0, w1, Cw, P,
                ix.c4);
    zero(dx, static_cast<size_t>(R) * D);
    c3.backward(dx.data(), dctx.data(), dh3.data(), x.data(), ctx.data(), Bs, T, D, w0, Cw, P,
                ix.c3);
    for (int l = c.layers - 1; l >= 0; --l) layers[l].backward(dx.data(), P, ix.denoiser[l], p);
    // The PE adds a constant: its backward is the identity, after the dropout's.
    zero(dh, static_cast<size_t>(R) * D);
    grad::dropout_backward(dh.data(), dx.data(), pe_keep, static_cast<size_t>(R) * D, p);
    c1.backward(static_cast<S*>(nullptr), dctx.data(), dh.data(), y.data(), ctx.data(), Bs, T, 2, D,
                Cw, P, ix.c1);

    // Context gradient back through the encoder.
    ensure(dC, static_cast<size_t>(Bs) * dc);
    for (int b = 0; b < Bs; ++b)
      std::copy_n(dctx.data() + static_cast<size_t>(b) * Cw + 3, dc,
                  dC.data() + static_cast<size_t>(b) * dc);
    if (c.use_map) {
      zero(dlemb, std::max<size_t>(lrows * dc, 1));
      al.backward(dC.data(), dlemb.data(), P, ix.al, p);
      if (lrows > 0)
        grad::embed_backward(embed_grads(P, ix.lane), dlemb.data(), lane, lv.data(), lr.data(),
                             embed_weights(P, ix.lane), static_cast<int>(lrows), dc);
    }
    zero(dcls, static_cast<size_t>(Bs) * dc);
    grad::layernorm_backward(dcls.data(), P.d(ix.tnw), P.d(ix.tnb), dC.data(), cls_in.data(),
                             cls_mean.data(), cls_rstd.data(), P(ix.tnw), Bs, dc);
    const int Tt = Tp + 1;
    zero(dtok, static_cast<size_t>(Bs) * Tt * dc);
    for (int b = 0; b < Bs; ++b)
      std::copy_n(dcls.data() + static_cast<size_t>(b) * dc, dc,
                  dtok.data() + (static_cast<size_t>(b) * Tt + Tp) * dc);
    if (c.enc_temporal_layers > 0)
      temporal.back().backward_query_row(dtok.data(), P, ix.temporal.back(), p);
    for (int l = c.enc_temporal_layers - 2; l >= 0; --l)
      temporal[l].backward(dtok.data(), nullptr, P, ix.temporal[l], p);
    if (S* g = P.d(ix.tpos)) grad::add_rows_backward(g, dtok.data(), Bs, Tt, 0, Tt, dc);
    if (S* g = P.d(ix.cls)) grad::add_rows_backward(g, dtok.data(), Bs, Tt, Tp, 1, dc);
    const int Rc = Bs * Tp;
    ensure(dxa, static_cast<size_t>(Rc) * dc);
    for (int b = 0; b < Bs; ++b)
      std::copy_n(dtok.data() + static_cast<size_t>(b) * Tt * dc, static_cast<size_t>(Tp) * dc,
                  dxa.data() + static_cast<size_t>(b) * Tp * dc);
    zero(dnemb, std::max<size_t>(nrows * dc, 1));
    aa.backward(dxa.data(), dnemb.data(), P, ix.aa, p);
    if (nrows > 0)
      grad::embed_backward(embed_grads(P, ix.nbr), dnemb.data(), nbr, nd.data(), nr.data(),
                           embed_weights(P, ix.nbr), static_cast<int>(nrows), dc);
    grad::embed_backward(embed_grads(P, ix.center), dxa.data(), center, xs.data(),
                         static_cast<const S*>(nullptr), embed_weights(P, ix.center), Rc, dc);
  }
};

// ---------------------------------------------------------------- stage 2 on one slice

template <typename S>
struct ScorerSlice {
  int Bs = 0, M = 0;
  // paper design
  const uint8_t* keep_mlp = nullptr;
  std::vector<S> q, k, v, probs, a, A, m, H;
  std::vector<uint8_t> keep_probs, keep_m;
  const uint8_t* probs_keep = nullptr;
  grad::FfnSaved<S> mlp;
  std::vector<S> dH, dA, dm, da, dq, dk, dv;
  // residual design
  PreLnBlock<S> block;
  std::vector<S> x, z, zmean, zrstd, dz, dx;
  // both
  std::vector<float> row_scratch;
  std::vector<S> rows, score, score_probs, target, psi, dscore;

  // Returns Σ over the slice's agents of the loss.
  double forward(const ModelConfig& c, const NetIndex& ix, const Params<S>& P,
                 const ScorerBatch& batch, int b0, int b1, double p, Rng* rng, ScorerLoss loss) {
    Bs = b1 - b0, M = batch.M;
    const int T = c.T_f, dc = c.d_context, in = scorer_input_width(c), R = Bs * M;
    const bool residual = c.scorer_design == ScorerDesign::residual;
    ensure(rows, static_cast<size_t>(R) * in);
    ensure(target, static_cast<size_t>(R));
    if (loss == ScorerLoss::rank) ensure(psi, static_cast<size_t>(R));
    ensure(row_scratch, static_cast<size_t>(M) * in);
    for (int b = 0; b < Bs; ++b) {
      const size_t first = static_cast<size_t>(b0 + b) * M;
      scorer_input_rows(
          c, batch.traj.data() + first * 2 * T, M,
          batch.context.data() + static_cast<size_t>(b0 + b) * dc,
          residual ? batch.history.data() + static_cast<size_t>(b0 + b) * c.T_p * 2 : nullptr,
          row_scratch.data());
      std::copy(row_scratch.data(), row_scratch.data() + static_cast<size_t>(M) * in,
                rows.data() + static_cast<size_t>(b) * M * in);
      for (int j = 0; j < M; ++j) {
        target[static_cast<size_t>(b) * M + j] = static_cast<S>(batch.target[first + j]);
        if (loss == ScorerLoss::rank)
          psi[static_cast<size_t>(b) * M + j] = static_cast<S>(batch.psi[first + j]);
      }
    }
    ensure(score, R);
    if (residual)
      forward_residual(c, ix, P, p, rng);
    else
      forward_paper(c, ix, P, p, rng);
    if (loss == ScorerLoss::rank)
      return grad::pairwise_rank_forward(score.data(), psi.data(), Bs, M);
    return grad::softmax_cross_entropy_forward(ensure(score_probs, R), score.data(), target.data(),
                                               Bs, M);
  }

  void forward_paper(const ModelConfig& c, const NetIndex& ix, const Params<S>& P, double p,
                     Rng* rng) {
    const int in = scorer_input_width(c), d = c.scorer_d, R = Bs * M;
    const size_t nd = static_cast<size_t>(R) * d;
    grad::linear_forward(ensure(q, nd), rows.data(), P(ix.qw), P(ix.qb), R, in, d);
    grad::linear_forward(ensure(k, nd), rows.data(), P(ix.kw), P(ix.kb), R, in, d);
    grad::linear_forward(ensure(v, nd), rows.data(), P(ix.vw), P(ix.vb), R, in, d);
    const size_t np = static_cast<size_t>(Bs) * c.scorer_heads * M * M;
    probs_keep = maybe_mask(keep_probs, np, p, rng);
    grad::attention_forward(ensure(a, nd), d, ensure(probs, np), probs_keep, p, q.data(), d,
                            k.data(), d, v.data(), d, nullptr, Bs, M, M, d, c.scorer_heads);
    grad::linear_forward(ensure(A, nd), a.data(), P(ix.ow), P(ix.ob), R, d, d);
    grad::ffn_forward(ensure(m, nd), mlp, A.data(), P(ix.m0w), P(ix.m0b), P(ix.m2w), P(ix.m2b), R,
                      d, c.scorer_ffn, p, rng);
    keep_mlp = maybe_mask(keep_m, nd, p, rng);
    grad::dropout_apply(m.data(), m.data(), keep_mlp, nd, p);
    ensure(H, nd);
    for (size_t i = 0; i < nd; ++i) H[i] = A[i] + m[i];
    grad::linear_forward(score.data(), H.data(), P(ix.dw), P(ix.db), R, d, 1);
  }

  // x = embed(rows); pre-LN block over each agent's M rows; z = LN(x); score = head(z).
  void forward_residual(const ModelConfig& c, const NetIndex& ix, const Params<S>& P, double p,
                        Rng* rng) {
    const int in = scorer_input_width(c), d = c.scorer_d, R = Bs * M;
    const size_t nd = static_cast<size_t>(R) * d;
    grad::linear_forward(ensure(x, nd), rows.data(), P(ix.sew), P(ix.seb), R, in, d);
    block.forward(x.data(), nullptr, nullptr, Bs, M, M, d, c.scorer_heads, c.scorer_ffn, P,
                  ix.sblock, p, rng);
    grad::layernorm_forward(ensure(z, nd), ensure(zmean, R), ensure(zrstd, R), x.data(), P(ix.snw),
                            P(ix.snb), R, d);
    grad::linear_forward(score.data(), z.data(), P(ix.shw), P(ix.shb), R, d, 1);
  }

  void backward(const ModelConfig& c, const NetIndex& ix, const Params<S>& P, double dloss,
                double p, ScorerLoss loss) {
    const int R = Bs * M;
    zero(dscore, R);
    if (loss == ScorerLoss::rank)
      grad::pairwise_rank_backward(dscore.data(), score.data(), psi.data(), dloss, Bs, M);
    else
      grad::softmax_cross_entropy_backward(dscore.data(), score_probs.data(), target.data(), dloss,
                                           Bs, M);
    if (c.scorer_design == ScorerDesign::residual)
      backward_residual(c, ix, P, p);
    else
      backward_paper(c, ix, P, p);
  }

  void backward_residual(const ModelConfig& c, const NetIndex& ix, const Params<S>& P, double p) {
    const int in = scorer_input_width(c), d = c.scorer_d, R = Bs * M;
    const size_t nd = static_cast<size_t>(R) * d;
    zero(dz, nd);
    grad::linear_backward(dz.data(), P.d(ix.shw), P.d(ix.shb), dscore.data(), z.data(), P(ix.shw),
                          R, d, 1);
    zero(dx, nd);
    grad::layernorm_backward(dx.data(), P.d(ix.snw), P.d(ix.snb), dz.data(), x.data(), zmean.data(),
                             zrstd.data(), P(ix.snw), R, d);
    block.backward(dx.data(), static_cast<S*>(nullptr), P, ix.sblock, p);
    // The rows are data (candidates and the frozen C): parameter gradients only.
    grad::linear_backward(static_cast<S*>(nullptr), P.d(ix.sew), P.d(ix.seb), dx.data(),
                          rows.data(), P(ix.sew), R, in, d);
  }

  void backward_paper(const ModelConfig& c, const NetIndex& ix, const Params<S>& P, double p) {
    const int in = scorer_input_width(c), d = c.scorer_d, R = Bs * M;
    const size_t nd = static_cast<size_t>(R) * d;
    zero(dH, nd);
    grad::linear_backward(dH.data(), P.d(ix.dw), P.d(ix.db), dscore.data(), H.data(), P(ix.dw), R,
                          d, 1);
    ensure(dA, nd);
    std::copy(dH.data(), dH.data() + nd, dA.data());
    zero(dm, nd);
    grad::dropout_backward(dm.data(), dH.data(), keep_mlp, nd, p);
    grad::ffn_backward(dA.data(), P.d(ix.m0w), P.d(ix.m0b), P.d(ix.m2w), P.d(ix.m2b), dm.data(),
                       mlp, A.data(), P(ix.m0w), P(ix.m2w), R, d, c.scorer_ffn, p);
    zero(da, nd);
    grad::linear_backward(da.data(), P.d(ix.ow), P.d(ix.ob), dA.data(), a.data(), P(ix.ow), R, d,
                          d);
    zero(dq, nd);
    zero(dk, nd);
    zero(dv, nd);
    grad::attention_backward(dq.data(), d, dk.data(), d, dv.data(), d, da.data(), d, probs.data(),
                             probs_keep, p, q.data(), d, k.data(), d, v.data(), d, Bs, M, M, d,
                             c.scorer_heads);
    // The rows are data ([τ̂, C] with C frozen): parameter gradients only.
    grad::linear_backward(static_cast<S*>(nullptr), P.d(ix.qw), P.d(ix.qb), dq.data(), rows.data(),
                          P(ix.qw), R, in, d);
    grad::linear_backward(static_cast<S*>(nullptr), P.d(ix.kw), P.d(ix.kb), dk.data(), rows.data(),
                          P(ix.kw), R, in, d);
    grad::linear_backward(static_cast<S*>(nullptr), P.d(ix.vw), P.d(ix.vb), dv.data(), rows.data(),
                          P(ix.vw), R, in, d);
  }
};

// ---------------------------------------------------------------- batch checks

void check_denoiser_batch(const ModelConfig& c, const DenoiserBatch& batch) {
  const size_t B = batch.inputs.size(), n = B * c.T_f * 2;
  if (batch.y0.size() != n || batch.eps.size() != n || batch.eta.size() != B)
    fail("denoiser batch: " + std::to_string(B) + " agents need y0 and eps of B·T_f·2 = " +
         std::to_string(n) + " values and B steps (got " + std::to_string(batch.y0.size()) + ", " +
         std::to_string(batch.eps.size()) + ", " + std::to_string(batch.eta.size()) + ")");
  if (!batch.speed.empty() && batch.speed.size() != B)
    fail("denoiser batch: " + std::to_string(B) + " agents need none or B speed factors (got " +
         std::to_string(batch.speed.size()) + ")");
  for (size_t b = 0; b < B; ++b) {
    if (!batch.speed.empty() && !(batch.speed[b] > 0 && std::isfinite(batch.speed[b])))
      fail("denoiser batch agent " + std::to_string(b) + ": speed factor must be finite and > 0");
    const ModelInput* in = batch.inputs[b];
    // Built only on failure: a string per agent would allocate in every training step.
    const auto who = [b] { return "denoiser batch agent " + std::to_string(b) + ": "; };
    if (!in) fail(who() + "no input");
    if (batch.eta[b] < 1 || batch.eta[b] > c.H)
      fail(who() + "step η = " + std::to_string(batch.eta[b]) + " is outside 1.." +
           std::to_string(c.H));
    if (in->T_p != c.T_p || in->x.rows() != c.T_p || in->x.cols() != 2)
      fail(who() + "history must be T_p = " + std::to_string(c.T_p) + " rows of 2");
    const int64_t nt = static_cast<int64_t>(in->N) * c.T_p;
    if (in->N < 0 || in->nbr_valid.size() != static_cast<size_t>(nt) || in->nbr_disp.rows() != nt ||
        in->nbr_rel.rows() != nt ||
        (nt > 0 && (in->nbr_disp.cols() != 2 || in->nbr_rel.cols() != 2)))
      fail(who() + "neighbour arrays must hold N·T_p = " + std::to_string(nt) + " rows");
    if (c.use_map && (in->L < 0 || in->lane_vec.rows() != in->L || in->lane_rel.rows() != in->L ||
                      (in->L > 0 && (in->lane_vec.cols() != 2 || in->lane_rel.cols() != 2))))
      fail(who() + "lane arrays must hold L = " + std::to_string(in->L) + " rows of 2");
  }
}

void check_scorer_batch(const ModelConfig& c, const ScorerBatch& batch, ScorerLoss loss) {
  const size_t B = batch.B, M = batch.M;
  if (batch.B < 0 || batch.M < 1 || batch.context.size() != B * c.d_context ||
      batch.traj.size() != B * M * c.T_f * 2 || batch.target.size() != B * M)
    fail("scorer batch: B = " + std::to_string(batch.B) + ", M = " + std::to_string(batch.M) +
         " need M ≥ 1, B·d_c context values, B·M·T_f·2 trajectory values and B·M targets");
  if (loss == ScorerLoss::rank && batch.psi.size() != B * M)
    fail("scorer batch: the rank loss needs B·M = " + std::to_string(B * M) + " ψ values (got " +
         std::to_string(batch.psi.size()) + ")");
  if (c.scorer_design == ScorerDesign::residual && batch.history.size() != B * c.T_p * 2)
    fail("scorer batch: the residual scorer needs B·T_p·2 = " + std::to_string(B * c.T_p * 2) +
         " history values (got " + std::to_string(batch.history.size()) + ")");
}

// Slices [first, last) of B for thread t of n: contiguous, in order.
inline int slice_begin(int B, int t, int n) {
  return static_cast<int>(static_cast<int64_t>(B) * t / n);
}

// dst += src, then src = 0 (the two never overlap: restrict lets the loops vectorise).
template <typename S>
void add_and_clear(S* __restrict dst, S* __restrict src, size_t n) {
  // Both were last written by the other thread: lines asked for ahead (prefetch_for_write).
  constexpr size_t kBlock = 64 / sizeof(S), kAhead = 1024 / sizeof(S);
  for (size_t j0 = 0; j0 < n; j0 += kBlock) {
    if (j0 + kAhead < n) {
      prefetch_for_write(dst + j0 + kAhead);
      prefetch_for_write(src + j0 + kAhead);
    }
    const size_t j1 = std::min(n, j0 + kBlock);
    for (size_t j = j0; j < j1; ++j) dst[j] += src[j];
    for (size_t j = j0; j < j1; ++j) src[j] = S(0);
  }
}

// Both graphs: per-thread slices with their own gradient buffers, summed in thread order.
template <typename S, typename Slice>
struct Runner {
  ModelConfig config;
  NetIndex ix;
  int threads;
  std::vector<Slice> slices;
  std::vector<std::vector<std::vector<S>>> thread_grads;
  std::vector<uint64_t> seeds;

  // scorer: whether this graph trains the scorer tensors (stage 2) or all the others
  // (stage 1); a thread's gradient buffers cover only those.
  Runner(const ModelConfig& c, int t, bool scorer) : config(c), ix(c), threads(t) {
    if (t < 1) fail("training graph: thread count must be ≥ 1 (got " + std::to_string(t) + ")");
    slices.resize(t);
    thread_grads.resize(t);
    for (const ParamSpec& s : param_specs(c)) {
      trained.push_back((s.name.rfind("scorer.", 0) == 0) == scorer);
    }
  }

  // Points the runner at a parameter set (and its gradients, or null), checking every tensor's
  // size against the config. Keeps the pointers, so a step allocates nothing.
  template <typename Values>
  void bind(const Values& values, Values* grads, const char* what) {
    const std::vector<size_t>& n = config_sizes();
    bool ok = values.size() == n.size() && (!grads || grads->size() == n.size());
    for (size_t i = 0; ok && i < n.size(); ++i)
      ok = values[i].size() == n[i] && (!grads || (*grads)[i].size() == n[i]);
    if (!ok)
      fail(std::string(what) + ": the parameter set does not match the graph's model config \"" +
           config.name + "\" (tensor count or sizes differ)");
    value_ptrs.resize(n.size());
    grad_ptrs.resize(grads ? n.size() : 0);
    for (size_t i = 0; i < n.size(); ++i) value_ptrs[i] = values[i].data();
    for (size_t i = 0; i < grad_ptrs.size(); ++i) grad_ptrs[i] = (*grads)[i].data();
  }

  // body(slice, b0, b1, params, rng) → partial sum; back(slice, params) does the backward.
  // Gradients go to the bound buffers when bind() was given some. cost (B entries, optional):
  // each agent's expected work, so the contiguous slices carry about equal shares of it rather
  // than equal agent counts (the encoder's work grows with the neighbour count).
  template <typename Body, typename Back>
  double run(int B, bool training, Rng& rng, Body body, Back back,
             const std::vector<double>* cost = nullptr) {
    const bool with_grads = !grad_ptrs.empty();
    const size_t count = value_ptrs.size();
    const int team = std::max(1, std::min(threads, B));
    seeds.resize(team);
    partial.assign(team, 0.0);
    split(B, team, cost);
    for (int t = 0; t < team; ++t) seeds[t] = training ? rng.next_u64() : 0;
    // Thread 0 adds straight into the caller's buffers, the others into their own, which are
    // then added in thread order: with the caller's buffers zeroed (as a training step has
    // them), the same sums as if every slice had its own.
    if (with_grads)
      for (int t = 1; t < team; ++t) {
        thread_grads[t].resize(count);
        for (size_t i = 0; i < count; ++i)
          ensure(thread_grads[t][i], trained[i] ? config_sizes()[i] : 0);
      }
    thread_params.resize(threads);
    for (int t = 0; t < team; ++t) {
      Params<S>& P = thread_params[t];
      P.v.assign(value_ptrs.begin(), value_ptrs.end());
      P.g.resize(with_grads ? count : 0);
      for (size_t i = 0; i < P.g.size(); ++i)
        P.g[i] = !trained[i] ? nullptr : t == 0 ? grad_ptrs[i] : thread_grads[t][i].data();
    }
#pragma omp parallel num_threads(team)
    {
      // Eigen must not open its own team inside ours (a one-thread region is not "parallel"
      // to it): one Eigen thread per worker.
      omp_set_num_threads(1);
      grad::set_gemm_bf16(gemm_bf16);
      const int t = omp_get_thread_num();
      // Threads 1… add into buffers that are zero here: new ones are, and the reduction below
      // zeroes what it reads (an exception cannot leave this region half done: it would end the
      // program).
      Rng local(seeds[t]);
      const int b0 = bounds[t], b1 = bounds[t + 1];
      slices[t].Bs = 0;  // an empty slice must not leave a stale size behind
      if (b1 > b0) {
        partial[t] = body(slices[t], b0, b1, thread_params[t], training ? &local : nullptr);
        if (with_grads) back(slices[t], thread_params[t]);
      }
      if (with_grads && team > 1) {
        // Each thread reduces one fixed share of every tensor, adding the slices' gradients in
        // thread order: per element the same sums as one serial loop, for any team.
#pragma omp barrier
        for (size_t i = 0; i < count; ++i) {
          const size_t n = thread_grads[1][i].size(), j0 = n * t / team, j1 = n * (t + 1) / team;
          S* dst = grad_ptrs[i];
          for (int s = 1; s < team; ++s)
            add_and_clear(dst + j0, thread_grads[s][i].data() + j0, j1 - j0);
        }
      }
      grad::set_gemm_bf16(false);  // the ops called outside a graph stay fp32
    }
    double total = 0;
    for (double v : partial) total += v;
    return total;
  }

  // bounds[t] … bounds[t + 1] − 1: thread t's agents. Without costs, equal counts; with them,
  // each boundary where the running cost comes closest to its share (a function of the batch
  // and the team only, so a resumed run splits as the uninterrupted one did).
  void split(int B, int team, const std::vector<double>* cost) {
    bounds.assign(team + 1, B);
    for (int t = 0; t < team; ++t) bounds[t] = slice_begin(B, t, team);
    if (!cost || team == 1) return;
    double total = 0;
    for (int b = 0; b < B; ++b) total += (*cost)[b];
    double run_cost = 0;
    int b = 0;
    for (int t = 1; t < team; ++t) {
      const double target = total * t / team;
      while (b < B && run_cost + (*cost)[b] <= target) run_cost += (*cost)[b++];
      if (b < B && target - run_cost > run_cost + (*cost)[b] - target) run_cost += (*cost)[b++];
      bounds[t] = std::max(b, bounds[t - 1]);
    }
  }

  bool gemm_bf16 = false;  // every GEMM of the graph in bf16 (the graph's Precision)
  std::vector<int> bounds;
  std::vector<const S*> value_ptrs;
  std::vector<S*> grad_ptrs;
  std::vector<Params<S>> thread_params;
  std::vector<bool> trained;  // by spec index
  std::vector<double> partial;

  const std::vector<size_t>& config_sizes() {
    if (sizes.empty())
      for (const ParamSpec& s : param_specs(config)) {
        size_t n = 1;
        for (int64_t d : s.shape) n *= static_cast<size_t>(d);
        sizes.push_back(n);
      }
    return sizes;
  }
  std::vector<size_t> sizes;
};

template <typename S>
std::vector<S> pe_table(const ModelConfig& c) {
  const int T = c.T_f, D = c.d_model;
  std::vector<S> pe(static_cast<size_t>(T) * D, S(0));
  for (int p = 0; p < T; ++p)
    for (int i = 0; 2 * i < D; ++i) {
      const double freq = std::pow(10000.0, -2.0 * i / D);
      pe[static_cast<size_t>(p) * D + 2 * i] = static_cast<S>(std::sin(p * freq));
      if (2 * i + 1 < D)
        pe[static_cast<size_t>(p) * D + 2 * i + 1] = static_cast<S>(std::cos(p * freq));
    }
  return pe;
}

template <typename S>
struct DenoiserEngine {
  Runner<S, DenoiserSlice<S>> runner;
  Schedule schedule;
  std::vector<S> pe;
  std::vector<float> eps_hat, context;
  std::vector<double> cost;

  DenoiserEngine(const ModelConfig& c, int threads)
      : runner(c, threads, false),
        schedule(Schedule::linear(c.H, c.beta_1, c.beta_H)),
        pe(pe_table<S>(c)) {}

  // Parameters must be bound (runner.bind) first.
  double run(const DenoiserBatch& batch, bool training, Rng& rng) {
    const ModelConfig& c = runner.config;
    check_denoiser_batch(c, batch);
    const int B = static_cast<int>(batch.inputs.size());
    if (B == 0) return 0;
    const double n = static_cast<double>(B) * c.T_f * 2, p = training ? c.dropout : 0.0;
    // Work per agent: the denoiser and the temporal encoder are fixed, the neighbour part grows
    // with the valid neighbour steps (the rows the attention keys come from).
    cost.resize(B);
    for (int b = 0; b < B; ++b) cost[b] = stage1_forward_flops(c, *batch.inputs[b]);
    const double sq = runner.run(
        B, training, rng,
        [&](DenoiserSlice<S>& s, int b0, int b1, const Params<S>& P, Rng* r) {
          return s.forward(c, runner.ix, P, schedule, pe, batch, b0, b1, p, r);
        },
        [&](DenoiserSlice<S>& s, const Params<S>& P) { s.backward(c, runner.ix, P, 1.0 / n, p); },
        &cost);
    eps_hat.resize(static_cast<size_t>(B) * c.T_f * 2);
    context.resize(static_cast<size_t>(B) * c.d_context);
    size_t e = 0, k = 0;
    for (const auto& s : runner.slices) {
      if (e >= eps_hat.size()) break;
      const size_t ne = static_cast<size_t>(s.Bs) * c.T_f * 2,
                   nc = static_cast<size_t>(s.Bs) * c.d_context;
      for (size_t i = 0; i < ne; ++i) eps_hat[e + i] = static_cast<float>(s.eps_hat[i]);
      for (size_t i = 0; i < nc; ++i) context[k + i] = static_cast<float>(s.C[i]);
      e += ne, k += nc;
    }
    return sq / n;
  }
};

template <typename S>
struct ScorerEngine {
  Runner<S, ScorerSlice<S>> runner;
  ScorerLoss loss;
  std::vector<float> scores;

  ScorerEngine(const ModelConfig& c, int threads, ScorerLoss l = ScorerLoss::ce)
      : runner(c, threads, true), loss(l) {}

  double run(const ScorerBatch& batch, bool training, Rng& rng) {
    const ModelConfig& c = runner.config;
    check_scorer_batch(c, batch, loss);
    const int B = batch.B;
    if (B == 0) return 0;
    const double p = training ? c.dropout : 0.0;
    const double ce = runner.run(
        B, training, rng,
        [&](ScorerSlice<S>& s, int b0, int b1, const Params<S>& P, Rng* r) {
          return s.forward(c, runner.ix, P, batch, b0, b1, p, r, loss);
        },
        [&](ScorerSlice<S>& s, const Params<S>& P) {
          s.backward(c, runner.ix, P, 1.0 / B, p, loss);
        });
    scores.resize(static_cast<size_t>(B) * batch.M);
    size_t o = 0;
    for (const auto& s : runner.slices) {
      if (o >= scores.size()) break;
      for (size_t i = 0; i < static_cast<size_t>(s.Bs) * s.M; ++i)
        scores[o + i] = static_cast<float>(s.score[i]);
      o += static_cast<size_t>(s.Bs) * s.M;
    }
    return ce / B;
  }
};

}  // namespace

// ---------------------------------------------------------------- public graphs

struct DenoiserTrainGraph::Impl : DenoiserEngine<float> {
  using DenoiserEngine<float>::DenoiserEngine;
};

double stage1_forward_flops(const ModelConfig& c, const ModelInput& in) {
  const double dc = c.d_context, h = c.enc_heads;
  size_t steps = 0;
  for (uint8_t v : in.nbr_valid) steps += v != 0;
  // A key row: its embedding (two 2 → d_c inputs, d_c → d_c) and, per head, its score u·x and
  // its share of ē = Σ w·x; a query: u = W_kᵀ q and W_v ē on top of DiceModel's query side.
  const double per_key = 2 * (4 * dc + dc * dc + 2 * h * dc), per_query = 2 * 2 * dc * dc;
  double flops = encoder_flops(c, 0, 0) + denoiser_flops(c, 1) + c.T_p * per_query +
                 per_key * static_cast<double>(steps);
  if (c.enc_temporal_layers > 0) {
    // The last temporal layer has one query, the cls token, and T_p + 1 keys: its projections,
    // FFN and out_proj for one row, u and W_v ē, and per key its scores and share of ē.
    const double Tt = c.T_p + 1, F = c.enc_ffn;
    const double full = 2 * (Tt * (4 * dc * dc + 2 * dc * F) + 2 * Tt * Tt * dc);
    flops += 2 * (2 * dc * dc + 2 * dc * F + 2 * dc * dc + Tt * 2 * h * dc) - full;
  }
  if (c.use_map)  // the lane layer without its key rows' K/V projections and attention terms
    flops += encoder_flops(c, 0, in.L) - encoder_flops(c, 0, 0) -
             2 * in.L * (2 * dc * dc + 2 * dc) + in.L * 2 * (2 * h * dc) + per_query;
  return flops;
}

namespace {
// Whether a graph's GEMMs run in bf16; asking for it where the CPU cannot is the caller's error
// (dice train resolves --precision with effective_precision first).
bool graph_gemm_bf16(Precision precision, const char* what) {
  if (precision == Precision::fp32) return false;
  if (!bf16_available())
    fail(std::string(what) + ": bf16 GEMMs asked for, but " +
         (cpu_has_avx512_bf16() ? "BF16 is switched off (DICE_DISABLE_BF16)"
                                : "this CPU lacks AVX512-BF16 (vdpbf16ps)") +
         "; ask for fp32 (dice train falls back to it with a note)");
  return true;
}
}  // namespace

DenoiserTrainGraph::DenoiserTrainGraph(const ModelConfig& config, int threads,
                                       Precision gemm_precision)
    : impl_(std::make_unique<Impl>(config, threads)) {
  impl_->runner.gemm_bf16 = graph_gemm_bf16(gemm_precision, "stage-1 graph");
}
DenoiserTrainGraph::~DenoiserTrainGraph() = default;

double DenoiserTrainGraph::forward_backward(ParamSet& params, const DenoiserBatch& batch,
                                            bool training, Rng& rng) {
  impl_->runner.bind(params.values, &params.grads, "stage-1 graph");
  return impl_->run(batch, training, rng);
}

double DenoiserTrainGraph::forward(const ParamSet& params, const DenoiserBatch& batch) {
  impl_->runner.bind(params.values, static_cast<std::vector<std::vector<float>>*>(nullptr),
                     "stage-1 graph");
  Rng unused(0);
  // The validation loss is the model's as inference (fp32) runs it, whatever trains it.
  const bool bf16 = impl_->runner.gemm_bf16;
  impl_->runner.gemm_bf16 = false;
  const double loss = impl_->run(batch, false, unused);
  impl_->runner.gemm_bf16 = bf16;
  return loss;
}

const std::vector<float>& DenoiserTrainGraph::last_eps_hat() const { return impl_->eps_hat; }
const std::vector<float>& DenoiserTrainGraph::last_context() const { return impl_->context; }

struct ScorerTrainGraph::Impl : ScorerEngine<float> {
  using ScorerEngine<float>::ScorerEngine;
};

ScorerTrainGraph::ScorerTrainGraph(const ModelConfig& config, int threads, ScorerLoss loss)
    : impl_(std::make_unique<Impl>(config, threads, loss)) {}
ScorerTrainGraph::~ScorerTrainGraph() = default;

double ScorerTrainGraph::forward_backward(ParamSet& params, const ScorerBatch& batch, bool training,
                                          Rng& rng) {
  impl_->runner.bind(params.values, &params.grads, "stage-2 graph");
  return impl_->run(batch, training, rng);
}

double ScorerTrainGraph::forward(const ParamSet& params, const ScorerBatch& batch) {
  impl_->runner.bind(params.values, static_cast<std::vector<std::vector<float>>*>(nullptr),
                     "stage-2 graph");
  Rng unused(0);
  return impl_->run(batch, false, unused);
}

const std::vector<float>& ScorerTrainGraph::last_scores() const { return impl_->scores; }

// ---------------------------------------------------------------- double twins

namespace {
template <typename Engine, typename Batch, typename... Extra>
double run_f64(const ModelConfig& config, const std::vector<std::vector<double>>& values,
               const Batch& batch, std::vector<std::vector<double>>* grads, const Rng* dropout_rng,
               Extra... extra) {
  Engine engine(config, 1, extra...);
  engine.runner.bind(values, grads, "double-precision graph");
  Rng rng = dropout_rng ? *dropout_rng : Rng(0);  // a copy: the same masks on every call
  return engine.run(batch, dropout_rng != nullptr, rng);
}
}  // namespace

double denoiser_loss_f64(const ModelConfig& config, const std::vector<std::vector<double>>& values,
                         const DenoiserBatch& batch, std::vector<std::vector<double>>* grads,
                         const Rng* dropout_rng) {
  return run_f64<DenoiserEngine<double>>(config, values, batch, grads, dropout_rng);
}

double scorer_loss_f64(const ModelConfig& config, const std::vector<std::vector<double>>& values,
                       const ScorerBatch& batch, std::vector<std::vector<double>>* grads,
                       const Rng* dropout_rng, ScorerLoss loss) {
  return run_f64<ScorerEngine<double>>(config, values, batch, grads, dropout_rng, loss);
}

// ---------------------------------------------------------------- scorer target

const char* scorer_loss_name(ScorerLoss l) { return l == ScorerLoss::rank ? "rank" : "ce"; }

ScorerLoss parse_scorer_loss(const std::string& name) {
  if (name == "ce") return ScorerLoss::ce;
  if (name == "rank") return ScorerLoss::rank;
  fail("--scorer-loss: expected ce or rank, got '" + printable(name, 40) + "'");
}

std::vector<float> scorer_target(const float* traj, int M, int T, const float* truth, double lambda,
                                 double tau) {
  if (M < 1) fail("scorer_target: needs at least one candidate");
  if (!(tau > 0)) fail("scorer_target: temperature τ must be > 0");
  std::vector<double> logit(M);
  for (int j = 0; j < M; ++j)
    logit[j] = -psi(traj + static_cast<size_t>(j) * T * 2, truth, T, lambda) / tau;
  const double mx = *std::max_element(logit.begin(), logit.end());
  double sum = 0;
  for (double& l : logit) sum += (l = std::exp(l - mx));
  std::vector<float> out(M);
  for (int j = 0; j < M; ++j) out[j] = static_cast<float>(logit[j] / sum);
  return out;
}

}  // namespace dice
