"""Schedule, the counter-based noise of core/base/rng.h and the DDPM / DDIM samplers of
core/sampling/diffusion.cpp, reproducing the C++ draws bit for bit (the noise of sample j depends only on
(seed, j), step noise on (seed ^ salt, j·(H+1) + η))."""
import math

import numpy as np

MASK64 = (1 << 64) - 1
GOLDEN = 0x9E3779B97F4A7C15
STEP_NOISE_SALT = 0xD1CE5A17C0FFEE01


def _splitmix64_np(x):
    x = x + np.uint64(GOLDEN)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def splitmix64(x):
    x = (x + GOLDEN) & MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & MASK64
    return x ^ (x >> 31)


def hash_key(seed, stream, index):
    return splitmix64(splitmix64(splitmix64(seed & MASK64) ^ (stream & MASK64)) ^ (index & MASK64))


def _uniform01_np(seed, streams, counters):
    with np.errstate(over="ignore"):
        h = _splitmix64_np(np.asarray(splitmix64(seed & MASK64), np.uint64) ^ streams)
        h = _splitmix64_np(h ^ counters)
    return ((h >> np.uint64(11)).astype(np.float64) + 0.5) * (1.0 / 9007199254740992.0)


def _libm(f):
    vectorised = np.frompyfunc(f, 1, 1)
    return lambda v: vectorised(v).astype(np.float64)


def normal_fill(n, seed, streams, exact=True):
    """[len(streams), n] float32 standard normals: row r is `normal_fill(out, n, seed, streams[r])`.
    exact=False uses numpy's vector log/sin/cos: much faster, and a value may then differ from
    the C++ one by a float32 ulp (fine for training draws)."""
    streams = np.asarray(streams, dtype=np.uint64).reshape(-1, 1)
    c = np.arange(n, dtype=np.uint64)[None, :]
    pair = c >> np.uint64(1)
    u1 = _uniform01_np(seed, streams, np.uint64(2) * pair)
    u2 = _uniform01_np(seed, streams, np.uint64(2) * pair + np.uint64(1))
    # The C library's log/sin/cos (Python's math), not numpy's own vector versions, which
    # differ in the last bit now and then and would move a float32 noise value by one ulp.
    if exact:
        log, sin, cos = (_libm(f) for f in (math.log, math.sin, math.cos))
    else:
        log, sin, cos = np.log, np.sin, np.cos
    r = np.sqrt(-2.0 * log(u1))
    a = 6.283185307179586 * u2
    odd = (c & np.uint64(1)).astype(bool)
    return np.where(odd, r * sin(a), r * cos(a)).astype(np.float32)


class Rng:
    """The sequential generator of core/base/rng.h (shuffles, the random selector, training)."""

    def __init__(self, seed=0):
        self.state = seed & MASK64

    def next_u64(self):
        self.state = (self.state + GOLDEN) & MASK64
        return splitmix64(self.state)

    def uniform(self):
        return ((self.next_u64() >> 11) + 0.5) * (1.0 / 9007199254740992.0)

    def below(self, n):
        return self.next_u64() % n if n else 0

    def normal(self):
        u1, u2 = self.uniform(), self.uniform()
        return math.sqrt(-2.0 * math.log(u1)) * math.cos(6.283185307179586 * u2)


class Schedule:
    """Index 0..H; 0 is clean (β_0 = 0, ᾱ_0 = 1)."""

    def __init__(self, H, beta_1, beta_H):
        if H < 1:
            raise ValueError(f"diffusion schedule: H = {H} must be at least 1")
        self.H = H
        self.beta = [0.0] * (H + 1)
        self.alpha = [1.0] * (H + 1)
        self.alpha_bar = [1.0] * (H + 1)
        for eta in range(1, H + 1):
            t = 0.0 if H == 1 else (eta - 1) / (H - 1)
            self.beta[eta] = beta_1 + (beta_H - beta_1) * t
            self.alpha[eta] = 1.0 - self.beta[eta]
            self.alpha_bar[eta] = self.alpha_bar[eta - 1] * self.alpha[eta]

    @staticmethod
    def of(config):
        return Schedule(config.H, config.beta_1, config.beta_H)


def q_sample(y0, eps, schedule, eta):
    """y_η = √ᾱ y_0 + √(1−ᾱ) ε in double, rounded to float. eta: int or array per row."""
    ab = np.asarray(schedule.alpha_bar)[np.asarray(eta)]
    ab = ab.reshape(ab.shape + (1,) * (np.ndim(y0) - np.ndim(ab)))
    return (np.sqrt(ab) * y0.astype(np.float64) + np.sqrt(1.0 - ab) * eps.astype(np.float64)
            ).astype(np.float32)


def sampler_steps(schedule, kind, gamma):
    stride = 1 if kind == "ddpm" else gamma
    if kind == "ddim" and (gamma < 1 or schedule.H % gamma != 0):
        raise ValueError(f"--steps: γ = {gamma} does not divide H = {schedule.H}")
    return list(range(schedule.H, stride - 1, -stride))


def sampler_sigma(schedule, eta, nxt, kind, eta_ddim, ddpm_posterior_sigma=False):
    """σ of the update η → nxt: DDPM √β_η (or the posterior σ̃), 0 at η = 1; DDIM
    η_DDIM √((1−ᾱ')/(1−ᾱ)) √(1−ᾱ/ᾱ'), ᾱ' = ᾱ_nxt (ᾱ_0 = 1)."""
    ab, ab_next = schedule.alpha_bar[eta], schedule.alpha_bar[nxt]
    if kind == "ddpm":
        if eta <= 1:
            return 0.0
        if ddpm_posterior_sigma:
            return math.sqrt((1.0 - ab_next) / (1.0 - ab) * schedule.beta[eta])
        return math.sqrt(schedule.beta[eta])
    if eta_ddim > 0.0:
        return eta_ddim * math.sqrt((1.0 - ab_next) / (1.0 - ab)) * math.sqrt(1.0 - ab / ab_next)
    return 0.0


def sampler_update(schedule, y, eps, eta, nxt, kind, eta_ddim, seed, ddpm_posterior_sigma=False):
    """One reverse step y_η → y_nxt in double, rounded to float; returns (y_nxt, x̂0).

    DDPM (eq. 14): (y − β/√(1−ᾱ) ε̂)/√α + σ z. DDIM (eq. 15): √ᾱ' x̂0 + √(1−ᾱ'−σ²) ε̂ + σ z
    with x̂0 = (y − √(1−ᾱ) ε̂)/√ᾱ. z is stream j·(H+1) + η of seed ^ STEP_NOISE_SALT."""
    M, T = y.shape[:2]
    ab, ab_next = schedule.alpha_bar[eta], schedule.alpha_bar[nxt]
    sqrt_ab, sqrt_1m_ab = math.sqrt(ab), math.sqrt(1.0 - ab)
    sigma = sampler_sigma(schedule, eta, nxt, kind, eta_ddim, ddpm_posterior_sigma)
    yd, ed = np.asarray(y, np.float64), np.asarray(eps, np.float32).astype(np.float64)
    x0 = (yd - sqrt_1m_ab * ed) / sqrt_ab
    if kind == "ddpm":
        out = (yd - schedule.beta[eta] / sqrt_1m_ab * ed) * (1.0 / math.sqrt(schedule.alpha[eta]))
    else:
        # Clamped at 0: rounding in 1 − ᾱ' − σ² can go slightly negative at η_DDIM = 1.
        out = math.sqrt(ab_next) * x0 + math.sqrt(max(0.0, 1.0 - ab_next - sigma * sigma)) * ed
    if sigma > 0.0:
        step_seed = (seed ^ STEP_NOISE_SALT) & MASK64
        streams = np.arange(M, dtype=np.uint64) * np.uint64(schedule.H + 1) + np.uint64(eta)
        out = out + sigma * normal_fill(T * 2, step_seed, streams).reshape(M, T, 2).astype(np.float64)
    return out.astype(np.float32), x0.astype(np.float32)


def run_sampler(schedule, eps_fn, M, T, kind="ddim", gamma=20, eta_ddim=0.0, seed=0,
                record_trace=True, ddpm_posterior_sigma=False, on_step=None):
    """eps_fn(y [M, T, 2] float32, eta) → ε̂ [M, T, 2]. Visits H, H−γ, …, γ (DDIM) or H … 1
    (DDPM) from y_H = stream j of seed per sample. Returns (y0, steps): steps a list of dicts
    {eta, eta_next, alpha_bar, alpha_bar_next, y, eps, x0} when record_trace. on_step, when
    given, is called with each such dict as the step is made (a trace recorder)."""
    if eta_ddim < 0:
        raise ValueError("sampler: η_DDIM must be non-negative")
    stride = 1 if kind == "ddpm" else gamma
    y = normal_fill(T * 2, seed, np.arange(M)).reshape(M, T, 2)
    trace = []
    for eta in sampler_steps(schedule, kind, gamma):
        nxt = eta - stride
        eps = np.asarray(eps_fn(y, eta), dtype=np.float32).reshape(M, T, 2)
        y_next, x0 = sampler_update(schedule, y, eps, eta, nxt, kind, eta_ddim, seed,
                                    ddpm_posterior_sigma)
        if record_trace or on_step is not None:
            step = {"eta": eta, "eta_next": nxt, "alpha_bar": schedule.alpha_bar[eta],
                    "alpha_bar_next": schedule.alpha_bar[nxt], "y": y, "eps": eps, "x0": x0}
            if record_trace:
                trace.append(step)
            if on_step is not None:
                on_step(step)
        y = y_next
    return y, trace
