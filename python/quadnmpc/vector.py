"""A Gymnasium ``VectorEnv`` whose sub-environments are stepped together in one Rust call."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from quadnmpc._core import BatchEnv
from quadnmpc.envs._config import build_config
from quadnmpc.envs.quad_env import _EXPERTS, rust_seed

__all__ = ["QuadVectorEnv", "seeds_for"]

_MODES = {
    AutoresetMode.NEXT_STEP: "next_step",
    AutoresetMode.SAME_STEP: "same_step",
    AutoresetMode.DISABLED: "disabled",
}


def seeds_for(seed: int | Sequence[int | None] | None, num_envs: int) -> list[int | None]:
    """Per-sub-env seeds after Gymnasium's convention: an int ``s`` gives ``s + i``."""
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, int | np.integer):
        return [int(seed) + i for i in range(num_envs)]
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise ValueError(f"got {len(seeds)} seeds for {num_envs} envs")
    return [None if s is None else int(s) for s in seeds]


class QuadVectorEnv(VectorEnv):
    """``num_envs`` :class:`quadnmpc.envs.QuadEnv` environments in one Rust batch.

    ``gymnasium.make_vec("quadnmpc/Figure8-v0", num_envs=n)`` builds this class (the ids'
    ``vector_entry_point``). Every :class:`~quadnmpc.envs.QuadEnv` argument except
    ``render_mode`` is accepted and applies to every sub-env.

    * ``step`` runs all sub-envs in one Rust call on contiguous buffers, with the GIL released
      and, from 256 envs on, in parallel across cores. Arrays returned are fresh.
    * Autoreset: ``autoreset_mode`` ``AutoresetMode.NEXT_STEP`` (default; the step after an
      episode ends resets that sub-env, ignores its action and returns reward 0) or
      ``AutoresetMode.SAME_STEP`` (the reset happens in the same step; ``info["final_obs"]``
      (object array, ``None`` elsewhere) and ``info["final_info"]`` carry the terminal
      observation and info, masked by ``info["_final_obs"]`` / ``info["_final_info"]``), or
      ``AutoresetMode.DISABLED`` (reset sub-envs with ``reset(options={"reset_mask": mask})``).
    * ``reset(seed=s)`` seeds sub-env ``i`` with ``s + i`` exactly as ``QuadEnv.reset(seed=s + i)``
      does, so observations equal those of ``n`` single envs bit for bit, autoresets included.
    * ``expert_actions(kind)`` returns the expert's actions for every sub-env's current state,
      solved in parallel in Rust.
    * A bad action (shape, dtype, NaN/∞) raises ``ValueError`` before any sub-env moves.

    ``info`` holds batched arrays (with Gymnasium's ``_key`` masks): ``time`` (n,), ``state``
    (n, 12), ``reference`` (n, 12), ``u`` (n, 4), ``cost_position``, ``cost_attitude``,
    ``cost_input`` (n,), and ``expert_action`` (n, 4) with ``expert_in_info=True``.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        *,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        expert_in_info: bool = False,
        expert: str = "paper",
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError("QuadVectorEnv does not render; use a single QuadEnv to render")
        if isinstance(autoreset_mode, str):
            autoreset_mode = AutoresetMode(autoreset_mode)
        if autoreset_mode not in _MODES:
            raise ValueError(f"unsupported autoreset_mode {autoreset_mode!r}")
        if expert not in _EXPERTS:
            raise ValueError(f"expert must be one of {_EXPERTS}, got {expert!r}")
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.num_envs = int(num_envs)
        self.autoreset_mode = autoreset_mode
        self.metadata = {**self.metadata, "autoreset_mode": autoreset_mode}
        self.render_mode = None
        self.expert_in_info = bool(expert_in_info)
        self.expert = expert
        config_json = build_config(autoreset=_MODES[autoreset_mode], **kwargs)
        self._core = BatchEnv(config_json, self.num_envs)
        self.config: dict[str, Any] = json.loads(self._core.config_json())
        obs_dim = self._core.obs_dim
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        if self.config["action_mode"] == "raw":
            lo, hi = self.config["u_min"], self.config["u_max"]
            self.single_action_space = spaces.Box(lo, hi, (4,), np.float32)
        else:
            self.single_action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._seeded = np.zeros(self.num_envs, dtype=bool)
        self._all_true = np.ones(self.num_envs, dtype=bool)

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the sub-envs (all, or those in ``options["reset_mask"]``).

        Args:
            seed: ``int`` ``s`` (sub-env ``i`` gets ``s + i``), a list of per-env seeds (``None``
                entries continue their generator) or ``None``.
            options: ``{"reset_mask": bool array (n,)}`` resets only the masked sub-envs.

        Returns:
            ``(observations (n, obs_dim) float32, info)``.
        """
        self._np_random_seed = None
        if seed is not None:
            first = seed if isinstance(seed, int | np.integer) else next(iter(seed), None)
            self._np_random, self._np_random_seed = seeding.np_random(first)
        mask = None
        if options:
            unknown = set(options) - {"reset_mask"}
            if unknown:
                raise ValueError(f"unknown reset options {sorted(unknown)}; supported: reset_mask")
            mask = np.asarray(options["reset_mask"], dtype=bool)
            if mask.shape != (self.num_envs,):
                raise ValueError(f"reset_mask must have shape ({self.num_envs},), got {mask.shape}")
        per_env = seeds_for(seed, self.num_envs)
        need = np.ones(self.num_envs, dtype=bool) if mask is None else mask
        for i, s in enumerate(per_env):
            # Seed exactly as QuadEnv.reset(seed=s) does; unseeded first resets use entropy.
            if need[i] and (s is not None or not self._seeded[i]):
                self._core.seed_env(i, rust_seed(seeding.np_random(s)[0]))
                self._seeded[i] = True
        obs = self._core.reset(None if mask is None else mask)
        return obs, self._info(None)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env with ``actions`` of shape ``(num_envs, 4)``.

        Raises:
            ValueError: bad shape, dtype or a non-finite value (no sub-env is changed).
            RuntimeError: before ``reset`` or after ``close``.
        """
        obs, rewards, terminated, truncated = self._core.step(actions)
        done = terminated | truncated
        info = self._info(done if self.autoreset_mode == AutoresetMode.SAME_STEP else None)
        return obs, rewards, terminated, truncated, info

    def _info(self, done: np.ndarray | None) -> dict[str, Any]:
        core = self._core
        mask = self._all_true
        costs = core.costs()
        info: dict[str, Any] = {
            "time": core.times(),
            "state": core.states(),
            "reference": core.reference_states(),
            "u": core.inputs(),
            "cost_position": costs[:, 0].copy(),
            "cost_attitude": costs[:, 1].copy(),
            "cost_input": costs[:, 2].copy(),
        }
        for key in list(info):
            info["_" + key] = mask.copy()
        if self.expert_in_info:
            info["expert_action"] = core.expert_actions(self.expert)
            info["_expert_action"] = mask.copy()
        if done is not None and done.any():
            final_obs_rows = core.final_observations()
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = final_obs_rows[i]
            final_info = {
                "state": core.final_states(),
                "u": info["u"].copy(),
                "cost_position": info["cost_position"].copy(),
                "cost_attitude": info["cost_attitude"].copy(),
                "cost_input": info["cost_input"].copy(),
            }
            for key in list(final_info):
                final_info["_" + key] = done.copy()
            info["final_obs"] = final_obs
            info["_final_obs"] = done.copy()
            info["final_info"] = final_info
            info["_final_info"] = done.copy()
        return info

    def expert_actions(self, kind: str | None = None) -> np.ndarray:
        """Actions ``(num_envs, 4)`` of the expert ``kind`` (``"paper"``, ``"tuned"`` NMPC or
        ``"pid"``) for every sub-env's current state, in one parallel Rust call."""
        return self._core.expert_actions(kind or self.expert)

    @property
    def core(self) -> BatchEnv:
        """The underlying ``quadnmpc._core.BatchEnv``."""
        return self._core

    @property
    def states(self) -> np.ndarray:
        """True states ``(num_envs, 12)`` (a copy)."""
        return self._core.states()

    def close_extras(self, **kwargs: Any) -> None:
        """Release the Rust batch."""
        self._core.close()

    def __repr__(self) -> str:
        return f"QuadVectorEnv({self.config['task']}, num_envs={self.num_envs})"
