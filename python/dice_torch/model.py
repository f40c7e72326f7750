"""The DICE network as torch.nn modules (docs/model.md; C++: core/model/model.cpp).

Module paths are the dice tensor names, so `state_dict()` is the weights file: `encoder.*`,
`denoiser.*`, `scorer.*` with the same shapes. Batched: the encoder takes B agents (neighbours
and lanes padded, with masks), the denoiser B rows of T_f tokens each with its own context.
"""
import math

import torch
from torch import nn
import torch.nn.functional as F

from .config import SCORER_DENSITY_BANDWIDTHS, ModelConfig

LAYERNORM_EPS = 1e-5


def masked_attention(q, k, v, heads, key_mask=None, dropout=0.0, training=False):
    """softmax(q kᵀ/√d_h) v per head. q [G, Tq, d], k/v [G, Tk, d], key_mask [G, Tk] bool.

    A query whose keys are all masked (or Tk = 0) gets output 0, as the C++ does (PyTorch's own
    MHA would give NaN there).
    """
    G, Tq, d = q.shape
    Tk = k.shape[1]
    dh = d // heads
    if Tk == 0:
        # Output 0, but still a function of q, k and v: DDP wants a gradient (zero) for every
        # parameter even when a whole batch has no neighbour or lane.
        return q * 0.0 + (k.sum() + v.sum()) * 0.0
    qh = q.reshape(G, Tq, heads, dh).transpose(1, 2)
    kh = k.reshape(G, Tk, heads, dh).transpose(1, 2)
    vh = v.reshape(G, Tk, heads, dh).transpose(1, 2)
    scores = qh @ kh.transpose(-1, -2) / math.sqrt(dh)
    if key_mask is not None:
        any_valid = key_mask.any(dim=1)
        # A fully masked group attends to everything, then is zeroed: no NaN in the backward.
        usable = key_mask | ~any_valid[:, None]
        scores = scores.masked_fill(~usable[:, None, None, :], float("-inf"))
        probs = torch.softmax(scores, dim=-1) * any_valid[:, None, None, None].to(scores.dtype)
    else:
        probs = torch.softmax(scores, dim=-1)
    probs = F.dropout(probs, dropout, training)
    return (probs @ vh).transpose(1, 2).reshape(G, Tq, d)


class PackedAttention(nn.Module):
    """nn.MultiheadAttention's tensors (in_proj_weight rows q, k, v; out_proj) with key masks."""

    def __init__(self, d, heads, dropout):
        super().__init__()
        self.heads, self.dropout = heads, dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * d, d))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * d))
        self.out_proj = nn.Linear(d, d)

    def forward(self, query, keys, key_mask=None):
        d = query.shape[-1]
        w, b = self.in_proj_weight, self.in_proj_bias
        q = F.linear(query, w[:d], b[:d])
        k = F.linear(keys, w[d:2 * d], b[d:2 * d])
        v = F.linear(keys, w[2 * d:], b[2 * d:])
        a = masked_attention(q, k, v, self.heads, key_mask, self.dropout, self.training)
        return self.out_proj(a)


class PreLNBlock(nn.Module):
    """x + MHA(LN1 x, keys); x + FFN(LN2 x). Self-attention when keys is None (keys = LN1 x)."""

    def __init__(self, d, heads, ffn, dropout, attn_name):
        super().__init__()
        self.attn_name = attn_name
        self.norm1 = nn.LayerNorm(d, eps=LAYERNORM_EPS)
        self.add_module(attn_name, PackedAttention(d, heads, dropout))
        self.norm2 = nn.LayerNorm(d, eps=LAYERNORM_EPS)
        self.linear1 = nn.Linear(d, ffn)
        self.linear2 = nn.Linear(ffn, d)
        self.drop = nn.Dropout(dropout)

    def forward(self, x, keys=None, key_mask=None):
        h = self.norm1(x)
        attn = getattr(self, self.attn_name)
        x = x + self.drop(attn(h, h if keys is None else keys, key_mask))
        h = self.norm2(x)
        return x + self.drop(self.linear2(self.drop(F.relu(self.linear1(h)))))


class TwoInputEmbed(nn.Module):
    """LN(Lin(ReLU(LN(Lin_a(a) + Lin_b(b))))) with tensors `{a}`, `{b}`, `out.{0,2,3}`."""

    def __init__(self, dc, a_name, b_name):
        super().__init__()
        self.a_name, self.b_name = a_name, b_name
        self.add_module(a_name, nn.Linear(2, dc))
        self.add_module(b_name, nn.Linear(2, dc))
        self.out = nn.Sequential(nn.LayerNorm(dc, eps=LAYERNORM_EPS), nn.ReLU(), nn.Linear(dc, dc),
                                 nn.LayerNorm(dc, eps=LAYERNORM_EPS))

    def forward(self, a, b):
        return self.out(getattr(self, self.a_name)(a) + getattr(self, self.b_name)(b))


class TemporalStack(nn.Module):
    def __init__(self, n, dc, heads, ffn, dropout):
        super().__init__()
        self.layers = nn.ModuleList(PreLNBlock(dc, heads, ffn, dropout, "self_attn")
                                    for _ in range(n))


class Encoder(nn.Module):
    """HiVT-style f_ξ: one agent's history, neighbours (and lanes) → context C (d_c)."""

    def __init__(self, c: ModelConfig):
        super().__init__()
        dc, self.config = c.d_context, c
        self.center_embed = nn.Sequential(nn.Linear(2, dc), nn.LayerNorm(dc, eps=LAYERNORM_EPS),
                                          nn.ReLU(), nn.Linear(dc, dc),
                                          nn.LayerNorm(dc, eps=LAYERNORM_EPS))
        self.nbr_embed = TwoInputEmbed(dc, "disp", "rel")
        self.aa = PreLNBlock(dc, c.enc_heads, c.enc_ffn, c.dropout, "attn")
        self.cls_token = nn.Parameter(torch.zeros(1, dc))
        self.temporal_pos = nn.Parameter(torch.zeros(c.T_p + 1, dc))
        self.temporal = TemporalStack(c.enc_temporal_layers, dc, c.enc_heads, c.enc_ffn, c.dropout)
        self.temporal_norm = nn.LayerNorm(dc, eps=LAYERNORM_EPS)
        if c.use_map:
            self.lane_embed = TwoInputEmbed(dc, "vec", "rel")
            self.al = PreLNBlock(dc, c.enc_heads, c.enc_ffn, c.dropout, "attn")

    def forward(self, batch):
        """batch: dict of float32 tensors already divided by data_scale (see data.collate):
        x [B, T_p, 2], nbr_disp / nbr_rel [B, N, T_p, 2], nbr_valid [B, N, T_p] bool,
        lane_vec / lane_rel [B, L, 2], lane_valid [B, L] bool. Returns C [B, d_c]."""
        x = batch["x"]
        B, Tp, _ = x.shape
        dc = self.config.d_context
        c = self.center_embed(x)                                     # [B, Tp, dc]
        nd, nr, valid = batch["nbr_disp"], batch["nbr_rel"], batch["nbr_valid"]
        N = nd.shape[1]
        e = self.nbr_embed(nd, nr)                                   # [B, N, Tp, dc]
        keys = e.permute(0, 2, 1, 3).reshape(B * Tp, N, dc)          # one key group per step
        mask = valid.permute(0, 2, 1).reshape(B * Tp, N)
        c = self.aa(c.reshape(B * Tp, 1, dc), keys, mask).reshape(B, Tp, dc)
        tokens = torch.cat([c, self.cls_token.expand(B, 1, dc)], dim=1) + self.temporal_pos
        for layer in self.temporal.layers:
            tokens = layer(tokens)
        ctx = self.temporal_norm(tokens[:, Tp])                      # [B, dc]
        if self.config.use_map:
            lanes = self.lane_embed(batch["lane_vec"], batch["lane_rel"])   # [B, L, dc]
            ctx = self.al(ctx[:, None, :], lanes, batch["lane_valid"])[:, 0]
        return ctx


class ConcatSquashLinear(nn.Module):
    """MID's CSL: (x Wᵀ + b) ⊙ σ(ctx Gᵀ + g) + ctx B_hᵀ."""

    def __init__(self, d_in, d_out, d_ctx):
        super().__init__()
        self._layer = nn.Linear(d_in, d_out)
        self._hyper_gate = nn.Linear(d_ctx, d_out)
        self._hyper_bias = nn.Linear(d_ctx, d_out, bias=False)

    def forward(self, x, ctx):
        """x [B, T, d_in], ctx [B, d_ctx]."""
        gate = torch.sigmoid(self._hyper_gate(ctx))[:, None, :]
        shift = self._hyper_bias(ctx)[:, None, :]
        return self._layer(x) * gate + shift


def sinusoidal_pe(T, D):
    """The Vaswani table in double, then float (as core/model/nn.cpp sinusoidal_pe)."""
    pe = torch.zeros(T, D, dtype=torch.float64)
    p = torch.arange(T, dtype=torch.float64)[:, None]
    i = torch.arange(0, (D + 1) // 2, dtype=torch.float64)
    freq = torch.pow(torch.tensor(10000.0, dtype=torch.float64), -2.0 * i / D)
    pe[:, 0::2] = torch.sin(p * freq)
    pe[:, 1::2] = torch.cos(p * freq[: D // 2])
    return pe.float()


class DenoiserTransformer(nn.Module):
    def __init__(self, c: ModelConfig):
        super().__init__()
        self.layers = nn.ModuleList(
            nn.TransformerEncoderLayer(c.d_model, c.heads, c.ffn, c.dropout, activation="relu",
                                       layer_norm_eps=LAYERNORM_EPS, batch_first=True,
                                       norm_first=False)
            for _ in range(c.layers))


class Denoiser(nn.Module):
    """MID TransformerConcatLinear ε_θ(y_η, η, C)."""

    def __init__(self, c: ModelConfig):
        super().__init__()
        self.config = c
        ctx = 3 + c.d_context
        w0, w1 = c.head_widths
        self.concat1 = ConcatSquashLinear(2, c.d_model, ctx)
        self.transformer = DenoiserTransformer(c)
        self.concat3 = ConcatSquashLinear(c.d_model, w0, ctx)
        self.concat4 = ConcatSquashLinear(w0, w1, ctx)
        self.linear = ConcatSquashLinear(w1, 2, ctx)
        self.register_buffer("pe", sinusoidal_pe(c.T_f, c.d_model), persistent=False)
        self.pe_dropout = nn.Dropout(c.dropout)

    def time_context(self, eta, context):
        """[β_η, sin β_η, cos β_η, C]: β in double, then float. eta [B] long, context [B, d_c]."""
        beta = schedule_beta(self.config, eta.to(torch.float64))
        t = torch.stack([beta, torch.sin(beta), torch.cos(beta)], dim=1).to(context.dtype)
        return torch.cat([t, context], dim=1)

    def forward(self, y, eta, context):
        """y [B, T_f, 2] model units, eta [B] (1..H), context [B, d_c] → ε̂ [B, T_f, 2]."""
        ctx = self.time_context(eta, context)
        h = self.pe_dropout(self.concat1(y, ctx) + self.pe)
        for layer in self.transformer.layers:
            h = layer(h)
        # No activation between the heads (as MID).
        return self.linear(self.concat4(self.concat3(h, ctx), ctx), ctx)


def schedule_beta(c: ModelConfig, eta):
    if c.H == 1:
        return torch.full_like(eta, c.beta_1)
    return c.beta_1 + (c.beta_H - c.beta_1) * (eta - 1) / (c.H - 1)


# ---- scorers: one class per architecture, chosen from the config by `scorer_architecture`.

def scorer_input_rows(c: ModelConfig, traj, context, history=None):
    """The scorer's rows per candidate, in float as the C++ `scorer_input_rows`. Paper:
    [τ̂_j/scale, (τ̂_j − mean τ̂)/scale if scorer_offsets, C]. Residual: [τ̂_j, τ̂_j − mean τ̂,
    τ̂_j − CV] / scale, the set scalars (mean ADE and endpoint distance to the others, endpoint
    densities), the CV scalars (ADE, FDE to CV, CV travel), C. traj [B, M, T_f, 2] metres,
    context [B, d_c], history [B, T_p, 2] displacements (metres; residual only) → [B, M, width]."""
    B, M = traj.shape[:2]
    T = c.T_f
    flat = traj.reshape(B, M, -1)
    inv = torch.tensor(1.0 / c.scorer_scale, dtype=torch.float32).to(flat.dtype)
    residual = c.scorer_design == "residual"
    parts = [flat * inv]
    if c.scorer_offsets or residual:
        # Sum in candidate order then divide by M in float: the C++ rounding.
        mean = flat.sum(dim=1, keepdim=True) / float(M)
        parts.append((flat - mean) * inv)
    if residual:
        if history is None:
            raise ValueError("the residual scorer reads the agent's history (constant-velocity "
                             "features); none was given")
        v = history[:, -1, :].to(flat.dtype)                                # [B, 2]
        steps = torch.arange(1, T + 1, dtype=flat.dtype, device=flat.device)
        cv = steps[None, :, None] * v[:, None, :]                          # [B, T, 2]
        to_cv = traj - cv[:, None]
        parts.append(to_cv.reshape(B, M, -1) * inv)
        d = torch.sqrt(((traj[:, :, None] - traj[:, None, :]) ** 2).sum(-1))  # [B, M, M, T]
        self_pair = torch.eye(M, dtype=torch.bool, device=flat.device)
        others = 1.0 / (M - 1) if M > 1 else 0.0
        ade = (d.sum(-1) / float(T)).masked_fill(self_pair, 0.0)
        end = d[..., -1]
        scalars = [ade.sum(-1) * others * inv, end.masked_fill(self_pair, 0.0).sum(-1) * others * inv]
        for b in SCORER_DENSITY_BANDWIDTHS:
            h = torch.tensor(b * c.scorer_scale, dtype=torch.float32).to(flat.dtype)
            k = torch.exp(-0.5 * (end * end) / (h * h)).masked_fill(self_pair, 0.0)
            scalars.append(k.sum(-1) * others)
        dcv = torch.sqrt((to_cv ** 2).sum(-1))                             # [B, M, T]
        scalars.append(dcv.sum(-1) / float(T) * inv)
        scalars.append(dcv[..., -1] * inv)
        travel = torch.sqrt((v ** 2).sum(-1)) * float(T) * inv             # [B]
        scalars.append(travel[:, None].expand(B, M))
        parts.append(torch.stack(scalars, dim=-1))
    parts.append(context[:, None, :].expand(B, M, context.shape[-1]))
    return torch.cat(parts, dim=-1)


class AttentionScorerAttn(nn.Module):
    def __init__(self, d_in, d, heads, dropout):
        super().__init__()
        self.heads, self.dropout = heads, dropout
        self.q_proj, self.k_proj, self.v_proj = (nn.Linear(d_in, d) for _ in range(3))
        self.out_proj = nn.Linear(d, d)

    def forward(self, s):
        a = masked_attention(self.q_proj(s), self.k_proj(s), self.v_proj(s), self.heads,
                             None, self.dropout, self.training)
        return self.out_proj(a)


class AttentionScorer(nn.Module):
    """The paper's g_φ (eq. 6–9): attention over the M candidate rows, residual MLP, W_down."""

    architecture = "attention"

    def __init__(self, c: ModelConfig):
        super().__init__()
        self.config = c
        self.attn = AttentionScorerAttn(c.scorer_input_width(), c.scorer_d, c.scorer_heads,
                                        c.dropout)
        self.mlp = nn.Sequential(nn.Linear(c.scorer_d, c.scorer_ffn), nn.ReLU(),
                                 nn.Linear(c.scorer_ffn, c.scorer_d))
        self.down = nn.Linear(c.scorer_d, 1)
        self.drop = nn.Dropout(c.dropout)

    def forward(self, traj, context, history=None):
        """traj [B, M, T_f, 2] agent-frame positions (metres) → raw scores [B, M]. The paper's
        scorer reads no history."""
        a = self.attn(scorer_input_rows(self.config, traj, context))
        # Dropout inside the MLP and on its output; A itself is the residual (C++ train graph).
        h = a + self.drop(self.mlp[2](self.drop(self.mlp[1](self.mlp[0](a)))))
        return self.down(h)[..., 0]


class ResidualScorer(nn.Module):
    """The residual scorer (docs/model.md): embed each row, one pre-LN transformer block over the
    M rows, LayerNorm, a linear head. Each row reaches its score through the residual path."""

    architecture = "residual"

    def __init__(self, c: ModelConfig):
        super().__init__()
        self.config = c
        self.embed = nn.Linear(c.scorer_input_width(), c.scorer_d)
        self.block = PreLNBlock(c.scorer_d, c.scorer_heads, c.scorer_ffn, c.dropout, "attn")
        self.norm = nn.LayerNorm(c.scorer_d, eps=LAYERNORM_EPS)
        self.head = nn.Linear(c.scorer_d, 1)

    def forward(self, traj, context, history=None):
        """traj [B, M, T_f, 2] metres, context [B, d_c], history [B, T_p, 2] → scores [B, M]."""
        x = self.embed(scorer_input_rows(self.config, traj, context, history))
        return self.head(self.norm(self.block(x)))[..., 0]


SCORER_ARCHITECTURES = {AttentionScorer.architecture: AttentionScorer,
                        ResidualScorer.architecture: ResidualScorer}


def scorer_architecture(c: ModelConfig):
    """Which scorer class a config asks for: `scorer_design` "paper" is the attention scorer of
    eq. 9 (`scorer_offsets` only widens its rows), "residual" the residual one."""
    return ResidualScorer.architecture if c.scorer_design == "residual" else \
        AttentionScorer.architecture


class DiceNet(nn.Module):
    def __init__(self, c: ModelConfig):
        super().__init__()
        self.config = c
        self.encoder = Encoder(c)
        self.denoiser = Denoiser(c)
        self.scorer = SCORER_ARCHITECTURES[scorer_architecture(c)](c)
