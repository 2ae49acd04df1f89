"""Gymnasium environments of quadnmpc: ``quadnmpc/Spiral-v0``, ``quadnmpc/Figure8-v0``,
``quadnmpc/Hover-v0`` (registered by ``import quadnmpc``; see :class:`QuadEnv`)."""

from __future__ import annotations

import gymnasium as gym

from quadnmpc._core import ENV_DEFAULTS
from quadnmpc.envs._config import SEED_STEP
from quadnmpc.envs.quad_env import QuadEnv, observation_names, rust_seed

__all__ = ["ENV_IDS", "SEED_STEP", "QuadEnv", "observation_names", "register_envs", "rust_seed"]

#: Registered ids and their task.
ENV_IDS: dict[str, str] = {
    "quadnmpc/Spiral-v0": "spiral",
    "quadnmpc/Figure8-v0": "figure8",
    "quadnmpc/Hover-v0": "hover",
}

#: Episode length of every id (the Rust default, 300 steps: 30 s at T = 0.1 s, the seed's
#: simulation); ``gym.make`` gives it to ``TimeLimit``, ``gym.make_vec`` to the vector env.
MAX_EPISODE_STEPS: int = ENV_DEFAULTS["max_episode_steps"]


def register_envs() -> None:
    """Register every id with Gymnasium (idempotent). ``gym.make(id)`` builds a
    :class:`QuadEnv`; ``gym.make_vec(id, num_envs=n)`` a :class:`quadnmpc.vector.QuadVectorEnv`."""
    for env_id, task in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="quadnmpc.envs.quad_env:QuadEnv",
            vector_entry_point="quadnmpc.vector:QuadVectorEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs={"task": task},
        )
