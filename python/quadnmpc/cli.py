"""The ``quadnmpc`` command line.

``quadnmpc bench --json results/bench.json --plots results/`` flies every controller on the seed's
three scenarios (spiral, figure-8, figure-8 with the 5 N step at 15 s), prints a metrics table with
the seed's reported values beside ours, writes one JSON record per (controller, scenario) and one
PNG per scenario. The controllers, scenarios, records, tables and plots live in
:mod:`quadnmpc.benchmark` (re-exported here under their old names).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from quadnmpc._core import Nmpc, QuadnmpcError, SimResult
from quadnmpc._progress import Progress
from quadnmpc.benchmark import (  # noqa: F401 - re-exported: the CLI's public names
    CONTROLLERS,
    SCENARIOS,
    SEED_TABLE,
    U_BOUNDS,
    Scenario,
    markdown_table,
    plot_scenario,
    record,
    run_one,
    scenario_figure,
    table,
)
from quadnmpc.envs import OBSTACLE_TASKS
from quadnmpc.envs._common import EXPERTS


def bench(args: argparse.Namespace) -> int:
    if args.obstacles is not None:
        return obstacle_bench(args)
    controllers = args.controllers or list(CONTROLLERS)
    scenarios = args.scenarios or list(SCENARIOS)
    for c in controllers:
        if c not in CONTROLLERS:
            raise UsageError(f"unknown controller {c!r}; known: {', '.join(CONTROLLERS)}")
    for s in scenarios:
        if s not in SCENARIOS:
            raise UsageError(f"unknown scenario {s!r}; known: {', '.join(SCENARIOS)}")

    records = []
    by_scenario: dict[str, dict[str, SimResult]] = {s: {} for s in scenarios}
    runs = Progress(len(scenarios) * len(controllers), "quadnmpc bench", "run",
                    enabled=False if args.no_progress else None)  # fmt: skip
    try:
        for s in scenarios:
            for c in controllers:
                result = run_one(c, s, args.duration, args.dt)
                by_scenario[s][c] = result
                records.append(record(c, s, result))
                runs.update(1, f"{c} on {s}")
    except KeyboardInterrupt:
        # Keep what was finished: the JSON of the runs flown so far, marked interrupted.
        if args.json is not None and records:
            _write_bench_json(args, controllers, scenarios, records, interrupted=True)
        raise
    finally:
        runs.close()

    print(f"quadnmpc bench: duration {args.duration:g} s, dt {args.dt:g} s")
    print(table(records))

    if args.json is not None:
        _write_bench_json(args, controllers, scenarios, records, interrupted=False)
    if args.markdown is not None:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(markdown_table(records) + "\n")
        print(f"wrote {args.markdown}")
    if args.plots is not None:
        for s, results in by_scenario.items():
            path = args.plots / f"{s}.png"
            plot_scenario(s, results, path)
            print(f"wrote {path}")
    return 0


def _write_bench_json(
    args: argparse.Namespace,
    controllers: list[str],
    scenarios: list[str],
    records: list[dict[str, Any]],
    *,
    interrupted: bool,
) -> None:
    out: dict[str, Any] = {
        "benchmark": "controllers",
        "duration_s": args.duration,
        "dt_s": args.dt,
        "controllers": controllers,
        "scenarios": {s: SCENARIOS[s].label for s in scenarios},
        "records": records,
    }
    if interrupted:
        out["interrupted"] = True
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2, allow_nan=False) + "\n")
    note = " (interrupted: the runs finished so far)" if interrupted else ""
    print(f"wrote {args.json}{note}")


class UsageError(Exception):
    """A mistake the user can fix (a missing file, an existing output, an unknown name, a bad
    value): :func:`main` prints its message on one line and exits with status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (status 2), naming where the help is."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _version() -> str:
    from quadnmpc._core import __version__

    return f"quadnmpc {__version__}"


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="quadnmpc", description=__doc__.splitlines()[0])
    ap.add_argument("--version", action="version", version=_version())
    ap.add_argument(
        "--debug",
        action="store_true",
        help="show the traceback of an error (also QUADNMPC_DEBUG=1)",
    )
    sub = ap.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bench", help="controllers on the seed's scenarios: table, JSON, plots")
    b.add_argument("--json", type=Path, default=None, help="write the records to this JSON file")
    b.add_argument("--plots", type=Path, default=None, help="write one PNG per scenario here")
    b.add_argument("--markdown", type=Path, default=None, help="write the table as Markdown here")
    b.add_argument("--duration", type=float, default=30.0, help="simulated time [s] (30)")
    b.add_argument(
        "--dt",
        type=float,
        default=0.1,
        help="control period [s] (0.1); the NMPC rows are rebuilt for it over the same "
        "prediction time (e.g. N = 90 at 0.02 s)",
    )
    b.add_argument(
        "--controllers", nargs="+", default=None, help=f"subset of: {', '.join(CONTROLLERS)}"
    )
    b.add_argument(
        "--scenarios", nargs="+", default=None, help=f"subset of: {', '.join(SCENARIOS)}"
    )
    b.add_argument("--no-progress", action="store_true", help="no progress output")
    b.add_argument("--obstacles", nargs="+", default=None, choices=list(OBSTACLE_TASKS),
                   metavar="SCENARIO",
                   help="instead: the safety table (collisions, clearance, margin violations, "
                   f"success) of the controllers on obstacle scenes: {', '.join(OBSTACLE_TASKS)}")
    b.add_argument("--scenes", type=int, default=20, help="with --obstacles: scenes each (20)")
    b.set_defaults(func=bench)
    s = sub.add_parser(
        "serve",
        help="the shared-memory env and expert server (iceoryx2; see quadnmpc.shm)",
        description="Serve batched envs, NMPC labels and rollouts to other processes of this "
        "user over iceoryx2 shared memory, until SIGINT/SIGTERM.",
    )
    s.add_argument("--name", default="default", help="server name (default: 'default')")
    s.add_argument("--threads", type=int, default=0, help="label threads (0: every core)")
    s.add_argument("--max-clients", type=int, default=None, help="client processes at once (32)")
    s.add_argument(
        "--max-envs-per-session", type=int, default=None, help="envs per session (65536)"
    )
    s.add_argument("--max-total-envs", type=int, default=None, help="envs of all sessions (262144)")
    s.add_argument("--max-payload-bytes", type=int, default=None, help="largest payload (256 MiB)")
    s.add_argument(
        "--spin-us", type=int, default=None,
        help="how long a service polls after a request before it blocks [µs] (400)",
    )  # fmt: skip
    s.add_argument(
        "--cleanup",
        action="store_true",
        help="remove what killed quadnmpc servers and clients left in /dev/shm and "
        "iceoryx2's folder, then exit",
    )
    s.set_defaults(func=serve)
    t = sub.add_parser(
        "train",
        help="train an SB3 agent on a -v1 env with the shipped recipe (needs the rl extra)",
        description="Train ALGO on TASK with the recipe in quadnmpc.learn.train.RECIPES; writes "
        "model.zip, vecnormalize.pkl and run.json (env settings, recipe, evaluations) to --out.",
    )
    t.add_argument("algo", choices=["ppo", "sac"])
    t.add_argument("--task", default="hover", choices=["hover", "figure8", "spiral", "track"])
    t.add_argument("--timesteps", type=int, default=None, help="env steps (the recipe's)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--n-envs", type=int, default=None, help="batched envs (the recipe's)")
    t.add_argument("--out", type=Path, default=None, help="folder (runs/ALGO-TASK-SEED)")
    t.add_argument("--init", type=Path, default=None, help="start from this saved run's policy")
    t.add_argument(
        "--critic-warmup",
        type=int,
        default=None,
        help="ppo: env steps whose updates train the critic alone (two rollouts with --init)",
    )
    t.add_argument(
        "--swarm", choices=["formation4", "swap8"], default=None,
        help="ppo with parameter sharing on a multi-vehicle scenario (its own task; --n-envs "
        "counts vehicles)",
    )  # fmt: skip
    t.add_argument(
        "--action-map", choices=["v1", "v2"], default="v1",
        help="the action map of the -v1 ids (the recipes') or of the -v2 ids (bent near hover, "
        "for PPO at its defaults)",
    )  # fmt: skip
    t.add_argument("--eval-every", type=int, default=None, help="steps between evaluations")
    t.add_argument("--tensorboard", type=Path, default=None, help="TensorBoard log folder")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--overwrite", action="store_true", help="replace an existing run in --out")
    t.set_defaults(func=train_cmd)
    c = sub.add_parser(
        "collect",
        help="fly an expert on the batched -v1 envs and write a Minari dataset (data extra)",
        description="Fly EXPERT on TASK (random starts, optional DART action noise) and write "
        "the Minari dataset quadnmpc/TASK/EXPERT-v0 (infos: expert action, state, time).",
    )
    c.add_argument("--task", default="figure8",
                   choices=["hover", "figure8", "spiral", "forest", "figure8-pillars",
                            "gates"])  # fmt: skip
    c.add_argument("--expert", default="tuned", choices=["paper", "tuned", "pid"])
    c.add_argument("--episodes", type=int, default=1000)
    c.add_argument("--noise", type=float, default=0.0, help="σ of the action noise (0)")
    c.add_argument("--n-envs", type=int, default=64, help="envs flown at once (64)")
    c.add_argument("--seed", type=int, default=0, help="episode k is seeded seed + k")
    c.add_argument(
        "--domain-randomization", type=float, default=None, metavar="F",
        help="draw mass, inertia, thrust and drag factors in [1 - F, 1 + F] per episode",
    )  # fmt: skip
    c.add_argument("--disturbance", nargs="*", default=None, help="any of step, wind, gusts")
    c.add_argument(
        "--swarm", choices=["formation4", "swap8"], default=None,
        help="a multi-vehicle scenario: --episodes worlds, one dataset episode per vehicle "
        "(quadnmpc/TASK-LAYOUTM/EXPERT-v0)",
    )  # fmt: skip
    c.add_argument("--dataset", default=None, help="dataset id (quadnmpc/TASK/EXPERT-v0)")
    c.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    c.set_defaults(func=collect_cmd)
    im = sub.add_parser(
        "imitate",
        help="behaviour cloning from a Minari dataset, or DAgger online (rl extra)",
        description="Train an SB3 ActorCriticPolicy by imitation; writes the run format of "
        "`quadnmpc train` (fine-tune it with `quadnmpc train ppo --init OUT`).",
    )
    im.add_argument("method", choices=["bc", "dagger"])
    im.add_argument("--dataset", default=None, help="bc: Minari dataset id")
    im.add_argument("--task", default="figure8",
                    choices=["hover", "figure8", "spiral", "track", "line", *OBSTACLE_TASKS],
                    help="a task, or an obstacle task (its -v1 id's scenes: forest, "
                    "figure8-pillars, gates)")  # fmt: skip
    im.add_argument("--expert", default="tuned", choices=list(EXPERTS))
    im.add_argument(
        "--robust",
        action="store_true",
        help="dagger: train under random force steps, ±20%% mass/inertia/thrust and measurement "
        "noise, with the last 3 steps in the observation (quadnmpc.learn.imitate.ROBUST_KWARGS)",
    )
    im.add_argument(
        "--history", type=int, default=None, help="dagger: past steps in the observation"
    )
    im.add_argument(
        "--keep-rounds",
        action="store_true",
        help="dagger: also save every round to OUT/rounds/<k>",
    )
    im.add_argument(
        "--estimator",
        action="store_true",
        help="dagger: end the observation with the tuned NMPC's disturbance estimate "
        "(QuadEnv's estimator=True)",
    )
    im.add_argument(
        "--action-scale", type=float, default=None,
        help="dagger: the relative action map's reach, U = U_hover (1 ± scale) at a = ±1 (the "
        "-v1 ids: 1; the NMPC after a 5 N step uses up to 7x hover)",
    )  # fmt: skip
    im.add_argument(
        "--action-gain", type=float, default=None,
        help="dagger: the relative map's slope at a = 0 as a share of the scale (-v1: 1, -v2: "
        "0.25)",
    )  # fmt: skip
    im.add_argument("--iterations", type=int, default=10, help="dagger rounds (10)")
    im.add_argument(
        "--episodes", type=int, default=None,
        help="dagger episodes per round (256; --swarm: worlds per round, 64)",
    )  # fmt: skip
    im.add_argument("--beta", type=float, default=0.5, help="dagger: P(expert) = beta**round")
    im.add_argument("--epochs", type=int, default=None, help="passes per fit (bc 30, dagger 15)")
    im.add_argument(
        "--seed-start",
        type=float,
        default=0.25,
        help="dagger: fraction of episodes from the seed's X(0) = 0 (0.25)",
    )
    im.add_argument(
        "--phase-zero",
        type=float,
        default=0.5,
        help="dagger: fraction of the random starts at the reference's phase 0 (0.5)",
    )
    im.add_argument(
        "--validation",
        type=int,
        default=None,
        help="dagger: pick the round that flies most of N held-out random starts (1000; "
        "--swarm: worlds, 50)",
    )
    im.add_argument(
        "--max-steps",
        type=int,
        default=100,
        help="dagger: cut each training episode after this many steps (100; 0: whole episodes)",
    )
    im.add_argument(
        "--start-scale",
        type=float,
        default=None,
        help="dagger: widen the training random starts (init_noise times this; 1.3; --swarm: 1)",
    )
    im.add_argument(
        "--swarm", choices=["formation4", "swap8"], default=None,
        help="dagger with parameter sharing on a multi-vehicle scenario "
        "(quadnmpc.learn.swarm.dagger; flown by quadnmpc eval --swarm)",
    )  # fmt: skip
    im.add_argument(
        "--through-contacts", action="store_true",
        help="dagger --swarm: training worlds fly on through contacts",
    )
    im.add_argument(
        "--neighbour-range", type=float, default=None,
        help="dagger --swarm: observe only the neighbours within this many metres",
    )  # fmt: skip
    im.add_argument(
        "--solo", type=int, default=None,
        help="dagger --swarm: lone-vehicle episodes per round, neighbours absent (0)",
    )  # fmt: skip
    im.add_argument("--seed", type=int, default=0)
    im.add_argument("--out", type=Path, default=None, help="folder (runs/METHOD-TASK-SEED)")
    im.add_argument("--overwrite", action="store_true", help="replace an existing run in --out")
    im.add_argument("--no-progress", action="store_true", help="no progress output")
    im.set_defaults(func=imitate_cmd)
    ev = sub.add_parser(
        "eval",
        help="leaderboard: learned policies against the NMPC and PID on the seed's scenarios",
        description="Fly each POLICY (nmpc-paper, nmpc-tuned, pid or a saved run folder) on "
        "the seed's scenarios from X(0) = 0 and from random starts; print the tables, "
        "write JSON, Markdown and plots.",
    )
    ev.add_argument("policies", nargs="+", metavar="POLICY")
    ev.add_argument("--starts", type=int, default=50, help="random starts per task (50)")
    ev.add_argument("--duration", type=float, default=30.0, help="simulated time [s] (30)")
    ev.add_argument("--seed", type=int, default=0, help="seed of the random starts")
    ev.add_argument("--json", type=Path, default=None)
    ev.add_argument("--markdown", type=Path, default=None)
    ev.add_argument("--suite", choices=["seed", "full"], default="seed",
                    help="scenarios: the seed's three (default) or the full suite (hover, steps "
                    "along every axis, plants 20%% off, noise, held-out references)")
    ev.add_argument("--heatmap", type=Path, default=None,
                    help="PNG of pass/fail and error, policy x scenario")
    ev.add_argument("--plots", type=Path, default=None,
                    help="one PNG per seed scenario here")
    ev.add_argument("--no-progress", action="store_true", help="no progress output")
    ev.add_argument("--obstacles", choices=list(OBSTACLE_TASKS), default=None,
                    help="instead: the safety leaderboard on this obstacle scenario (success, "
                    "collisions, margin violations, clearance, cost over --starts scenes)")
    ev.add_argument("--swarm", choices=["formation4", "swap8"], default=None,
                    help="instead: the multi-vehicle leaderboard on this scenario (worlds flown "
                    "cleanly, contacts, early ends, rms, closest approach over --starts worlds)")
    ev.set_defaults(func=eval_cmd)
    lb = sub.add_parser(
        "label",
        help="NMPC labels for a dataset of states, on a Ray cluster (ray extra)",
        description="Add the NMPC's input u, status, fallback, cost and iterations to every row "
        "of INPUT (Parquet with columns state (12 floats) and time, an .npz with those arrays, "
        "or a Minari dataset id from `quadnmpc collect`); other columns pass through. Writes a "
        "Parquet dataset (a directory of files) with Ray Data.",
    )
    lb.add_argument("--input", required=True, help="states: .parquet file/dir, .npz or Minari id")
    lb.add_argument("--output", required=True, type=Path, help="Parquet directory to write")
    lb.add_argument("--address", default=None, help="Ray cluster (default: RAY_ADDRESS or local)")
    lb.add_argument("--task", default="figure8", help="reference: spiral, figure8 or hover")
    lb.add_argument("--preset", default="tuned", choices=["paper", "tuned"])
    lb.add_argument("--mode", default="full", choices=["full", "rti"])
    lb.add_argument(
        "--concurrency", type=int, default=None,
        help="labelling actors (default: as many as fit, leaving 1 CPU for Ray Data's tasks)",
    )  # fmt: skip
    lb.add_argument("--batch-size", type=int, default=512, help="rows per solve_batch call")
    lb.add_argument(
        "--num-cpus", type=float, default=1.0,
        help="CPUs each actor reserves (1; on a 2-CPU machine 0.5 gives 2 actors)",
    )  # fmt: skip
    lb.add_argument(
        "--stall-timeout", type=float, default=600.0,
        help="fail if the job makes no progress for this long [s] (600)",
    )  # fmt: skip
    lb.add_argument("--overwrite", action="store_true", help="replace an existing --output")
    lb.set_defaults(func=label_cmd)
    for p in sub.choices.values():  # `quadnmpc CMD ... --debug` as well as `quadnmpc --debug CMD`
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show the traceback of an error")  # fmt: skip
    return ap


def label_cmd(args: argparse.Namespace) -> int:
    import time

    import ray

    from quadnmpc.distributed import label_dataset, states_dataset, write_labels

    _check_label_args(args)
    start = time.perf_counter()
    if not ray.is_initialized():
        ray.init(address=args.address, log_to_driver=False)
    labelled = label_dataset(
        states_dataset(args.input),
        task=args.task,
        preset=args.preset,
        mode=args.mode,
        concurrency=args.concurrency,
        batch_size=args.batch_size,
        num_cpus=args.num_cpus,
    )
    write_labels(labelled, args.output, stall_timeout=args.stall_timeout)
    rows = ray.data.read_parquet(str(args.output)).count()
    elapsed = time.perf_counter() - start
    print(
        f"wrote {rows} labelled rows to {args.output} in {elapsed:.1f} s ({rows / elapsed:.0f}/s)"
    )
    return 0


def _check_label_args(args: argparse.Namespace) -> None:
    """What ``label`` can check before Ray starts (which takes seconds): the input exists,
    the output does not (unless ``--overwrite``), the task, preset and sizes are valid."""
    import shutil

    from quadnmpc._core import Reference

    source = str(args.input)
    if not Path(source).exists():
        if source.endswith((".parquet", ".npz")) or "/" not in source:
            raise UsageError(f"no input {source!r}: give a .parquet file or folder, an .npz file "
                             "or a Minari dataset id")  # fmt: skip
        _check_dataset(source)  # not a path: a Minari dataset id
    Reference.by_name(args.task)
    Nmpc(args.preset, mode=args.mode)
    for flag, value in (("--concurrency", args.concurrency), ("--batch-size", args.batch_size)):
        if value is not None and value < 1:
            raise UsageError(f"{flag} must be >= 1, got {value}")
    if not args.num_cpus > 0:
        raise UsageError(f"--num-cpus must be > 0, got {args.num_cpus}")
    if not args.stall_timeout > 0:
        raise UsageError(f"--stall-timeout must be > 0, got {args.stall_timeout}")
    out = Path(args.output)
    if out.exists() and (out.is_file() or any(out.iterdir())):
        if not args.overwrite:
            raise UsageError(f"output {str(out)!r} exists: pass --overwrite to replace it, or "
                             "another --output")  # fmt: skip
        if out.is_dir():
            shutil.rmtree(out)
        else:
            out.unlink()


def swarm_eval(args: argparse.Namespace) -> int:
    """``quadnmpc eval --swarm SCENARIO POLICY ...``: the multi-vehicle leaderboard."""
    from quadnmpc.learn.swarm import leaderboard, leaderboard_table

    if args.starts < 1:
        raise UsageError(f"--starts must be >= 1 with --swarm, got {args.starts}")
    rows = leaderboard(list(args.policies), args.swarm, args.starts, seed=50_000_000 + args.seed)
    return _print_rows(args, "swarm", rows, leaderboard_table(rows))


def _print_rows(args: argparse.Namespace, key: str, rows: list[Any], text: str) -> int:
    """Print a leaderboard's table ``text``; write ``{key: rows}`` to ``--json`` and the table
    to ``--markdown`` if asked."""
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_json_safe_deep({key: rows}), indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.markdown is not None:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(text + "\n")
        print(f"wrote {args.markdown}")
    return 0


def _obstacle_table(
    args: argparse.Namespace, policies: list[str], scenarios: list[str], scenes: int, seed: int
) -> int:
    """Print (and write as asked) the obstacle leaderboard of ``policies`` on ``scenarios``."""
    from quadnmpc.learn.obstacles import leaderboard, leaderboard_table

    if scenes < 1:
        raise UsageError(f"the number of scenes must be >= 1, got {scenes}")
    rows = [r for s in scenarios for r in leaderboard(policies, s, scenes, seed=seed)]
    return _print_rows(args, "obstacles", rows, leaderboard_table(rows))


def obstacle_bench(args: argparse.Namespace) -> int:
    """``quadnmpc bench --obstacles SCENARIO ...``: the controllers' safety table."""
    from quadnmpc.learn.obstacles import EXPERTS as KNOWN

    controllers = args.controllers or list(KNOWN)
    for c in controllers:
        if c not in KNOWN:
            raise UsageError(f"no obstacle form of controller {c!r}; known: {', '.join(KNOWN)}")
    return _obstacle_table(args, controllers, list(args.obstacles), args.scenes, 30_000_000)


def eval_cmd(args: argparse.Namespace) -> int:
    from quadnmpc.learn.leaderboard import evaluate_policies, tables

    if args.swarm is not None:
        return swarm_eval(args)
    if args.obstacles is not None:
        return _obstacle_table(args, list(args.policies), [args.obstacles], args.starts,
                               30_000_000 + args.seed)  # fmt: skip
    for name in args.policies:
        if name not in CONTROLLERS and not (Path(name) / "run.json").is_file():
            raise UsageError(
                f"no policy {name!r}: give {', '.join(CONTROLLERS)} or a run folder written "
                "by `quadnmpc train` / `quadnmpc imitate` (with run.json)"
            )
    if args.starts < 0:
        raise UsageError(f"--starts must be >= 0, got {args.starts}")
    result = evaluate_policies(
        args.policies,
        starts=args.starts,
        duration=args.duration,
        seed=args.seed,
        suite=args.suite,
        progress=False if args.no_progress else None,
    )
    text = tables(result)
    print(text)
    if args.json is not None:
        out = {k: v for k, v in result.items() if k != "runs"}
        out["policies"] = list(args.policies)
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_json_safe_deep(out), indent=2, allow_nan=False) + "\n")
        print(f"wrote {args.json}")
    if args.markdown is not None:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(text + "\n")
        print(f"wrote {args.markdown}")
    if args.heatmap is not None:
        from quadnmpc.learn.leaderboard import heatmap

        heatmap(result, args.heatmap)
        print(f"wrote {args.heatmap}")
    if args.plots is not None:
        for s, results in result["runs"].items():
            if s not in SCENARIOS:
                continue
            path = args.plots / f"{s}.png"
            plot_scenario(s, results, path)
            print(f"wrote {path}")
    return 0


def _json_safe_deep(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _json_safe_deep(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_json_safe_deep(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def imitate_cmd(args: argparse.Namespace) -> int:
    from quadnmpc.learn.imitate import bc, dagger

    if args.method == "bc":
        if not args.dataset:
            print("quadnmpc imitate bc: --dataset is required", file=sys.stderr)
            return 2
        _check_dataset(args.dataset)
        out = args.out or Path("runs") / f"bc-{args.dataset.replace('/', '-')}-{args.seed}"
        _check_run_folder(out, args.overwrite)
        policy = bc(args.dataset, epochs=args.epochs or 30, seed=args.seed, out=out)
    elif args.swarm is not None:
        return swarm_dagger(args)
    else:
        from quadnmpc.learn.imitate import ROBUST_KWARGS

        swarm_only = {"solo": args.solo is not None, "through_contacts": args.through_contacts,
                      "neighbour_range": args.neighbour_range is not None}  # fmt: skip
        for name, on in swarm_only.items():
            if on:
                raise UsageError(f"--{name.replace('_', '-')} needs --swarm")
        robust = "-robust" if args.robust else ""
        out = args.out or Path("runs") / f"dagger-{args.task}{robust}-{args.expert}-{args.seed}"
        _check_run_folder(out, args.overwrite)
        env_kwargs = dict(ROBUST_KWARGS) if args.robust else {}
        if args.history is not None:
            env_kwargs["history"] = args.history
        if args.estimator:
            env_kwargs["estimator"] = True
        if args.action_scale is not None:
            env_kwargs["action_scale"] = args.action_scale
        if args.action_gain is not None:
            env_kwargs["action_gain"] = args.action_gain
        policy = dagger(
            args.task,
            args.expert,
            env_kwargs=env_kwargs,
            iterations=args.iterations,
            episodes=256 if args.episodes is None else args.episodes,
            epochs=args.epochs or 15,
            beta=args.beta,
            seed=args.seed,
            out=out,
            seed_start=args.seed_start,
            phase_zero=args.phase_zero,
            validation=1000 if args.validation is None else args.validation,
            max_steps=args.max_steps or None,
            start_scale=1.3 if args.start_scale is None else args.start_scale,
            progress=False if args.no_progress else None,
            keep_rounds=args.keep_rounds,
        )
        for e in policy.info["evaluations"]:
            print(
                f"round {e['iteration']}: {e['pairs']:>8} labels, flew {e['steps']:>3} steps, "
                f"final error {e['final_error_m']:.3f} m, rms {e['rms_error_m']:.3f} m"
                + (
                    f", held-out starts flown {e['validation_success']:.0%}"
                    if "validation_success" in e
                    else ""
                )
                + f" ({e['wall_s']:.0f} s)"
            )
    f = policy.info["final"]
    if "success" in f:  # a multi-vehicle dataset: flown over held-out worlds
        print(
            f"{args.method}: {f['success']:.0%} of {f['worlds']} held-out worlds flown cleanly, "
            f"rms {f['rms_m']:.3f} m; wrote {out}"
        )
        return 0
    print(
        f"{args.method}: from the seed's start the policy flies {f['steps']} steps, final "
        f"error {f['final_error_m']:.3f} m, rms {f['rms_error_m']:.3f} m; wrote {out}"
    )
    return 0


def swarm_dagger(args: argparse.Namespace) -> int:
    """``quadnmpc imitate dagger --swarm SCENARIO``: DAgger with parameter sharing, the
    recipe's defaults (``quadnmpc.learn.swarm.dagger``) where an option is not given."""
    from quadnmpc.learn.swarm import SCENARIOS, dagger

    single = {"robust": args.robust, "history": args.history is not None,
              "keep_rounds": args.keep_rounds, "estimator": args.estimator,
              "action_scale": args.action_scale is not None,
              "action_gain": args.action_gain is not None,
              "seed_start": args.seed_start != 0.25}  # fmt: skip
    given = [name for name, on in single.items() if on]
    if given:
        raise UsageError(f"--swarm does not take --{given[0].replace('_', '-')}")
    if args.expert not in ("paper", "tuned", "pid"):
        raise UsageError(f"--swarm labels with paper, tuned or pid, got {args.expert}")
    out = args.out or Path("runs") / f"dagger-{args.swarm}-{args.expert}-{args.seed}"
    _check_run_folder(out, args.overwrite)
    chosen = {"worlds": args.episodes, "epochs": args.epochs, "validation": args.validation,
              "start_scale": args.start_scale, "solo": args.solo,
              "neighbour_range": args.neighbour_range,
              "through_contacts": args.through_contacts or None}  # fmt: skip
    policy = dagger(
        **SCENARIOS[args.swarm],
        expert=args.expert,
        iterations=args.iterations,
        beta=args.beta,
        seed=args.seed,
        phase_zero=args.phase_zero,
        max_steps=args.max_steps or None,
        out=out,
        progress=False if args.no_progress else None,
        **{k: v for k, v in chosen.items() if v is not None},
    )
    for e in policy.info["evaluations"]:
        print(
            f"round {e['iteration']}: {e['pairs']:>8} labels"
            + (
                f", held-out worlds flown cleanly {e['validation_success']:.0%}, rms "
                f"{e['validation_rms_m']:.3f} m"
                if "validation_success" in e
                else ""
            )
            + f" ({e['wall_s']:.0f} s)"
        )
    best = policy.info["evaluations"][policy.info["best_iteration"]]
    print(
        f"dagger: best round {best['iteration']} of {args.swarm}"
        + (f", {best['validation_success']:.0%} of held-out worlds flown cleanly"
           if "validation_success" in best else "")
        + f"; wrote {out} (fly it: quadnmpc eval --swarm {args.swarm} {out})"
    )  # fmt: skip
    return 0


def collect_cmd(args: argparse.Namespace) -> int:
    import time

    from quadnmpc.learn.data import collect

    env_kwargs: dict[str, Any] = {}
    if args.domain_randomization:
        f = float(args.domain_randomization)
        env_kwargs["domain_randomization"] = {
            k: (1.0 - f, 1.0 + f) for k in ("mass", "inertia", "thrust_coeff", "drag_coeff")
        }
    if args.disturbance:
        env_kwargs["disturbance"] = list(args.disturbance)
    start = time.perf_counter()
    if args.swarm is not None:
        from quadnmpc.learn.swarm import SCENARIOS
        from quadnmpc.learn.swarm import collect as collect_worlds

        data = collect_worlds(
            **SCENARIOS[args.swarm],
            expert=args.expert,
            worlds=args.episodes,
            noise=args.noise,
            worlds_at_once=max(1, args.n_envs // SCENARIOS[args.swarm]["vehicles"]),
            seed=args.seed,
            env_kwargs=env_kwargs,
            dataset=args.dataset,
            progress=False if args.no_progress else None,
            overwrite=args.overwrite,
        )
    else:
        data = collect(
            args.task,
            args.expert,
            args.episodes,
            noise=args.noise,
            n_envs=args.n_envs,
            seed=args.seed,
            env_kwargs=env_kwargs,
            dataset=args.dataset,
            progress=False if args.no_progress else None,
            overwrite=args.overwrite,
        )
    print(
        f"wrote {data.spec.dataset_id}: {data.total_episodes} episodes, {data.total_steps} "
        f"steps in {time.perf_counter() - start:.1f} s, to {data.spec.data_path}"
    )
    return 0


def train_cmd(args: argparse.Namespace) -> int:
    from quadnmpc.learn.train import train

    if args.swarm is not None:
        return swarm_train(args)
    out = args.out or Path("runs") / f"{args.algo}-{args.task}-{args.seed}"
    _check_run_folder(out, args.overwrite)
    if args.init is not None and not (args.init / "run.json").is_file():
        raise UsageError(f"--init {str(args.init)!r} is not a run folder (no run.json)")
    policy = train(
        args.algo,
        args.task,
        timesteps=args.timesteps,
        seed=args.seed,
        out=out,
        n_envs=args.n_envs,
        init=args.init,
        critic_warmup=args.critic_warmup,
        eval_every=args.eval_every,
        progress=False if args.no_progress else None,
        tensorboard=args.tensorboard,
        env_kwargs=_action_map(args.action_map),
    )
    for e in policy.info["evaluations"]:
        print(
            f"{e['timesteps']:>9} steps {e['wall_s']:7.1f} s: flew {e['steps']:>3} steps, "
            f"final error {e['final_error_m']:.3f} m, max over the last 10 s "
            f"{e['max_error_last_10s_m']:.3f} m, return {e['return']:.1f}"
        )
    f = policy.info["final"]
    print(
        f"trained {args.algo} on {args.task} in {policy.info['wall_s']:.0f} s; from the seed's "
        f"start it flies {f['steps']} steps, final error {f['final_error_m']:.3f} m; wrote {out}"
    )
    return 0


def _action_map(version: str) -> dict[str, Any]:
    """The env settings ``--action-map`` changes: none for ``v1``, ``-v2``'s action gain."""
    from quadnmpc.envs import V2_KWARGS

    return {} if version == "v1" else {"action_gain": V2_KWARGS["action_gain"]}


def swarm_train(args: argparse.Namespace) -> int:
    """``quadnmpc train ppo --swarm SCENARIO``: PPO with parameter sharing."""
    from quadnmpc.learn.swarm import SCENARIOS, ppo

    if args.algo != "ppo":
        raise UsageError(f"--swarm trains ppo only, got {args.algo}")
    given = [f for f in ("init", "critic_warmup", "tensorboard")
             if getattr(args, f) is not None]  # fmt: skip
    if given:
        raise UsageError(f"--swarm does not take --{given[0].replace('_', '-')}")
    spec = SCENARIOS[args.swarm]
    if args.n_envs is not None and (args.n_envs < 1 or args.n_envs % spec["vehicles"]):
        raise UsageError(
            f"--n-envs {args.n_envs} is not a multiple of {args.swarm}'s {spec['vehicles']} "
            "vehicles"
        )
    out = args.out or Path("runs") / f"ppo-{args.swarm}-{args.seed}"
    _check_run_folder(out, args.overwrite)
    worlds = None if args.n_envs is None else args.n_envs // spec["vehicles"]
    policy = ppo(**spec, timesteps=args.timesteps, worlds=worlds, seed=args.seed, out=out,
                 eval_every=args.eval_every,
                 progress=False if args.no_progress else None)  # fmt: skip
    for e in policy.info["evaluations"]:
        print(
            f"{e['timesteps']:>9} steps {e['wall_s']:7.1f} s: {e['success']:.0%} of "
            f"{e['worlds']} held-out worlds flown cleanly, rms {e['rms_m']:.3f} m"
        )
    f = policy.info["final"]
    print(
        f"trained ppo on {args.swarm} in {policy.info['wall_s']:.0f} s; {f['success']:.0%} of "
        f"{f['worlds']} held-out worlds flown cleanly, rms {f['rms_m']:.3f} m; wrote {out}"
    )
    return 0


def _check_run_folder(out: Path, overwrite: bool) -> None:
    """Refuse to write a run over an existing one unless ``overwrite``."""
    if (out / "run.json").exists() and not overwrite:
        raise UsageError(
            f"{str(out)!r} holds a run already: pass --overwrite to replace it, or --out "
            "another folder"
        )


def _check_dataset(name: str) -> None:
    """A Minari dataset id that exists locally (the ``data`` extra)."""
    import minari

    if name not in minari.list_local_datasets():
        raise UsageError(
            f"no local Minari dataset {name!r}: `quadnmpc collect` writes one "
            "(`minari list local` lists them)"
        )


def serve(args: argparse.Namespace) -> int:
    from quadnmpc import _core

    if args.cleanup:
        cleaned, failed = _core.cleanup()
        print(f"removed the resources of {cleaned} dead iceoryx2 nodes ({failed} failed)")
        return 0 if failed == 0 else 1

    def ready() -> None:
        print(f"quadnmpc server {args.name!r} ready (pid {os.getpid()})", flush=True)

    _core.serve(
        args.name,
        args.threads,
        max_clients=args.max_clients,
        max_envs_per_session=args.max_envs_per_session,
        max_total_envs=args.max_total_envs,
        max_payload_bytes=args.max_payload_bytes,
        spin_us=args.spin_us,
        ready=ready,
    )
    return 0


#: Errors a user can cause and fix: one line (``--debug``: the traceback), exit status 2.
USER_ERRORS: tuple[type[BaseException], ...] = (
    UsageError,
    QuadnmpcError,
    FileNotFoundError,
    FileExistsError,
    IsADirectoryError,
    NotADirectoryError,
    PermissionError,
)

#: The extra that provides a module the CLI imports lazily.
EXTRAS = {
    "stable_baselines3": "rl",
    "torch": "rl",
    "minari": "data",
    "ray": "ray",
    "pyarrow": "ray",
    "matplotlib": "the default install",
}


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; returns the exit status: 0 done, 2 a mistake the user can fix (one
    line on standard error), 130 interrupted (Ctrl-C)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --help, --version (0) or a usage error (2, already printed)
        return e.code if isinstance(e.code, int) else 2
    debug = args.debug or os.environ.get("QUADNMPC_DEBUG", "") not in ("", "0")
    prog = f"quadnmpc {args.command}"
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"{prog}: interrupted", file=sys.stderr, flush=True)
        return 130
    except USER_ERRORS as e:
        if debug:
            raise
        print(f"{prog}: error: {_one_line(e)}", file=sys.stderr, flush=True)
        return 2
    except ModuleNotFoundError as e:
        extra = EXTRAS.get((e.name or "").split(".")[0])
        if debug or extra is None:
            raise
        hint = f"pip install 'quadnmpc[{extra}]'" if extra != "the default install" else ""
        print(f"{prog}: error: {e.name} is not installed: {hint or 'reinstall quadnmpc'}",
              file=sys.stderr, flush=True)  # fmt: skip
        return 2


def run() -> NoReturn:
    """The ``quadnmpc`` console script: :func:`main`, then exit with its status. An interrupted
    job (Ctrl-C, status 130) exits at once, without waiting for the interpreter's teardown
    (torch's and Ray's take a second or more; Ray's local processes end with this one)."""
    code = main()
    if code == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    sys.exit(code)


def _one_line(e: BaseException) -> str:
    """The message of ``e`` on one line (an ``OSError`` as "what: path")."""
    if isinstance(e, OSError) and e.filename is not None and e.strerror:
        return f"{e.strerror}: {e.filename}"
    text = str(e) or type(e).__name__
    return " ".join(text.split())


if __name__ == "__main__":
    run()
