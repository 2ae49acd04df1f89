"""A standard PPO at its defaults on hover: what each action parameterisation makes of it.

``PPO("MlpPolicy", gym.make(ENV_ID, **settings), seed=S).learn(T)`` — SB3's defaults exactly
(one env, no ``VecNormalize``, 2048-step rollouts, minibatch 64, learning rate 3e-4, initial
action std 1), as a user who has never read our recipes would train it. Each variant is then
flown deterministically from ``--starts`` random starts (``reset(seed=10000 + i)``, seeds no
training episode draws) for the whole 300-step episode and reports:

* ``final_error_m``: the median distance to the hover point at the last step (and the worst),
  a crashed flight counting as infinite; ``within_0.05_m`` counts the flights ending within it;
* ``max_last10_m``: the median of each flight's largest error over its last 10 s;
* ``clipped``: the share of the deterministic action components outside ``[-1, 1]`` (which the
  env clips) over those flights, and the policy's action std at the end.

``python benchmarks/ppo_defaults.py [--timesteps 1000000] [--only NAME ...] [--jobs 2]``; JSON
in ``benchmarks/results/ppo_defaults.json``, a Markdown table on stdout. Variants run as
separate processes (torch on one thread each), ``--jobs`` at a time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

#: name -> (env id, settings on top of the id's own).
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "Hover-v1": ("quadnmpc/Hover-v1", {}),
    "Hover-v2": ("quadnmpc/Hover-v2", {}),
    "Hover-v1, action scale 0.3": ("quadnmpc/Hover-v1", {"action_scale": 0.3}),
    "Hover-v1, action gain 0.25": ("quadnmpc/Hover-v1", {"action_gain": 0.25}),
    "Hover-v1, action gain 0.25, position scale 0.1": (
        "quadnmpc/Hover-v1",
        {"action_gain": 0.25, "tracking_weights": {"position_scale": 0.1}},
    ),
}

EPISODE_STEPS = 300
LAST_STEPS = 100  # the last 10 s at T = 0.1 s


def fly(model: Any, env_id: str, settings: dict[str, Any], starts: int) -> dict[str, Any]:
    """Fly ``model`` deterministically from ``starts`` seeded random starts."""
    import gymnasium as gym
    import numpy as np

    import quadnmpc  # noqa: F401  (registers the ids)

    env = gym.make(env_id, **settings)
    finals, lasts, flown = [], [], []
    clipped = total = 0
    for i in range(starts):
        obs, _ = env.reset(seed=10_000 + i)
        errors = []
        steps = 0
        for _ in range(EPISODE_STEPS):
            action, _ = model.predict(obs, deterministic=True)
            clipped += int(np.count_nonzero(np.abs(action) > 1.0))
            total += action.size
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            errors.append(float(np.linalg.norm(info["state"][:3] - info["reference"][:3])))
            if terminated or truncated:
                break
        flown.append(steps)
        finals.append(errors[-1] if steps == EPISODE_STEPS else float("inf"))
        lasts.append(max(errors[-LAST_STEPS:]) if steps == EPISODE_STEPS else float("inf"))
    env.close()
    return {
        "starts": starts,
        "flown_all": sum(s == EPISODE_STEPS for s in flown),
        "final_error_m": float(np.median(finals)),
        "final_error_worst_m": float(np.max(finals)),
        "max_last10_m": float(np.median(lasts)),
        "within_0.05_m": sum(f <= 0.05 for f in finals),
        "clipped": clipped / max(total, 1),
    }


def run_one(name: str, timesteps: int, seed: int, starts: int,
            save: Path | None = None) -> dict[str, Any]:
    """Train and fly one variant (in this process)."""
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import PPO

    import quadnmpc  # noqa: F401

    torch.set_num_threads(1)
    env_id, settings = VARIANTS[name]
    t0 = time.perf_counter()
    model = PPO("MlpPolicy", gym.make(env_id, **settings), seed=seed, verbose=0)
    model.learn(total_timesteps=timesteps)
    wall = time.perf_counter() - t0
    if save is not None:
        save.mkdir(parents=True, exist_ok=True)
        model.save(save / f"{name.replace(' ', '_').replace(',', '')}-seed{seed}.zip")
    std = float(np.exp(model.policy.log_std.detach().numpy()).mean())
    return {"variant": name, "env_id": env_id, "settings": settings, "seed": seed,
            "timesteps": timesteps, "train_wall_s": wall, "action_std": std,
            **fly(model, env_id, settings, starts)}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--timesteps", type=int, default=1_000_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--starts", type=int, default=20)
    p.add_argument("--only", nargs="*", default=None, help="variant names")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--json", type=Path,
                   default=Path(__file__).parent / "results" / "ppo_defaults.json")
    p.add_argument("--save", type=Path, default=None, help="directory for the trained models")
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)  # worker mode
    args = p.parse_args(argv)
    if args.one is not None:
        print(json.dumps(run_one(args.one, args.timesteps, args.seed, args.starts, args.save)))
        return
    names = args.only or list(VARIANTS)
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        p.error(f"unknown variants {unknown}; known: {list(VARIANTS)}")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RAYON_NUM_THREADS": "1"}
    rows: list[dict[str, Any]] = []
    pending = list(names)
    running: list[subprocess.Popen[str]] = []
    while pending or running:
        while pending and len(running) < args.jobs:
            cmd = [sys.executable, __file__, "--one", pending.pop(0),
                   "--timesteps", str(args.timesteps), "--seed", str(args.seed),
                   "--starts", str(args.starts)]
            if args.save is not None:
                cmd += ["--save", str(args.save)]
            running.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env))
        done = running.pop(0)
        out, _ = done.communicate()
        if done.returncode != 0:
            raise SystemExit(f"variant failed: {done.args}")
        rows.append(json.loads(out.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), file=sys.stderr)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "command": " ".join(["python", "benchmarks/ppo_defaults.py", *(argv or sys.argv[1:])]),
        "machine": platform.platform(), "cpus": os.cpu_count(), "rows": rows}, indent=2) + "\n")
    print(f"| variant | env steps | train wall [s] | flown (of {args.starts}) | final error, "
          "median / worst [m] | within 0.05 m | max error last 10 s, median [m] | clipped | "
          "action std |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['variant']} | {r['timesteps']} | {r['train_wall_s']:.0f} | {r['flown_all']} | "
              f"{r['final_error_m']:.3f} / {r['final_error_worst_m']:.3f} | {r['within_0.05_m']} | "
              f"{r['max_last10_m']:.3f} | {100 * r['clipped']:.0f} % | {r['action_std']:.2f} |")


if __name__ == "__main__":
    main()
