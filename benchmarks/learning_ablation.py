"""What each ``-v1`` choice changes in learning speed: SB3 PPO with its default hyperparameters
(the shipped recipe: 16 envs, ``VecNormalize``) on hover, one env choice changed at a time.

``python benchmarks/learning_ablation.py [--timesteps 600000] [--eval-every 50000]`` trains each
variant with seed 0, evaluates it from the seed's start (``X(0) = 0``, 1 m below the hover
point) every ``eval-every`` steps and reports the first evaluation that flies all 300 steps and
ends within 0.1 m ("hover learned"), the final evaluation and the wall time. JSON in
``benchmarks/results/learning_ablation.json``, a Markdown table on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

from quadnmpc.learn.train import train

#: name -> env settings on top of the -v1 ones (quadnmpc.envs.V1_KWARGS).
VARIANTS: dict[str, dict[str, Any]] = {
    "v1 (relative actions, scale 1.0; tracking reward; random starts)": {"action_scale": 1.0},
    "v1 with action scale 0.5": {"action_scale": 0.5},
    "v1 without VecNormalize (PPO exactly as SB3 ships it)": {"normalize": False},
    "v1 with the v0 action map (normalized)": {"action_mode": "normalized"},
    "v1 (scale 0.5) with the v0 reward (seed's cost, penalty 1/step)": {
        "action_scale": 0.5,
        "reward": "cost",
        "termination_penalty": 1.0,
    },
    "v1 (scale 0.5) without random starts (the seed's X(0) = 0)": {
        "action_scale": 0.5,
        "randomize_init": False,
    },
    "v0 (all three v0 choices)": {
        "action_mode": "normalized",
        "reward": "cost",
        "termination_penalty": 1.0,
        "randomize_init": False,
    },
}

HOVER_ERROR_M = 0.1


def learned_at(evaluations: list[dict[str, Any]]) -> int | None:
    for e in evaluations:
        if e["survived"] and e["steps"] == 300 and e["final_error_m"] <= HOVER_ERROR_M:
            return int(e["timesteps"])
    return None


#: ``--smoke``: the train() arguments of a run that only shows the harness works.
SMOKE: dict[str, Any] = {"n_envs": 2,
                         "hyperparameters": {"n_steps": 32, "batch_size": 32, "n_epochs": 1}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--timesteps", type=int, default=600_000)
    ap.add_argument("--eval-every", type=int, default=50_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="*", default=None, help="variant names (substrings)")
    ap.add_argument(
        "--smoke", action="store_true",
        help="2 envs and tiny PPO rollouts: does it run and write its JSON (the tests)",
    )  # fmt: skip
    ap.add_argument(
        "--json", type=Path, default=Path(__file__).parent / "results" / "learning_ablation.json"
    )
    args = ap.parse_args()
    rows = []
    for name, overrides in VARIANTS.items():
        if args.only and not any(s in name for s in args.only):
            continue
        start = time.perf_counter()
        overrides = dict(overrides)
        normalize = overrides.pop("normalize", None)
        policy = train(
            "ppo",
            "hover",
            timesteps=args.timesteps,
            seed=args.seed,
            eval_every=args.eval_every,
            env_kwargs=overrides,
            normalize=normalize,
            progress=False,
            **(SMOKE if args.smoke else {}),
        )
        evals = policy.info["evaluations"]
        row = {
            "variant": name,
            "env_overrides": overrides,
            "normalize": policy.info["normalize"],
            "learned_at_steps": learned_at(evals),
            "final": policy.info["final"],
            "evaluations": evals,
            "wall_s": time.perf_counter() - start,
        }
        rows.append(row)
        f = row["final"]
        print(
            f"{name}: learned at {row['learned_at_steps']}, final: flew {f['steps']} steps, "
            f"error {f['final_error_m']:.3f} m ({row['wall_s']:.0f} s)",
            flush=True,
        )
    out = {
        "command": "python benchmarks/learning_ablation.py "
        + " ".join(
            f"--{k.replace('_', '-')} {v}"
            for k, v in (
                ("timesteps", args.timesteps),
                ("eval_every", args.eval_every),
                ("seed", args.seed),
            )
        ),
        "algo": "ppo (SB3 defaults, 16 envs, VecNormalize)",
        "task": "hover",
        "hover_error_m": HOVER_ERROR_M,
        "rows": rows,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
    }
    if args.only and args.json.exists():
        # A partial run updates its variants in the existing results and keeps the others.
        done = {r["variant"] for r in rows}
        kept = [r for r in json.loads(args.json.read_text())["rows"] if r["variant"] not in done]
        rows = sorted(kept + rows, key=lambda r: list(VARIANTS).index(r["variant"]))
        out["rows"] = rows
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2) + "\n")
    print("\n| variant | hover learned at (steps) | final: steps flown | final error [m] |")
    print("|---|---|---|---|")
    for r in rows:
        at = (
            "not within the budget"
            if r["learned_at_steps"] is None
            else f"{r['learned_at_steps']:,}"
        )
        f = r["final"]
        print(f"| {r['variant']} | {at} | {f['steps']} | {f['final_error_m']:.3f} |")
    print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
