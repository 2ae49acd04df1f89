"""PPO runs from the seed's start, one row per run (a harness: it measures and prints, it asserts
nothing).

Each run (a folder written by ``quadnmpc train``) is flown deterministically from the seed's
``X(0) = 0`` for 30 s on the benchmark's plant (``quadnmpc.Plant()``: RK4, 8 substeps; the env
has 4) through :class:`quadnmpc.learn.leaderboard.LearnedController`, as ``quadnmpc eval`` flies it.
Reported: steps flown (of 300), the largest position error from 3 s on (after the seed's 3 s
transient; the strict reading of "max error after settling" for a policy that never stays in
the 0.05 m band), the simulator's ``max_error_after_settling_m`` (which, for a policy that only
enters the band at the end, is the error of those last samples), rms over the run, and the
run's training wall time and env steps.

With ``--train SEED [SEED ...]`` it first trains those seeds with the shipped recipe
(``quadnmpc train ppo --task TASK --seed S --out OUT/ppo-TASK-S``), ``--jobs`` at a time.

Run: ``.venv/bin/python benchmarks/ppo_seeds.py runs/ppo-figure8-* --json OUT.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from quadnmpc import Plant, simulate
from quadnmpc.learn.leaderboard import LearnedController
from quadnmpc.learn.train import load

#: The seed's transient [s]: errors before it are not counted.
TRANSIENT_S = 3.0


def fly(run: Path) -> dict:
    policy = load(run)
    task = policy.settings["task"]
    result = simulate(LearnedController(policy, task), task, plant=Plant())
    m = result.metrics()
    return {
        "run": str(run),
        "task": task,
        "seed": policy.info.get("seed"),
        "timesteps": policy.info.get("timesteps"),
        "wall_s": policy.info.get("wall_s"),
        "steps": int(m["steps"]),
        "max_error_after_3s_m": result.max_error_from(TRANSIENT_S),
        "max_error_after_settling_m": float(m["max_error_after_settling_m"]),
        "settling_time_s": m["settling_time_s"],
        "rms_error_m": float(m["rms_error_m"]),
        "hyperparameters": policy.info.get("hyperparameters"),
        "settings": {k: policy.settings.get(k) for k in ("seed_start_probability", "task")},
    }


def train(seed: int, task: str, out: Path) -> Path:
    folder = out / f"ppo-{task}-{seed}"
    cmd = [sys.executable, "-m", "quadnmpc", "train", "ppo", "--task", task, "--seed", str(seed),
           "--out", str(folder), "--no-progress"]  # fmt: skip
    subprocess.run(cmd, check=True)
    return folder


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="*", type=Path)
    ap.add_argument("--train", nargs="+", type=int, default=[], metavar="SEED")
    ap.add_argument("--task", default="figure8")
    ap.add_argument("--out", type=Path, default=Path("runs"))
    ap.add_argument("--jobs", type=int, default=1, help="trainings at a time (1)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    runs = list(args.runs)
    if args.train:
        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            runs += list(pool.map(lambda s: train(s, args.task, args.out), args.train))
    rows = [fly(run) for run in runs]
    print("| run | seed | env steps | wall [s] | flown | max error ≥ 3 s [m] "
          "| max after settling [m] (settled at) | rms [m] |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        settled = "—" if r["settling_time_s"] is None else f"{r['settling_time_s']:.1f} s"
        wall = "—" if r["wall_s"] is None else f"{r['wall_s']:.0f}"
        print(f"| {Path(r['run']).name} | {r['seed']} | {r['timesteps']} | {wall} "
              f"| {r['steps']} | {r['max_error_after_3s_m']:.3f} "
              f"| {r['max_error_after_settling_m']:.3f} ({settled}) | {r['rms_error_m']:.3f} |")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"runs": rows}, indent=2))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
