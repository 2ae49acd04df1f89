"""The NMPC's cost among obstacles as the scene grows and the obstacles in reach do not.

Run: ``python benchmarks/bench_scene_scale.py`` (a minute or two; ``--sizes``, ``--repeats``).
Prints a table and writes ``benchmarks/results/bench_scene_scale.json``.

The tuned NMPC flies ``Scene.forest(line, 11)`` (20 pillars along a line at z = 1, 1 m/s for
20 s, ground plane z = 0) once; its states are then solved in turn by controllers whose scenes
are that forest plus ``n − 20`` pillars standing far away (x ≥ 40 m, never within reach of the
flight), each state by every controller before the next state (side by side in one run, the
controllers warm-started along the same states). Since the far pillars are never in reach, the
controllers see the same surfaces and return the same inputs (checked); only the time the scan
for surfaces in reach takes can differ. Columns: p50 and p90 solve time per scene size, and the
ratio of each p50 to the 20-pillar scene's. A scan of every surface at every stage and SQP
iteration would grow with ``n``; the scene's grid of footprints (``rust/plant/src/scene/grid.rs``)
keeps the cost to the surfaces near each stage.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

import quadnmpc as q

RESULTS = Path(__file__).resolve().parent / "results"
T = 0.1


def far_pillars(count: int) -> list[dict]:
    """``count`` pillars on a grid 1.5 m apart from x = 40 m on (far from the flight)."""
    side = max(1, int(np.ceil(np.sqrt(count))))
    return [
        {
            "kind": "cylinder",
            "center": (40.0 + 1.5 * (i % side), -0.5 * 1.5 * side + 1.5 * (i // side)),
            "radius": 0.25,
            "height": None,
        }
        for i in range(count)
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 200, 2000, 20000])
    ap.add_argument("--repeats", type=int, default=3, help="passes over the states")
    ap.add_argument("--duration", type=float, default=20.0, help="flight length [s]")
    ap.add_argument("--json", type=Path, default=RESULTS / "bench_scene_scale.json")
    args = ap.parse_args()
    if min(args.sizes) < 20:
        ap.error("--sizes: each scene holds the 20-pillar forest, so every size must be >= 20")
    line = q.Reference.line([0, 0, 1], [1, 0, 0], 20.0)
    forest = q.Scene.forest(line, 11)
    scenes = {
        n: q.Scene(forest.obstacles + far_pillars(n - len(forest)), ground=0.0)
        for n in args.sizes
    }
    x0 = np.zeros(12)
    x0[:3] = line.position(0.0)
    flight = q.simulate(
        q.Nmpc("tuned", scene=forest), line, duration=args.duration, initial_state=x0
    )
    states = np.asarray(flight.states)
    times: dict[int, list[float]] = {n: [] for n in args.sizes}
    same_inputs = True
    started = time.time()
    for _ in range(args.repeats):
        ctl = {n: q.Nmpc("tuned", scene=s) for n, s in scenes.items()}
        for k, x in enumerate(states[:-1]):
            inputs = []
            for n in args.sizes:
                sol = ctl[n].solve(x, k * T, line)
                times[n].append(sol.solve_time)
                inputs.append(np.asarray(sol.u))
            same_inputs &= all(np.array_equal(inputs[0], u) for u in inputs[1:])
    base = float(np.median(times[args.sizes[0]]))
    rows = []
    for n in args.sizes:
        t = np.asarray(times[n])
        rows.append(
            {
                "obstacles": n,
                "p50_ms": float(np.median(t)) * 1e3,
                "p90_ms": float(np.quantile(t, 0.9)) * 1e3,
                "p50_ratio_to_first": float(np.median(t)) / base,
                "solves": int(t.size),
            }
        )
    print(f"\nTuned NMPC, {len(states) - 1} states of a 20-pillar forest flight, x{args.repeats}")
    print(f"{'obstacles':>9} | {'p50 [ms]':>8} {'p90 [ms]':>8} | {'p50 / first':>11}")
    for r in rows:
        print(
            f"{r['obstacles']:>9} | {r['p50_ms']:>8.3f} {r['p90_ms']:>8.3f} | "
            f"{r['p50_ratio_to_first']:>11.2f}"
        )
    print(f"same inputs from every scene: {same_inputs}")
    out = {
        "benchmark": "bench_scene_scale",
        "command": "python benchmarks/bench_scene_scale.py "
        f"--sizes {' '.join(map(str, args.sizes))} --repeats {args.repeats}",
        "same_inputs": bool(same_inputs),
        "rows": rows,
        "wall_s": time.time() - started,
        "load_average_1m_at_end": os.getloadavg()[0],
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
        },
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
