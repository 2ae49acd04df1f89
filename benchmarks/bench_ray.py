"""Ray scale-out speed: :func:`quadnmpc.distributed.label_dataset` and ``RayVecEnv`` against the
in-process batch solve and ``QuadVecEnv``, side by side in one run on this machine.

1. labels/s of ``label_dataset`` (tuned preset, full SQP, cold solves, figure-8) with 1 actor
   (1 CPU), 1 actor (every CPU) and 2 actors (1 CPU each), against ``Nmpc("tuned").solve_batch``
   in process on every core, over the same random states near the figure-8. Each Ray run is a
   fresh Ray Data execution (its actors start inside the timing): ``total`` is rows / wall time
   from the call to the last row, ``steady`` the rows after the first output batch / the time
   after it (the rate once the actors run, which is what a large job sees).
2. env-steps/s of ``RayVecEnv`` (1 and 2 actors) against ``QuadVecEnv`` at 64, 1024 and 8192
   envs (zero actions, 300-step episodes with autoreset, ``full_info=False`` as PPO's rollout
   loop with VecNormalize reads the infos only at episode ends).
3. RLlib sampling: env-steps/s of one ``SingleAgentEnvRunner`` (PPO's module acting, the
   shipped ``ppo_config``, hover) with ``vectorize="native"`` (one ``QuadVectorEnv``) against
   ``"sync"`` (Gymnasium's ``SyncVectorEnv`` over single ``QuadEnv`` s), 16 and 128 envs;
4. an extrapolation to a cluster from the measured per-CPU label rate and the Ray overhead.

Interleaved: each repeat runs every variant once in an order rotated from repeat to repeat;
tables report medians over repeats, a ratio is the median of per-repeat ratios. Targets are
printed beside the values; nothing is asserted.

    python benchmarks/bench_ray.py [--quick] [--json PATH] [--markdown PATH]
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
import ray

import quadnmpc
from quadnmpc import Nmpc
from quadnmpc.distributed import RayVecEnv, label_dataset, states_dataset
from quadnmpc.sb3 import QuadVecEnv

TASK = "figure8"
CPUS = os.cpu_count() or 1
#: (label, actors, CPUs per actor).
LABEL_VARIANTS = [("ray 1 actor × 1 CPU", 1, 1), (f"ray 1 actor × {CPUS} CPU", 1, CPUS),
                  ("ray 2 actors × 1 CPU", 2, 1)]  # fmt: skip
TARGET_RATIO = 0.85


def states_near_figure8(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Random states around the figure-8 reference at random times (as bench_shm.py)."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0.0, 30.0, n)
    ref = quadnmpc.Reference.figure8().state(t)
    scale = np.array([0.2] * 3 + [0.1] * 3 + [0.3] * 3 + [0.2] * 3)
    return ref + rng.normal(size=(n, 12)) * scale, t


def time_in_process(states: np.ndarray, t: np.ndarray) -> dict[str, float]:
    nmpc = Nmpc("tuned")
    start = time.perf_counter()
    result = nmpc.solve_batch(states, t, TASK)
    elapsed = time.perf_counter() - start
    assert not result.fallback.any()
    return {"total": len(states) / elapsed, "steady": len(states) / elapsed}


def time_ray(ds: Any, n: int, actors: int, cpus: int, batch_size: int) -> dict[str, float]:
    start = time.perf_counter()
    out = label_dataset(ds, task=TASK, preset="tuned", concurrency=actors, num_cpus=cpus,
                        batch_size=batch_size)  # fmt: skip
    rows = first_rows = 0
    first = None
    for batch in out.iter_batches(batch_size=None, batch_format="numpy"):
        rows += len(batch["u"])
        if first is None:
            first, first_rows = time.perf_counter(), rows
    end = time.perf_counter()
    assert rows == n, (rows, n)
    return {"total": n / (end - start), "steady": (n - first_rows) / (end - first)}


def bench_labels(n: int, repeats: int, batch_size: int) -> dict[str, Any]:
    states, t = states_near_figure8(n)
    ds = states_dataset({"state": states, "time": t}, block_rows=batch_size).materialize()
    variants = ["in-process"] + [v[0] for v in LABEL_VARIANTS]
    runs: dict[str, list[dict[str, float]]] = {v: [] for v in variants}
    for r in range(repeats):
        order = variants[r % len(variants) :] + variants[: r % len(variants)]
        for v in order:
            if v == "in-process":
                runs[v].append(time_in_process(states, t))
            else:
                _, actors, cpus = next(x for x in LABEL_VARIANTS if x[0] == v)
                runs[v].append(time_ray(ds, n, actors, cpus, batch_size))
            print(f"  repeat {r}: {v}: {runs[v][-1]['steady']:.0f} labels/s (steady)", flush=True)
    rows = []
    for v in variants:
        total = [x["total"] for x in runs[v]]
        steady = [x["steady"] for x in runs[v]]
        ratio_total = [x["total"] / b["total"] for x, b in zip(runs[v], runs["in-process"],
                                                                 strict=True)]  # fmt: skip
        ratio_steady = [x["steady"] / b["steady"] for x, b in zip(runs[v], runs["in-process"],
                                                                    strict=True)]  # fmt: skip
        rows.append({
            "variant": v, "labels_per_s_total": float(np.median(total)),
            "labels_per_s_steady": float(np.median(steady)),
            "ratio_total": float(np.median(ratio_total)),
            "ratio_steady": float(np.median(ratio_steady)),
        })  # fmt: skip
    return {"states": n, "batch_size": batch_size, "repeats": repeats, "rows": rows}


def steps_per_s(env: Any, steps: int) -> float:
    actions = np.zeros((env.num_envs, 4), np.float32)
    env.reset()
    for _ in range(5):
        env.step(actions)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(actions)
    return env.num_envs * steps / (time.perf_counter() - start)


def bench_envs(counts: list[int], repeats: int, steps: int) -> list[dict[str, Any]]:
    kw = {"task": TASK, "full_info": False}
    out = []
    for n in counts:
        envs = {"QuadVecEnv": QuadVecEnv(n, **kw),
                "RayVecEnv 1 actor": RayVecEnv(n, num_actors=1, num_cpus=0.5, **kw),
                "RayVecEnv 2 actors": RayVecEnv(n, num_actors=2, num_cpus=0.5, **kw)}  # fmt: skip
        runs: dict[str, list[float]] = {k: [] for k in envs}
        names = list(envs)
        for r in range(repeats):
            for name in names[r % len(names) :] + names[: r % len(names)]:
                runs[name].append(steps_per_s(envs[name], steps))
        for name, env in envs.items():
            ratio = [x / b for x, b in zip(runs[name], runs["QuadVecEnv"], strict=True)]
            out.append({"num_envs": n, "env": name, "steps_per_s": float(np.median(runs[name])),
                        "ratio": float(np.median(ratio))})  # fmt: skip
            env.close()
        print(f"  {n} envs done", flush=True)
    return out


def bench_rllib(counts: list[int], repeats: int, steps: int) -> list[dict[str, Any]]:
    from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

    from quadnmpc.distributed.rllib import ppo_config

    out = []
    for n in counts:
        runners = {
            v: SingleAgentEnvRunner(config=ppo_config("hover", vectorize=v, num_env_runners=0,
                                                      num_envs_per_env_runner=n))
            for v in ("native", "sync")
        }  # fmt: skip
        runs: dict[str, list[float]] = {v: [] for v in runners}
        for r in range(repeats + 1):  # the first round warms up
            for v in list(runners)[r % 2 :] + list(runners)[: r % 2]:
                start = time.perf_counter()
                runners[v].sample(num_timesteps=steps, random_actions=False)
                if r > 0:
                    runs[v].append(steps / (time.perf_counter() - start))
        for v, runner in runners.items():
            ratio = [x / b for x, b in zip(runs[v], runs["sync"], strict=True)]
            out.append({"num_envs": n, "vectorize": v, "steps_per_s": float(np.median(runs[v])),
                        "ratio_to_sync": float(np.median(ratio))})  # fmt: skip
            runner.stop()
    return out


def extrapolate(labels: dict[str, Any]) -> dict[str, Any]:
    """What 10⁸ labels cost on 32 nodes, from the 2-actor steady per-CPU rate."""
    two = next(r for r in labels["rows"] if r["variant"] == "ray 2 actors × 1 CPU")
    per_cpu = two["labels_per_s_steady"] / 2
    cpu_hours = 1e8 / per_cpu / 3600
    return {
        "labels_per_s_per_cpu": per_cpu,
        "ray_efficiency": two["ratio_steady"],
        "cpu_hours_for_1e8": cpu_hours,
        "hours_on_32_nodes": {c: cpu_hours / (32 * c) for c in (2, 16, 64)},
    }


def markdown(result: dict[str, Any]) -> str:
    lab = result["labels"]
    lines = [
        f"Labels: {lab['states']} tuned full-SQP cold solves, batch_size {lab['batch_size']}, "
        f"median of {lab['repeats']} interleaved repeats ({result['machine']['cpus']} CPUs).",
        "",
        "| variant | labels/s (steady) | labels/s (total) | ratio steady | ratio total |",
        "|---|---|---|---|---|",
    ]
    for r in lab["rows"]:
        lines.append(f"| {r['variant']} | {r['labels_per_s_steady']:.0f} | "
                     f"{r['labels_per_s_total']:.0f} | {r['ratio_steady']:.3f} | "
                     f"{r['ratio_total']:.3f} |")  # fmt: skip
    lines += [
        "",
        f"Target: 2 actors ≥ {TARGET_RATIO} of in-process.",
        "",
        "| envs | env | env-steps/s | ratio to QuadVecEnv |",
        "|---|---|---|---|",
    ]
    for r in result["envs"]:
        lines.append(f"| {r['num_envs']} | {r['env']} | {r['steps_per_s']:.3g} | "
                     f"{r['ratio']:.3f} |")  # fmt: skip
    lines += [
        "",
        "| envs per runner | RLlib vectorize | env-steps/s (sampling) | ratio to sync |",
        "|---|---|---|---|",
    ]
    for r in result["rllib"]:
        lines.append(f"| {r['num_envs']} | {r['vectorize']} | {r['steps_per_s']:.0f} | "
                     f"{r['ratio_to_sync']:.2f} |")  # fmt: skip
    x = result["extrapolation"]
    hours = ", ".join(f"{c} CPUs/node: {h:.2f} h" for c, h in x["hours_on_32_nodes"].items())
    lines += [
        "",
        f"Extrapolation: {x['labels_per_s_per_cpu']:.0f} labels/s per CPU through Ray "
        f"(efficiency {x['ray_efficiency']:.2f} of in-process); 10⁸ labels = "
        f"{x['cpu_hours_for_1e8']:.0f} CPU-hours; on 32 nodes: {hours}.",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, one repeat")
    parser.add_argument(
        "--smoke", action="store_true",
        help="tiny sizes: does it run and write its JSON (the tests; figures meaningless)",
    )  # fmt: skip
    parser.add_argument("--json", default=str(Path(__file__).parent / "results" / "ray.json"))
    parser.add_argument("--markdown", default=None)
    args = parser.parse_args(argv)
    n, repeats, counts, steps = (3000, 1, [64, 1024], 50) if args.quick else (
        16000, 3, [64, 1024, 8192], 200)  # fmt: skip
    rllib_counts, rllib_steps = [16, 128], 2048 if args.quick else 8192
    if args.smoke:
        n, repeats, counts, steps, rllib_counts, rllib_steps = 1000, 1, [16], 5, [16], 64
    # address="local": a fresh instance of its own, whatever cluster a stale session file names.
    ray.init(address="local", num_cpus=CPUS, include_dashboard=False, log_to_driver=False)
    ray.data.DataContext.get_current().enable_progress_bars = False
    print(f"labels ({n} states, {repeats} repeats)", flush=True)
    labels = bench_labels(n, repeats, batch_size=500)
    print("env steps", flush=True)
    envs = bench_envs(counts, repeats, steps)
    print("rllib sampling", flush=True)
    rllib = bench_rllib(rllib_counts, repeats, rllib_steps)
    result = {
        "machine": {"cpus": CPUS, "platform": platform.platform(), "ray": ray.__version__},
        "labels": labels,
        "envs": envs,
        "rllib": rllib,
    }
    result["extrapolation"] = extrapolate(labels)
    ray.shutdown()
    table = markdown(result)
    print(table)
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    if args.markdown:
        Path(args.markdown).write_text(table + "\n")


if __name__ == "__main__":
    main()
