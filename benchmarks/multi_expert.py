"""The multi-vehicle NMPC expert: collisions, separation, tracking and solve times on the swarm
tasks, from random perturbed starts.

A harness: it measures and prints, it asserts nothing. Scenarios (``--scenarios``):

* ``swap8``: the antipodal swap of 8 vehicles on a circle of radius 2 m at 1 m (minimum-jerk
  lines crossing the centre at 4 s), 20 s; settled from 14 s;
* ``formation4``: 4 vehicles on the default ring (neighbours 1 m apart) flying the seed's
  figure-8 at a random phase, 30 s; settled from 10 s.

Each start is a world (``--starts`` of them, default 100, in one batch): random starts around
each vehicle's reference (``init_noise``: 0.2 m, 0.1 rad, 0.2 m/s, 0.1 rad/s per axis; overlapping
draws redrawn by the env), flown by the env's NMPC expert (``--expert``, default ``tuned``):
each vehicle's NMPC keeps to its side of the plane halfway between its and each neighbour's
previous plans, moved by the vehicle radius (buffered Voronoi cells along the horizon; soft,
linear), all vehicles solved in parallel. Reported per scenario: worlds with a contact
(``clearance < 0``, spheres of 0.3 m) or any early end, the smallest centre distance over every
world and step, the largest position error of any vehicle after settling, the rms tracking error
(mean over vehicles), and the per-vehicle solve time p50 / p99 beside the single-vehicle NMPC's on
the same reference (vehicle 0's, from the same start distribution, as many envs) measured right
after it in the same run.

Prints a Markdown table and writes JSON (default ``benchmarks/results/multi_expert.json``).

    .venv/bin/python benchmarks/multi_expert.py [--starts K] [--scenarios ...] [--expert tuned]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

import quadnmpc
from quadnmpc._core import BatchEnv
from quadnmpc.envs._config import build_config
from quadnmpc.learn import swarm

HERE = Path(__file__).resolve().parent
NOISE = swarm.SWARM_INIT_NOISE
SCENARIOS: dict[str, dict[str, Any]] = {
    "swap8": {"task": "hover", "vehicles": 8, "layout": "swap", "seconds": 20.0, "settle": 14.0},
    "formation4": {"task": "figure8", "vehicles": 4, "layout": "formation", "seconds": 30.0,
                   "settle": 10.0},  # fmt: skip
}


def config(task: Any, m: int, layout: str | None, seconds: float) -> dict[str, Any]:
    kwargs: dict[str, Any] = {}
    if m > 1:
        kwargs["swarm"] = {"vehicles": m, "layout": layout, "neighbours": min(3, m - 1)}
    return build_config(
        task=task,
        autoreset="disabled",
        max_episode_steps=int(round(seconds / 0.1)),
        randomize_init=True,
        init_noise=NOISE,
        **kwargs,
    )


def fly(env: BatchEnv, steps: int, expert: str, m: int, settle_step: int) -> dict[str, Any]:
    n = env.num_envs
    worlds = n // m
    contact = np.zeros(worlds, dtype=bool)
    ended = np.zeros(worlds, dtype=bool)
    alive = np.ones(worlds, dtype=bool)
    min_sep = np.full(worlds, np.inf)
    settled = np.zeros(worlds)
    sq = np.zeros(n)
    count = np.zeros(n)
    times: list[np.ndarray] = []
    t0 = time.perf_counter()
    for k in range(steps):
        a = env.expert_actions(expert)
        times.append(env.expert_solve_times(expert).reshape(worlds, m)[alive].ravel())
        _, _, term, trunc = env.step(a)
        x = env.states()[:, :3].reshape(worlds, m, 3)
        err = np.linalg.norm(env.states()[:, :3] - env.reference_states()[:, :3], axis=1)
        live_rows = np.repeat(alive, m)
        sq[live_rows] += err[live_rows] ** 2
        count[live_rows] += 1
        if m > 1:
            d = np.linalg.norm(x[:, :, None] - x[:, None], axis=-1) + np.eye(m) * 1e9
            min_sep = np.where(alive, np.minimum(min_sep, d.min(axis=(1, 2))), min_sep)
        safety = env.costs()[:, 3].reshape(worlds, m).max(axis=1) > 0
        contact |= alive & safety
        if k + 1 >= settle_step:
            settled = np.where(alive, np.maximum(settled, err.reshape(worlds, m).max(1)), settled)
        done = term.reshape(worlds, m).any(1)
        ended |= alive & done
        alive &= ~(done | trunc.reshape(worlds, m).any(1))
        if not alive.any():
            break
    wall = time.perf_counter() - t0
    solve = np.concatenate(times) * 1e3
    rms = np.sqrt(sq / np.maximum(count, 1))
    return {
        "worlds": worlds,
        "worlds_with_contact": int(contact.sum()),
        "worlds_ended_early": int(ended.sum()),
        "min_separation_m": float(min_sep.min()) if m > 1 else None,
        "max_settled_error_m": float(settled.max()),
        "rms_tracking_m": float(rms.mean()),
        "solve_ms_p50": float(np.percentile(solve, 50)),
        "solve_ms_p99": float(np.percentile(solve, 99)),
        "wall_s": wall,
    }


def scenario(name: str, starts: int, expert: str, seed: int) -> dict[str, Any]:
    s = SCENARIOS[name]
    m, steps = s["vehicles"], int(round(s["seconds"] / 0.1))
    settle_step = int(round(s["settle"] / 0.1))
    env = BatchEnv(config(s["task"], m, s["layout"], s["seconds"]), starts * m)
    env.seed(list(range(seed, seed + starts * m)))
    env.reset()
    # The single-vehicle baseline flies vehicle 0's reference (a formation place is the task
    # translated: the task itself, the same solve).
    reference = env.episode_reference(0) if s["layout"] == "swap" else s["task"]
    multi = fly(env, steps, expert, m, settle_step)
    single_env = BatchEnv(config(reference, 1, None, s["seconds"]), starts)
    single_env.seed(list(range(seed, seed + starts)))
    single_env.reset()
    single = fly(single_env, steps, expert, 1, settle_step)
    return {
        "scenario": name,
        "vehicles": m,
        "multi": multi,
        "single": single,
        "solve_p50_ratio": multi["solve_ms_p50"] / single["solve_ms_p50"],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--starts", type=int, default=100)
    p.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=list(SCENARIOS))
    p.add_argument("--expert", default="tuned")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--json", type=Path, default=HERE / "results" / "multi_expert.json")
    args = p.parse_args()
    rows = [scenario(name, args.starts, args.expert, args.seed) for name in args.scenarios]
    print("| scenario | worlds | with contact | ended early | min separation [m] "
          "| max settled error [m] | rms [m] (single) | solve p50 / p99 [ms] | single p50 "
          "| ratio |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        mu, si = r["multi"], r["single"]
        print(f"| {r['scenario']} | {mu['worlds']} | {mu['worlds_with_contact']} "
              f"| {mu['worlds_ended_early']} | {mu['min_separation_m']:.3f} "
              f"| {mu['max_settled_error_m']:.4f} | {mu['rms_tracking_m']:.4f} "
              f"({si['rms_tracking_m']:.4f}) | {mu['solve_ms_p50']:.3f} / {mu['solve_ms_p99']:.2f} "
              f"| {si['solve_ms_p50']:.3f} | {r['solve_p50_ratio']:.2f} |")  # fmt: skip
    out = {
        "benchmark": "multi_expert",
        "quadnmpc": quadnmpc.__version__,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "settings": vars(args) | {"json": str(args.json), "init_noise": NOISE},
        "rows": rows,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
