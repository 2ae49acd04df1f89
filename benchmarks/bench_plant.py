"""Plant stepping speed: quadnmpc from Python vs a NumPy RK4 peer vs the pure Rust kernel.

Run: ``python benchmarks/bench_plant.py`` (or ``make bench``). Prints a table and writes
``benchmarks/results/bench_plant.json``. This is a measurement, not a test: nothing here asserts on
time.

Rows, at 1, 64, 1024 and 16384 plants, all with the same model, RK4 and substeps (the plant's
default ``DEFAULT_SUBSTEPS`` per 0.01 s step):

* ``step``          -- ``Plant.step(states, u, dt)`` returning a fresh array (1-D call at n = 1);
* ``step_inplace``  -- ``Plant.step_inplace(states, u, dt)`` writing into the caller's array;
* ``numpy``         -- the seed's equations transcribed with NumPy, vectorised over plants
  (:func:`oracles.numpy_model.rk4`, the tests' transcription);
* ``rust_kernel``   -- ``quadnmpc._core._bench_step_batch``: the Rust ``Plant::step_batch`` loop
  timed inside Rust (no Python per iteration).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import _repo_path  # noqa: F401  (the repository root, for oracles/)
import numpy as np

import quadnmpc
from oracles.numpy_model import rk4
from quadnmpc import _core

SIZES = (1, 64, 1024, 16384)
DT = 0.01


def initial(n: int, hover: float) -> tuple[np.ndarray, np.ndarray]:
    """Random positions, velocities and attitudes with zero body rates, and hover inputs: the
    attitude then stays constant while stepping, so every row times the same work however many
    steps a buffer has been through."""
    rng = np.random.default_rng(0)
    states = np.zeros((n, 12))
    states[:, 0:9] = rng.normal(scale=0.1, size=(n, 9))
    u = np.full((n, 4), hover)
    return states, u


def calibrate(fn, target: float) -> int:
    """Number of calls of ``fn`` lasting about ``target`` seconds."""
    fn()
    iters = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(iters):
            fn()
        el = time.perf_counter() - t0
        if el >= target / 4 or iters >= 1 << 24:
            return max(1, int(iters * target / max(el, 1e-9)))
        iters *= 2


def loop_time(fn, iters: int) -> float:
    t0 = time.perf_counter()
    for _ in range(iters):
        fn()
    return (time.perf_counter() - t0) / iters


def bench(n: int, min_time: float, rounds: int) -> dict:
    """Seconds per call of each variant: ``rounds`` interleaved rounds (so every variant sees the
    same machine load, which matters on a shared machine), best round kept."""
    plant = quadnmpc.Plant()
    params = plant.params.to_dict()
    substeps = plant.substeps
    states, u = initial(n, plant.params.hover_input)
    x1, u1 = states[0].copy(), u[0].copy()
    buf = states.copy()
    slot = min_time / rounds

    variants = {
        # n = 1 uses the 1-D call, the way a single environment would.
        "step": (lambda: plant.step(x1, u1, DT)) if n == 1 else (lambda: plant.step(states, u, DT)),
        "step_inplace": lambda: plant.step_inplace(buf, u, DT),
        "numpy": lambda: rk4(states, u, DT, substeps, params),
    }
    iters = {k: calibrate(fn, slot) for k, fn in variants.items()}
    # The Rust kernel times its own loop (no Python per iteration).
    rust_iters = iters["step_inplace"]
    best = {k: math.inf for k in [*variants, "rust_kernel"]}
    for _ in range(rounds):
        for k, fn in variants.items():
            best[k] = min(best[k], loop_time(fn, iters[k]))
        el = _core._bench_step_batch(n, rust_iters, states=states, u=u, dt=DT, plant=plant)
        best["rust_kernel"] = min(best["rust_kernel"], el / rust_iters)

    rate = {k: n / v for k, v in best.items()}
    return {
        "n": n,
        "substeps": substeps,
        "rounds": rounds,
        "seconds_per_call": best,
        "plant_steps_per_s": rate,
        "speedup_vs_numpy": {
            "step": rate["step"] / rate["numpy"],
            "step_inplace": rate["step_inplace"] / rate["numpy"],
            "rust_kernel": rate["rust_kernel"] / rate["numpy"],
        },
        "rust_kernel_over_python": {
            "step": rate["rust_kernel"] / rate["step"],
            "step_inplace": rate["rust_kernel"] / rate["step_inplace"],
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    ap.add_argument("--min-time", type=float, default=2.0,
                    help="seconds of timing per (variant, size) [default 2.0]")
    ap.add_argument("--rounds", type=int, default=5,
                    help="interleaved rounds per size, best kept [default 5]")
    ap.add_argument("--json", type=Path,
                    default=Path(__file__).resolve().parent / "results" / "bench_plant.json")
    args = ap.parse_args()

    rows = [bench(n, args.min_time, args.rounds) for n in args.sizes]
    hdr = (f"{'plants':>7} | {'step /s':>11} {'inplace /s':>11} {'numpy /s':>11} "
           f"{'rust /s':>11} | {'step/np':>8} {'inpl/np':>8} | {'rust/step':>9} {'rust/inpl':>9}")
    print(f"plant-steps per second (RK4, {rows[0]['substeps']} substeps, dt = {DT:g} s)")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        s, sp, k = r["plant_steps_per_s"], r["speedup_vs_numpy"], r["rust_kernel_over_python"]
        print(f"{r['n']:>7} | {s['step']:>11.3e} {s['step_inplace']:>11.3e} {s['numpy']:>11.3e} "
              f"{s['rust_kernel']:>11.3e} | {sp['step']:>7.1f}x {sp['step_inplace']:>7.1f}x | "
              f"{k['step']:>8.2f}x {k['step_inplace']:>8.2f}x")
    out = {
        "benchmark": "bench_plant",
        "dt": DT,
        "command": "python benchmarks/bench_plant.py",
        "load_average_1m_at_end": os.getloadavg()[0],
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "numpy": np.__version__},
        "rows": rows,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
