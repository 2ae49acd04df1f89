"""Success rate of saved imitation runs over many random starts (a harness: it measures and
prints, it asserts nothing).

Each run (a folder written by ``quadnmpc imitate`` or ``quadnmpc train``) is flown alone on its
own task from ``--starts`` random starts at the reference's phase 0 — the leaderboard's kind of
start, with the env's own start noise — in one batch (:func:`quadnmpc.learn.imitate.validate`: a
success is a full episode that ends its last 10 s within ``--within`` of the reference). The
seeds start at ``--seed-base`` (10000 by default: no training round or held-out validation of
``quadnmpc imitate dagger`` with fewer than 10000 episodes uses them). Fifty starts cannot tell
98 % from 100 %; a thousand can.

Run: ``.venv/bin/python benchmarks/dagger_success.py RUN [RUN ...] --json OUT.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from quadnmpc.learn.imitate import validate
from quadnmpc.learn.train import load

#: What each row records of how the run was trained (``None`` where a run predates a setting).
TRAINING_KEYS = ("method", "iterations", "episodes", "epochs", "phase_zero", "start_scale",
                 "max_steps", "validation", "best_iteration", "wall_s")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--starts", type=int, default=1000)
    ap.add_argument("--seed-base", type=int, default=10_000)
    ap.add_argument("--within", type=float, default=0.1, help="success radius [m] (0.1)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--task",
        action="append",
        default=None,
        help="fly on this task instead of the run's own (repeatable): a name, or JSON such as "
        '\'{"track": {"seed_tasks": 0}}\' (a new random reference per start)',
    )
    args = ap.parse_args()
    tasks = [None] if not args.task else [_task(t) for t in args.task]

    seeds = list(range(args.seed_base, args.seed_base + args.starts))
    rows = []
    print("| run | task | starts | success | wall [s] |\n|---|---|---|---|---|")
    for run in args.runs:
        policy = load(run)
        for flown in tasks:
            started = time.perf_counter()
            rate = validate(policy, seeds, within_m=args.within, task=flown)
            wall = time.perf_counter() - started
            task = policy.settings["task"] if flown is None else flown
            training = {k: policy.info.get(k) for k in TRAINING_KEYS}
            rows.append({"run": str(run), "task": task, "trained_on": policy.settings["task"],
                         "starts": args.starts, "seed_base": args.seed_base,
                         "within_m": args.within, "success_rate": rate,
                         "training": training})  # fmt: skip
            name = task if isinstance(task, str) else json.dumps(task)
            print(f"| {run.name} | {name} | {args.starts} | {rate:.1%} | {wall:.1f} |")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"runs": rows}, indent=2))
        print(f"wrote {args.json}")


def _task(text: str) -> str | dict:
    """A task name, or a JSON mapping (``{"track": {...}}``)."""
    return json.loads(text) if text.lstrip().startswith("{") else text


if __name__ == "__main__":
    main()
