"""Shared-memory server speed: the iceoryx2 clients of :mod:`quadnmpc.shm` against the in-process
envs and expert, and against Gymnasium / SB3 subprocess vector envs.

Measured side by side in one run, against one ``quadnmpc serve`` child (``with Server() as srv``),
same workload everywhere (figure-8 task from the seed's start, zero actions, 300-step episodes
with autoreset):

1. round trip of one ``step`` at 1 env (p50 / p99 [µs]): ``ShmVectorEnv.step``, its raw
   ``env.core.step`` (``ShmBatchEnv.step``, no Gymnasium info dict), and the in-process
   ``QuadVectorEnv.step`` / ``BatchEnv.step`` for reference;
2. env-steps/s at 1, 16, 256, 1024, 4096 envs of ``ShmVectorEnv`` and ``QuadVectorEnv``; at the
   small counts only (1 and 16: one OS process per env is slow on a small machine) also SB3
   ``SubprocVecEnv`` and Gymnasium ``AsyncVectorEnv(shared_memory=True)`` over
   ``gym.make("quadnmpc/Figure8-v0")`` single envs (both on the ``forkserver`` start method, with
   quadnmpc preloaded in the fork server), and the SB3 ``ShmVecEnv`` / ``QuadVecEnv``;
3. labels/s of ``ExpertClient.label`` vs the in-process ``Nmpc(preset).solve_batch`` on the same
   batch of random states near the figure-8 (presets ``tuned`` and ``paper``, full SQP, cold);
4. SB3 PPO fps (default hyperparameters except ``n_steps``; MLP, CPU) on ``ShmVecEnv`` vs
   ``QuadVecEnv``, end to end and in rollout collection alone.

Fairness on a noisy machine: every comparison is interleaved — each repeat runs every variant
once, in an order rotated from repeat to repeat — and the tables report the median over repeats;
a ratio is the median of the per-repeat ratios (the two numbers of a ratio come from the same
repeat, seconds apart). The issue's targets are printed beside the measured values; nothing is
asserted.

Prints Markdown tables and writes JSON (default ``benchmarks/results/shm.json``).

    python benchmarks/bench_shm.py [--quick] [--json PATH] [--markdown PATH]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import quadnmpc
from quadnmpc.shm import ExpertClient, Server, ShmVectorEnv
from quadnmpc.vector import QuadVectorEnv

TASK = "figure8"
ENV_ID = "quadnmpc/Figure8-v0"
PRESETS = ("tuned", "paper")

#: The issue's targets: summary key -> (comparison, value).
TARGETS: dict[str, tuple[str, float]] = {
    "step_p50_us_shm_1env": ("<=", 20.0),
    "shm_vs_inproc_1024": (">=", 0.8),
    "shm_vs_inproc_4096": (">=", 0.8),
    "shm_vs_subproc_16": (">=", 20.0),
    "shm_vs_async_16": (">=", 20.0),
    "labels_shm_vs_inproc_tuned": (">=", 0.9),
    "labels_shm_vs_inproc_paper": (">=", 0.9),
}


def make_single_env() -> gym.Env:
    """One ``gym.make`` env (module level, so that subprocess vector envs can pickle it)."""
    import quadnmpc  # noqa: F401  (registers the ids in the child)

    return gym.make(ENV_ID)


# -- Interleaving and timing helpers ------------------------------------------------------------


def interleaved(fns: dict[str, Callable[[], Any]], repeats: int) -> dict[str, list[Any]]:
    """Call every ``fns[name]()`` once per repeat (after one discarded warm-up call each), the
    order rotated by one from repeat to repeat; returns the results per name."""
    names = list(fns)
    for name in names:
        fns[name]()
    out: dict[str, list[Any]] = {name: [] for name in names}
    for r in range(repeats):
        k = r % len(names)
        for name in names[k:] + names[:k]:
            out[name].append(fns[name]())
    return out


def paired_ratio(a: list[float], b: list[float]) -> float:
    """Median of the per-repeat ratios ``a[i] / b[i]``."""
    return float(np.median(np.asarray(a) / np.asarray(b)))


def latencies(step: Callable[[Any], Any], action: np.ndarray, steps: int) -> np.ndarray:
    """Wall time [µs] of each of ``steps`` calls ``step(action)``."""
    out = np.empty(steps)
    clock = time.perf_counter_ns
    for i in range(steps):
        start = clock()
        step(action)
        out[i] = clock() - start
    return out / 1e3


def throughput(step: Callable[[Any], Any], n: int, min_time: float) -> Callable[[], float]:
    """A measurement: env-steps/s of ``step(zeros (n, 4))`` over at least ``min_time`` s."""
    action = np.zeros((n, 4), np.float32)
    chunk = max(1, 1000 // n)

    def run() -> float:
        steps, start = 0, time.perf_counter()
        while True:
            for _ in range(chunk):
                step(action)
            steps += chunk * n
            elapsed = time.perf_counter() - start
            if elapsed >= min_time:
                return steps / elapsed

    return run


# -- 1. Step round trip -------------------------------------------------------------------------


def bench_round_trip(srv: Server, steps: int, repeats: int) -> dict[str, dict[str, float]]:
    shm = ShmVectorEnv(1, task=TASK, server=srv)
    local = QuadVectorEnv(1, task=TASK)
    shm.reset(seed=0)
    local.reset(seed=0)
    action = np.zeros((1, 4), np.float32)
    variants = {
        "ShmVectorEnv.step": shm.step,
        "ShmVectorEnv.core.step (ShmBatchEnv.step, no infos)": shm.core.step,
        "QuadVectorEnv.step (in-process)": local.step,
        "QuadVectorEnv.core.step (BatchEnv.step, in-process)": local.core.step,
    }
    fns = {name: (lambda s=s: latencies(s, action, steps)) for name, s in variants.items()}
    runs = interleaved(fns, repeats)
    shm.close()
    local.close()
    out = {}
    for name, samples in runs.items():
        out[name] = {
            "p50_us": float(np.median([np.percentile(x, 50) for x in samples])),
            "p99_us": float(np.median([np.percentile(x, 99) for x in samples])),
            "min_us": float(min(x.min() for x in samples)),
            "steps_per_repeat": steps,
        }
        print(f"  {name:<54} p50 {out[name]['p50_us']:8.1f} µs  p99 {out[name]['p99_us']:8.1f} µs",
              flush=True)  # fmt: skip
    return out


# -- 2. Throughput ------------------------------------------------------------------------------


def bench_throughput(
    srv: Server, counts: list[int], slow_counts: list[int], min_time: float, repeats: int
) -> tuple[list[dict[str, Any]], dict[str, float]]:
    sb3 = _sb3()
    rows: list[dict[str, Any]] = []
    ratios: dict[str, float] = {}
    for n in sorted(set(counts) | set(slow_counts)):
        envs: dict[str, Any] = {}
        if n in counts:
            envs["ShmVectorEnv"] = ShmVectorEnv(n, task=TASK, server=srv)
            envs["QuadVectorEnv"] = QuadVectorEnv(n, task=TASK)
        if n in slow_counts:
            envs["AsyncVectorEnv"] = gym.vector.AsyncVectorEnv(
                [make_single_env] * n, shared_memory=True, context="forkserver"
            )
            if sb3 is not None:
                envs["ShmVecEnv (SB3)"] = sb3["ShmVecEnv"](n, task=TASK, server=srv)
                envs["QuadVecEnv (SB3)"] = sb3["QuadVecEnv"](n, task=TASK)
                envs["SubprocVecEnv"] = sb3["SubprocVecEnv"]([make_single_env] * n)
        fns = {}
        for name, env in envs.items():
            if name.endswith("(SB3)") or name == "SubprocVecEnv":
                env.seed(0)
                env.reset()
            else:
                env.reset(seed=0)
            fns[name] = throughput(env.step, n, min_time)
        runs = interleaved(fns, repeats)
        for env in envs.values():
            env.close()
        for name, rates in runs.items():
            rate = float(np.median(rates))
            rows.append({"name": name, "num_envs": n, "env_steps_per_s": rate,
                         "repeats": [float(x) for x in rates]})  # fmt: skip
            print(f"  {name:<18} n={n:>5}  {rate:>13,.0f} env-steps/s", flush=True)
        shm = runs.get("ShmVectorEnv")
        for peer, key in (("QuadVectorEnv", "inproc"), ("SubprocVecEnv", "subproc"),
                          ("AsyncVectorEnv", "async")):  # fmt: skip
            if shm is not None and peer in runs:
                ratios[f"shm_vs_{key}_{n}"] = paired_ratio(shm, runs[peer])
        if "ShmVecEnv (SB3)" in runs:
            ratios[f"sb3_shm_vs_inproc_{n}"] = paired_ratio(
                runs["ShmVecEnv (SB3)"], runs["QuadVecEnv (SB3)"]
            )
            ratios[f"sb3_shm_vs_subproc_{n}"] = paired_ratio(
                runs["ShmVecEnv (SB3)"], runs["SubprocVecEnv"]
            )
    return rows, ratios


# -- 3. Labels ----------------------------------------------------------------------------------


def label_batch(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random states near the figure-8 and their times (as ``bench_nmpc.py``)."""
    rng = np.random.default_rng(0)
    ref = quadnmpc.Reference.figure8()
    t = rng.uniform(0.0, 25.0, n)
    states = np.array([ref.state(ti, attitude="zero") for ti in t])
    states[:, 0:3] += rng.uniform(-0.2, 0.2, (n, 3))
    states[:, 6:9] += rng.uniform(-0.2, 0.2, (n, 3))
    return states, t


def bench_labels(srv: Server, n: int, repeats: int) -> dict[str, dict[str, Any]]:
    client = ExpertClient(srv)
    states, t = label_batch(n)
    out = {}
    for preset in PRESETS:
        nmpc = quadnmpc.Nmpc(preset)

        def shm(preset: str = preset) -> float:
            start = time.perf_counter()
            client.label(states, t, task=TASK, preset=preset, mode="full")
            return n / (time.perf_counter() - start)

        def local(nmpc: quadnmpc.Nmpc = nmpc) -> float:
            start = time.perf_counter()
            nmpc.solve_batch(states, t, TASK)
            return n / (time.perf_counter() - start)

        runs = interleaved({"shm": shm, "local": local}, repeats)
        same = np.array_equal(
            client.label(states, t, task=TASK, preset=preset).u, nmpc.solve_batch(states, t, TASK).u
        )
        out[preset] = {
            "batch": n,
            "expert_client_labels_per_s": float(np.median(runs["shm"])),
            "solve_batch_labels_per_s": float(np.median(runs["local"])),
            "ratio": paired_ratio(runs["shm"], runs["local"]),
            "identical_u": bool(same),
        }
        r = out[preset]
        print(f"  {preset:<6} ExpertClient.label {r['expert_client_labels_per_s']:9,.0f}/s  "
              f"Nmpc.solve_batch {r['solve_batch_labels_per_s']:9,.0f}/s  "
              f"ratio {r['ratio']:.3f}  identical u: {same}", flush=True)  # fmt: skip
    return out


# -- 4. PPO -------------------------------------------------------------------------------------


def bench_ppo(srv: Server, n: int, n_steps: int, timesteps: int, repeats: int) -> dict[str, Any]:
    sb3 = _sb3()
    from stable_baselines3 import PPO

    venvs = {
        "ShmVecEnv": sb3["ShmVecEnv"](n, task=TASK, server=srv),
        "QuadVecEnv": sb3["QuadVecEnv"](n, task=TASK),
    }
    rollout_time: dict[str, float] = {}
    models = {}
    for name, venv in venvs.items():
        model = PPO("MlpPolicy", venv, n_steps=n_steps, seed=0, device="cpu")
        collect = model.collect_rollouts

        def timed_collect(*args: Any, _collect: Any = collect, _name: str = name, **kw: Any) -> Any:
            start = time.perf_counter()
            try:
                return _collect(*args, **kw)
            finally:
                rollout_time[_name] += time.perf_counter() - start

        model.collect_rollouts = timed_collect
        models[name] = model
        rollout_time[name] = 0.0

    def run(name: str) -> tuple[float, float]:
        rollout_time[name] = 0.0
        start = time.perf_counter()
        models[name].learn(total_timesteps=timesteps, reset_num_timesteps=False)
        wall = time.perf_counter() - start
        return timesteps / wall, timesteps / rollout_time[name]

    runs = interleaved({name: (lambda name=name: run(name)) for name in models}, repeats)
    for venv in venvs.values():
        venv.close()
    out: dict[str, Any] = {
        "num_envs": n, "n_steps": n_steps, "timesteps_per_repeat": timesteps,
    }  # fmt: skip
    for name, values in runs.items():
        out[name] = {
            "fps": float(np.median([v[0] for v in values])),
            "rollout_fps": float(np.median([v[1] for v in values])),
        }
        print(f"  PPO on {name:<10} {out[name]['fps']:9,.0f} fps end to end, "
              f"{out[name]['rollout_fps']:9,.0f} fps in rollouts", flush=True)  # fmt: skip
    out["fps_ratio"] = paired_ratio([v[0] for v in runs["ShmVecEnv"]],
                                    [v[0] for v in runs["QuadVecEnv"]])  # fmt: skip
    out["rollout_fps_ratio"] = paired_ratio([v[1] for v in runs["ShmVecEnv"]],
                                            [v[1] for v in runs["QuadVecEnv"]])  # fmt: skip
    return out


def _sb3() -> dict[str, Any] | None:
    try:
        from stable_baselines3.common.vec_env import SubprocVecEnv

        from quadnmpc.sb3 import QuadVecEnv
        from quadnmpc.shm import ShmVecEnv
    except ImportError:
        return None
    return {"SubprocVecEnv": SubprocVecEnv, "QuadVecEnv": QuadVecEnv, "ShmVecEnv": ShmVecEnv}


# -- Report -------------------------------------------------------------------------------------


def _met(key: str, value: float | None) -> str:
    if value is None:
        return "not measured"
    op, target = TARGETS[key]
    ok = value <= target if op == "<=" else value >= target
    return "yes" if ok else "**no**"


def markdown(result: dict[str, Any]) -> str:
    s = result["summary"]
    fmt_target = {
        "step_p50_us_shm_1env": ("ShmVectorEnv.step round trip p50, 1 env", "{:.1f} µs",
                                 "≤ {:g} µs"),
        "shm_vs_inproc_1024": ("ShmVectorEnv / QuadVectorEnv, 1024 envs", "{:.2f}", "≥ {:g}"),
        "shm_vs_inproc_4096": ("ShmVectorEnv / QuadVectorEnv, 4096 envs", "{:.2f}", "≥ {:g}"),
        "shm_vs_subproc_16": ("ShmVectorEnv / SubprocVecEnv, 16 envs", "{:.1f}×", "≥ {:g}×"),
        "shm_vs_async_16": ("ShmVectorEnv / AsyncVectorEnv, 16 envs", "{:.1f}×", "≥ {:g}×"),
        "labels_shm_vs_inproc_tuned": ("labels/s ExpertClient / solve_batch, tuned", "{:.2f}",
                                       "≥ {:g}"),
        "labels_shm_vs_inproc_paper": ("labels/s ExpertClient / solve_batch, paper", "{:.2f}",
                                       "≥ {:g}"),
    }  # fmt: skip
    cfg = result["config"]
    out = [
        f"Targets (median of {cfg['repeats']} interleaved repeats; ratios: median of per-repeat "
        "ratios)",
        "",
        "| measurement | measured | target | met |",
        "|---|---|---|---|",
    ]
    for key, (label, vfmt, tfmt) in fmt_target.items():
        v = s.get(key)
        out.append(f"| {label} | {'—' if v is None else vfmt.format(v)} "
                   f"| {tfmt.format(TARGETS[key][1])} | {_met(key, v)} |")  # fmt: skip
    out += [
        "",
        "Step round trip at 1 env",
        "",
        "| call | p50 [µs] | p99 [µs] |",
        "|---|---|---|",
    ]
    for name, r in result["round_trip"].items():
        out.append(f"| {name} | {r['p50_us']:.1f} | {r['p99_us']:.1f} |")
    names = list(dict.fromkeys(r["name"] for r in result["throughput"]))
    counts = sorted({r["num_envs"] for r in result["throughput"]})
    rate = {(r["name"], r["num_envs"]): r["env_steps_per_s"] for r in result["throughput"]}
    out += [
        "",
        "Env-steps/s (zero actions, figure-8)",
        "",
        "| envs | " + " | ".join(names) + " | Shm / Quad |",
        "|---|" + "---|" * (len(names) + 1),
    ]
    for n in counts:
        cells = [f"{rate[(k, n)]:,.0f}" if (k, n) in rate else "—" for k in names]
        ratio = s.get(f"shm_vs_inproc_{n}")
        cells.append("—" if ratio is None else f"{ratio:.2f}")
        out.append(f"| {n} | " + " | ".join(cells) + " |")
    if result["labels"]:
        out += [
            "",
            "NMPC labels/s (full SQP, cold starts)",
            "",
            "| preset | batch | ExpertClient.label | Nmpc.solve_batch | ratio | identical u |",
            "|---|---|---|---|---|---|",
        ]
        for preset, r in result["labels"].items():
            out.append(f"| {preset} | {r['batch']} | {r['expert_client_labels_per_s']:,.0f} "
                       f"| {r['solve_batch_labels_per_s']:,.0f} | {r['ratio']:.3f} "
                       f"| {r['identical_u']} |")  # fmt: skip
    ppo = result.get("ppo")
    if ppo:
        out += [
            "",
            f"SB3 PPO ({ppo['num_envs']} envs, n_steps={ppo['n_steps']}, other hyperparameters "
            f"default, {ppo['timesteps_per_repeat']} timesteps per repeat, CPU)",
            "",
            "| vec env | fps end to end | fps in rollouts |",
            "|---|---|---|",
        ]
        for name in ("ShmVecEnv", "QuadVecEnv"):
            out.append(f"| {name} | {ppo[name]['fps']:,.0f} | {ppo[name]['rollout_fps']:,.0f} |")
        out.append(f"| ratio | {ppo['fps_ratio']:.3f} | {ppo['rollout_fps_ratio']:.3f} |")
    return "\n".join(out)


def machine() -> dict[str, Any]:
    info: dict[str, Any] = {
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "quadnmpc": quadnmpc.__version__,
        "numpy": np.__version__,
        "gymnasium": gym.__version__,
        "loadavg_start": list(os.getloadavg()),
    }
    try:
        import stable_baselines3
        import torch

        info["stable_baselines3"] = stable_baselines3.__version__
        info["torch"] = torch.__version__
        info["torch_threads"] = torch.get_num_threads()
    except ImportError:
        pass
    return info


# -- Main ---------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (a smoke test, noisy)")
    parser.add_argument("--json", default=str(Path(__file__).parent / "results" / "shm.json"))
    parser.add_argument("--markdown", default=None, help="also write the tables as Markdown")
    parser.add_argument("--repeats", type=int, default=None, help="interleaved repeats (5)")
    parser.add_argument("--min-time", type=float, default=None,
                        help="seconds per throughput measurement (1.0)")  # fmt: skip
    parser.add_argument("--no-ppo", action="store_true", help="skip the PPO comparison")
    parser.add_argument("--spin-us", type=int, default=None,
                        help="the server's poll after each request [µs] (its default)")  # fmt: skip
    args = parser.parse_args(argv)
    q = args.quick
    cfg = {
        "quick": q,
        "repeats": args.repeats or (2 if q else 5),
        "min_time_s": args.min_time or (0.05 if q else 1.0),
        "round_trip_steps": 300 if q else 5000,
        "counts": [1, 16, 256, 1024, 4096],
        "slow_counts": [1, 16],
        "label_batch": 32 if q else 512,
        "ppo_num_envs": 16,
        "ppo_n_steps": 8 if q else 128,
    }
    cfg["ppo_timesteps"] = cfg["ppo_num_envs"] * cfg["ppo_n_steps"] * (1 if q else 2)
    reps = cfg["repeats"]
    info = machine()
    # Subprocess vector envs: fork after torch / the Rust thread pools is unsafe, and spawning
    # one interpreter per env that imports everything (SB3's worker imports torch: ~1 s each) is
    # slow; a fork server that has imported them once forks each env cheaply (SB3's
    # SubprocVecEnv uses forkserver by default). Startup is not measured either way.
    preload = ["__main__", "numpy", "gymnasium", "quadnmpc"]
    if _sb3() is not None:
        preload.append("stable_baselines3.common.vec_env.subproc_vec_env")
    multiprocessing.set_forkserver_preload(preload)

    result: dict[str, Any] = {"config": cfg}
    wall: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        wall[name] = now - clock
        clock = now

    with Server(spin_us=args.spin_us) as srv:
        lap("server_start")
        print(f"server {srv.name} (pid {srv.pid})")
        print(f"\n1. step round trip, 1 env ({cfg['round_trip_steps']} steps x {reps} repeats)")
        result["round_trip"] = bench_round_trip(srv, cfg["round_trip_steps"], reps)
        lap("round_trip")
        print(f"\n2. throughput (>= {cfg['min_time_s']} s per measurement x {reps} repeats)")
        rows, ratios = bench_throughput(srv, cfg["counts"], cfg["slow_counts"], cfg["min_time_s"],
                                        reps)  # fmt: skip
        result["throughput"] = rows
        lap("throughput")
        print(f"\n3. labels/s ({cfg['label_batch']} states near the figure-8)")
        result["labels"] = bench_labels(srv, cfg["label_batch"], reps)
        lap("labels")
        if not args.no_ppo and _sb3() is not None:
            print(f"\n4. PPO ({cfg['ppo_num_envs']} envs, n_steps={cfg['ppo_n_steps']})")
            result["ppo"] = bench_ppo(srv, cfg["ppo_num_envs"], cfg["ppo_n_steps"],
                                      cfg["ppo_timesteps"], reps)  # fmt: skip
            lap("ppo")

    summary: dict[str, float] = {
        "step_p50_us_shm_1env": result["round_trip"]["ShmVectorEnv.step"]["p50_us"],
        "step_p99_us_shm_1env": result["round_trip"]["ShmVectorEnv.step"]["p99_us"],
        "core_step_p50_us_shm_1env": result["round_trip"][
            "ShmVectorEnv.core.step (ShmBatchEnv.step, no infos)"]["p50_us"],
        **ratios,
    }  # fmt: skip
    for preset, r in result["labels"].items():
        summary[f"labels_shm_vs_inproc_{preset}"] = r["ratio"]
    if "ppo" in result:
        summary["ppo_fps_shm_vs_inproc"] = result["ppo"]["fps_ratio"]
        summary["ppo_rollout_fps_shm_vs_inproc"] = result["ppo"]["rollout_fps_ratio"]
    result["summary"] = summary
    result["targets"] = {k: {"op": op, "value": v, "met": _met(k, summary.get(k)) == "yes"}
                         for k, (op, v) in TARGETS.items()}  # fmt: skip
    lap("server_stop")
    result["wall_time_s"] = wall
    info["loadavg_end"] = list(os.getloadavg())
    result["machine"] = info
    result["command"] = "python benchmarks/bench_shm.py" + (" --quick" if q else "") + (
        f" --spin-us {args.spin_us}" if args.spin_us is not None else ""
    )
    result["unix_time"] = time.time()

    md = markdown(result)
    print("\n" + md)
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    print(f"\nwrote {path}")
    if args.markdown:
        Path(args.markdown).write_text(md + "\n")
        print(f"wrote {args.markdown}")


if __name__ == "__main__":
    main()
