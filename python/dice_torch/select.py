"""Candidate selection (core/sampling/select.cpp): NMS, random, clustering, k-medoids. Distances in
double on the float agent-frame positions, as the C++."""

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


def pairwise_distances(traj, distance="endpoint"):
    M = len(traj)
    d = np.zeros((M, M))
    for a in range(M):
        for b in range(a + 1, M):
            d[a, b] = d[b, a] = traj_distance(traj[a], traj[b], distance)
    return d


def select_clustering(traj, K, radius):
    M = len(traj)
    dist = pairwise_distances(traj, "ade")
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


MAX_MEDOID_TEMPERATURE = 1000.0


def medoid_weights(scores, temperature):
    """softmax(Ŝ / T) in double, rounded to float (core's medoid_weights)."""
    if not (0 < temperature <= MAX_MEDOID_TEMPERATURE):
        raise ValueError(f"T = {temperature} is not a medoid temperature in (0, 1000]")
    s = np.asarray(scores, np.float32).astype(np.float64)
    if not np.all(np.isfinite(s)):
        raise ValueError("k-medoids weights: a score is not finite")
    e = np.exp((s - s.max()) / temperature)
    return (e / e.sum()).astype(np.float32)


def select_kmedoids(traj, K, distance="endpoint", weights=None):
    """The K candidates minimising sum_j w_j · min over the kept of d(j, k): greedy (add the one
    that lowers the sum most, K times), then best-improvement swaps while one lowers it by more
    than 1e-12 of its value; ties to the lower candidate, then the earlier medoid. Sums run in
    the C++'s order, so the decisions are the same."""
    M = len(traj)
    d = pairwise_distances(traj, distance)
    w = np.ones(M) if weights is None else np.asarray(weights, np.float32).astype(np.float64)
    if weights is not None and (not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0):
        raise ValueError("k-medoids: weights must be finite, non-negative and not all 0")
    inf = float("inf")
    medoids, is_medoid = [], [False] * M
    nearest = [inf] * M
    for _ in range(K):
        best, best_cost = -1, inf
        for c in range(M):
            if is_medoid[c]:
                continue
            cost = 0.0
            for j in range(M):
                cost += w[j] * min(nearest[j], d[j, c])
            if best < 0 or cost < best_cost:
                best, best_cost = c, cost
        medoids.append(best)
        is_medoid[best] = True
        nearest = [min(nearest[j], d[j, best]) for j in range(M)]
    for _ in range(64 * M):
        owner, second = [0] * M, [inf] * M
        for j in range(M):
            n1, n2, o = inf, inf, -1
            for i, m in enumerate(medoids):
                dj = d[j, m]
                if dj < n1:
                    n2, n1, o = n1, dj, i
                elif dj < n2:
                    n2 = dj
            nearest[j], second[j], owner[j] = n1, n2, max(o, 0)
        objective = 0.0
        for j in range(M):
            objective += w[j] * nearest[j]
        best_change, best_c, best_i = -1e-12 * max(1.0, objective), -1, -1
        for c in range(M):
            if is_medoid[c]:
                continue
            shared, change = 0.0, [0.0] * K
            for j in range(M):
                dc = d[j, c]
                stay = min(dc, nearest[j])
                shared += w[j] * (stay - nearest[j])
                change[owner[j]] += w[j] * (min(dc, second[j]) - stay)
            for i in range(K):
                total = shared + change[i]
                if total < best_change:
                    best_change, best_c, best_i = total, c, i
        if best_c < 0:
            break
        is_medoid[medoids[best_i]] = False
        medoids[best_i] = best_c
        is_medoid[best_c] = True
    kept, dec = [], _decisions(M)
    for i, m in enumerate(medoids):
        dec[m]["rank"] = i
        _keep(kept, dec, m, False)
    for c in range(M):
        if dec[c]["kept"]:
            continue
        for k in kept:
            dk = float(d[c, k])
            if dec[c]["suppressed_by"] < 0 or dk < dec[c]["distance"]:
                dec[c]["suppressed_by"], dec[c]["distance"] = k, dk
    return kept, dec
