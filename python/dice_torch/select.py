"""Candidate selection (core/sampling/select.cpp): NMS, random, clustering. Distances in double on the
float agent-frame positions, as the C++."""

import numpy as np

from .diffusion import Rng


def traj_distance(a, b, distance="endpoint"):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])
    if distance == "endpoint":
        return float(d[-1])
    return float(sum(d.tolist()) / len(d))


def _decisions(M):
    return [{"candidate": c, "rank": -1, "kept": False, "filled": False, "kept_order": -1,
             "suppressed_by": -1, "distance": -1.0} for c in range(M)]


def _keep(kept, decisions, c, filled):
    decisions[c].update(kept=True, filled=filled, kept_order=len(kept))
    kept.append(c)


def select_nms(traj, scores, K, omega, distance="endpoint", fill=True):
    """Candidates in descending score (ties: lower index first). Each is compared with the kept
    ones in the order they were kept; the first within ω (distance ≤ ω) is its `suppressed_by`.
    Unsuppressed candidates are kept until K; then, if fewer than K survived, the best-scored
    unkept ones fill up to K (`filled`)."""
    M = len(scores)
    scores = np.asarray(scores, np.float32)
    order = sorted(range(M), key=lambda j: -float(scores[j]))  # sorted() is stable
    kept, dec = [], _decisions(M)
    for r, c in enumerate(order):
        dec[c]["rank"] = r
        for k in kept:
            dist = traj_distance(traj[c], traj[k], distance)
            if dist <= omega:
                dec[c]["suppressed_by"], dec[c]["distance"] = k, dist
                break
        if dec[c]["suppressed_by"] < 0 and len(kept) < K:
            _keep(kept, dec, c, False)
    if fill:
        for c in order:
            if len(kept) >= K:
                break
            if not dec[c]["kept"]:
                _keep(kept, dec, c, True)
    return kept, dec


def select_random(M, K, seed):
    perm = list(range(M))
    rng = Rng(seed)
    for i in range(M - 1):
        j = i + rng.below(M - i)
        perm[i], perm[j] = perm[j], perm[i]
    kept, dec = [], _decisions(M)
    for i, c in enumerate(perm):
        dec[c]["rank"] = i
        if i < K:
            _keep(kept, dec, c, False)
    return kept, dec


def select_clustering(traj, K, radius):
    M = len(traj)
    dist = np.zeros((M, M))
    for a in range(M):
        for b in range(a + 1, M):
            dist[a, b] = dist[b, a] = traj_distance(traj[a], traj[b], "ade")
    kept, dec = [], _decisions(M)
    covered = np.zeros(M, bool)
    while len(kept) < K:
        best, best_gain = -1, -1
        for c in range(M):
            if dec[c]["kept"]:
                continue
            gain = int(np.sum(~covered & (dist[c] <= radius)))
            if gain > best_gain:
                best, best_gain = c, gain
        dec[best]["rank"] = len(kept)
        _keep(kept, dec, best, False)
        covered |= dist[best] <= radius
    for c in range(M):
        if dec[c]["kept"]:
            continue
        for k in kept:
            dk = dist[c, k]
            if dk <= radius and (dec[c]["suppressed_by"] < 0 or dk < dec[c]["distance"]):
                dec[c]["suppressed_by"], dec[c]["distance"] = k, float(dk)
    return kept, dec
