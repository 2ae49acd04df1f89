"""The NMPC among obstacles: collisions, clearance, success and tracking on random pillar forests
and on the figure-8 with pillars standing on its path, and the cost of the obstacle rows.

Run: ``python benchmarks/bench_obstacles.py`` (100 forests and 20 figure-8 scenes per preset,
a few minutes; ``--quick`` for 4 and 2). Prints tables and writes
``benchmarks/results/bench_obstacles.json``.

Scenarios (every scene from its seed; the reference is obstacle-blind, the NMPC leaves it):

* ``forest``: a straight line along x at 1 m/s for 20 s at z = 1 through ``Scene.forest``
  (20 unbounded pillars of radius 0.15-0.35 m within 1.5 m of the line, gaps >= 1 m, ground
  plane z = 0), flown for 25 s;
* ``figure8-pillars``: the seed's figure-8 with ``Scene.random_pillars_on`` (2 pillars of
  radius 0.1 m on the path), flown for 20 s.

The clearance is measured on a dense path: each control period is re-simulated in 10 plant
steps of 0.01 s under the applied input (so a collision between control steps is seen).
A flight **collides** if the dense clearance goes below 0; it **succeeds** if it does not collide,
its tracking error stays below 1.5 m from 3 s on (it detours, it does not leave), and it ends
within 0.05 m (plus the preset's own end error without obstacles) of the reference's end unless
that end point is within 0.5 m of an obstacle's margin (there the NMPC rightly holds off).
``>= margin`` is the share of flights whose dense clearance stays >= the NMPC's margin (0.1 m)
minus 1 mm.

Timing (``--timing``, on by default): the states of a tuned flight through a dense forest
(pillars within 1 m of the line, 40 wanted, gaps >= 0.7 m) are solved in sequence by the tuned
controller with that scene and, side by side in the same run, by one without a scene; the table
gives each one's p50 solve time, their ratio, and how many pillars were in reach (clearance
< 1.5 m) of the predicted path at each solve.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

import quadnmpc as q

RESULTS = Path(__file__).resolve().parent / "results"
T = 0.1
MARGIN = 0.1


def dense_path(states: np.ndarray, inputs: np.ndarray, sub: int = 10) -> np.ndarray:
    """Positions every ``T / sub`` s: each period re-simulated under its input."""
    plant = q.Plant()
    out = [states[0, :3]]
    for x, u in zip(states[:-1], inputs, strict=True):
        for _ in range(sub):
            x = plant.step(x, u, T / sub)
            out.append(x[:3])
    return np.asarray(out)


def fly(preset: str, scene: q.Scene | None, reference: q.Reference, duration: float) -> dict:
    x0 = np.zeros(12)
    x0[:3] = reference.position(0.0)
    nmpc = q.Nmpc(preset, scene=scene) if scene is not None else q.Nmpc(preset)
    r = q.simulate(nmpc, reference, duration=duration, initial_state=x0)
    states, inputs = np.asarray(r.states), np.asarray(r.inputs)
    t = np.asarray(r.t)
    err = np.linalg.norm(states[:, :3] - reference.position(t), axis=1)
    return {
        "states": states,
        "inputs": inputs,
        "end_error_m": float(err[-1]),
        "max_error_after_3s_m": float(err[t >= 3.0].max()),
        "end_position": reference.position(t[-1]),
        "rms_error_m": float(np.sqrt(np.mean(err**2))),
        "solve_time_s": np.asarray(r.control_time),
    }


def scenario(name: str, preset: str, seeds: range) -> dict:
    if name == "forest":
        reference = q.Reference.line([0, 0, 1], [1, 0, 0], 20.0)
        duration = 25.0

        def make(seed: int) -> q.Scene:
            return q.Scene.forest(reference, seed)
    else:
        reference = q.Reference.figure8()
        duration = 20.0

        def make(seed: int) -> q.Scene:
            return q.Scene.random_pillars_on(reference, seed)

    blind = fly(preset, None, reference, duration)
    flights = []
    for seed in seeds:
        scene = make(seed)
        f = fly(preset, scene, reference, duration)
        safety = scene.safety(dense_path(f["states"], f["inputs"]), margin=MARGIN)
        collided = safety["collided"]
        end_blocked = scene.clearance(f["end_position"]) < MARGIN + 0.5
        reached = end_blocked or f["end_error_m"] < blind["end_error_m"] + 0.05
        flights.append(
            {
                "seed": seed,
                "obstacles": len(scene),
                "min_clearance_m": safety["min_clearance_m"],
                "collision": collided,
                "collision_samples": safety["collision_samples"],
                "margin_violation_samples": safety["violation_samples"],
                "margin_violation_depth_m": safety["max_violation_depth_m"],
                "success": (not collided) and f["max_error_after_3s_m"] < 1.5 and reached,
                "rms_error_m": f["rms_error_m"],
                "end_error_m": f["end_error_m"],
                "p50_solve_ms": float(np.median(f["solve_time_s"]) * 1e3),
            }
        )
    mins = np.array([f["min_clearance_m"] for f in flights])
    return {
        "scenario": name,
        "preset": preset,
        "flights": len(flights),
        "collision_rate": float(np.mean([f["collision"] for f in flights])),
        "success_rate": float(np.mean([f["success"] for f in flights])),
        "min_clearance_m": float(mins.min()),
        "share_at_margin": float(np.mean(mins >= MARGIN - 1e-3)),
        "rms_error_m": float(np.mean([f["rms_error_m"] for f in flights])),
        "blind_rms_error_m": blind["rms_error_m"],
        "per_flight": flights,
    }


def timing(repeats: int, states_file: Path | None = None) -> dict:
    """p50 solve time with a dense forest in reach vs without a scene, on the same states.

    The states are those of the tuned NMPC's flight through the forest; with `states_file`
    they are read from it if it exists, else flown and written to it (so that two builds are
    timed on the same states: their flights differ at the solvers' tolerance).
    """
    line = q.Reference.line([0, 0, 1], [1, 0, 0], 20.0)
    scene = q.Scene.forest(line, 11, count=40, band=1.0, gap=0.7)
    if states_file is not None and states_file.exists():
        states = np.load(states_file)
    else:
        states = fly("tuned", scene, line, 20.0)["states"]
        if states_file is not None:
            np.save(states_file, states)
    rows = {}
    in_reach = []
    for p in states[:-1, :3]:
        in_reach.append(int(np.sum(q.Scene(scene.obstacles).nearest(p, k=100, reach=1.5)[1] < 1.5)))
    for label, slots in (("4 slots", 4), ("10 slots", 10)):
        with_scene, without = [], []
        for _ in range(repeats):
            a = q.Nmpc("tuned", scene=scene, soft={"obstacles": {"slots": slots}})
            b = q.Nmpc("tuned")
            for k, x in enumerate(states[:-1]):
                # Side by side: each state solved by both before the next one.
                with_scene.append(a.solve(x, k * T, line).solve_time)
                without.append(b.solve(x, k * T, line).solve_time)
        p50a, p50b = float(np.median(with_scene)), float(np.median(without))
        rows[label] = {
            "p50_with_scene_ms": p50a * 1e3,
            "p50_without_ms": p50b * 1e3,
            "ratio": p50a / p50b,
            "solves": len(with_scene),
        }
    return {
        "scene": "Scene.forest(line, 11, count=40, band=1.0, gap=0.7)",
        "obstacles": len(scene),
        "pillars_in_reach_p50": float(np.median(in_reach)),
        "pillars_in_reach_max": int(np.max(in_reach)),
        "rows": rows,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--forests", type=int, default=100)
    ap.add_argument("--pillar-seeds", type=int, default=20)
    ap.add_argument("--presets", nargs="+", default=["tuned", "paper"])
    ap.add_argument("--repeats", type=int, default=3, help="timing rounds")
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--timing-only", action="store_true", help="the timing rows alone")
    ap.add_argument("--states", type=Path, help="timing states (.npy): read, or flown and written")
    ap.add_argument("--quick", action="store_true", help="4 forests, 2 figure-8 scenes, 1 round")
    ap.add_argument("--json", type=Path, help="default results/bench_obstacles.json "
                    "(with --timing-only results/bench_obstacles_timing.json)")  # fmt: skip
    args = ap.parse_args()
    if args.quick:
        args.forests, args.pillar_seeds, args.repeats = 4, 2, 1
    if args.json is None:
        name = "bench_obstacles_timing.json" if args.timing_only else "bench_obstacles.json"
        args.json = RESULTS / name
    started = time.time()
    table = []
    for preset in [] if args.timing_only else args.presets:
        table.append(scenario("forest", preset, range(args.forests)))
        table.append(scenario("figure8-pillars", preset, range(args.pillar_seeds)))
    print(f"{'scenario':<16} {'preset':<6} {'flights':>7} {'collide':>8} {'success':>8} "
          f"{'min clr m':>9} {'>=margin':>8} {'rms m':>7} {'blind rms':>9}")  # fmt: skip
    for r in table:
        print(f"{r['scenario']:<16} {r['preset']:<6} {r['flights']:>7} "
              f"{r['collision_rate']:>8.1%} {r['success_rate']:>8.1%} "
              f"{r['min_clearance_m']:>9.3f} {r['share_at_margin']:>8.1%} "
              f"{r['rms_error_m']:>7.3f} {r['blind_rms_error_m']:>9.3f}")  # fmt: skip
    timed = None
    if not args.no_timing:
        timed = timing(args.repeats, args.states)
        print(f"\ntiming on {timed['scene']}: pillars in reach of the path p50 "
              f"{timed['pillars_in_reach_p50']:.0f}, "
              f"max {timed['pillars_in_reach_max']}")  # fmt: skip
        print(f"{'rows':<9} {'p50 with ms':>11} {'p50 without ms':>14} {'ratio':>6}")
        for label, row in timed["rows"].items():
            print(f"{label:<9} {row['p50_with_scene_ms']:>11.2f} {row['p50_without_ms']:>14.2f} "
                  f"{row['ratio']:>6.2f}")  # fmt: skip
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(
        json.dumps(
            {
                "benchmark": "bench_obstacles",
                "command": " ".join(["python benchmarks/bench_obstacles.py", *sys.argv[1:]]),
                "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
                "elapsed_s": time.time() - started,
                "scenarios": table,
                "timing": timed,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
