"""A parameter-shared DAgger policy on its multi-vehicle task beside the NMPC expert, over unseen
worlds.

A harness: it measures and prints, it asserts nothing. Reads a run saved by
``quadnmpc.learn.swarm.dagger`` (``model.zip``, ``vecnormalize.pkl``, ``run.json`` whose settings
hold the ``swarm`` setting) and flies, over ``--worlds`` held-out worlds (default 100; seeds no
training round used: world ``w``'s vehicle ``i`` seeded ``--seed + w·M + i``, random starts as in
training, one whole episode each), first the policy alone, then the run's expert from the same
starts (``quadnmpc.learn.swarm.evaluate``). Reported for both: the share of worlds that finish
without a contact or any termination, the tracking rms and the closest approach; and the rms
ratio policy / expert. With ``--blind`` also the policy with its neighbour block zeroed (every
neighbour absent: its tracking alone, ``quadnmpc.learn.swarm.Blind``). A single-vehicle run
(``quadnmpc imitate dagger``, no ``swarm`` setting) is flown by every vehicle of its task's
formation of ``--vehicles`` (default 4), seeing no neighbour.

Prints a Markdown table and writes JSON (default ``benchmarks/results/dagger_swarm.json``).

    .venv/bin/python benchmarks/dagger_swarm.py RUN [--worlds K] [--seed S] [--blind] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

import quadnmpc
from quadnmpc.learn import swarm
from quadnmpc.learn.train import load

HERE = Path(__file__).resolve().parent


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("--worlds", type=int, default=100)
    p.add_argument("--seed", type=int, default=50_000_000)
    p.add_argument("--blind", action="store_true", help="also fly the policy neighbour-blind")
    p.add_argument("--vehicles", type=int, default=4,
                   help="a single-vehicle run: the formation's vehicles (4)")  # fmt: skip
    p.add_argument("--json", type=Path, default=HERE / "results" / "dagger_swarm.json")
    args = p.parse_args()
    policy = load(args.run)
    expert = policy.info.get("expert", "tuned")
    settings = dict(policy.settings)
    if "swarm" not in settings:
        # A single-vehicle run: every vehicle of the task's formation flies it, seeing no
        # neighbour (its own observation settings, the swarm tasks' starts).
        drop = ("init_noise", "randomize_init", "seed_start_probability", "random_phase")
        base = swarm.swarm_settings(settings["task"], args.vehicles, "formation", neighbours=0)
        settings = {**{k: v for k, v in settings.items() if k not in drop},
                    "init_noise": base["init_noise"], "swarm": base["swarm"]}  # fmt: skip
        args.blind = False
    learned = swarm.evaluate(policy, settings, args.worlds, seed=args.seed, expert=expert)
    nmpc = swarm.evaluate(None, settings, args.worlds, seed=args.seed, expert=expert)
    ratio = learned["rms_m"] / nmpc["rms_m"]
    rows = [("DAgger policy", learned), (f"NMPC expert ({expert})", nmpc)]
    blind = None
    if args.blind:
        blind = swarm.evaluate(swarm.Blind(policy), settings, args.worlds, seed=args.seed)
        rows.insert(1, ("DAgger policy, neighbours hidden", blind))
    print("| flown by | worlds | without contact or early end | rms [m] | closest [m] |")
    print("|---|---:|---:|---:|---:|")
    for name, r in rows:
        closest = "—" if r["closest_m"] is None else f"{r['closest_m']:.3f}"
        print(f"| {name} | {r['worlds']} | {r['success']:.0%} | {r['rms_m']:.4f} | {closest} |")
    for name, r in rows:
        if r["failed_at_s"]:
            times = ", ".join(f"{t:.1f}" for t in r["failed_at_s"])
            print(f"{name}: worlds failed at (s) {times}")
    print(f"\nrms ratio policy / expert: {ratio:.2f}")
    out = {
        "benchmark": "dagger_swarm",
        "quadnmpc": quadnmpc.__version__,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "run": str(args.run),
        "run_info": {k: v for k, v in policy.info.items() if k != "evaluations"},
        "training": policy.info.get("evaluations"),
        "settings": settings,
        "worlds": args.worlds,
        "seed": args.seed,
        "policy": {k: v for k, v in learned.items() if k != "clean"},
        "expert": {k: v for k, v in nmpc.items() if k != "clean"},
        "rms_ratio": ratio,
    }
    if blind is not None:
        out["policy_neighbours_hidden"] = {k: v for k, v in blind.items() if k != "clean"}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
