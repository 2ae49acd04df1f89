"""Gymnasium environments of quadnmpc: ``quadnmpc/Spiral-v0``, ``quadnmpc/Figure8-v0``,
``quadnmpc/Hover-v0`` (the seed's problem: its cost as the reward) and their ``-v1`` versions for
learning (a symmetric action map around hover, a tracking reward with a survival bonus, random
starts), and ``-v2`` (``-v1`` with the action map bent near hover, for PPO at its defaults);
registered by ``import quadnmpc``; see :class:`QuadEnv`."""

from __future__ import annotations

import gymnasium as gym

from quadnmpc._core import ENV_DEFAULTS, InvalidParameterError
from quadnmpc.envs._config import SEED_STEP
from quadnmpc.envs.quad_env import QuadEnv, observation_names, rust_seed

__all__ = [
    "ENV_IDS",
    "OBSTACLE_KWARGS",
    "OBSTACLE_TASKS",
    "SEED_STEP",
    "V1_KWARGS",
    "V2_KWARGS",
    "QuadEnv",
    "observation_names",
    "register_envs",
    "rust_seed",
    "task_settings",
]

#: Registered ids and their task.
ENV_IDS: dict[str, str] = {
    "quadnmpc/Spiral-v0": "spiral",
    "quadnmpc/Figure8-v0": "figure8",
    "quadnmpc/Hover-v0": "hover",
    "quadnmpc/Spiral-v1": "spiral",
    "quadnmpc/Figure8-v1": "figure8",
    "quadnmpc/Hover-v1": "hover",
    "quadnmpc/Forest-v1": "line",
    "quadnmpc/Figure8Pillars-v1": "figure8",
    "quadnmpc/Gates-v1": "line",
    "quadnmpc/Track-v1": "track",
    "quadnmpc/Spiral-v2": "spiral",
    "quadnmpc/Figure8-v2": "figure8",
    "quadnmpc/Hover-v2": "hover",
    "quadnmpc/Track-v2": "track",
}

#: The obstacle ids' own arguments (on top of ``V1_KWARGS``): the task ``"line"`` is a straight
#: line along x at 1 m/s and z = 1 for 20 s (``Reference.line``); each episode draws a new scene.
#: The figure-8 starts at its own start (no random phase), which the pillars keep clear of.
OBSTACLE_KWARGS: dict[str, dict[str, object]] = {
    "quadnmpc/Forest-v1": {"obstacles": "forest"},
    "quadnmpc/Figure8Pillars-v1": {"obstacles": "pillars", "random_phase": False},
    "quadnmpc/Gates-v1": {"obstacles": "gates"},
}

#: The obstacle tasks by name (``quadnmpc imitate dagger --task forest``): their ids.
OBSTACLE_TASKS: dict[str, str] = {
    "forest": "quadnmpc/Forest-v1",
    "figure8-pillars": "quadnmpc/Figure8Pillars-v1",
    "gates": "quadnmpc/Gates-v1",
}

#: What the ``-v1`` ids change against ``-v0`` (any of it can be overridden in ``gym.make``):
#: actions ``U = U_hover·(1 + a)``, ``a ∈ [-1, 1]`` (0 to twice the hover input, symmetric), the
#: tracking reward (``QuadEnv``'s Rewards section) and random starts around the reference.
#: ``-v0`` stays the seed's problem, for comparability. Why these: ``docs/learning.md``.
V1_KWARGS: dict[str, object] = {
    "action_mode": "relative",
    "action_scale": 1.0,
    "reward": "tracking",
    "termination_penalty": 0.0,
    "randomize_init": True,
}

#: What the ``-v2`` ids change against ``-v1``: the relative action map bent near hover
#: (``action_gain``: ``U = U_hover·(1 + g·a + (1 − g)·a³)``, the same ends) so that an action's
#: noise around hover moves the inputs ``g`` times as much, for a standard PPO at its defaults
#: (one env, no normalisation, initial action std 1). The learning recipes stay on ``-v1``, where
#: they were measured. Why: ``docs/learning.md``, "A standard PPO at its defaults".
V2_KWARGS: dict[str, object] = {**V1_KWARGS, "action_gain": 0.25}

#: Episode length of every id (the Rust default, 300 steps: 30 s at T = 0.1 s, the seed's
#: simulation); ``gym.make`` gives it to ``TimeLimit``, ``gym.make_vec`` to the vector env.
MAX_EPISODE_STEPS: int = ENV_DEFAULTS["max_episode_steps"]


def register_envs() -> None:
    """Register every id with Gymnasium (idempotent). ``gym.make(id)`` builds a
    :class:`QuadEnv`; ``gym.make_vec(id, num_envs=n)`` a :class:`quadnmpc.vector.QuadVectorEnv`."""
    for env_id, task in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        kwargs: dict[str, object] = {
            "task": task,
            **(V1_KWARGS if env_id.endswith("-v1") else {}),
            **(V2_KWARGS if env_id.endswith("-v2") else {}),
            **OBSTACLE_KWARGS.get(env_id, {}),
        }
        gym.register(
            id=env_id,
            entry_point="quadnmpc.envs.quad_env:QuadEnv",
            vector_entry_point="quadnmpc.vector:QuadVectorEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs=kwargs,
        )


def task_settings(task: str) -> dict[str, object]:
    """The ``-v1`` env settings of a learning task: for a task name (``"figure8"``, ``"line"``,
    ...) ``{"task": task, **V1_KWARGS}``; for an obstacle task of :data:`OBSTACLE_TASKS` or a
    registered ``-v1`` id, that id's arguments (its task, ``V1_KWARGS`` and its obstacles); for a
    ``-v2`` id its task and ``V2_KWARGS``.

    Raises:
        InvalidParameterError: a registered id that is neither ``-v1`` nor ``-v2``."""
    env_id = OBSTACLE_TASKS.get(task, task)
    if env_id in ENV_IDS:
        if env_id.endswith("-v2"):
            return {"task": ENV_IDS[env_id], **V2_KWARGS}
        if not env_id.endswith("-v1"):
            raise InvalidParameterError(f"{env_id!r} is not a -v1 or -v2 id (learning uses them)")
        return {"task": ENV_IDS[env_id], **V1_KWARGS, **OBSTACLE_KWARGS.get(env_id, {})}
    return {"task": task, **V1_KWARGS}
