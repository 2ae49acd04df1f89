"""The distributed multi-vehicle NMPC beside a centralised reference (CasADi + IPOPT).

A harness: it measures and prints, it asserts nothing. On the antipodal swap of ``M`` vehicles
(``--vehicles``, default 2 and 4; circle of radius 2 m at 1 m, crossing at ``--duration`` / 2),
two closed loops fly the same env from the same starts (``--starts``: the symmetric start and
``K − 1`` random perturbed ones), both solving the paper preset's OCP per vehicle (the seed's
cost, Euler model, N = 18, 0 ≤ U ≤ 100):

* ``distributed``: the env's ``paper`` expert — each vehicle's Rust NMPC with soft, linear
  separating planes between its and its neighbours' previous plans (buffered Voronoi cells,
  0.3 m radii, 0.1 m margin), all vehicles solved in parallel;
* ``centralised``: one IPOPT NLP of all ``M`` OCPs with hard separation constraints
  ``|p_i − p_j| ≥ 0.7 m`` at every predicted stage of every pair
  (``oracles.casadi_ocp.CasadiSwarmOcp``), warm-started with its shifted previous solution.

Reported per M: the closed-loop seed cost (the env's cost terms summed over vehicles and steps,
mean over starts) of each, their ratio, the smallest centre distance, the largest final distance
to the goal and the wall time per control step. The centralised problem is the better-informed
one (it plans every vehicle at once): the ratio says what distributing the solve costs.

Prints a Markdown table and writes JSON (default ``benchmarks/results/multi_central.json``).

    .venv/bin/python benchmarks/multi_central.py [--vehicles 2 4] [--starts K] [--seconds S]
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

import quadnmpc
from quadnmpc._core import BatchEnv
from quadnmpc.envs._config import build_config

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from oracles.casadi_ocp import CasadiSwarmOcp  # noqa: E402

N = 18
NOISE = {"position": 0.15, "attitude": 0.05, "velocity": 0.15, "rates": 0.05}


def make_env(m: int, duration: float, seconds: float, seed: int, randomize: bool) -> BatchEnv:
    cfg = build_config(
        task="hover",
        action_mode="raw",
        autoreset="disabled",
        max_episode_steps=int(round(seconds / 0.1)),
        randomize_init=randomize,
        init_noise=NOISE,
        random_phase=False,
        swarm={"vehicles": m, "layout": {"swap": {"duration": duration}}},
    )
    env = BatchEnv(cfg, m)
    env.seed([seed + i for i in range(m)])
    env.reset()
    return env


def min_distance(x: np.ndarray) -> float:
    m = len(x)
    d = np.linalg.norm(x[:, None, :3] - x[None, :, :3], axis=-1) + np.eye(m) * 1e9
    return float(d.min())


def fly(env: BatchEnv, steps: int, act) -> dict[str, Any]:
    m = env.num_envs
    cost, closest, wall = 0.0, np.inf, 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        a = act(env)
        wall += time.perf_counter() - t0
        _, _, term, trunc = env.step(a)
        cost += float(env.costs()[:, :3].sum())
        closest = min(closest, min_distance(env.states()))
        if term.any() or trunc.any():
            break
    goal = np.concatenate([env.reference_positions(i, [1e3]) for i in range(m)])
    final = float(np.linalg.norm(env.states()[:, :3] - goal, axis=1).max())
    return {"cost": cost, "closest_m": closest, "final_error_m": final,
            "wall_per_step_s": wall / steps, "terminated": bool(term.any())}  # fmt: skip


def central_actor(m: int):
    ocp = CasadiSwarmOcp(m, horizon=N)
    guess: dict[str, Any] = {}

    def act(env: BatchEnv) -> np.ndarray:
        x0 = env.states().copy()
        t = env.times()
        x_ref = np.stack([
            env.reference_positions(i, t[i] + 0.1 * np.arange(1, N + 1)) for i in range(m)
        ])  # fmt: skip
        xr = np.zeros((m, N, 12))
        xr[:, :, :3] = x_ref
        xg, ug = guess.get("x"), guess.get("u")
        sol = ocp.solve(x0, xr, xg, ug)
        guess["x"] = np.concatenate([sol.x_pred[:, 1:], sol.x_pred[:, -1:]], axis=1)
        guess["u"] = np.concatenate([sol.u_pred[:, 1:], sol.u_pred[:, -1:]], axis=1)
        return np.clip(sol.u, 0.0, 100.0).astype(np.float32)

    return act


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", type=int, nargs="+", default=[2, 4])
    p.add_argument("--starts", type=int, default=3)
    p.add_argument("--duration", type=float, default=6.0)
    p.add_argument("--seconds", type=float, default=12.0)
    p.add_argument("--seed", type=int, default=500)
    p.add_argument("--json", type=Path, default=HERE / "results" / "multi_central.json")
    args = p.parse_args()
    steps = int(round(args.seconds / 0.1))
    rows = []
    for m in args.vehicles:
        runs = []
        for s in range(args.starts):
            seed, rnd = args.seed + 100 * s, s > 0
            dist = fly(make_env(m, args.duration, args.seconds, seed, rnd), steps,
                       lambda e: e.expert_actions("paper"))  # fmt: skip
            cent = fly(make_env(m, args.duration, args.seconds, seed, rnd), steps,
                       central_actor(m))  # fmt: skip
            runs.append({"start": "symmetric" if s == 0 else f"random {seed}",
                         "distributed": dist, "centralised": cent,
                         "cost_ratio": dist["cost"] / cent["cost"]})  # fmt: skip
        ratio = float(np.mean([r["cost_ratio"] for r in runs]))
        rows.append({"vehicles": m, "runs": runs, "mean_cost_ratio": ratio})
    print("| M | start | cost distributed | cost centralised | ratio | closest d / c [m] "
          "| final error d / c [m] | wall/step d / c [ms] |")  # fmt: skip
    print("|---:|---|---:|---:|---:|---:|---:|---:|")
    for row in rows:
        for r in row["runs"]:
            d, c = r["distributed"], r["centralised"]
            print(f"| {row['vehicles']} | {r['start']} | {d['cost']:.1f} | {c['cost']:.1f} "
                  f"| {r['cost_ratio']:.3f} | {d['closest_m']:.3f} / {c['closest_m']:.3f} "
                  f"| {d['final_error_m']:.3f} / {c['final_error_m']:.3f} "
                  f"| {1e3 * d['wall_per_step_s']:.1f} "
                  f"/ {1e3 * c['wall_per_step_s']:.0f} |")  # fmt: skip
    out = {
        "benchmark": "multi_central",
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
