"""Per-agent metrics (core/sampling/metrics.cpp), in double on float positions."""
import math

import numpy as np


def point_errors(pred, gt):
    pred, gt = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    return np.hypot(pred[..., 0] - gt[..., 0], pred[..., 1] - gt[..., 1])


def _average_ranks(v):
    order = sorted(range(len(v)), key=lambda i: v[i])
    rank = [0.0] * len(v)
    i = 0
    while i < len(v):
        j = i
        while j + 1 < len(v) and v[order[j + 1]] == v[order[i]]:
            j += 1
        for k in range(i, j + 1):
            rank[order[k]] = 0.5 * (i + j) + 1.0
        i = j + 1
    return rank


def spearman(a, b):
    n = len(a)
    if n < 2 or any(math.isnan(x) for x in a) or any(math.isnan(x) for x in b):
        return math.nan
    ra, rb = _average_ranks(list(a)), _average_ranks(list(b))
    mean = 0.5 * (n + 1)
    sab = saa = sbb = 0.0
    for x, y in zip(ra, rb):
        sab += (x - mean) * (y - mean)
        saa += (x - mean) ** 2
        sbb += (y - mean) ** 2
    return math.nan if saa == 0 or sbb == 0 else sab / math.sqrt(saa * sbb)


def agent_metrics(traj, gt, kept, scores, lam, miss_threshold=2.0):
    """traj [M, T, 2] float agent-frame positions, gt [T, 2]. minADE and minFDE over the kept are
    minimised independently (they may come from different candidates); so are oracle_ade and
    oracle_fde over all M; oracle_index is argmin ψ."""
    err = point_errors(traj, gt[None])                        # [M, T]
    T = err.shape[1]
    ade = np.array([sum(row.tolist()) / T for row in err])    # summed in step order, as C++
    fde = err[:, -1]
    psi = ade + lam * fde
    kept = list(kept)
    m = {"min_ade": float(min(ade[kept])), "min_fde": float(min(fde[kept])),
         "miss": bool(all(fde[k] > miss_threshold for k in kept)),
         "miss_max": bool(all(err[k].max() > miss_threshold for k in kept)),
         "oracle_ade": float(ade.min()), "oracle_fde": float(fde.min()),
         "oracle_index": int(np.argmin(psi))}
    m["regret"] = m["min_fde"] - m["oracle_fde"]
    m["rank_corr"] = spearman([float(s) for s in scores], [-float(p) for p in psi])
    m["per_candidate"] = [{"ade": float(a), "fde": float(f), "psi": float(p)}
                          for a, f, p in zip(ade, fde, psi)]
    return m


def scorer_target(traj, gt, lam, tau):
    """softmax(−ψ/τ) over the M candidates, in double then float (core/train/train_graph.cpp)."""
    err = point_errors(traj, gt[None])
    psi = err.mean(axis=1) + lam * err[:, -1]
    logit = -psi / tau
    w = np.exp(logit - logit.max())
    return (w / w.sum()).astype(np.float32)
