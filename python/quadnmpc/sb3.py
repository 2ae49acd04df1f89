"""A native Stable-Baselines3 ``VecEnv`` over the Rust batch (SB3 is an optional extra).

SB3 does not accept a Gymnasium ``VectorEnv``; :class:`QuadVecEnv` implements SB3's own
interface on the same Rust batch as :class:`quadnmpc.vector.QuadVectorEnv`. Importing this module
needs ``stable-baselines3`` (``pip install 'quadnmpc[rl]'``); ``import quadnmpc`` does not.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from quadnmpc._core import BatchEnv
from quadnmpc.envs._config import build_config
from quadnmpc.envs.quad_env import _EXPERTS, rust_seed

__all__ = ["QuadVecEnv"]

_READ_ONLY = frozenset(
    {"state", "time", "step_count", "params", "phase", "observation_space", "action_space",
     "config", "task", "index"}
)  # fmt: skip


class _SubEnv:
    """The view of one sub-env that ``get_attr`` / ``set_attr`` / ``env_method`` act on.

    Read-only attributes: ``state`` (12,), ``time`` [s], ``step_count``, ``params`` (dict),
    ``phase`` [s], ``observation_space``, ``action_space``, ``config``, ``task``, ``index``,
    ``render_mode`` (None). Methods: ``set_state(state)``, ``expert_action(kind=None)``,
    ``get_wrapper_attr(name)``. ``set_attr`` of any other name stores a per-sub-env attribute.
    """

    render_mode: str | None = None
    _owner: QuadVecEnv
    index: int

    def __init__(self, owner: QuadVecEnv, index: int) -> None:
        object.__setattr__(self, "_owner", owner)
        object.__setattr__(self, "index", index)

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _READ_ONLY:
            raise AttributeError(f"sub-env attribute {name!r} is read-only")
        object.__setattr__(self, name, value)

    @property
    def observation_space(self) -> spaces.Space:
        return self._owner.observation_space

    @property
    def action_space(self) -> spaces.Space:
        return self._owner.action_space

    @property
    def config(self) -> dict[str, Any]:
        return self._owner.config

    @property
    def task(self) -> str:
        return self._owner.config["task"]

    @property
    def state(self) -> np.ndarray:
        return self._owner.core.states()[self.index]

    @property
    def time(self) -> float:
        return float(self._owner.core.times()[self.index])

    @property
    def step_count(self) -> int:
        return int(self._owner.core.step_counts()[self.index])

    @property
    def params(self) -> dict[str, float]:
        return self._owner.core.params(self.index)

    @property
    def phase(self) -> float:
        return float(self._owner.core.phase(self.index))

    def set_state(self, state: Any) -> None:
        """Overwrite this sub-env's state (12 floats); its observation follows."""
        self._owner.core.set_state(self.index, [float(v) for v in np.ravel(state)])

    def expert_action(self, kind: str | None = None) -> np.ndarray:
        """The expert's action for this sub-env's current state."""
        return self._owner.expert_actions(kind)[self.index]

    def get_wrapper_attr(self, name: str) -> Any:
        return getattr(self, name)


class QuadVecEnv(VecEnv):
    """``num_envs`` quadcopter envs as an SB3 ``VecEnv``, stepped in one Rust call.

    Takes every :class:`quadnmpc.envs.QuadEnv` argument except ``render_mode`` (applied to every
    sub-env). Semantics follow SB3's ``DummyVecEnv`` over ``QuadEnv``:

    * ``step`` returns ``(obs, rewards (float32), dones, infos)``; a sub-env that finished is reset
      in the same step, its ``infos[i]`` holds ``"terminal_observation"`` and
      ``"TimeLimit.truncated"`` (truncated and not terminated). Other infos are empty dicts (keep
      the step lean; the state is available through ``get_attr("state")``).
    * ``seed(s)`` makes the next ``reset()`` seed sub-env ``i`` with ``s + i``, exactly as
      ``QuadEnv.reset(seed=s + i)``; ``seed()`` draws ``s`` at random. Seeds and options are
      used once. Observations then equal ``DummyVecEnv`` over ``QuadEnv`` bit for bit.
    * ``set_options({"state": 12 floats})`` (or a list, one dict per sub-env) starts the next
      episode(s) from that state.
    * ``get_attr`` / ``set_attr`` / ``env_method`` act on per-sub-env views (see ``_SubEnv``:
      ``state``, ``time``, ``step_count``, ``params``, ``phase``, ``set_state``,
      ``expert_action`` …); ``env_is_wrapped`` is ``False`` for every wrapper (there are no
      per-env Gymnasium wrappers; use ``VecMonitor`` for episode statistics).
    * ``expert_actions(kind)`` gives the NMPC/PID expert's actions for all sub-envs.

    Bad actions (shape, dtype, NaN/∞) raise ``ValueError`` and change no sub-env.
    """

    def __init__(
        self,
        num_envs: int = 1,
        *,
        expert: str = "paper",
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError("QuadVecEnv does not render; use a single QuadEnv to render")
        if expert not in _EXPERTS:
            raise ValueError(f"expert must be one of {_EXPERTS}, got {expert!r}")
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        n = int(num_envs)
        self.expert = expert
        self._core = BatchEnv(build_config(autoreset="same_step", **kwargs), n)
        self.config: dict[str, Any] = json.loads(self._core.config_json())
        obs_space = spaces.Box(-np.inf, np.inf, (self._core.obs_dim,), np.float32)
        if self.config["action_mode"] == "raw":
            act_space = spaces.Box(self.config["u_min"], self.config["u_max"], (4,), np.float32)
        else:
            act_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._views = [_SubEnv(self, i) for i in range(n)]
        self._seeded = np.zeros(n, dtype=bool)
        self._actions: Any = None
        super().__init__(n, obs_space, act_space)

    # -- SB3 VecEnv API -------------------------------------------------------------------------

    def reset(self) -> VecEnvObs:
        """Reset every sub-env (with the seeds and options set since the last reset)."""
        for i, s in enumerate(self._seeds):
            if s is not None or not self._seeded[i]:
                self._core.seed_env(i, rust_seed(seeding.np_random(s)[0]))
                self._seeded[i] = True
        obs = self._core.reset()
        changed = False
        for i, opts in enumerate(self._options):
            if not opts:
                continue
            unknown = set(opts) - {"state"}
            if unknown:
                raise ValueError(f"unknown reset options {sorted(unknown)}; supported: 'state'")
            self._core.set_state(i, [float(v) for v in np.ravel(opts["state"])])
            changed = True
        if changed:
            obs = self._core.observations()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        actions, self._actions = self._actions, None
        obs, rewards, terminated, truncated = self._core.step(actions)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            final = self._core.final_observations()
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = final[i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self._core.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self._views[i], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for i in self._get_indices(indices):
            setattr(self._views[i], attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        return [
            getattr(self._views[i], method_name)(*method_args, **method_kwargs)
            for i in self._get_indices(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]

    def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int | np.integer):
            indices = [int(indices)]
        return [int(i) % self.num_envs if -self.num_envs <= i < self.num_envs else _bad(i, self)
                for i in indices]  # fmt: skip

    # -- Extras ---------------------------------------------------------------------------------

    def expert_actions(self, kind: str | None = None) -> np.ndarray:
        """Actions ``(num_envs, 4)`` of the expert ``kind`` (``"paper"``, ``"tuned"`` or ``"pid"``)
        for every sub-env's current state, solved in parallel in Rust."""
        return self._core.expert_actions(kind or self.expert)

    @property
    def core(self) -> BatchEnv:
        """The underlying ``quadnmpc._core.BatchEnv``."""
        return self._core

    @property
    def states(self) -> np.ndarray:
        """True states ``(num_envs, 12)`` (a copy)."""
        return self._core.states()


def _bad(i: int, env: QuadVecEnv) -> int:
    raise IndexError(f"env index {i} out of range for {env.num_envs} envs")
