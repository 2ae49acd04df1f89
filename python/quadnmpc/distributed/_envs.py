"""Envs in Ray actors: a batch whose sub-envs are sharded over actors, behind the same vector envs.

:class:`RayBatchEnv` looks like the Rust ``BatchEnv`` (the methods the vector envs call) but
holds its ``num_envs`` sub-envs as contiguous shards, one native ``BatchEnv`` per Ray actor.
:class:`RayVecEnv` (SB3) and :class:`RayVectorEnv` (Gymnasium) are the in-process
``QuadVecEnv`` / ``QuadVectorEnv`` over it, so their semantics, seeding included, are those of
the in-process envs: the same seeds and actions give the same episodes bit for bit.

One step is one round trip: each actor steps its shard and sends back, with the step's arrays,
what the vector env will read next (the step's infos, the expert's actions for
``expert_in_info``, and for the shards where an episode ended the terminal observations and
infos). Per-env seeds are sent with the next reset.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from functools import partial
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from quadnmpc._core import (
    BatchEnv,
    InvalidParameterError,
    NonFiniteError,
    QuadnmpcError,
    ShapeError,
    StateError,
)
from quadnmpc.distributed._label import _positive_int, _ray
from quadnmpc.envs._common import make_core
from quadnmpc.vector import QuadVectorEnv

__all__ = ["EnvActorError", "RayBatchEnv", "RayVectorEnv", "shard_sizes"]


class EnvActorError(QuadnmpcError, RuntimeError):
    """An env actor died or failed; its sub-envs are gone (make a new env)."""


def shard_sizes(num_envs: int, num_actors: int) -> list[int]:
    """Contiguous shard sizes: ``num_envs`` split over ``num_actors`` as evenly as possible
    (the first shards one larger)."""
    base, extra = divmod(num_envs, num_actors)
    return [base + (k < extra) for k in range(num_actors)]


class _EnvShard:
    """The actor: one native ``BatchEnv`` of a shard's sub-envs."""

    def __init__(self, config: dict[str, Any], num_envs: int, threads: int) -> None:
        if threads > 0:
            os.environ["RAYON_NUM_THREADS"] = str(threads)
        self.core = BatchEnv(config, num_envs)

    def ping(self) -> bool:
        return True

    def node_id(self) -> str:
        import ray

        return ray.get_runtime_context().get_node_id()

    def call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        return getattr(self.core, name)(*args, **kwargs)

    def reset(
        self, seeds: Sequence[tuple[int, int]], mask: np.ndarray | None, plan: dict[str, Any]
    ) -> tuple[np.ndarray, dict[str, Any]]:
        for i, s in seeds:
            self.core.seed_env(i, s)
        obs = self.core.reset(mask)
        return obs, self._extras(plan, None)

    def step(
        self, actions: np.ndarray, plan: dict[str, Any]
    ) -> tuple[tuple[np.ndarray, ...], dict[str, Any]]:
        result = self.core.step(actions)
        done = result[2] | result[3]
        return result, self._extras(plan, done)

    def _extras(self, plan: dict[str, Any], done: np.ndarray | None) -> dict[str, Any]:
        core, out = self.core, {}
        if plan["info"] == "list":
            out["info_list"] = core.info_list()
        elif plan["info"] == "dict":
            out["infos"] = core.infos()
        if plan["expert"] is not None:
            out["expert_actions"] = core.expert_actions(plan["expert"])
        if plan["final"] and done is not None and done.any():
            out["final_observations"] = core.final_observations()
            if plan["info"] == "list":
                out["terminal_info_list"] = core.info_list(terminal=True)
            elif plan["info"] == "dict":
                out["terminal_infos"] = core.infos(terminal=True, mask=done)
        return out


#: Methods returning one array over the sub-envs (concatenated over the shards).
_CONCAT = frozenset(
    {"observations", "final_observations", "final_states", "states", "rewards", "reward_terms",
     "terminated", "truncated", "times", "step_counts", "costs", "inputs", "reference_states",
     "disturbance_forces", "expert_actions", "expert_inputs"}
)  # fmt: skip
#: Methods returning one list entry per sub-env.
_LISTS = frozenset({"info_list", "done_reasons"})
#: Methods of one sub-env, ``(i, ...)``.
_INDEXED = frozenset({"info", "reference_positions", "params", "phase", "set_state"})
#: Methods applied to every shard alike.
_BROADCAST = frozenset({"set_autoreset", "set_max_episode_steps"})
#: Methods that change the sub-envs (they drop what the last step prefetched).
_MUTATING = frozenset({"set_state", "set_autoreset", "set_max_episode_steps"})


class RayBatchEnv:
    """``num_envs`` sub-envs as ``num_actors`` contiguous shards, each a native ``BatchEnv`` in a
    Ray actor (the interface of ``quadnmpc._core.BatchEnv`` that the vector envs use, plus the
    per-env reads of their ``get_attr``).

    After a step, ``final_observations()`` and the terminal infos hold the rows of the sub-envs
    whose episode ended in that step (what the vector envs read); the other rows are zeros.

    Arguments:
        config: the env configuration (``quadnmpc.envs._config.build_config``).
        num_envs: sub-envs in all.
        num_actors: shards (default: one per CPU the cluster has, at most ``num_envs``).
        num_cpus: CPUs each actor reserves (and the rayon threads it steps with).
        actor_options: more ``.options(...)`` for the actors (``resources``,
            ``scheduling_strategy``, ``runtime_env`` …).
        start_timeout: seconds to wait for the actors to start (then :class:`EnvActorError`,
            e.g. when other work holds the CPUs they need).
        wait_for_cpus: a cluster with fewer CPUs in all than ``num_actors × num_cpus`` is an
            :class:`EnvActorError` at once (the actors could never start), unless this is
            ``True`` (an autoscaler may add nodes within ``start_timeout``).
    """

    def __init__(
        self,
        config: dict[str, Any],
        num_envs: int,
        *,
        num_actors: int | None = None,
        num_cpus: float = 1.0,
        actor_options: dict[str, Any] | None = None,
        start_timeout: float = 60.0,
        wait_for_cpus: bool = False,
    ) -> None:
        ray = _ray()
        if not ray.is_initialized():
            ray.init()
        # One world (a multi-vehicle config's shards hold whole worlds).
        m = int(dict(config.get("swarm") or {}).get("vehicles", 1))
        self._template = BatchEnv(config, m)
        if num_envs % m:
            raise InvalidParameterError(
                f"num_envs ({num_envs}) must be a multiple of swarm.vehicles ({m})"
            )
        worlds = num_envs // m
        if num_actors is None:
            num_actors = max(1, min(worlds, int(ray.cluster_resources().get("CPU", 1))))
        num_actors = _positive_int("num_actors", num_actors)
        if num_actors > worlds:
            raise InvalidParameterError(
                f"num_actors ({num_actors}) must not exceed num_envs ({num_envs})"
                + ("" if m == 1 else f" / swarm.vehicles ({m}): a shard holds whole worlds")
            )
        if not (isinstance(num_cpus, int | float) and num_cpus >= 0):
            raise InvalidParameterError(f"num_cpus must be >= 0, got {num_cpus!r}")
        cpus = float(ray.cluster_resources().get("CPU", 0.0))
        if not wait_for_cpus and num_actors * num_cpus > cpus + 1e-9:
            fit = int(cpus // num_cpus) if num_cpus > 0 else num_actors
            raise EnvActorError(
                f"{num_actors} env actors of num_cpus={num_cpus} need {num_actors * num_cpus:g} "
                f"CPUs and the cluster has {cpus:g}: they would never start. Pass "
                f"num_actors <= {max(fit, 1)} or num_cpus <= {cpus / num_actors:.3g} "
                "(wait_for_cpus=True waits start_timeout s for an autoscaler)"
            )
        self.num_envs = num_envs
        self.sizes = [m * k for k in shard_sizes(worlds, num_actors)]
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)]).astype(int)
        actor = ray.remote(_EnvShard).options(num_cpus=num_cpus, **dict(actor_options or {}))
        threads = max(1, int(num_cpus))
        self.actors = [actor.remote(config, n, threads) for n in self.sizes]
        self._plan: dict[str, Any] = {"info": None, "expert": None, "final": True}
        self._seeds: list[list[tuple[int, int]]] = [[] for _ in self.sizes]
        self._cache: dict[str, Any] = {}
        self._pending: list[Any] | None = None
        self._closed = False
        ready = [a.ping.remote() for a in self.actors]
        _, waiting = ray.wait(ready, num_returns=len(ready), timeout=start_timeout)
        if waiting:
            self.close()
            raise EnvActorError(
                f"{len(waiting)} of {len(ready)} env actors did not start within "
                f"{start_timeout} s: the cluster has {ray.cluster_resources().get('CPU', 0)} CPUs "
                f"for {len(ready)} actors of num_cpus={num_cpus}"
            )
        self._get(ready)

    # -- what is local ----------------------------------------------------------------------

    @property
    def obs_dim(self) -> int:
        return self._template.obs_dim

    @property
    def hover_input(self) -> float:
        return self._template.hover_input

    @property
    def input_bounds(self) -> tuple[float, float]:
        return self._template.input_bounds

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def num_actors(self) -> int:
        return len(self.actors)

    def config(self) -> dict[str, Any]:
        return self._template.config()

    def action_to_input(self, action: Any) -> list[float]:
        return self._template.action_to_input(action)

    def input_to_action(self, u: Any) -> list[float]:
        return self._template.input_to_action(u)

    def node_ids(self) -> list[str]:
        """The Ray node each shard's actor runs on."""
        self._check_open()
        return self._get(a.node_id.remote() for a in self.actors)

    def plan(self, *, info: str | None, expert: str | None, final: bool) -> None:
        """What every step and reset sends back besides its arrays: ``info`` ``"list"``
        (``info_list()``), ``"dict"`` (``infos()``) or ``None``; the actions of expert
        ``expert`` (or ``None``); with ``final``, the terminal observations and infos of the
        shards where an episode ended."""
        self._plan = {"info": info, "expert": expert, "final": bool(final)}

    # -- calls to the shards ----------------------------------------------------------------

    def _get(self, refs: Any) -> list[Any]:
        ray = _ray()
        try:
            return ray.get(list(refs))
        except ray.exceptions.RayTaskError as e:
            cause = e.cause if isinstance(e.cause, BaseException) else None
            if isinstance(cause, QuadnmpcError | ValueError | IndexError):
                raise cause from None
            raise EnvActorError(f"an env actor failed: {e}") from e
        except ray.exceptions.RayActorError as e:
            self._closed = True
            raise EnvActorError(
                f"an env actor died ({e.__class__.__name__}); its sub-envs are lost"
            ) from e

    def _all(self, name: str, *args: Any, **kwargs: Any) -> list[Any]:
        self._check_open()
        if name in _MUTATING:
            self._cache = {}
        return self._get(a.call.remote(name, *args, **kwargs) for a in self.actors)

    def _shard(self, i: Any) -> tuple[int, int]:
        if isinstance(i, bool) or not isinstance(i, int | np.integer):
            raise InvalidParameterError(f"env index must be an int, got {i!r}")
        if not 0 <= i < self.num_envs:
            from quadnmpc._core import IndexOutOfRangeError

            raise IndexOutOfRangeError(f"env index {i} out of range for {self.num_envs} envs")
        k = int(np.searchsorted(self.offsets, i, side="right")) - 1
        return k, int(i) - int(self.offsets[k])

    def _check_open(self) -> None:
        if self._closed:
            raise StateError("the env is closed")

    def __getattr__(self, name: str) -> Any:
        if name in _CONCAT:
            return partial(self._concat, name)
        if name in _LISTS:
            return partial(self._list, name)
        if name in _INDEXED:
            return partial(self._indexed, name)
        if name in _BROADCAST:
            return partial(self._broadcast, name)
        raise AttributeError(name)

    def _concat(self, name: str, *args: Any, **kwargs: Any) -> np.ndarray:
        key = name if name != "expert_actions" else ("expert_actions", *args, *kwargs.values())
        cached = self._cached(key)
        if cached is not None:
            return cached
        return np.concatenate(self._all(name, *args, **kwargs))

    def _list(self, name: str, terminal: bool = False) -> list[Any]:
        key = ("terminal_" if terminal else "") + name
        cached = self._cached(key)
        if cached is not None:
            return cached
        parts = self._all(name, terminal=terminal) if name == "info_list" else self._all(name)
        return [x for part in parts for x in part]

    def _indexed(self, name: str, i: Any, *args: Any, **kwargs: Any) -> Any:
        self._check_open()
        k, j = self._shard(i)
        if name in _MUTATING:
            self._cache = {}
        return self._get([self.actors[k].call.remote(name, j, *args, **kwargs)])[0]

    def _broadcast(self, name: str, *args: Any) -> None:
        self._all(name, *args)

    def _cached(self, key: Any) -> Any:
        """A prefetched result of the last step or reset, merged over the shards, or ``None``."""
        if key == ("expert_actions", self._plan["expert"]):
            key = "expert_actions"
        if not isinstance(key, str) or key not in self._cache:
            return None
        parts = self._cache[key]
        if key == "terminal_infos":
            return _merge_infos(parts, self.sizes)
        if key == "infos":
            return _merge_infos(parts, self.sizes)
        if key in ("info_list", "terminal_info_list"):
            # Handed out once: the caller owns (and may edit) these dicts, as the batch's own.
            del self._cache[key]
            out: list[Any] = []
            for part, n in zip(parts, self.sizes, strict=True):
                out.extend(part if part is not None else [{} for _ in range(n)])
            return out
        if key == "final_observations":
            return np.concatenate(
                [
                    p if p is not None else np.zeros((n, self.obs_dim), np.float32)
                    for p, n in zip(parts, self.sizes, strict=True)
                ]
            )
        return np.concatenate(parts)

    def infos(self, terminal: bool = False, mask: Any = None, keys: Any = None) -> dict[str, Any]:
        if keys is not None:
            wanted = {str(k) for k in keys}
            return {k: v for k, v in self.infos(terminal, mask).items()
                    if k in wanted or (k[:1] == "_" and k[1:] in wanted)}  # fmt: skip
        if not terminal and mask is None and "infos" in self._cache:
            return self._cached("infos")
        if terminal and "terminal_infos" in self._cache and mask is not None:
            if np.array_equal(np.asarray(mask), self._cache["done"]):
                return self._cached("terminal_infos")
        self._check_open()
        masks = [None] * len(self.actors) if mask is None else self._split(np.asarray(mask))
        parts = self._get(
            a.call.remote("infos", terminal=terminal, mask=m)
            for a, m in zip(self.actors, masks, strict=True)
        )
        return _merge_infos(parts, self.sizes)

    # -- seeding, reset, step ---------------------------------------------------------------

    def seed_env(self, i: int, seed: int) -> None:
        """Seed sub-env ``i`` (sent with the next reset)."""
        self._check_open()
        k, j = self._shard(i)
        self._seeds[k].append((j, int(seed)))

    def seed(self, seeds: Sequence[int]) -> None:
        if len(seeds) != self.num_envs:
            raise ShapeError(f"need {self.num_envs} seeds, got {len(seeds)}")
        for i, s in enumerate(seeds):
            self.seed_env(i, s)

    def reset(self, mask: Any = None) -> np.ndarray:
        self._check_open()
        masks = [None] * len(self.actors) if mask is None else self._split(np.asarray(mask))
        seeds, self._seeds = self._seeds, [[] for _ in self.sizes]
        results = self._get(
            a.reset.remote(s, m, self._plan)
            for a, s, m in zip(self.actors, seeds, masks, strict=True)
        )
        self._keep([extras for _, extras in results], None)
        return np.concatenate([obs for obs, _ in results])

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        self.send(actions)
        return self.recv()

    def send(self, actions: Any) -> None:
        """Start a step of every shard with ``actions`` ``(num_envs, 4)`` (checked here: a bad
        action raises before any shard moves) and return at once."""
        self._check_open()
        if self._pending is not None:
            raise StateError("a step is already under way: recv() it first")
        a = _checked_actions(actions, self.num_envs)
        self._cache = {}
        self._pending = [
            actor.step.remote(a[lo:hi], self._plan)
            for actor, lo, hi in zip(self.actors, self.offsets[:-1], self.offsets[1:], strict=True)
        ]

    def recv(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Wait for the step started by :meth:`send`; ``(obs, rewards, terminated, truncated)``."""
        if self._pending is None:
            raise StateError("recv() called without send()")
        pending, self._pending = self._pending, None
        results = self._get(pending)
        out = tuple(np.concatenate([r[0][j] for r in results]) for j in range(4))
        self._keep([extras for _, extras in results], out[2] | out[3])
        return out  # type: ignore[return-value]

    def _keep(self, extras: list[dict[str, Any]], done: np.ndarray | None) -> None:
        keys = {k for e in extras for k in e}
        self._cache = {k: [e.get(k) for e in extras] for k in keys}
        if done is not None:
            self._cache["done"] = done

    def _split(self, mask: np.ndarray) -> list[np.ndarray]:
        if mask.shape != (self.num_envs,):
            raise ShapeError(f"mask must be ({self.num_envs},), got {mask.shape}")
        return [mask[lo:hi] for lo, hi in zip(self.offsets[:-1], self.offsets[1:], strict=True)]

    def close(self) -> None:
        """Stop the actors (their sub-envs are gone)."""
        if self._closed:
            return
        self._closed = True
        self._cache = {}
        ray = _ray()
        for a in self.actors:
            ray.kill(a)

    def __repr__(self) -> str:
        return f"RayBatchEnv(num_envs={self.num_envs}, shards={self.sizes})"


def _merge_infos(parts: list[dict[str, Any] | None], sizes: list[int]) -> dict[str, Any]:
    """Batched info dicts of the shards as one (a missing shard: every key masked out, zeros)."""
    template = next((p for p in parts if p is not None), {})
    out = {}
    for key, value in template.items():
        pieces = []
        for p, n in zip(parts, sizes, strict=True):
            if p is not None:
                pieces.append(p[key])
            elif value.dtype == object:
                pieces.append(np.full(n, None, dtype=object))
            else:
                pieces.append(np.zeros((n, *value.shape[1:]), dtype=value.dtype))
        out[key] = np.concatenate(pieces)
    return out


def _checked_actions(actions: Any, n: int) -> np.ndarray:
    """The actions as the Rust batch checks them (so a bad one changes no shard)."""
    if isinstance(actions, np.ndarray):
        # One rule for arrays and lists: integer, boolean and float16 arrays become float64.
        if actions.dtype.kind in "iub" or actions.dtype == np.float16:
            actions = actions.astype(np.float64)
        if actions.dtype not in (np.float32, np.float64):
            raise ShapeError(
                "`action` dtype must be a real number type (float, integer or bool), "
                f"got {actions.dtype}"
            )
        a = actions
    else:
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError):
            raise ShapeError(f"`action` must be an (n, 4) float array, got {actions!r}") from None
    if a.shape != (n, 4):
        raise ShapeError(f"`action` has shape {a.shape}, expected ({n}, 4) (float32 or float64)")
    bad = ~np.isfinite(a)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise NonFiniteError(f"non-finite action for env {i} (component {j}): {a[i, j]}")
    return a


class _RayCore:
    """Mixed in before an in-process env class: its batch is a :class:`RayBatchEnv`."""

    _factory: Any

    def _ray_from(self, **options: Any) -> None:
        self._factory = partial(RayBatchEnv, **options)

    def _new_core(self, num_envs: Any, **kwargs: Any) -> Any:
        return make_core(num_envs, factory=self._factory, **kwargs)


class RayVectorEnv(_RayCore, QuadVectorEnv):
    """:class:`~quadnmpc.vector.QuadVectorEnv` whose sub-envs live in Ray actors.

    Takes every ``QuadVectorEnv`` argument plus ``num_actors`` (shards; default one per CPU of
    the cluster), ``num_cpus`` (per actor), ``actor_options``, ``start_timeout`` and
    ``wait_for_cpus`` (see :class:`RayBatchEnv`). The same seeds and actions give the same
    observations, rewards, flags and infos as ``QuadVectorEnv`` bit for bit. A dead actor is an
    :class:`EnvActorError`.
    """

    def __init__(
        self,
        num_envs: int = 1,
        *,
        num_actors: int | None = None,
        num_cpus: float = 1.0,
        actor_options: dict[str, Any] | None = None,
        start_timeout: float = 60.0,
        wait_for_cpus: bool = False,
        **kwargs: Any,
    ) -> None:
        self._ray_from(num_actors=num_actors, num_cpus=num_cpus, actor_options=actor_options,
                       start_timeout=start_timeout, wait_for_cpus=wait_for_cpus)  # fmt: skip
        super().__init__(num_envs, **kwargs)
        self._core.plan(
            info="dict",
            expert=self.expert if self.expert_in_info else None,
            final=self.autoreset_mode == AutoresetMode.SAME_STEP,
        )

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Any]:
        self.send(actions)
        return self.recv()

    def send(self, actions: Any) -> None:
        """Start a step on the actors and return at once (a bad action raises here)."""
        self._core.send(actions)

    def recv(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Wait for the step started by :meth:`send`; what ``step`` returns."""
        return self._step_result(*self._core.recv())

    def __repr__(self) -> str:
        return (
            f"RayVectorEnv({self.config['task']}, num_envs={self.num_envs}, "
            f"shards={self._core.sizes})"
        )


def _vec_env_class() -> type:
    from quadnmpc.sb3 import SentStepVecEnv

    class RayVecEnv(_RayCore, SentStepVecEnv):
        """:class:`~quadnmpc.sb3.QuadVecEnv` (SB3) whose sub-envs live in Ray actors.

        Takes every ``QuadVecEnv`` argument plus ``num_actors``, ``num_cpus``,
        ``actor_options``, ``start_timeout`` and ``wait_for_cpus`` (see :class:`RayVectorEnv`).
        ``step_async`` sends the step to the actors and ``step_wait`` gathers it, so the
        learner's work overlaps the actors'. Same seeds and actions give the same episodes
        as ``QuadVecEnv``, bit for bit.
        """

        def __init__(
            self,
            num_envs: int = 1,
            *,
            num_actors: int | None = None,
            num_cpus: float = 1.0,
            actor_options: dict[str, Any] | None = None,
            start_timeout: float = 60.0,
            wait_for_cpus: bool = False,
            **kwargs: Any,
        ) -> None:
            self._ray_from(num_actors=num_actors, num_cpus=num_cpus, actor_options=actor_options,
                           start_timeout=start_timeout, wait_for_cpus=wait_for_cpus)  # fmt: skip
            super().__init__(num_envs, **kwargs)
            self._core.plan(info="list" if self.full_info else None, expert=None, final=True)

        def __repr__(self) -> str:
            return f"RayVecEnv(num_envs={self.num_envs}, shards={self._core.sizes})"

    return RayVecEnv
