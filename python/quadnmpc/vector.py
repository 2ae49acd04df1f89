"""A Gymnasium ``VectorEnv`` whose sub-environments are stepped together in one Rust call."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from quadnmpc._core import INFO_KEYS, BatchEnv, InvalidParameterError, ShapeError
from quadnmpc.envs._common import (
    action_space,
    check_expert,
    make_core,
    observation_space,
    reset_state_option,
    seed_core,
    seeds_for,
)
from quadnmpc.envs._info import LazyInfo

__all__ = ["LazyInfo", "QuadVectorEnv", "seeds_for"]

_MODES = {
    AutoresetMode.NEXT_STEP: "next_step",
    AutoresetMode.SAME_STEP: "same_step",
    AutoresetMode.DISABLED: "disabled",
}


def _info_keys(keys: Sequence[str] | None) -> list[str] | None:
    """``info_keys`` checked against ``INFO_KEYS``.

    Raises:
        InvalidParameterError: a string (not a sequence of keys) or an unknown key.
    """
    if keys is None:
        return None
    if isinstance(keys, str):
        raise InvalidParameterError(f"info_keys must be a sequence of keys, got {keys!r}")
    out = [str(k) for k in keys]
    unknown = [k for k in out if k not in INFO_KEYS]
    if unknown:
        raise InvalidParameterError(
            f"unknown info key {unknown[0]!r}; expected some of {', '.join(INFO_KEYS)}"
        )
    return out


class QuadVectorEnv(VectorEnv):
    """``num_envs`` :class:`quadnmpc.envs.QuadEnv` environments in one Rust batch.

    ``gymnasium.make_vec("quadnmpc/Figure8-v0", num_envs=n)`` builds this class (the ids'
    ``vector_entry_point``). Every :class:`~quadnmpc.envs.QuadEnv` argument except
    ``render_mode`` is accepted and applies to every sub-env. ``max_episode_steps`` (300 by
    default and from the registry; ``-1``: no limit) is the episode length, owned by the Rust
    core: there is no ``TimeLimit`` for vector envs.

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
    * A bad action (shape, dtype, NaN/∞) raises ``ShapeError`` / ``NonFiniteError`` (both
      ``ValueError``) before any sub-env moves.

    ``info`` holds the single env's keys as batched arrays with Gymnasium's ``_key`` masks,
    exactly as ``SyncVectorEnv`` over :class:`~quadnmpc.envs.QuadEnv` assembles them: ``time``
    (n,) float64, ``step`` (n,) int64, ``state`` and ``reference`` (n, 12), ``u`` (n, 4), the cost
    and reward terms (n,) float64, ``done_reason`` (n,) object, and ``expert_action`` (n, 4)
    float32 with ``expert_in_info=True``. A sub-env reset in the step (either autoreset mode)
    reports its reset info; with SAME_STEP, ``final_info`` holds the terminal infos.
    ``info_keys``: hold only these keys (e.g. ``()`` for none, ``("done_reason",)``).

    The info is built lazily (``lazy_info=True``, default): the step copies its fields out of
    the Rust buffers and a :class:`~quadnmpc.envs._info.LazyInfo` (a ``dict``) builds each
    key's array the first time it is read — building all of them would be a third of a step at
    thousands of envs. The values are the same as ``lazy_info=False`` (a plain dict built in
    the step) and stay those of their own step when read later.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        *,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        expert_in_info: bool = False,
        expert: str = "tuned",
        render_mode: str | None = None,
        info_keys: Sequence[str] | None = None,
        lazy_info: bool = True,
        **kwargs: Any,
    ) -> None:
        if render_mode is not None:
            raise InvalidParameterError(
                "QuadVectorEnv does not render; use a single QuadEnv to render"
            )
        try:
            autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise InvalidParameterError(
                f"unsupported autoreset_mode {autoreset_mode!r}; expected one of "
                f"{[m.value for m in _MODES]}"
            ) from None
        self.expert = check_expert(expert)
        #: The info keys each step builds (``None``: every one of ``quadnmpc._core.INFO_KEYS``).
        self.info_keys: list[str] | None = _info_keys(info_keys)
        #: Whether infos are :class:`~quadnmpc.envs._info.LazyInfo` (built on first access).
        self.lazy_info = bool(lazy_info)
        self._core = self._new_core(num_envs, autoreset=_MODES[autoreset_mode], **kwargs)
        self.num_envs = self._core.num_envs
        self.autoreset_mode = autoreset_mode
        self.metadata = {**self.metadata, "autoreset_mode": autoreset_mode}
        self.render_mode = None
        self.expert_in_info = bool(expert_in_info)
        self.config: dict[str, Any] = self._core.config()
        self.single_observation_space = observation_space(self._core)
        self.single_action_space = action_space(self.config)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._seeded = np.zeros(self.num_envs, dtype=bool)

    def _new_core(self, num_envs: Any, **kwargs: Any) -> BatchEnv:
        """The batch behind the env (a subclass may put it elsewhere, see ``quadnmpc.shm``)."""
        return make_core(num_envs, **kwargs)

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
        reset_state_option(options, {"reset_mask"})
        mask = None
        if options and options.get("reset_mask") is not None:
            mask = np.asarray(options["reset_mask"])
            if mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
                raise ShapeError(
                    f"reset_mask must be a bool array of shape ({self.num_envs},), "
                    f"got {mask.dtype} {mask.shape}"
                )
        seed_core(self._core, seeds_for(seed, self.num_envs), self._seeded, mask)
        obs = self._core.reset(mask)
        return obs, self._info(None)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env with ``actions`` of shape ``(num_envs, 4)``.

        Raises:
            ShapeError, NonFiniteError: bad shape, dtype or a non-finite value (no sub-env is
                changed).
            StateError: before ``reset`` or after ``close``.
        """
        return self._step_result(*self._core.step(actions))

    def _step_result(
        self, obs: np.ndarray, rewards: np.ndarray, terminated: np.ndarray, truncated: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        done = terminated | truncated
        info = self._info(done if self.autoreset_mode == AutoresetMode.SAME_STEP else None)
        return obs, rewards, terminated, truncated, info

    def _info(self, done: np.ndarray | None) -> dict[str, Any]:
        core = self._core
        info = self._batched_info()
        if self.expert_in_info:
            info["expert_action"] = core.expert_actions(self.expert)
            info["_expert_action"] = np.ones(self.num_envs, dtype=bool)
        if done is not None and done.any():
            final_obs_rows = core.final_observations()
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = final_obs_rows[i]
            info["final_obs"] = final_obs
            info["_final_obs"] = done.copy()
            info["final_info"] = self._batched_info(terminal=True, mask=done)
            info["_final_info"] = done.copy()
        return info

    def _batched_info(self, terminal: bool = False, mask: np.ndarray | None = None) -> dict:
        """The (terminal) info of the rows in ``mask`` (all without one): lazy or built now."""
        # A core without snapshots (Ray's shards ship their infos built) builds them at once.
        if self.lazy_info and hasattr(self._core, "info_snapshot"):
            return LazyInfo(self._core.info_snapshot(terminal, mask, self.info_keys))
        return self._core.infos(terminal, mask, self.info_keys)

    def expert_actions(self, kind: str | None = None) -> np.ndarray:
        """Actions ``(num_envs, 4)`` of the expert ``kind`` (``"tuned"``, ``"paper"`` NMPC or
        ``"pid"``; default: the ``expert`` argument, ``"tuned"`` unless given) for every
        sub-env's current state, in one parallel Rust call."""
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
        """Release the Rust batch (nothing to release if the constructor raised before it
        existed: ``VectorEnv.__del__`` still calls this)."""
        core = getattr(self, "_core", None)
        if core is not None:
            core.close()

    def __repr__(self) -> str:
        return f"QuadVectorEnv({self.config['task']}, num_envs={self.num_envs})"
