"""A native Stable-Baselines3 ``VecEnv`` over the Rust batch (SB3 is an optional extra).

SB3 does not accept a Gymnasium ``VectorEnv``; :class:`QuadVecEnv` implements SB3's own
interface on the same Rust batch as :class:`quadnmpc.vector.QuadVectorEnv`. Importing this module
needs ``stable-baselines3`` (``pip install 'quadnmpc[rl]'``); ``import quadnmpc`` does not.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from quadnmpc._core import BatchEnv, IndexOutOfRangeError, InvalidParameterError, StateError
from quadnmpc.envs._common import (
    action_space,
    check_expert,
    make_core,
    observation_space,
    reset_state_option,
    seed_core,
    state_row,
)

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
    ``get_wrapper_attr(name)``, ``set_wrapper_attr(name, value)`` (as Gymnasium's ``Env``).
    ``set_attr`` of any other name stores a per-sub-env attribute.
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
        """The task's name (``"samples"`` for a reference given by its samples)."""
        task = self._owner.config["task"]
        return task if isinstance(task, str) else next(iter(task))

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
        self._owner.core.set_state(self.index, state_row(state))

    def expert_action(self, kind: str | None = None) -> np.ndarray:
        """The expert's action for this sub-env's current state."""
        return self._owner.expert_actions(kind)[self.index]

    def get_wrapper_attr(self, name: str) -> Any:
        return getattr(self, name)

    def set_wrapper_attr(self, name: str, value: Any, *, force: bool = True) -> bool:
        """Set ``name`` (Gymnasium's ``Env.set_wrapper_attr``: there are no wrappers, so the
        attribute is set on this view; read-only attributes raise ``AttributeError``)."""
        if not force and not hasattr(self, name):
            return False
        setattr(self, name, value)
        return True


class QuadVecEnv(VecEnv):
    """``num_envs`` quadcopter envs as an SB3 ``VecEnv``, stepped in one Rust call.

    Takes every :class:`quadnmpc.envs.QuadEnv` argument except ``render_mode`` (applied to every
    sub-env). Semantics follow SB3's ``DummyVecEnv`` over ``QuadEnv``:

    * ``step`` returns ``(obs, rewards (float32), dones, infos)``; ``infos[i]`` is the single
      env's info plus ``"TimeLimit.truncated"`` (``full_info=True``, default; ``False`` keeps only
      the episode-end keys, for speed). A sub-env that finished is reset in the same step; its
      ``infos[i]`` is its terminal info plus ``"terminal_observation"`` and
      ``"TimeLimit.truncated"`` (truncated and not terminated), and ``reset_infos[i]`` its
      reset info — as ``DummyVecEnv`` over ``QuadEnv``.
    * ``max_episode_steps`` (default 300, ``-1``: no limit) is the episode length, owned by the
      Rust core (SB3's ``make_vec_env`` over ``gym.make`` uses ``TimeLimit`` instead; the single
      env then follows the wrapper).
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

    Bad actions (shape, dtype, NaN/∞, ``None``) raise ``ShapeError`` / ``NonFiniteError`` (both
    ``ValueError``) and change no sub-env.
    """

    def __init__(
        self,
        num_envs: int = 1,
        *,
        expert: str = "tuned",
        render_mode: str | None = None,
        full_info: bool = True,
        **kwargs: Any,
    ) -> None:
        if render_mode is not None:
            raise InvalidParameterError(
                "QuadVecEnv does not render; use a single QuadEnv to render"
            )
        self.expert = check_expert(expert)
        self.full_info = bool(full_info)
        self._core = self._new_core(num_envs, autoreset="same_step", **kwargs)
        n = self._core.num_envs
        self.config: dict[str, Any] = self._core.config()
        self._views = [_SubEnv(self, i) for i in range(n)]
        self._seeded = np.zeros(n, dtype=bool)
        self._actions: Any = _NO_ACTIONS
        super().__init__(n, observation_space(self._core), action_space(self.config))

    def _new_core(self, num_envs: Any, **kwargs: Any) -> BatchEnv:
        """The batch behind the env (a subclass may put it elsewhere, see ``quadnmpc.shm``)."""
        return make_core(num_envs, **kwargs)

    # -- SB3 VecEnv API -------------------------------------------------------------------------

    def reset(self) -> VecEnvObs:
        """Reset every sub-env (with the seeds and options set since the last reset)."""
        states = [reset_state_option(opts, {"state"}) for opts in self._options]
        rows = [None if x is None else state_row(x) for x in states]
        seed_core(self._core, self._seeds, self._seeded)
        obs = self._core.reset()
        for i, x in enumerate(rows):
            if x is not None:
                self._core.set_state(i, x)
        if any(x is not None for x in rows):
            obs = self._core.observations()
        self.reset_infos = (
            self._core.info_list() if self.full_info else [{} for _ in range(self.num_envs)]
        )
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is _NO_ACTIONS:
            raise StateError("step_wait() called without step_async()")
        actions, self._actions = self._actions, _NO_ACTIONS
        return self._step_result(*self._core.step(actions))

    def _step_result(
        self, obs: np.ndarray, rewards: np.ndarray, terminated: np.ndarray, truncated: np.ndarray
    ) -> VecEnvStepReturn:
        dones = terminated | truncated
        if self.full_info:
            infos: list[dict[str, Any]] = self._core.info_list()
            for info in infos:
                info["TimeLimit.truncated"] = False
        else:
            infos = [{} for _ in range(self.num_envs)]
        if dones.any():
            final = self._core.final_observations()
            terminal = self._core.info_list(terminal=True) if self.full_info else None
            for i in np.flatnonzero(dones):
                if terminal is not None:
                    self.reset_infos[i] = infos[i]
                    del self.reset_infos[i]["TimeLimit.truncated"]
                    infos[i] = terminal[i]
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

    def __getstate__(self) -> dict[str, Any]:
        return self.__dict__.copy()

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._views = [_SubEnv(self, i) for i in range(self.num_envs)]

    # -- Extras ---------------------------------------------------------------------------------

    def expert_actions(self, kind: str | None = None) -> np.ndarray:
        """Actions ``(num_envs, 4)`` of the expert ``kind`` (``"tuned"``, ``"paper"`` or ``"pid"``;
        default: the ``expert`` argument, ``"tuned"`` unless given) for every sub-env's current
        state, solved in parallel in Rust."""
        return self._core.expert_actions(kind or self.expert)

    @property
    def core(self) -> BatchEnv:
        """The underlying ``quadnmpc._core.BatchEnv``."""
        return self._core

    @property
    def states(self) -> np.ndarray:
        """True states ``(num_envs, 12)`` (a copy)."""
        return self._core.states()


class SentStepVecEnv(QuadVecEnv):
    """A :class:`QuadVecEnv` whose batch steps in other processes (a shared-memory server, Ray
    actors): ``step_async`` sends the step (a bad action raises there) and ``step_wait``
    receives it, so the caller's own work overlaps the stepping. The batch has ``send(actions)``
    and ``recv() -> (obs, rewards, terminated, truncated)``."""

    _sent = False

    def step_async(self, actions: np.ndarray) -> None:
        self._core.send(actions)
        self._sent = True

    def step_wait(self) -> VecEnvStepReturn:
        if not self._sent:
            raise StateError("step_wait() called without step_async()")
        self._sent = False
        return self._step_result(*self._core.recv())


def _bad(i: int, env: QuadVecEnv) -> int:
    raise IndexOutOfRangeError(f"env index {i} out of range for {env.num_envs} envs")


#: ``step_wait`` without a ``step_async`` (``None`` is an action, and a bad one).
_NO_ACTIONS = object()
