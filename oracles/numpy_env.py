"""``quadnmpc/Figure8-v0`` transcribed to pure NumPy: the cross-check of the Rust environment
(``tests/test_env_numpy.py``) and its speed peer (``benchmarks/bench_env.py``).

Built on :mod:`oracles.numpy_model` (the one NumPy transcription of the seed's model); imports
nothing from ``quadnmpc._core``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from oracles.numpy_model import figure8, hover_input, rk4

__all__ = ["NumpyQuadEnv"]

#: The env's defaults: input bounds [rad²/s²], period [s], RK4 substeps, look-ahead points.
U_MIN, U_MAX, DT, SUBSTEPS, K = 0.0, 100.0, 0.1, 4, 5
#: Reward weights: position, attitude, input, scale, termination penalty per remaining step.
Q_P, Q_A, R_U, SCALE, PENALTY = 5.0, 1.0, 0.1, 0.01, 1.0
#: Termination: tilt [rad] and squared position error [m²].
MAX_TILT, MAX_ERR2 = 1.4, 25.0


class NumpyQuadEnv(gym.Env):
    """``quadnmpc/Figure8-v0`` (seed parameters, seed start, no randomisation) in NumPy: same RK4
    substeps, observation, action map, reward and termination as the Rust environment."""

    metadata = {"render_modes": []}

    def __init__(self, max_episode_steps: int = 300) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, (12 + 3 * K,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.max_episode_steps = max_episode_steps
        self.hover = hover_input()
        self.x = np.zeros(12)
        self.k = 0

    def _obs(self) -> np.ndarray:
        t = self.k * DT
        p, v = figure8(t)
        x = self.x
        parts = [x[:3] - p, x[3:6], x[6:9] - v, x[9:12]]
        parts += [figure8(t + j * DT)[0] - x[:3] for j in range(1, K + 1)]
        return np.concatenate(parts).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x = np.zeros(12)
        self.k = 0
        return self._obs(), {}

    def step(self, action: np.ndarray):
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        h = self.hover
        u = np.where(a >= 0, h + a * (U_MAX - h), h + a * (h - U_MIN))
        x = rk4(self.x, u, DT, SUBSTEPS)
        self.k += 1
        finite = bool(np.isfinite(x).all())
        if finite:
            self.x = x
        p, _ = figure8(self.k * DT)
        e = self.x[:3] - p
        cost = Q_P * e @ e + Q_A * self.x[3:6] @ self.x[3:6] + R_U * u @ u
        tilt = np.cos(self.x[3]) * np.cos(self.x[4]) < np.cos(MAX_TILT)
        terminated = (not finite) or bool(tilt) or bool(e @ e > MAX_ERR2)
        truncated = self.k >= self.max_episode_steps
        reward = -SCALE * cost
        if terminated:  # per remaining step of the episode
            reward -= PENALTY * max(self.max_episode_steps - self.k, 1)
        return self._obs(), float(reward), terminated, truncated, {}
