"""NMPC solve time against the horizon, per QP path (a harness: it measures and prints, it asserts
nothing).

The closed-loop figure-8 of the paper preset (30 s at T = 0.1 s from X(0) = 0) with
``Nmpc("paper", horizon=N)`` for each N, solved by:

- ``riccati``: the shortcut by the Riccati recursion (``qp.shortcut_solver = "riccati"``, O(N));
- ``condensed``: the shortcut on the condensed Hessian (``"condensed"``, O(N³); N ≤ 100 only);
- ``clarabel``: every QP by Clarabel on the sparse QP (``qp.unconstrained_shortcut = False``).

Runs are interleaved (every path at every N once per repeat, so all see the same machine load)
and per-step times pooled over the repeats. Printed: p50 / p99 per step, mean SQP iterations,
the share of QPs the shortcut answered, the largest input gap to the condensed path (or to
Clarabel above N = 100), and the growth exponent of the p50 from N = 36 to 150
(``log(p50(150) / p50(36)) / log(150 / 36)``).

Run: ``.venv/bin/python benchmarks/bench_horizon.py`` (writes
benchmarks/results/bench_horizon.json).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
from pathlib import Path

import numpy as np

import quadnmpc

PATHS = {
    "riccati": {"qp": {"shortcut_solver": "riccati"}},
    "condensed": {"qp": {"shortcut_solver": "condensed"}},
    "clarabel": {"qp": {"unconstrained_shortcut": False}},
}
CONDENSED_MAX = 100


def run(path: str, n: int, duration: float):
    nmpc = quadnmpc.Nmpc("paper", horizon=n, **PATHS[path])
    return quadnmpc.simulate(nmpc, "figure8", duration=duration)


def measure(horizons, paths, repeats: int, duration: float):
    times: dict = {}
    last: dict = {}
    for _ in range(repeats):
        for n in horizons:
            for path in paths:
                if path == "condensed" and n > CONDENSED_MAX:
                    continue
                res = run(path, n, duration)
                times.setdefault((path, n), []).extend(res.control_time)
                last[(path, n)] = res
    rows = []
    for (path, n), t in times.items():
        res = last[(path, n)]
        ref = last.get(("condensed", n)) or last.get(("clarabel", n))
        gap = None
        if ref is not None and ref is not res:
            gap = float(np.abs(np.asarray(res.inputs) - np.asarray(ref.inputs)).max())
        t = np.asarray(t) * 1e3
        rows.append(
            {
                "path": path,
                "horizon": n,
                "p50_ms": float(np.percentile(t, 50)),
                "p99_ms": float(np.percentile(t, 99)),
                "sqp_iterations": float(np.mean(res.info["iterations"])),
                "shortcut_share": float(np.mean(np.asarray(res.info["qp_iterations"]) == 0)),
                "max_input_gap": gap,
                "gap_to": None
                if gap is None
                else ("condensed" if n <= CONDENSED_MAX else "clarabel"),
                "rms_error_m": res.metrics()["rms_error_m"],
            }
        )
    rows.sort(key=lambda r: (r["horizon"], list(paths).index(r["path"])))
    growth = {}
    for path in paths:
        p = {r["horizon"]: r["p50_ms"] for r in rows if r["path"] == path}
        if 36 in p and 150 in p:
            growth[path] = math.log(p[150] / p[36]) / math.log(150 / 36)
    return rows, growth


def markdown(rows, growth) -> str:
    out = [
        "| N | path | p50 [ms] | p99 [ms] | SQP it. | shortcut | max input gap | rms [m] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        gap = "—" if r["max_input_gap"] is None else f"{r['max_input_gap']:.1e} ({r['gap_to']})"
        out.append(
            f"| {r['horizon']} | {r['path']} | {r['p50_ms']:.3f} | {r['p99_ms']:.3f} | "
            f"{r['sqp_iterations']:.2f} | {100 * r['shortcut_share']:.0f} % | {gap} | "
            f"{r['rms_error_m']:.4f} |"
        )
    if growth:
        out.append("")
        out.append(
            "p50 growth N = 36 → 150: " + ", ".join(f"{k} N^{v:.2f}" for k, v in growth.items())
        )
    return "\n".join(out)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", type=int, nargs="+", default=[18, 36, 50, 100, 150])
    parser.add_argument("--paths", nargs="+", default=list(PATHS), choices=list(PATHS))
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument(
        "--json",
        default=str(Path(__file__).parent / "results" / "bench_horizon.json"),
    )
    args = parser.parse_args(argv)
    rows, growth = measure(args.horizons, args.paths, args.repeats, args.duration)
    print(markdown(rows, growth))
    result = {
        "benchmark": "bench_horizon",
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "scenario": "paper preset, figure-8, closed loop from X(0) = 0",
        "duration_s": args.duration,
        "repeats": args.repeats,
        "rows": rows,
        "p50_growth_36_to_150": growth,
    }
    Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
