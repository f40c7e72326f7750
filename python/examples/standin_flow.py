"""A stand-in for another group's sampler: a flow-matching loop with a hand-made velocity field in
place of a trained network, so the recording example runs without weights. It is not a
predictor: its "model" is a constant-velocity extrapolation of the history with a per-sample
random speed and turn, and the flow carries Gaussian noise (t = 0) to those targets (t = 1).

It works the way MoFlow-style samplers do: states are positions relative to the current
position in the agent frame (x along the last step, dice's heading rule), divided by a fixed
normaliser (`scale` units per metre), integrated with Euler steps of a velocity field.
"""
import numpy as np


class StandInFlow:
    def __init__(self, history, T=12, scale=0.5, seed=0):
        """history [T_p, 2] world metres; T future steps; scale: units per metre (0.5: one
        unit is 2 m)."""
        h = np.asarray(history, np.float64)
        step = h[-1] - h[-2] if len(h) > 1 else np.zeros(2)
        self.speed = float(np.hypot(*step))  # metres per step; the agent frame's x is along it
        self.T, self.scale = T, scale
        self.rng = np.random.default_rng(seed)

    def targets(self, M):
        """M end states: constant velocity along +x with a random speed factor and a random
        turn rate per sample, in normalised units."""
        speed = self.speed * np.clip(self.rng.normal(1.0, 0.2, M), 0.3, None)
        turn = self.rng.normal(0.0, 0.06, M)  # radians per step
        k = np.arange(1, self.T + 1)
        heading = turn[:, None] * k[None, :]
        steps = speed[:, None, None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        return np.cumsum(steps, axis=1) * self.scale  # [M, T, 2]

    def sample_noise(self, M):
        self._target = self.targets(M)
        return self.rng.standard_normal((M, self.T, 2))

    def velocity(self, x, t):
        """The flow-matching velocity toward the targets: (x̂_1 − x_t) / (1 − t)."""
        return (self._target - x) / (1.0 - t)

    def score(self, x):
        """Higher for samples closer to plain constant velocity (a stand-in score head)."""
        cv = np.arange(1, self.T + 1)[:, None] * np.array([self.speed, 0.0]) * self.scale
        return -np.sqrt(((x - cv) ** 2).sum(-1)).mean(-1) / self.scale
