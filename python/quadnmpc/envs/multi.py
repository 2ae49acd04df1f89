"""Several quadcopters in one world as a PettingZoo ``ParallelEnv`` (:class:`MultiQuadEnv`).

One world of ``vehicles`` quadcopters is one Rust batch of that many rows (the ``swarm`` setting
of ``EnvConfig``): each agent's observation, action, reward and flags are its row's, and the
world steps, collides and resets in one Rust call. For parameter-shared training over many
worlds, :class:`quadnmpc.vector.QuadVectorEnv` with ``swarm=`` and ``num_envs = worlds ×
vehicles`` gives one sub-env per agent (SuperSuit's ``pettingzoo_env_to_vec_env`` layout).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from quadnmpc._core import InvalidParameterError
from quadnmpc.envs._common import action_space, make_core, observation_space, rust_seed
from quadnmpc.envs._config import count

try:
    from pettingzoo import ParallelEnv
except ImportError as err:  # pragma: no cover - the extra is part of the test install
    raise ImportError(
        "quadnmpc.envs.multi needs PettingZoo: pip install 'quadnmpc[multi]'"
    ) from err

__all__ = ["MultiQuadEnv", "env", "parallel_env"]


class MultiQuadEnv(ParallelEnv):
    """``vehicles`` quadcopters of the seed paper in one world, as a PettingZoo ``ParallelEnv``.

    Agents ``"quad_0" … "quad_{M-1}"``; each one's observation is the single-vehicle
    observation of :class:`quadnmpc.envs.QuadEnv` against its own reference, then (with
    ``neighbours = K``) the ``K`` nearest other vehicles: their position and velocity relative
    to it and a presence flag (7 entries each, nearest first; ``observation_names(...,
    neighbours=K)``); with ``neighbour_range = r`` only the others within ``r`` metres (a
    sensing range: farther ones are absent, all zeros). Actions and rewards are the
    single-vehicle ones.

    Layouts: ``"formation"`` (the task's reference translated per vehicle: by default a
    horizontal ring whose neighbours are 1 m apart, or ``{"formation": {"offsets": [[x, y, z],
    ...], "delays": [s, ...]}}``; with ``task="hover"`` a multi-hover) and ``"swap"`` (the
    antipodal swap: vehicles on a circle of radius 2 m at 1 m height fly minimum-jerk lines
    through the centre in 8 s; ``{"swap": {"radius", "height", "duration"}}``).

    Vehicles are spheres of ``radius`` (default 0.3 m): two closer than ``2·radius`` collide
    (``info["cost"] = 1``, the Safety-Gymnasium convention; ``info["clearance"]`` is the
    distance to the nearest obstacle surface or other vehicle's sphere). A collision
    terminates both (``terminate_on_collision``). ``end="world"`` (default): any termination
    ends the world's episode, the other agents are truncated (``done_reason == "partner"``) and
    ``env.agents`` empties; ``end="vehicle"``: a terminated agent leaves ``env.agents`` and the
    others fly on until the time limit or the last one leaves.

    Every other keyword is a :class:`quadnmpc.envs.QuadEnv` argument (``action_mode``,
    ``reward``, ``randomize_init``, ``max_episode_steps``, ...). With one vehicle the env is
    :class:`quadnmpc.envs.QuadEnv` of the same arguments bit for bit (same seed, same episode).

    ``reset(seed=s)`` seeds agent ``i`` as ``QuadEnv.reset(seed=s + i)`` does.
    """

    metadata = {"name": "quadnmpc_multi_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(
        self,
        vehicles: int = 4,
        *,
        layout: str | Mapping[str, Any] = "formation",
        neighbours: int | None = None,
        neighbour_range: float | None = None,
        radius: float | None = None,
        terminate_on_collision: bool = True,
        end: str = "world",
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        if render_mode is not None:
            raise InvalidParameterError("MultiQuadEnv does not render")
        if "swarm" in kwargs:
            raise InvalidParameterError(
                "MultiQuadEnv builds its `swarm` setting itself: give vehicles=, layout=, "
                "neighbours=, neighbour_range=, radius=, terminate_on_collision= and end= "
                "instead"
            )
        m = count("vehicles", vehicles, minimum=1, maximum=64)
        if end not in ("world", "vehicle"):
            raise InvalidParameterError(f"`end` must be 'world' or 'vehicle', got {end!r}")
        k = min(m - 1, 3) if neighbours is None else count("neighbours", neighbours)
        swarm: dict[str, Any] = {
            "vehicles": m,
            "layout": layout,
            "neighbours": k,
            "terminate_on_collision": bool(terminate_on_collision),
            "end": end,
        }
        if radius is not None:
            swarm["radius"] = radius
        if neighbour_range is not None:
            swarm["neighbour_range"] = neighbour_range
        self._core = make_core(m, autoreset="disabled", swarm=swarm, **kwargs)
        self.render_mode = None
        self.config: dict[str, Any] = self._core.config()
        self.possible_agents: list[str] = [f"quad_{i}" for i in range(m)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.observation_spaces = {a: observation_space(self._core) for a in self.possible_agents}
        self.action_spaces = {a: action_space(self.config) for a in self.possible_agents}
        self._seeded = False
        self._idle = np.zeros((m, 4), dtype=np.float32)

    @property
    def num_vehicles(self) -> int:
        """Vehicles in the world."""
        return len(self.possible_agents)

    def observation_space(self, agent: str) -> spaces.Box:
        """The observation space of ``agent`` (the same object on every call)."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        """The action space of ``agent`` (the same object on every call)."""
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start the world's episode; ``seed=s`` seeds agent ``i`` as ``QuadEnv`` seed ``s + i``
        (``None`` continues the generators, seeded from entropy on the first reset). No option
        is read (PettingZoo's API test passes some)."""
        if seed is not None or not self._seeded:
            base = None if seed is None else count("seed", seed)
            for i in range(self.num_vehicles):
                s = None if base is None else base + i
                self._core.seed_env(i, rust_seed(seeding.np_random(s)[0]))
            self._seeded = True
        obs = self._core.reset()
        self.agents = list(self.possible_agents)
        infos = self._core.info_list()
        return (
            {a: obs[i].copy() for i, a in enumerate(self.agents)},
            {a: infos[i] for i, a in enumerate(self.agents)},
        )

    def step(self, actions: Mapping[str, Any]) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Step every agent still in ``env.agents`` with its action (agents without one, or
        that have left, hold the hover action 0 — they are not stepped once left).

        Raises:
            InvalidParameterError: for an action of an agent not in ``env.agents``.
            ShapeError, NonFiniteError: for a bad action (nothing changes).
        """
        unknown = [a for a in actions if a not in self.agents]
        if unknown:
            raise InvalidParameterError(f"actions for agents not in env.agents: {unknown}")
        a = self._idle.copy()
        for agent, act in actions.items():
            a[self._index[agent]] = np.asarray(act, dtype=np.float32).reshape(4)
        obs, rewards, term, trunc = self._core.step(a)
        infos = self._core.info_list()
        live = self.agents
        out = (
            {ag: obs[self._index[ag]].copy() for ag in live},
            {ag: float(rewards[self._index[ag]]) for ag in live},
            {ag: bool(term[self._index[ag]]) for ag in live},
            {ag: bool(trunc[self._index[ag]]) for ag in live},
            {ag: infos[self._index[ag]] for ag in live},
        )
        self.agents = [ag for ag in live if not (out[2][ag] or out[3][ag])]
        return out

    def state(self) -> np.ndarray:
        """The world's state: every vehicle's 12-state, ``(M·12,)`` float64."""
        return self._core.states().reshape(-1).copy()

    @property
    def state_space(self) -> spaces.Box:
        """Space of :meth:`state`."""
        return spaces.Box(-np.inf, np.inf, (12 * self.num_vehicles,), np.float64)

    def close(self) -> None:
        """Release nothing (the Rust batch is freed with the env)."""


def parallel_env(**kwargs: Any) -> MultiQuadEnv:
    """PettingZoo's module convention: the parallel env (:class:`MultiQuadEnv` of ``kwargs``)."""
    return MultiQuadEnv(**kwargs)


def env(**kwargs: Any) -> Any:
    """PettingZoo's module convention: the AEC form of :func:`parallel_env` (agents act in turn;
    the world steps once all present agents have acted), by PettingZoo's ``parallel_to_aec``."""
    from pettingzoo.utils import parallel_to_aec

    return parallel_to_aec(parallel_env(**kwargs))
