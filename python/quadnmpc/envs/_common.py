"""What the single env, the Gymnasium vector env and the SB3 VecEnv share: the Rust batch they
wrap, its spaces, seeding, reset options and the expert names.

Each wrapper holds one ``quadnmpc._core.BatchEnv``; everything here is a function of it, so the
three produce the same episodes for the same seeds by construction.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from quadnmpc._core import BatchEnv, InvalidParameterError, ShapeError
from quadnmpc.envs._config import build_config, count

__all__ = [
    "EXPERTS",
    "action_space",
    "check_expert",
    "make_core",
    "observation_space",
    "reset_state_option",
    "rust_seed",
    "seed_core",
    "seeds_for",
    "enclosing_time_limit",
]

#: Expert names accepted by ``expert`` / ``expert_actions``.
EXPERTS = ("paper", "tuned", "tuned-steady", "pid", "paper-privileged", "tuned-privileged",
           "tuned-steady-privileged", "pid-privileged")


def check_expert(expert: Any) -> str:
    """``expert`` if it names an expert.

    Raises:
        InvalidParameterError: otherwise.
    """
    if not isinstance(expert, str) or expert not in EXPERTS:
        raise InvalidParameterError(f"expert must be one of {EXPERTS}, got {expert!r}")
    return expert


def make_core(num_envs: Any, *, factory: Any = None, **kwargs: Any) -> BatchEnv:
    """The Rust batch of ``num_envs`` envs configured by the env arguments ``kwargs``
    (``factory(config, n)`` builds it: ``BatchEnv`` by default, ``ShmBatchEnv`` for the
    shared-memory envs).

    Raises:
        InvalidParameterError, ShapeError: for a bad argument (nothing is allocated).
        OutOfMemoryError: if the machine cannot hold the batch.
    """
    from quadnmpc._core import MAX_ENVS

    n = count("num_envs", num_envs, minimum=1, maximum=MAX_ENVS)
    return (factory or BatchEnv)(build_config(**kwargs), n)


def observation_space(core: BatchEnv) -> spaces.Box:
    """One env's observation space: ``Box(-inf, inf, (12 + 3K,), float32)``."""
    return spaces.Box(-np.inf, np.inf, (core.obs_dim,), np.float32)


def action_space(config: Mapping[str, Any]) -> spaces.Box:
    """One env's action space: ``Box(-1, 1, (4,))``, or ``Box(u_min, u_max, (4,))`` in raw mode."""
    if config["action_mode"] == "raw":
        return spaces.Box(config["u_min"], config["u_max"], (4,), np.float32)
    return spaces.Box(-1.0, 1.0, (4,), np.float32)


def rust_seed(np_random: np.random.Generator) -> int:
    """The seed of the Rust generator, drawn from a Gymnasium ``np_random``.

    The single env draws it after ``super().reset(seed=s)``; the vector envs draw it from
    ``gymnasium.utils.seeding.np_random(s + i)`` for sub-env ``i``, so both produce the same
    episodes.
    """
    return int(np_random.integers(0, 2**63, dtype=np.int64))


def seeds_for(seed: int | Sequence[int | None] | None, num_envs: int) -> list[int | None]:
    """Per-sub-env seeds after Gymnasium's convention: an int ``s`` gives ``s + i``.

    Raises:
        InvalidParameterError: for a list of the wrong length or a non-integer seed.
    """
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
        return [int(seed) + i for i in range(num_envs)]
    if isinstance(seed, str | bytes) or not isinstance(seed, Sequence | np.ndarray):
        raise InvalidParameterError(f"seed must be an int, a list of ints or None, got {seed!r}")
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise InvalidParameterError(f"got {len(seeds)} seeds for {num_envs} envs")
    return [None if s is None else count("seed", s) for s in seeds]


def seed_core(core: BatchEnv, seeds: Sequence[int | None], seeded: np.ndarray, mask: Any = None):
    """Seed sub-env ``i`` exactly as ``QuadEnv.reset(seed=seeds[i])`` does; unseeded first resets
    draw from entropy. ``seeded`` (bool per env) records which envs have been seeded."""
    for i, s in enumerate(seeds):
        if (mask is None or mask[i]) and (s is not None or not seeded[i]):
            core.seed_env(i, rust_seed(seeding.np_random(s)[0]))
            seeded[i] = True


def reset_state_option(options: Mapping[str, Any] | None, allowed: set[str]) -> Any:
    """The ``"state"`` reset option (or ``None``) after checking that ``options`` holds only
    ``allowed`` keys.

    Raises:
        InvalidParameterError: for an unknown option.
    """
    if not options:
        return None
    if not isinstance(options, Mapping):
        raise InvalidParameterError(f"reset options must be a dict, got {options!r}")
    unknown = set(options) - allowed
    if unknown:
        raise InvalidParameterError(
            f"unknown reset options {sorted(unknown)}; supported: {sorted(allowed)}"
        )
    return options.get("state")


def state_row(state: Any) -> np.ndarray:
    """A 12-state reset option as a float64 vector (read by index, whatever its layout).

    Raises:
        ShapeError: if it does not hold 12 numbers.
    """
    try:
        x = np.asarray(state, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ShapeError(f"reset option `state` must be 12 numbers, got {state!r}") from None
    if x.shape != (12,):
        raise ShapeError(f"reset option `state` must be 12 numbers, got shape {x.shape}")
    return x


def enclosing_time_limit(env: gym.Env) -> gym.wrappers.TimeLimit | None:
    """The ``TimeLimit`` wrapper whose ``reset`` is calling ``env.reset`` right now, if any.

    ``gym.make(id, max_episode_steps=n)`` and the registry give the episode length to
    ``TimeLimit`` only; the env never sees it. Found on the call stack of its ``reset``, it becomes
    the env's own episode length, so that the core's truncation, its ``"time_limit"`` reason, the
    termination penalty's remaining steps and the gust schedule's horizon all agree with the
    wrapper: one owner (``TimeLimit``), one value.
    """
    frame = sys._getframe(1)
    for _ in range(64):
        frame = frame.f_back
        if frame is None:
            return None
        if frame.f_code.co_name != "reset":
            continue
        owner = frame.f_locals.get("self")
        if isinstance(owner, gym.wrappers.TimeLimit) and owner.unwrapped is env:
            return owner
    return None
