"""Behaviour cloning on an obstacle task: what the expert's margin makes of it.

For each ``--margins`` value ``m``: ``--episodes`` whole episodes of the task's env flown by its
tuned NMPC expert kept ``m`` clear of every surface (``obstacles={"expert_margin": m}``; three
quarters from random starts at the reference's phase 0, a quarter from the task's start),
every visited observation labelled with the expert's action; the DAgger learner's network
(:data:`quadnmpc.learn.imitate.NET_ARCH`) regressed on them (``--epochs`` passes, Adam 5e-4,
observations normalised as DAgger does); then flown alone over ``--scenes`` held-out episodes
by the safety leaderboard's :func:`quadnmpc.learn.obstacles.evaluate` (the env's default
margin: the learner is judged on the same scenes and rules as every other policy).

Reported per margin: labels, the fit's last epoch loss, the mean |label| on steps within 0.3 m
of a surface (how hard the expert acts there), the leaderboard's success, collision rate and
minimum clearance, and the learner's median steps flown.

``python benchmarks/bc_obstacles.py [--task forest] [--margins 0.1 0.3] [--episodes 256]
[--scenes 100]``; JSON in ``benchmarks/results/bc_obstacles.json``, a Markdown table on
stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def run(task: str, margin: float, episodes: int, scenes: int, epochs: int,
        seed: int) -> dict[str, Any]:
    """Collect, fit and fly one margin."""
    from quadnmpc.envs import task_settings
    from quadnmpc.learn.imitate import _Normalizer, _wrap, fit, new_policy, rollout
    from quadnmpc.learn.obstacles import evaluate

    base = task_settings(task)
    settings = {**base, "obstacles": {"scene": base["obstacles"], "expert_margin": margin}}
    rng = np.random.default_rng(seed)
    n_seed = episodes // 4
    seeds = [seed + i for i in range(episodes)]
    t0 = time.perf_counter()
    xs, ys = [], []
    for part, s in (({**settings, "random_phase": False}, seeds[n_seed:]),
                    ({**settings, "randomize_init": False}, seeds[:n_seed])):
        if s:
            x, y, _ = rollout(part, "tuned", s, None, 1.0, rng, None)
            xs.append(x)
            ys.append(y)
    x, y = np.concatenate(xs), np.concatenate(ys)
    label_s = time.perf_counter() - t0
    model = new_policy(task, base, seed)
    rms = _Normalizer(x).rms
    losses = fit(model, rms, x, y, epochs=epochs, seed=seed, lr=5e-4)
    policy = _wrap(model, rms, dict(base), {"task": task})
    flown = evaluate(policy, base, scenes)
    obstacles = x[:, -16:].reshape(len(x), 4, 4)  # the 4 nearest surfaces: vector, clearance
    near = obstacles[:, :, 3].min(axis=1) < 0.3
    return {"task": task, "expert_margin": margin, "episodes": episodes, "labels": int(len(x)),
            "label_wall_s": label_s, "final_loss": float(losses[-1]),
            "label_abs_near": float(np.abs(y[near]).mean()) if near.any() else float("nan"),
            "scenes": scenes, "success": flown["success"],
            "collision_rate": flown["collision_rate"],
            "min_clearance_m": flown["min_clearance_m"], "rms_m": flown["rms_m"]}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="forest", help="quadnmpc.envs.OBSTACLE_TASKS: a name")
    p.add_argument("--margins", type=float, nargs="+", default=[0.1, 0.3])
    p.add_argument("--episodes", type=int, default=256)
    p.add_argument("--scenes", type=int, default=100)
    p.add_argument("--epochs", type=int, default=15)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path,
                   default=Path(__file__).parent / "results" / "bc_obstacles.json")
    args = p.parse_args(argv)
    from quadnmpc.envs import OBSTACLE_TASKS

    if args.task not in OBSTACLE_TASKS:
        p.error(f"unknown obstacle task {args.task!r}; expected one of {list(OBSTACLE_TASKS)}")
    import torch

    torch.set_num_threads(min(2, os.cpu_count() or 1))
    rows = []
    for m in args.margins:
        rows.append(run(args.task, m, args.episodes, args.scenes, args.epochs, args.seed))
        print(json.dumps(rows[-1]), file=sys.stderr)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "command": " ".join(["python", "benchmarks/bc_obstacles.py", *(argv or sys.argv[1:])]),
        "machine": platform.platform(), "cpus": os.cpu_count(), "rows": rows}, indent=2) + "\n")
    print("| task | expert margin [m] | labels | final loss | mean abs label < 0.3 m | "
          f"success (of {args.scenes}) | collisions | min clearance [m] |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['task']} | {r['expert_margin']} | {r['labels']} | {r['final_loss']:.4f} | "
              f"{r['label_abs_near']:.2f} | {100 * r['success']:.0f} % | "
              f"{100 * r['collision_rate']:.0f} % | {r['min_clearance_m']:.3f} |")


if __name__ == "__main__":
    main()
