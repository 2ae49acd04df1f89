"""Imitation with parameter sharing on several vehicles per world (``swarm=``): one policy that
every vehicle runs on its own observation (its reference errors, look-ahead and nearest
neighbours), trained by DAgger on the multi-vehicle NMPC expert's labels.

- :func:`dagger` — rounds of batched worlds: the first flies the expert, later ones the learner
  with the expert's action executed with probability ``beta ** k`` per vehicle and step; every
  visited vehicle state is labelled by the expert (which keeps the vehicles apart) in one Rust
  call per step; the learner is refitted on all labels so far and validated on held-out worlds.
- :func:`evaluate` — fly a policy (or the expert) alone over held-out worlds: the share that
  finishes without a contact or any termination, the tracking rms and the closest approach.
- :func:`ppo` — SB3 PPO with parameter sharing over the vector form (one sub-env per vehicle),
  the task's PPO recipe: the multi-agent RL baseline beside DAgger.
- :func:`collect` — the expert's flights as a per-agent Minari dataset (one episode per vehicle
  of each world, with its world's states), for behaviour cloning with parameter sharing
  (:func:`quadnmpc.learn.imitate.bc`) or any offline learner; :func:`recover_env` rebuilds the
  world as a :class:`~quadnmpc.envs.multi.MultiQuadEnv`.

The learner, its normalisation and the run format are :mod:`quadnmpc.learn.imitate`'s; the
saved ``run.json`` settings hold the ``swarm`` setting, so the policy is flown by
:class:`quadnmpc.envs.multi.MultiQuadEnv` or the vector envs with those settings.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from quadnmpc._core import InvalidParameterError
from quadnmpc._progress import Progress
from quadnmpc.envs import V1_KWARGS
from quadnmpc.envs._common import check_expert, make_core
from quadnmpc.learn.data import _algorithm, _batch, claim, dataset_settings, seeded_core, write
from quadnmpc.learn.imitate import (
    _checkpoint,
    _Normalizer,
    _set_std,
    _wrap,
    fit,
    new_policy,
    rollout,
)
from quadnmpc.learn.train import TrainedPolicy, recipe, save, train
from quadnmpc.learn.worlds import _row_seeds, _vehicles, evaluate

__all__ = [
    "SCENARIOS",
    "Blind",
    "SWARM_INIT_NOISE",
    "collect",
    "dagger",
    "dataset_id",
    "evaluate",
    "leaderboard",
    "leaderboard_table",
    "neighbour_columns",
    "pad_neighbours",
    "ppo",
    "recover_env",
    "swarm_settings",
]

#: The swarm leaderboard's scenarios: ``swarm_settings`` arguments.
SCENARIOS: dict[str, dict[str, Any]] = {
    "formation4": {"task": "figure8", "vehicles": 4, "layout": "formation"},
    "swap8": {"task": "hover", "vehicles": 8, "layout": "swap"},
}
#: The random starts of the swarm tasks (``init_noise`` half-widths per axis: m, rad, m/s,
#: rad/s), narrower than a single vehicle's ``-v1`` starts (0.5 m): the default ring's
#: neighbours are 1 m apart and touch at 0.6 m, so 0.5 m starts put vehicles in contact
#: before any control acts (the separating expert flew 37 of 40 held-out formation worlds
#: cleanly with them, 40 of 40 with these; docs/multi.md).
SWARM_INIT_NOISE: dict[str, float] = {"position": 0.2, "attitude": 0.1, "velocity": 0.2,
                                      "rates": 0.1}  # fmt: skip
#: Experts by leaderboard name.
_EXPERTS = {"nmpc-tuned": "tuned", "nmpc-paper": "paper", "pid": "pid"}


def swarm_settings(
    task: str = "figure8",
    vehicles: int = 4,
    layout: str | Mapping[str, Any] = "formation",
    neighbours: int | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    neighbour_range: float | None = None,
) -> dict[str, Any]:
    """The env settings of a swarm task: ``task``'s ``-v1`` settings (relative actions, tracking
    reward, random starts of :data:`SWARM_INIT_NOISE`) and ``swarm = {vehicles, layout,
    neighbours}`` (default ``min(3, vehicles − 1)`` neighbours; with ``neighbour_range``, only
    those within it), ``env_kwargs`` on top."""
    k = min(3, vehicles - 1) if neighbours is None else neighbours
    swarm: dict[str, Any] = {"vehicles": vehicles, "layout": layout, "neighbours": k}
    if neighbour_range is not None:
        swarm["neighbour_range"] = neighbour_range
    return {"task": task, **V1_KWARGS, "init_noise": dict(SWARM_INIT_NOISE), "swarm": swarm,
            **dict(env_kwargs or {})}  # fmt: skip


def leaderboard(
    policies: list[str], scenario: str = "formation4", worlds: int = 100, seed: int = 50_000_000
) -> list[dict[str, Any]]:
    """Fly each policy (``nmpc-tuned``, ``nmpc-paper``, ``pid`` — the env's expert, the PID
    without any separation — or a run folder of :func:`dagger`) over the same ``worlds``
    held-out worlds of ``scenario`` (:data:`SCENARIOS`); one :func:`evaluate` row each, with
    the policy's name. A run flies with its own settings on the scenario's task, layout and
    starts (its vehicle count must match).

    Raises:
        InvalidParameterError: an unknown scenario or policy, or a run for another vehicle
            count.
    """
    from quadnmpc.learn.train import load

    if scenario not in SCENARIOS:
        raise InvalidParameterError(
            f"unknown swarm scenario {scenario!r}; expected {list(SCENARIOS)}"
        )
    spec = SCENARIOS[scenario]
    base = swarm_settings(**spec)
    rows = []
    for name in policies:
        if name in _EXPERTS:
            row = evaluate(None, base, worlds, seed=seed, expert=_EXPERTS[name])
        elif (Path(name) / "run.json").is_file():
            policy = load(name)
            own = dict(policy.settings)
            if _vehicles(own) != spec["vehicles"]:
                raise InvalidParameterError(
                    f"{name} was trained for {_vehicles(own)} vehicles, {scenario} has "
                    f"{spec['vehicles']}"
                )
            own["task"] = spec["task"]
            own["swarm"] = {**own["swarm"], "layout": spec["layout"]}
            # the scenario's starts for every row (a run saved before SWARM_INIT_NOISE has none)
            own["init_noise"] = base["init_noise"]
            row = evaluate(policy, own, worlds, seed=seed)
        else:
            raise InvalidParameterError(
                f"no policy {name!r}: give {', '.join(_EXPERTS)} or a run folder of "
                "quadnmpc.learn.swarm.dagger or .ppo"
            )
        rows.append({"policy": name, "scenario": scenario,
                     **{k: v for k, v in row.items() if k != "clean"}})  # fmt: skip
    return rows


def leaderboard_table(rows: list[dict[str, Any]]) -> str:
    """The rows of :func:`leaderboard` as a Markdown table."""
    lines = [
        "| policy | scenario | worlds | flown cleanly | with contact | ended early | rms [m] "
        "| closest [m] |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        closest = "—" if r["closest_m"] is None else f"{r['closest_m']:.3f}"
        lines.append(
            f"| {r['policy']} | {r['scenario']} | {r['worlds']} | {r['success']:.0%} "
            f"| {r['worlds_with_contact']} | {r['worlds_ended_early']} | {r['rms_m']:.4f} "
            f"| {closest} |"
        )
    return "\n".join(lines)


def dagger(
    task: str = "figure8",
    vehicles: int = 4,
    layout: str | Mapping[str, Any] = "formation",
    expert: str = "tuned",
    *,
    iterations: int = 8,
    worlds: int = 64,
    epochs: int = 15,
    beta: float = 0.5,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    out: str | Path | None = None,
    log_std: float = -1.6,
    max_steps: int | None = 100,
    lr: float = 5e-4,
    phase_zero: float = 0.5,
    validation: int = 50,
    start_scale: float = 1.0,
    through_contacts: bool = False,
    solo: int = 0,
    solo_scale: float = 1.3,
    neighbour_range: float | None = None,
    progress: bool | None = None,
) -> TrainedPolicy:
    """DAgger with parameter sharing: ``iterations`` rounds of ``worlds`` worlds of ``vehicles``
    (random starts; a ``phase_zero`` share of the worlds at the reference's phase 0, the rest
    at a random phase; every episode cut after ``max_steps``). Round 0 flies the expert, round
    ``k ≥ 1`` the learner with the expert's action executed with probability ``beta ** k`` per
    vehicle and step; every visited vehicle state's expert action is added to the data, and the
    learner is trained for ``epochs`` passes over all of it. After each round the learner is
    flown alone over ``validation`` held-out worlds (:func:`evaluate`); the returned learner is
    the best round's (highest success, then lowest rms; ``info["best_iteration"]``,
    ``info["evaluations"]``). With ``out``, every round that is the best so far is saved there
    as it ends (``"complete": false`` until the run finishes).

    ``start_scale`` widens (> 1) the training worlds' random starts (:data:`SWARM_INIT_NOISE`
    times it; validation keeps the task's own), as the single-vehicle recipe's does;
    ``through_contacts`` lets the training worlds fly on after a contact
    (``terminate_on_collision=False``), so the expert labels the states where vehicles touch
    and part again instead of the episode ending there.

    ``solo`` adds that many lone-vehicle episodes to every round, flown as the single-vehicle
    recipe flies its own (:func:`quadnmpc.learn.imitate.dagger`: the task's ``-v1`` random
    starts, ``solo_scale`` times as wide, the same ``phase_zero`` split, the same learner and
    mixing): a vehicle with no neighbour is a state of the task too (its neighbour slots are
    all zeros, "absent"), and the expert's label there is the single-vehicle NMPC's. They teach
    the tracking the swarm worlds' narrow starts do not reach (docs/multi.md).
    ``neighbour_range`` observes only the neighbours within it (the learner's sensing range;
    saved with the run's settings).

    Raises:
        InvalidParameterError: bad counts, ``beta`` or ``phase_zero`` outside [0, 1],
            ``start_scale`` or ``solo_scale`` not > 0, or an unknown expert.
    """
    check_expert(expert)
    if min(iterations, worlds, epochs, vehicles) < 1 or min(validation, solo) < 0:
        raise InvalidParameterError(
            "iterations, worlds, epochs and vehicles must be >= 1, validation and solo >= 0"
        )
    if not (0.0 <= beta <= 1.0 and 0.0 <= phase_zero <= 1.0):
        raise InvalidParameterError(
            f"beta and phase_zero must be in [0, 1], got {beta!r}, {phase_zero!r}"
        )
    for name, scale in (("start_scale", start_scale), ("solo_scale", solo_scale)):
        if not (np.isfinite(scale) and scale > 0.0):
            raise InvalidParameterError(f"{name} must be > 0, got {scale!r}")
    settings = swarm_settings(task, vehicles, layout, None, env_kwargs, neighbour_range)
    m = vehicles
    train_settings = {
        **settings,
        "init_noise": {k: v * start_scale for k, v in settings["init_noise"].items()},
        "swarm": {
            **settings["swarm"],
            "terminate_on_collision": (
                not through_contacts and settings["swarm"].get("terminate_on_collision", True)
            ),
        },
    }
    lone = _solo_settings(settings, solo_scale) if solo else None
    model = new_policy(task, settings, seed)
    rng = np.random.default_rng(seed)
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    rms = None
    best: tuple[Any, int, Any, Any] | None = None
    evaluations: list[dict[str, Any]] = []
    info: dict[str, Any] = {"algo": "ppo", "task": task, "seed": seed, "method": "dagger-swarm",
                            "expert": expert, "vehicles": m, "iterations": iterations,
                            "worlds": worlds, "epochs": epochs, "beta": beta,
                            "phase_zero": phase_zero, "validation": validation,
                            "max_steps": max_steps, "start_scale": start_scale,
                            "through_contacts": through_contacts, "solo": solo,
                            "solo_scale": solo_scale, "neighbour_range": neighbour_range,
                            "evaluations": evaluations}  # fmt: skip
    started = time.perf_counter()
    rounds = Progress(iterations, f"quadnmpc dagger-swarm {task}", "round", enabled=progress)
    n_zero = int(round(phase_zero * worlds))
    for k in range(iterations):
        p_expert = 1.0 if k == 0 else beta**k
        learner = None if k == 0 else _wrap(model, rms, settings, info)
        base = seed + k * worlds * m
        x, y = [], []
        for part, count, offset in (
            ({**train_settings, "random_phase": False}, n_zero, 0),
            (train_settings, worlds - n_zero, n_zero),
        ):
            if count:
                seeds = _row_seeds(base + offset * m, count, m)
                px, py, _ = rollout(part, expert, seeds, learner, p_expert, rng, max_steps)
                x.append(px)
                y.append(py)
        if lone is not None:
            n_lone = int(round(phase_zero * solo))
            first = seed + iterations * worlds * m + 2_000_000 + k * solo
            padded = None if learner is None else _Padded(learner, settings)
            for part, lo, hi in (
                ({**lone, "random_phase": False}, 0, n_lone),
                (lone, n_lone, solo),
            ):
                if hi > lo:
                    seeds = list(range(first + lo, first + hi))
                    px, py, _ = rollout(part, expert, seeds, padded, p_expert, rng, max_steps)
                    x.append(pad_neighbours(px, settings))
                    y.append(py)
        xs.append(np.concatenate(x))
        ys.append(np.concatenate(y))
        allx, ally = np.concatenate(xs), np.concatenate(ys)
        rms = _Normalizer(allx).rms
        fit(model, rms, allx, ally, epochs=epochs, seed=seed + k, lr=lr)
        record: dict[str, Any] = {"iteration": k, "p_expert": p_expert, "pairs": int(len(allx)),
                                  "wall_s": time.perf_counter() - started}  # fmt: skip
        if validation:
            held = seed + iterations * worlds * m + 1_000_000
            ev = evaluate(_wrap(model, rms, settings, info), settings, validation, seed=held,
                          expert=expert)  # fmt: skip
            record.update({"validation_success": ev["success"], "validation_rms_m": ev["rms_m"],
                           "validation_contacts": ev["worlds_with_contact"],
                           "validation_ended_early": ev["worlds_ended_early"]})  # fmt: skip
        evaluations.append(record)
        score = (record.get("validation_success", 0.0), -record.get("validation_rms_m", 0.0))
        if best is None or score > best[0]:
            best = (score, k, copy.deepcopy(model.policy.state_dict()), copy.deepcopy(rms))
            if out is not None:  # an interrupted run keeps its best round
                _checkpoint(model, rms, settings, info, record, log_std, out)
        rounds.update(1, f"round {k}: held-out worlds flown cleanly "
                         f"{record.get('validation_success', float('nan')):.0%}")  # fmt: skip
    rounds.close()
    assert best is not None
    _, info["best_iteration"], weights, rms = best
    model.policy.load_state_dict(weights)
    _set_std(model, log_std)
    info["wall_s"] = time.perf_counter() - started
    info["complete"] = True
    policy = _wrap(model, rms, settings, info)
    if out is not None:
        save(policy, out)
    return policy


def _solo_settings(settings: Mapping[str, Any], scale: float) -> dict[str, Any]:
    """A lone vehicle of the swarm task ``settings``: its ``-v1`` settings without the swarm,
    random starts of the single-vehicle env's widths times ``scale``."""
    lone = {k: v for k, v in settings.items() if k not in ("swarm", "init_noise")}
    widths = make_core(1, **lone).config()["init"]
    keys = ("position", "attitude", "velocity", "rates")
    return {**lone, "init_noise": {key: widths[key] * scale for key in keys}}


def pad_neighbours(obs: np.ndarray, settings: Mapping[str, Any]) -> np.ndarray:
    """Lone-vehicle observations ``obs`` (rows of the settings without ``swarm``) in the layout
    of the swarm ``settings``: the neighbour block (``7·K`` entries, after any obstacle
    entries and before the history and the estimate, :func:`quadnmpc.envs.observation_names`)
    inserted as all zeros — every neighbour absent."""
    k = int(dict(settings.get("swarm") or {}).get("neighbours", 0))
    at = obs.shape[1] - _tail(settings)
    zeros = np.zeros((obs.shape[0], 7 * k), dtype=obs.dtype)
    return np.concatenate([obs[:, :at], zeros, obs[:, at:]], axis=1)


def _tail(settings: Mapping[str, Any]) -> int:
    """Observation entries after the neighbour block: the history's and the estimate's."""
    estimate = settings.get("estimator") not in (None, False)  # True or a mapping (even {})
    return 16 * int(settings.get("history") or 0) + (10 if estimate else 0)


def neighbour_columns(settings: Mapping[str, Any], obs_dim: int) -> slice:
    """The neighbour block's columns in an observation of ``obs_dim`` entries of the swarm
    ``settings``."""
    k = int(dict(settings.get("swarm") or {}).get("neighbours", 0))
    end = obs_dim - _tail(settings)
    return slice(end - 7 * k, end)


class Blind:
    """``policy`` flown with every neighbour absent (its neighbour block zeroed): what the
    policy does from its own tracking alone, for telling its tracking and its use of the
    neighbours apart (``benchmarks/dagger_swarm.py --blind``)."""

    def __init__(self, policy: TrainedPolicy) -> None:
        self._act = policy.to_mlp() or policy.predict
        self._settings = policy.settings

    def to_mlp(self) -> Any:
        def act(obs: Any) -> np.ndarray:
            obs = np.array(obs, dtype=np.float32)
            obs[:, neighbour_columns(self._settings, obs.shape[1])] = 0.0
            return np.asarray(self._act(obs))

        return act

    def predict(self, obs: Any) -> np.ndarray:
        return self.to_mlp()(obs)


class _Padded:
    """A swarm learner flown on a lone vehicle: its observations padded by
    :func:`pad_neighbours` (``rollout``'s learner interface: ``to_mlp`` or ``predict``)."""

    def __init__(self, policy: TrainedPolicy, settings: Mapping[str, Any]) -> None:
        self._act = policy.to_mlp() or policy.predict
        self._settings = settings

    def to_mlp(self) -> Any:
        return lambda obs: self._act(pad_neighbours(np.asarray(obs), self._settings))

    def predict(self, obs: Any) -> np.ndarray:
        return np.asarray(self.to_mlp()(obs))


def _layout_name(layout: str | Mapping[str, Any]) -> str:
    return layout if isinstance(layout, str) else next(iter(layout), "formation")


def dataset_id(task: str, vehicles: int, layout: str | Mapping[str, Any], expert: str) -> str:
    """``quadnmpc/<task>-<layout><vehicles>/<expert>-v0``, e.g.
    ``quadnmpc/figure8-formation4/tuned-v0``."""
    return f"quadnmpc/{task}-{_layout_name(layout)}{vehicles}/{expert}-v0"


def collect(
    task: str = "figure8",
    vehicles: int = 4,
    layout: str | Mapping[str, Any] = "formation",
    expert: str = "tuned",
    worlds: int = 100,
    *,
    noise: float = 0.0,
    worlds_at_once: int = 16,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    dataset: str | None = None,
    progress: bool | None = None,
    overwrite: bool = False,
) -> Any:
    """Fly the multi-vehicle ``expert`` over ``worlds`` worlds of a swarm task
    (:func:`swarm_settings`: random starts of :data:`SWARM_INIT_NOISE`; ``worlds_at_once`` in one
    Rust batch) and write the per-agent Minari dataset (default id :func:`dataset_id`).

    Episode ``w·M + i`` is vehicle ``i`` of world ``w``: its own observations (neighbours
    included), executed actions (the expert's plus optional DART noise ``noise``), rewards and
    flags, and ``infos`` with the expert's clean action, the vehicle's state and the time, its
    index ``agent`` and its world's ``world_states`` ``(T+1, M, 12)`` per step. Its seed is
    the world's, ``seed + w·M``: ``recover_env(data).reset(seed=...)`` replays the world's
    start. The env's arguments are in the metadata (``quadnmpc_settings``); Gymnasium cannot
    make a multi-vehicle world, so the dataset has spaces and no env spec.

    Raises:
        InvalidParameterError: a bad argument, or the dataset exists and not ``overwrite``.
    """
    check_expert(expert)
    if min(worlds, worlds_at_once, vehicles) < 1:
        raise InvalidParameterError("worlds, worlds_at_once and vehicles must be >= 1")
    if not (np.isfinite(noise) and noise >= 0):
        raise InvalidParameterError(f"noise must be a finite σ >= 0, got {noise!r}")
    settings = swarm_settings(task, vehicles, layout, None, env_kwargs)
    m = vehicles
    probe = seeded_core(settings, _row_seeds(seed, 1, m))  # checks the settings first
    from quadnmpc.envs._common import action_space, observation_space

    spaces = (observation_space(probe), action_space(probe.config()))
    name = dataset or dataset_id(task, m, layout, expert)
    claim(name, overwrite)
    rng = np.random.default_rng(seed)

    def items() -> Any:
        for start in range(0, worlds, worlds_at_once):
            count = min(worlds_at_once, worlds - start)
            seeds = _row_seeds(seed + start * m, count, m)
            yield from _batch(settings, expert, seeds, noise, rng, vehicles=m)

    bar = Progress(worlds * m, f"quadnmpc collect {expert} on {name}", "episode",
                   enabled=progress)  # fmt: skip
    description = (
        f"{worlds} worlds of {m} vehicles ({_layout_name(layout)} on {task}) flown by the "
        f"{expert} expert (random starts{', action noise σ=' + str(noise) if noise else ''}); "
        f"episode w*{m}+i is vehicle i of world w; infos: the expert's clean action, the "
        "vehicle's state, the time, its index `agent` and its world's `world_states` per step."
    )
    return write(name, items(), bar, algorithm=_algorithm(expert, noise),
                 description=description, spaces=spaces, settings=settings)  # fmt: skip


def recover_env(dataset: Any, **kwargs: Any) -> Any:
    """The :class:`~quadnmpc.envs.multi.MultiQuadEnv` a dataset of :func:`collect` was flown in
    (``kwargs`` override its arguments); ``reset(seed=episode.seed)`` replays that world.

    Raises:
        InvalidParameterError: the dataset holds no multi-vehicle settings.
    """
    from quadnmpc.envs.multi import MultiQuadEnv

    settings = {**dataset_settings(dataset), **kwargs}
    swarm = dict(settings.pop("swarm", None) or {})
    if "vehicles" not in swarm:
        raise InvalidParameterError(
            f"dataset {dataset.spec.dataset_id!r} is not of several vehicles (no swarm setting)"
        )
    return MultiQuadEnv(**swarm, **settings)


def ppo(
    task: str = "figure8",
    vehicles: int = 4,
    layout: str | Mapping[str, Any] = "formation",
    *,
    timesteps: int | None = None,
    worlds: int | None = None,
    seed: int = 0,
    out: str | Path | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    hyperparameters: Mapping[str, Any] | None = None,
    eval_every: int | None = None,
    progress: bool | None = None,
) -> TrainedPolicy:
    """PPO with parameter sharing: one SB3 PPO policy trained over ``worlds`` worlds of
    ``vehicles`` (:func:`swarm_settings`: the swarm tasks' random starts, no seed-start resets
    — every vehicle at ``X(0) = 0`` would overlap), each vehicle one sub-env of the vector form
    (``quadnmpc.sb3.QuadVecEnv(worlds · M, swarm=...)``, SuperSuit's layout), with the task's
    PPO recipe (:func:`quadnmpc.learn.train.recipe`; default ``worlds``: the recipe's envs / M,
    so a rollout has the recipe's size). Every vehicle's own reward; a contact terminates its
    world. Each evaluation flies :data:`quadnmpc.learn.train.SWARM_EVAL_WORLDS` held-out
    worlds (``info["evaluations"]``, every ``eval_every`` env steps: by default 10 per run);
    the run flies in :func:`leaderboard` and ``quadnmpc eval
    --swarm``.

    Raises:
        InvalidParameterError: bad counts, or an unknown task.
    """
    rec = recipe("ppo", task)
    if vehicles < 1 or (worlds is not None and worlds < 1):
        raise InvalidParameterError(f"vehicles and worlds must be >= 1, got {vehicles}, {worlds}")
    n_worlds = max(1, rec.n_envs // vehicles) if worlds is None else worlds
    extra = {"seed_start_probability": 0.0, **dict(env_kwargs or {})}
    settings = swarm_settings(task, vehicles, layout, None, extra)
    policy = train("ppo", task, timesteps=timesteps, seed=seed, out=out,
                   n_envs=n_worlds * vehicles, env_kwargs=settings,
                   hyperparameters=hyperparameters, eval_every=eval_every,
                   progress=progress)  # fmt: skip
    policy.info.update({"method": "ppo-swarm", "vehicles": vehicles, "worlds": n_worlds})
    if out is not None:
        save(policy, out)
    return policy
