"""Multi-vehicle throughput: worlds of M vehicles with neighbour observations beside the
single-vehicle batch at the same total number of vehicles.

A harness: it measures and prints, it asserts nothing. For each world size ``M`` (default 8)
and total vehicle count ``V`` (default 8192, i.e. 1024 worlds × 8), two bare Rust cores
(``quadnmpc._core.BatchEnv(config, V).step(a)``) on the same workload — the figure-8 with the
``-v1`` settings (relative actions, tracking reward, random starts), autoreset next step, hover
actions (zeros):

* ``single``: one vehicle per world (today's env);
* ``multi``: ``swarm = {"vehicles": M, "neighbours": K}`` (default K = 3; the default ring
  formation, contact at 2 × 0.3 m terminating the world).

Each side is built once, warmed up, and stepped in chunks of about ``--chunk-time`` s,
interleaved (one chunk per side per round, the order alternating) until each has stepped
``--min-time`` s. A chunk's rate is its vehicle-steps (rows stepped) over its wall time;
reported: the median and best chunk rates, the multi/single ratio of the medians (measured side
by side in one run: the machine's speed varies between hosts, the ratio far less), and the
episode ends per 1000 vehicle-steps of an untimed probe chunk.

With ``--crazyflow``, crazyflow's ``Sim(n_worlds, n_drones)`` at the same worlds × vehicles
(JAX on this CPU, in the peers' venv of ``bench_peers.py``, never a project dependency) is
timed between two measurements of quadnmpc's ``multi`` side (their mean is its rate): one
vehicle-step there is ``sim.attitude_control(hover)`` + ``sim.step(1)`` (500 Hz, its default
dynamics; no contact detection, no observation), compile time (the first reset and step)
reported apart, chunks blocked on with ``jax.block_until_ready``. Its step is 1/500 s of
flight, quadnmpc's 0.1 s (4 RK4 substeps): both per-step and per-simulated-second rates are
given.

Prints a Markdown table and writes JSON (default ``benchmarks/results/bench_multi.json``).

    .venv/bin/python benchmarks/bench_multi.py [--vehicles V] [--world M ...] [--neighbours K]
        [--min-time S] [--chunk-time S] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

import quadnmpc
from quadnmpc._core import BatchEnv
from quadnmpc.envs import V1_KWARGS
from quadnmpc.envs._config import build_config

HERE = Path(__file__).resolve().parent


def config(m: int, k: int) -> dict[str, Any]:
    cfg = build_config(task="figure8", autoreset="next_step", **V1_KWARGS)
    if m > 1:
        cfg["swarm"] = {"vehicles": m, "neighbours": k}
    return cfg


def chunk(env: BatchEnv, a: np.ndarray, steps: int) -> float:
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(a)
    return time.perf_counter() - t0


def measure(v: int, m: int, k: int, min_time: float, chunk_time: float) -> dict[str, Any]:
    sides = {"single": config(1, k), "multi": config(m, k)}
    envs, steps, rates = {}, {}, {name: [] for name in sides}
    a = np.zeros((v, 4), dtype=np.float32)
    for name, cfg in sides.items():
        env = BatchEnv(cfg, v)
        env.seed(list(range(v)))
        env.reset()
        dt = chunk(env, a, 3) / 3
        steps[name] = max(1, int(chunk_time / max(dt, 1e-9)))
        envs[name] = env
    spent = {name: 0.0 for name in sides}
    order = list(sides)
    while min(spent.values()) < min_time:
        for name in order:
            wall = chunk(envs[name], a, steps[name])
            spent[name] += wall
            rates[name].append(v * steps[name] / wall)
        order.reverse()
    ends = {}
    for name, env in envs.items():
        count, probe = 0, max(10, steps[name])
        for _ in range(probe):
            _, _, term, trunc = env.step(a)
            count += int(np.count_nonzero(term | trunc))
        ends[name] = 1000.0 * count / (probe * v)
    med = {name: statistics.median(r) for name, r in rates.items()}
    return {
        "vehicles": v,
        "world": m,
        "worlds": v // m,
        "neighbours": k,
        "obs_dim": {name: env.obs_dim for name, env in envs.items()},
        "median_rate": med,
        "best_rate": {name: max(r) for name, r in rates.items()},
        "chunks": {name: len(r) for name, r in rates.items()},
        "ends_per_1000": ends,
        "ratio_multi_single": med["multi"] / med["single"],
    }


#: The crazyflow side, run by the peers' venv python: argv = worlds, drones, min_time, chunk_time.
CF_SCRIPT = r"""
import json, os, sys, time
os.environ.setdefault("JAX_PLATFORMS", "cpu")
import crazyflow
import jax, jax.numpy as jnp, numpy as np
from crazyflow.control import Control
from crazyflow.dynamics import load_params
from crazyflow.sim import Sim

w, m = int(sys.argv[1]), int(sys.argv[2])
min_time, chunk_time = float(sys.argv[3]), float(sys.argv[4])
t0 = time.perf_counter()
sim = Sim(n_worlds=w, n_drones=m, control=Control.attitude, device="cpu")
params = load_params(sim.dynamics, sim.drone)
mass = float(np.ravel(params["mass"])[0])
g = -float(np.ravel(params["gravity_vec"])[2])
acc = float(np.ravel(params.get("acc_coef", 0.0))[0])
coef = float(np.ravel(params.get("cmd_f_coef", 1.0))[0])
cmd = np.zeros((w, m, 4), np.float32)
cmd[..., 3] = (mass * g - acc) / coef
cmd = jnp.asarray(cmd)
sim.reset()
t1 = time.perf_counter()
sim.attitude_control(cmd)
sim.step(1)
jax.block_until_ready(sim.data.states.pos)
t2 = time.perf_counter()

def chunk(k):
    s = time.perf_counter()
    for _ in range(k):
        sim.attitude_control(cmd)
        sim.step(1)
    jax.block_until_ready(sim.data.states.pos)
    return time.perf_counter() - s

per = chunk(5) / 5
k = max(1, int(chunk_time / max(per, 1e-9)))
rates, spent = [], 0.0
while spent < min_time:
    dt = chunk(k)
    spent += dt
    rates.append(w * m * k / dt)
print(json.dumps({"worlds": w, "drones": m, "build_s": t1 - t0, "compile_s": t2 - t1,
                  "chunk_steps": k, "rates": rates, "crazyflow": crazyflow.__version__,
                  "jax": jax.__version__, "freq": int(sim.freq),
                  "dynamics": str(sim.dynamics), "control": str(sim.control)}))
"""


def crazyflow_rate(venv: Path, worlds: int, m: int, min_time: float, chunk_time: float) -> dict:
    """crazyflow's ``Sim(worlds, m)`` vehicle-steps/s in the peers' venv (set up if needed)."""
    import subprocess
    import sys

    sys.path.insert(0, str(HERE))
    from bench_peers import peer_python, setup_peers

    setup_peers(venv, force=False)
    res = subprocess.run(
        [str(peer_python(venv)), "-c", CF_SCRIPT, str(worlds), str(m), str(min_time),
         str(chunk_time)],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    out = json.loads(res.stdout.strip().splitlines()[-1])
    out["median_rate"] = statistics.median(out["rates"])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", type=int, default=8192)
    p.add_argument("--world", type=int, nargs="+", default=[8])
    p.add_argument("--neighbours", type=int, default=3)
    p.add_argument("--min-time", type=float, default=10.0)
    p.add_argument("--chunk-time", type=float, default=0.5)
    p.add_argument("--crazyflow", action="store_true", help="crazyflow's Sim beside it")
    p.add_argument("--peers-venv", type=Path, default=HERE / ".venv-peers")
    p.add_argument("--json", type=Path, default=HERE / "results" / "bench_multi.json")
    args = p.parse_args()
    rows = []
    for m in args.world:
        k = min(args.neighbours, m - 1)
        row = measure(args.vehicles, m, k, args.min_time, args.chunk_time)
        if args.crazyflow:
            row["crazyflow"] = crazyflow_rate(args.peers_venv, args.vehicles // m, m,
                                              args.min_time, args.chunk_time)  # fmt: skip
            again = measure(args.vehicles, m, k, args.min_time, args.chunk_time)
            rate = 0.5 * (row["median_rate"]["multi"] + again["median_rate"]["multi"])
            cf = row["crazyflow"]["median_rate"]
            row["multi_rate_bracketing"] = rate
            row["ratio_multi_crazyflow"] = rate / cf
            row["ratio_multi_crazyflow_per_sim_s"] = (rate * 0.1) / (cf / 500.0)
        rows.append(row)
    print("| vehicles | worlds × M | K | single [veh-steps/s] | multi [veh-steps/s] "
          "| multi / single | ends /1000 (single, multi) |")  # fmt: skip
    print("|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        med, ends = r["median_rate"], r["ends_per_1000"]
        print(f"| {r['vehicles']} | {r['worlds']} × {r['world']} | {r['neighbours']} "
              f"| {med['single']:.3g} | {med['multi']:.3g} | {r['ratio_multi_single']:.2f} "
              f"| {ends['single']:.1f}, {ends['multi']:.1f} |")  # fmt: skip
    for r in rows:
        if "crazyflow" in r:
            cf = r["crazyflow"]
            print(f"\ncrazyflow Sim({r['worlds']}, {r['world']}): {cf['median_rate']:.3g} "
                  f"vehicle-steps/s (median), compile {cf['compile_s']:.1f} s; quadnmpc multi "
                  f"{r['multi_rate_bracketing']:.3g}: x{r['ratio_multi_crazyflow']:.1f} per step, "
                  f"x{r['ratio_multi_crazyflow_per_sim_s']:.0f} per simulated second")  # fmt: skip
    out = {
        "benchmark": "bench_multi",
        "quadnmpc": quadnmpc.__version__,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "settings": vars(args) | {"json": str(args.json), "peers_venv": str(args.peers_venv)},
        "rows": rows,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
