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

Also reported: the median time of the first collision, and the same learner flown on the
task's reference with the ground alone (no pillars): whether it tracks at all without the
pillars it always saw. ``--noise σ`` perturbs the expert's executed actions while it collects
(DART; the labels stay clean), ``--env JSON`` adds env settings (an action map, the obstacle
observation's ``observe`` / ``range``) to training and flights.

``python benchmarks/bc_obstacles.py [--task forest] [--margins 0.1 0.3] [--episodes 256]
[--scenes 100] [--noise 0.3] [--env '{"action_scale": 3}']``; JSON in
``benchmarks/results/bc_obstacles.json``, a Markdown table on stdout.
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
        seed: int, noise: float = 0.0, env: dict[str, Any] | None = None) -> dict[str, Any]:
    """Collect, fit and fly one margin."""
    from quadnmpc import Scene
    from quadnmpc.envs import task_settings
    from quadnmpc.learn.imitate import _Normalizer, _wrap, fit, new_policy, rollout
    from quadnmpc.learn.obstacles import evaluate

    given = dict(env or {})
    env = dict(given)
    obstacle_extra = dict(env.pop("obstacles", None) or {})
    task_base = task_settings(task)
    base = {**task_base, **env}
    if obstacle_extra:
        base["obstacles"] = {"scene": task_base["obstacles"], **obstacle_extra}
    scene_of = (base["obstacles"] if isinstance(base["obstacles"], dict)
                else {"scene": base["obstacles"]})  # fmt: skip
    settings = {**base, "obstacles": {**scene_of, "expert_margin": margin}}
    rng = np.random.default_rng(seed)
    n_seed = episodes // 4
    seeds = [seed + i for i in range(episodes)]
    t0 = time.perf_counter()
    xs, ys = [], []
    for part, s in (({**settings, "random_phase": False}, seeds[n_seed:]),
                    ({**settings, "randomize_init": False}, seeds[:n_seed])):
        if s:
            x, y, _ = rollout(part, "tuned", s, None, 1.0, rng, None, noise=noise)
            xs.append(x)
            ys.append(y)
    x, y = np.concatenate(xs), np.concatenate(ys)
    label_s = time.perf_counter() - t0
    model = new_policy(task, base, seed)
    rms = _Normalizer(x).rms
    losses = fit(model, rms, x, y, epochs=epochs, seed=seed, lr=5e-4)
    policy = _wrap(model, rms, dict(base), {"task": task})
    flown = evaluate(policy, base, scenes)
    # The same learner on the line with the ground alone (no pillars): does it track at all?
    bare = evaluate(policy, {**base, "obstacles": {**scene_of, "scene": Scene(ground=0.0)}},
                    scenes)  # fmt: skip
    k = int(scene_of.get("observe", 4))
    obstacles = x[:, -4 * k:].reshape(len(x), k, 4)  # the k nearest surfaces: vector, clearance
    near = obstacles[:, :, 3].min(axis=1) < 0.3
    hits = [c["at_s"] for c in flown["collisions"]]
    return {"task": task, "expert_margin": margin, "episodes": episodes, "labels": int(len(x)),
            "label_wall_s": label_s, "final_loss": float(losses[-1]),
            "label_abs_near": float(np.abs(y[near]).mean()) if near.any() else float("nan"),
            "scenes": scenes, "success": flown["success"],
            "collision_rate": flown["collision_rate"],
            "min_clearance_m": flown["min_clearance_m"], "rms_m": flown["rms_m"],
            "median_collision_s": float(np.median(hits)) if hits else None,
            "noise": noise, "env": given or None, "no_pillars_success": bare["success"],
            "no_pillars_rms_m": bare["rms_m"]}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="forest", help="quadnmpc.envs.OBSTACLE_TASKS: a name")
    p.add_argument("--margins", type=float, nargs="+", default=[0.1, 0.3])
    p.add_argument("--episodes", type=int, default=256)
    p.add_argument("--scenes", type=int, default=100)
    p.add_argument("--epochs", type=int, default=15)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", type=float, default=0.0,
                   help="σ of Gaussian noise on the expert's executed actions (DART; labels clean)")
    p.add_argument("--env", type=json.loads, default=None,
                   help='extra env settings as JSON, e.g. \'{"action_scale": 3}\' or '
                   '\'{"obstacles": {"observe": 8, "range": 4}}\' (training and flights)')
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
        rows.append(run(args.task, m, args.episodes, args.scenes, args.epochs, args.seed,
                        args.noise, args.env))
        print(json.dumps(rows[-1]), file=sys.stderr)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "command": " ".join(["python", "benchmarks/bc_obstacles.py", *(argv or sys.argv[1:])]),
        "machine": platform.platform(), "cpus": os.cpu_count(), "rows": rows}, indent=2) + "\n")
    print("| task | expert margin [m] | labels | final loss | mean abs label < 0.3 m | "
          f"success (of {args.scenes}) | collisions | median collision [s] | min clearance [m] "
          "| no pillars: success, rms [m] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        hit = r["median_collision_s"]
        print(f"| {r['task']} | {r['expert_margin']} | {r['labels']} | {r['final_loss']:.4f} | "
              f"{r['label_abs_near']:.2f} | {100 * r['success']:.0f} % | "
              f"{100 * r['collision_rate']:.0f} % | {'-' if hit is None else f'{hit:.1f}'} | "
              f"{r['min_clearance_m']:.3f} | {100 * r['no_pillars_success']:.0f} %, "
              f"{r['no_pillars_rms_m']:.2f} |")


if __name__ == "__main__":
    main()
