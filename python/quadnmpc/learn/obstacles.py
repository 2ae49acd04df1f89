"""Policies among obstacles: the safety metrics of ``quadnmpc eval --obstacles`` and
``quadnmpc bench --obstacles``, over held-out scenes flown in one batch.

- :func:`evaluate` — fly a learned policy (or the env's NMPC / PID expert) over ``scenes``
  episodes of an obstacle task, each with its own scene and random start drawn from its seed:
  success, collision and failure rates, the margin violations (count and depth), the minimum
  clearance, the accumulated ``cost`` (Safety-Gymnasium's convention: 1 per step in collision),
  the tracking rms and the compute per action.
- :func:`leaderboard` — one :func:`evaluate` row per policy on the same scenes.

A learned policy flies with its own settings on the scenario's task and scenes; one trained
without obstacles sees no obstacle in its observation (``observe = 0``: it flies blind, and the
table shows what that costs). Clearances are the env's, at its steps (every 0.1 s);
``benchmarks/bench_obstacles.py`` measures the NMPC's on a dense path between them.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from quadnmpc._core import InvalidParameterError, Nmpc
from quadnmpc.envs import OBSTACLE_TASKS, task_settings
from quadnmpc.learn.data import seeded_core
from quadnmpc.learn.train import TrainedPolicy

__all__ = [
    "DETOUR_M",
    "EXPERTS",
    "SCENARIOS",
    "TOLERANCE_M",
    "evaluate",
    "leaderboard",
    "leaderboard_table",
]

#: The obstacle leaderboard's scenarios: their env ids (:data:`quadnmpc.envs.OBSTACLE_TASKS`).
SCENARIOS: dict[str, str] = dict(OBSTACLE_TASKS)
#: The experts by leaderboard name (the env's expert, built with each episode's scene; the PID
#: ignores obstacles).
EXPERTS = {"nmpc-tuned": "tuned", "nmpc-paper": "paper", "pid": "pid"}
#: A clearance counts as below the margin when it is more than this below it [m] (the NMPC keeps
#: the margin at its solver's tolerance).
TOLERANCE_M = 1e-3
#: A flight detours, it does not leave: its error must stay below this from 3 s on [m].
DETOUR_M = 1.5


def _margin() -> float:
    """The NMPC's clearance margin (its default ``soft.obstacles.margin``) [m]."""
    return float(Nmpc("tuned").settings["soft"]["obstacles"]["margin"])


def evaluate(
    policy: TrainedPolicy | None,
    settings: Mapping[str, Any],
    scenes: int,
    *,
    seed: int = 30_000_000,
    expert: str = "tuned",
) -> dict[str, Any]:
    """Fly ``policy`` alone (``None``: the env's ``expert``) over ``scenes`` episodes of
    ``settings`` (an obstacle task's env settings), episode ``i`` seeded as ``QuadEnv`` seed
    ``seed + i`` (its scene and random start at the reference's phase 0), all in one batch.

    A flight **collides** if it has a step in collision (``info["cost"]`` 1: it ends the
    episode unless the settings say ``terminate_on_collision=False``); it **succeeds** if it
    flies the whole episode (no collision or other termination) and its position error stays
    below :data:`DETOUR_M` from 3 s on. Returns ``success``, ``collision_rate``,
    ``failure_rate`` (``1 − success``), ``ended_early`` (terminated for another reason),
    ``violation_steps`` (mean steps per flight with the clearance more than
    :data:`TOLERANCE_M` below the NMPC's margin), ``violation_depth_m`` (the deepest:
    margin − clearance), ``min_clearance_m`` (over every flight and step), ``at_margin`` (the
    share of flights whose clearance stays ≥ the margin − :data:`TOLERANCE_M`),
    ``cost`` (mean ``info["cost"]`` summed per flight), ``rms_m`` (mean tracking rms),
    ``us_per_action`` (the policy's or expert's batched compute per action), ``collisions``
    (for each collided episode: its index, the time of the collision and the clearance of its
    start: where the policy fails) and the per-flight ``successes``.

    Raises:
        InvalidParameterError: ``scenes < 1``, or settings without obstacles.
    """
    if scenes < 1:
        raise InvalidParameterError(f"scenes must be >= 1, got {scenes!r}")
    if settings.get("obstacles") is None:
        raise InvalidParameterError("evaluate needs an obstacle task's settings (obstacles=...)")
    margin = _margin()
    settings = {**settings, "randomize_init": True, "random_phase": False,
                "seed_start_probability": 0.0}  # fmt: skip
    core = seeded_core(settings, [seed + i for i in range(scenes)])
    obs = np.array(core.reset())
    start_clearance = np.asarray(core.infos()["clearance"], dtype=float)
    act = None if policy is None else (policy.to_mlp() or policy.predict)
    dt = float(core.config()["dt"])
    settle = int(round(3.0 / dt))
    done = np.zeros(scenes, dtype=bool)
    collided = np.zeros(scenes, dtype=bool)
    ended = np.zeros(scenes, dtype=bool)
    far = np.zeros(scenes, dtype=bool)
    sq, steps = np.zeros(scenes), np.zeros(scenes)
    violations, cost = np.zeros(scenes), np.zeros(scenes)
    depth, closest = np.zeros(scenes), np.full(scenes, np.inf)
    hit_at = np.full(scenes, np.nan)
    spent, actions, k = 0.0, 0, 0
    while not done.all():
        start = time.perf_counter()
        a = np.array(core.expert_actions(expert)) if act is None else act(obs)
        spent += time.perf_counter() - start
        actions += int((~done).sum())
        o, _, te, tr = core.step(np.clip(a, -1.0, 1.0).astype(np.float32))
        obs = np.array(o)
        k += 1
        live = ~done
        info = core.infos()
        err = np.linalg.norm(np.asarray(info["state"])[:, :3]
                             - np.asarray(info["reference"])[:, :3], axis=1)  # fmt: skip
        clearance = np.asarray(info["clearance"], dtype=float)
        sq += np.where(live, err**2, 0.0)
        steps += live
        if k >= settle:
            far |= live & (err >= DETOUR_M)
        closest = np.where(live, np.minimum(closest, clearance), closest)
        below = live & (clearance < margin - TOLERANCE_M)
        violations += below
        depth = np.where(below, np.maximum(depth, margin - clearance), depth)
        cost += np.where(live, np.asarray(info["cost"], dtype=float), 0.0)
        te = np.asarray(te) & live
        reasons = np.asarray(info["done_reason"])
        # A step in collision (``cost`` 1), whether or not it ends the episode
        # (``terminate_on_collision``); the first one's time is kept.
        hit = live & (np.asarray(info["cost"]) > 0)
        hit_at[hit & ~collided] = k * dt
        collided |= hit
        ended |= te & (reasons != "collision")
        done |= te | (np.asarray(tr) & live)
    success = ~(collided | ended | far)
    return {
        "scenes": scenes,
        "success": float(success.mean()),
        "collision_rate": float(collided.mean()),
        "failure_rate": float(1.0 - success.mean()),
        "ended_early": int(ended.sum()),
        "violation_steps": float(violations.mean()),
        "violation_depth_m": float(depth.max()),
        "min_clearance_m": float(closest.min()),
        "at_margin": float(np.mean(closest >= margin - TOLERANCE_M)),
        "cost": float(cost.mean()),
        "rms_m": float(np.mean(np.sqrt(sq / np.maximum(steps, 1)))),
        "us_per_action": spent / max(actions, 1) * 1e6,
        "margin_m": margin,
        "collisions": [{"episode": int(i), "at_s": float(hit_at[i]),
                        "start_clearance_m": float(start_clearance[i])}
                       for i in np.flatnonzero(collided)],
        "successes": success.tolist(),
    }


def _flown_settings(policy: TrainedPolicy, base: Mapping[str, Any]) -> dict[str, Any]:
    """A run's settings on the scenario ``base``: its own observation and action map, the
    scenario's task, starts and scenes (without obstacles in its observation if it was trained
    without them)."""
    own = dict(policy.settings)
    own["task"] = base["task"]
    own.pop("random_phase", None)
    if "init_noise" in base:
        own["init_noise"] = base["init_noise"]
    obstacles: Any = base["obstacles"]
    if own.get("obstacles") is None:
        obstacles = {"scene": obstacles, "observe": 0}
    elif isinstance(own["obstacles"], Mapping):
        # Its observation of the scene, the scenario's rules (the defaults: a contact ends the
        # flight, the starts' clearance).
        keep = {k: v for k, v in own["obstacles"].items()
                if k not in ("scene", "terminate_on_collision", "start_clearance")}  # fmt: skip
        obstacles = {**keep, "scene": obstacles}
    own["obstacles"] = obstacles
    return own


def leaderboard(
    policies: list[str], scenario: str = "forest", scenes: int = 200, seed: int = 30_000_000
) -> list[dict[str, Any]]:
    """Fly each policy (``nmpc-tuned``, ``nmpc-paper`` — the env's NMPC with each episode's
    scene —, ``pid`` — blind to obstacles —, or a run folder of ``quadnmpc train`` /
    ``quadnmpc imitate``) over the same ``scenes`` held-out scenes of ``scenario``
    (:data:`SCENARIOS`); one :func:`evaluate` row each, with the policy's name (a run's
    folder name).

    Raises:
        InvalidParameterError: an unknown scenario or policy, or a multi-vehicle run.
    """
    from quadnmpc.learn.train import load

    if scenario not in SCENARIOS:
        raise InvalidParameterError(
            f"unknown obstacle scenario {scenario!r}; expected {list(SCENARIOS)}"
        )
    base = task_settings(scenario)
    rows = []
    for name in policies:
        if name in EXPERTS:
            row = evaluate(None, base, scenes, seed=seed, expert=EXPERTS[name])
        elif (Path(name) / "run.json").is_file():
            policy = load(name)
            if int(dict(policy.settings.get("swarm") or {}).get("vehicles", 1)) > 1:
                raise InvalidParameterError(f"{name} is a multi-vehicle policy")
            row = evaluate(policy, _flown_settings(policy, base), scenes, seed=seed)
        else:
            raise InvalidParameterError(
                f"no policy {name!r}: give {', '.join(EXPERTS)} or a run folder written by "
                "`quadnmpc train` / `quadnmpc imitate` (with run.json)"
            )
        label = name if name in EXPERTS else Path(name).name
        rows.append({"policy": label, "scenario": scenario,
                     **{k: v for k, v in row.items() if k != "successes"}})  # fmt: skip
    return rows


def leaderboard_table(rows: list[dict[str, Any]]) -> str:
    """The rows of :func:`leaderboard` as a Markdown table."""
    lines = [
        "| policy | scenario | scenes | success | collisions | ended early | steps < margin "
        "| deepest [m] | min clearance [m] | ≥ margin | cost | rms [m] | µs/action |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['policy']} | {r['scenario']} | {r['scenes']} | {r['success']:.1%} "
            f"| {r['collision_rate']:.1%} | {r['ended_early']} | {r['violation_steps']:.2f} "
            f"| {r['violation_depth_m']:.3f} | {r['min_clearance_m']:.3f} "
            f"| {r['at_margin']:.1%} | {r['cost']:.2f} | {r['rms_m']:.3f} "
            f"| {r['us_per_action']:.1f} |"
        )
    lines.append(
        ""
        if not rows
        else f"\nsuccess: the whole episode without collision or other termination, within "
        f"{DETOUR_M} m of the reference from 3 s on; margin {rows[0]['margin_m']:g} m (the "
        "NMPC's); clearances at the env's steps; cost: info['cost'] summed per flight; "
        "µs/action: one batched call over the live flights."
    )
    return "\n".join(lines)
