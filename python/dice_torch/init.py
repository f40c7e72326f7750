"""Random initialisation identical to `DiceModel::random` (core/model/model.cpp): xavier-uniform on
every weight matrix (bound √(6/(out+in))), zero biases, LayerNorm 1/0, learned tokens N(0, 0.02),
values drawn in tensor order from one `dice::Rng(seed)`. So `dice model init --seed N` and
`init_like_dice(net, N)` give the same bytes."""
import math

import numpy as np
import torch
from torch import nn

from .diffusion import GOLDEN, MASK64, _splitmix64_np

LEARNED_TOKENS = ("encoder.cls_token", "encoder.temporal_pos")


def spec_order(net):
    """Parameter names in the C++ `param_specs` order: module order, except that the encoder's
    learned tokens come after the agent–agent block (they are direct parameters of the encoder,
    which torch lists before its submodules)."""
    names = [n for n, _ in net.named_parameters()]
    rest = [n for n in names if n not in LEARNED_TOKENS]
    cut = max(i for i, n in enumerate(rest) if n.startswith("encoder.aa.")) + 1
    return rest[:cut] + [n for n in LEARNED_TOKENS if n in names] + rest[cut:]


def init_kinds(net):
    """[(name, kind)] in the C++ param_specs order (the modules register in that order)."""
    norms = set()
    for mod_name, mod in net.named_modules():
        if isinstance(mod, nn.LayerNorm):
            norms.add(mod_name + ".weight")
    out = []
    for name in spec_order(net):
        p = dict(net.named_parameters())[name]
        if name in LEARNED_TOKENS:
            kind = "normal002"
        elif name in norms:
            kind = "ones"
        elif p.dim() == 2:
            kind = "xavier"
        else:
            kind = "zeros"
        out.append((name, kind))
    return out


def _uniforms(seed, first, n):
    """Outputs first+1 … first+n of Rng(seed).uniform()."""
    k = np.arange(first + 1, first + n + 1, dtype=np.uint64)
    with np.errstate(over="ignore"):
        states = np.uint64(seed & MASK64) + np.uint64(GOLDEN) * k
        h = _splitmix64_np(states)
    return ((h >> np.uint64(11)).astype(np.float64) + 0.5) * (1.0 / 9007199254740992.0)


@torch.no_grad()
def init_like_dice(net, seed):
    params = dict(net.named_parameters())
    drawn = 0
    for name, kind in init_kinds(net):
        p = params[name]
        n = p.numel()
        if kind == "zeros":
            values = np.zeros(n, np.float32)
        elif kind == "ones":
            values = np.ones(n, np.float32)
        elif kind == "xavier":
            bound = math.sqrt(6.0 / float(p.shape[0] + p.shape[1]))
            values = ((2 * _uniforms(seed, drawn, n) - 1) * bound).astype(np.float32)
            drawn += n
        else:
            u = _uniforms(seed, drawn, 2 * n)
            drawn += 2 * n
            u1, u2 = u[0::2], u[1::2]
            values = np.array([0.02 * (math.sqrt(-2.0 * math.log(a)) * math.cos(6.283185307179586 * b))
                               for a, b in zip(u1, u2)], dtype=np.float32)
        p.copy_(torch.from_numpy(values.reshape(tuple(p.shape))))
    return net


def decays(net):
    """Names whose values AdamW decays: the xavier-initialised matrices only (not biases,
    LayerNorms or learned tokens), as core/train/train_graph.cpp."""
    return {name for name, kind in init_kinds(net) if kind == "xavier"}
