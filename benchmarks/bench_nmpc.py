"""NMPC speed benchmark (a harness: it measures and prints, it asserts nothing).

Measured side by side in one run on this machine:

1. per-step solve time (p50 / p99 / max) of full SQP and RTI, both presets, over the seed's three
   scenarios (30 s closed loop at T = 0.1 s from X(0) = 0), with the closed-loop error of each;
2. CasADi + IPOPT on the identical OCP (the paper preset): both solvers answer the same sequence
   of OCPs — the states of the paper preset's own figure-8 closed loop — each warm-started from its
   previous solution shifted by one step; ratio of the medians printed;
3. batch label throughput (labels/s) of ``Nmpc.solve_batch`` on all cores;
4. labels along trajectories: ``Nmpc.label_trajectories`` (each state warm-started from the
   previous one) against ``solve_batch`` (cold) on the same states — 16 closed-loop rollouts of
   30 s on the figure-8 and the spiral (tuned NMPC, PID, and both from offset starts) — labels/s
   interleaved best-of-repeats, mean SQP iterations, and the largest relative first-input gap
   where both converged, at the preset tolerance and at ``tol_kkt = 1e-6``; and the cold solves
   with ``jacobian_reuse=0`` (an ablation column, interleaved with the others).

``--labels-only`` runs 3 and 4 alone and merges them into the existing JSON.

Run: ``.venv/bin/python benchmarks/bench_nmpc.py`` (writes benchmarks/results/bench_nmpc.json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import _repo_path  # noqa: F401  (the repository root, for oracles/)
import numpy as np

import quadnmpc

N = 18
T = 0.1


def scenarios():
    return {
        "spiral": ("spiral", None),
        "figure8": ("figure8", None),
        "figure8-disturbed": ("figure8", quadnmpc.Disturbance.seed_step()),
    }


def pct(values, q):
    return float(np.percentile(np.asarray(values), q)) * 1e3


def closed_loop_rows(duration: float):
    rows = []
    runs = {}
    for preset in ("paper", "tuned"):
        for mode in ("full", "rti"):
            for name, (task, dist) in scenarios().items():
                nmpc = quadnmpc.Nmpc(preset=preset, mode=mode)
                res = quadnmpc.simulate(nmpc, task, disturbance=dist, duration=duration)
                m = res.metrics()
                times = np.asarray(res.control_time)
                rows.append(
                    {
                        "preset": preset,
                        "mode": mode,
                        "scenario": name,
                        "p50_ms": pct(times, 50),
                        "p99_ms": pct(times, 99),
                        "max_ms": float(times.max()) * 1e3,
                        "rms_error_m": m["rms_error_m"],
                        "max_error_after_settling_m": m["max_error_after_settling_m"],
                        "bound_violations": m["bound_violations"],
                    }
                )
                runs[(preset, mode, name)] = res
    # RTI vs full SQP closed-loop error, per preset and scenario.
    for row in rows:
        if row["mode"] == "rti":
            full = next(
                r
                for r in rows
                if r["mode"] == "full"
                and r["preset"] == row["preset"]
                and r["scenario"] == row["scenario"]
            )
            row["rms_error_minus_full_mm"] = (row["rms_error_m"] - full["rms_error_m"]) * 1e3
            row["max_error_minus_full_mm"] = (
                row["max_error_after_settling_m"] - full["max_error_after_settling_m"]
            ) * 1e3
            # Largest gap between the two error curves at the same sample (the max-after-settling
            # difference also moves when one run crosses the settling threshold a sample earlier).
            key = (row["preset"], row["scenario"])
            e_rti = np.asarray(runs[(key[0], "rti", key[1])].position_errors)
            e_full = np.asarray(runs[(key[0], "full", key[1])].position_errors)
            row["pointwise_max_error_gap_mm"] = float(np.abs(e_rti - e_full).max()) * 1e3
    return rows, runs


def window(ref, t):
    return np.array([ref.state(t + (i + 1) * T, attitude="zero") for i in range(N)])


def ipopt_comparison(states: np.ndarray, steps: int):
    """Both solvers on the same OCP sequence, each warm-started from its own previous solution."""
    from oracles.casadi_ocp import CasadiOcp

    ref = quadnmpc.Reference.figure8()
    ocp = CasadiOcp(tol=1e-8)
    ours_full = quadnmpc.Nmpc(preset="paper")
    ours_rti = quadnmpc.Nmpc(preset="paper", mode="rti")
    t_ipopt, t_full, t_rti, wall_full = [], [], [], []
    du, dcost = [], []
    guess = None
    for k in range(min(steps, len(states))):
        t = k * T
        x = states[k]
        w = window(ref, t)
        sol_i = ocp.solve(x, w, *(guess or (None, None)))
        xg = np.vstack([sol_i.x_pred[1:], sol_i.x_pred[-1:]])
        ug = np.vstack([sol_i.u_pred[1:], sol_i.u_pred[-1:]])
        guess = (xg, ug)
        start = time.perf_counter()
        sol_f = ours_full.solve(x, t, w)
        wall_full.append(time.perf_counter() - start)
        sol_r = ours_rti.solve(x, t, w)
        t_ipopt.append(sol_i.solve_time)
        t_full.append(sol_f.solve_time)
        t_rti.append(sol_r.solve_time)
        du.append(float(np.abs(sol_f.u - sol_i.u).max()))
        dcost.append(abs(sol_f.cost - sol_i.cost) / max(abs(sol_i.cost), 1e-12))
    return {
        "steps": len(t_ipopt),
        "ipopt_p50_ms": pct(t_ipopt, 50),
        "ipopt_p99_ms": pct(t_ipopt, 99),
        "sqp_p50_ms": pct(t_full, 50),
        "sqp_p99_ms": pct(t_full, 99),
        "sqp_python_call_p50_ms": pct(wall_full, 50),
        "rti_p50_ms": pct(t_rti, 50),
        "rti_p99_ms": pct(t_rti, 99),
        "speedup_sqp_vs_ipopt_p50": float(np.median(t_ipopt) / np.median(t_full)),
        "speedup_rti_vs_ipopt_p50": float(np.median(t_ipopt) / np.median(t_rti)),
        "max_abs_u_difference_sqp_vs_ipopt": float(np.max(du)),
        "median_rel_cost_difference_sqp_vs_ipopt": float(np.median(dcost)),
    }


def batch_throughput(n: int, repeats: int) -> tuple[dict, dict]:
    """Labels/s of ``solve_batch`` on ``n`` random states near the figure-8, and the fraction
    of them that converged; per preset and mode, for the tuned full SQP with the iteration
    cap raised from the preset's 10 to 20 (what a labeller that wants every label converged
    pays), and for both full-SQP presets without Jacobian reuse (``jacobian_reuse=0``, the
    ablation of that option). The repeats are interleaved across the configurations, best of
    ``repeats`` each."""
    rng = np.random.default_rng(0)
    ref = quadnmpc.Reference.figure8()
    t = rng.uniform(0.0, 25.0, n)
    states = np.array([ref.state(ti, attitude="zero") for ti in t])
    states[:, 0:3] += rng.uniform(-0.2, 0.2, (n, 3))
    states[:, 6:9] += rng.uniform(-0.2, 0.2, (n, 3))
    configs = [(f"{p}-{m}", p, {"mode": m}) for p in ("paper", "tuned") for m in ("full", "rti")]
    configs.append(("tuned-full-cap20", "tuned", {"mode": "full", "max_sqp_iterations": 20}))
    configs += [(f"{p}-full-no-reuse", p, {"mode": "full", "jacobian_reuse": 0})
                for p in ("paper", "tuned")]  # fmt: skip
    solvers = {key: quadnmpc.Nmpc(preset=preset, reference=ref, **extra)
               for key, preset, extra in configs}  # fmt: skip
    best = dict.fromkeys(solvers, np.inf)
    converged = {}
    for nmpc in solvers.values():
        nmpc.solve_batch(states[: min(n, 16)], t[: min(n, 16)])  # warm-up
    for _ in range(repeats):
        for key, nmpc in solvers.items():
            start = time.perf_counter()
            res = nmpc.solve_batch(states, t)
            best[key] = min(best[key], time.perf_counter() - start)
            converged[key] = float(np.mean([s == "converged" for s in res.status]))
    return {key: n / b for key, b in best.items()}, converged


def trajectory_states() -> tuple[np.ndarray, np.ndarray, list[int], list[str]]:
    """States and times of 16 closed-loop rollouts (30 s each), their lengths and tasks."""
    rng = np.random.default_rng(1)
    xs, ts, lengths, tasks = [], [], [], []
    for task in ("figure8", "spiral"):
        for k in range(8):
            ctrl = quadnmpc.Nmpc("tuned") if k % 2 else quadnmpc.Pid()
            x0 = np.zeros(12)
            if k >= 2:
                x0[:3] = rng.uniform(-0.5, 0.5, 3)
            r = quadnmpc.simulate(ctrl, task, duration=30.0, initial_state=x0)
            xs.append(r.states[:-1])
            ts.append(r.t[:-1])
            lengths.append(len(r.t) - 1)
            tasks.append(task)
    return np.concatenate(xs), np.concatenate(ts), lengths, tasks


def trajectory_throughput(repeats: int) -> list[dict]:
    states, t, lengths, tasks = trajectory_states()
    half = sum(lengths[:8])  # the first 8 rollouts are on the figure-8, the rest on the spiral
    parts = [("figure8", slice(0, half), lengths[:8]), ("spiral", slice(half, None), lengths[8:])]
    out = []
    for preset, extra in (("tuned", {}), ("paper", {}), ("tuned", {"tol_kkt": 1e-6}),
                          ("paper", {"tol_kkt": 1e-6})):  # fmt: skip
        cap = 20 if extra else 10
        nmpc = quadnmpc.Nmpc(preset, max_sqp_iterations=cap, **extra)
        # The cold solves without Jacobian reuse, for the ablation column.
        plain = quadnmpc.Nmpc(preset, max_sqp_iterations=cap, jacobian_reuse=0, **extra)
        kinds = ("cold", "warm", "cold-no-reuse")
        best = dict.fromkeys(kinds, np.inf)
        results = {}
        for r in range(repeats):
            for kind in kinds if r % 2 == 0 else kinds[::-1]:
                start = time.perf_counter()
                res = [nmpc.solve_batch(states[s], t[s], task) if kind == "cold"
                       else plain.solve_batch(states[s], t[s], task) if kind == "cold-no-reuse"
                       else nmpc.label_trajectories(states[s], t[s], ls, task)
                       for task, s, ls in parts]  # fmt: skip
                best[kind] = min(best[kind], time.perf_counter() - start)
                results[kind] = res
        cold_u = np.concatenate([x.u for x in results["cold"]])
        warm_u = np.concatenate([x.u for x in results["warm"]])
        statuses = zip(
            [s for x in results["cold"] for s in x.status],
            [s for x in results["warm"] for s in x.status],
            strict=True,
        )
        both = np.array([a == b == "converged" for a, b in statuses])
        gap = np.abs(warm_u - cold_u).max(axis=1) / np.abs(cold_u).max(axis=1)
        out.append({
            "preset": preset, "tol_kkt": extra.get("tol_kkt", nmpc.settings["tol_kkt"]),
            "states": len(states), "trajectories": len(lengths),
            "cold_labels_per_s": len(states) / best["cold"],
            "warm_labels_per_s": len(states) / best["warm"],
            "cold_no_reuse_labels_per_s": len(states) / best["cold-no-reuse"],
            "cold_no_reuse_iterations": float(
                np.mean([x.iterations.mean() for x in results["cold-no-reuse"]])
            ),
            "speedup": best["cold"] / best["warm"],
            "cold_iterations": float(np.mean([x.iterations.mean() for x in results["cold"]])),
            "warm_iterations": float(np.mean([x.iterations.mean() for x in results["warm"]])),
            "both_converged": float(both.mean()),
            "max_rel_gap_converged": float(gap[both].max()),
        })  # fmt: skip
    return out


def trajectory_markdown(rows: list[dict]) -> str:
    out = [
        f"Labels along trajectories ({rows[0]['states']} states of {rows[0]['trajectories']} "
        "rollouts), all cores, best of repeats:",
        "",
        "| preset | tol_kkt | cold labels/s | warm labels/s | speed-up | SQP it. cold | SQP it. "
        "warm | both converged | max rel. gap (converged) | cold, no reuse: labels/s | SQP it. |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['preset']} | {r['tol_kkt']:g} | {r['cold_labels_per_s']:.0f} "
            f"| {r['warm_labels_per_s']:.0f} | {r['speedup']:.2f}× | {r['cold_iterations']:.2f} "
            f"| {r['warm_iterations']:.2f} | {r['both_converged']:.3f} "
            f"| {r['max_rel_gap_converged']:.1e} | {r['cold_no_reuse_labels_per_s']:.0f} "
            f"| {r['cold_no_reuse_iterations']:.2f} |"
        )
    return "\n".join(out)


def markdown(result) -> str:
    """The README's NMPC speed tables."""
    out = [
        "| preset | mode | scenario | p50 [ms] | p99 [ms] | max [ms] | rms err [m] "
        "| max err after settling [m] | RTI − full rms [mm] | max_t abs(e_RTI − e_full) [mm] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["closed_loop"]:
        d = r.get("rms_error_minus_full_mm")
        g = r.get("pointwise_max_error_gap_mm")
        out.append(
            f"| {r['preset']} | {r['mode']} | {r['scenario']} | {r['p50_ms']:.3f} "
            f"| {r['p99_ms']:.3f} | {r['max_ms']:.3f} | {r['rms_error_m']:.4f} "
            f"| {r['max_error_after_settling_m']:.4f} "
            f"| {'' if d is None else f'{d:.2f}'} | {'' if g is None else f'{g:.2f}'} |"
        )
    ip = result["ipopt"]
    out += [
        "",
        f"Same OCP sequence ({ip['steps']} paper-preset figure-8 states), each solver "
        "warm-started:",
        "",
        "| solver | p50 [ms] | p99 [ms] | IPOPT p50 / p50 |",
        "|---|---|---|---|",
        f"| CasADi + IPOPT | {ip['ipopt_p50_ms']:.3f} | {ip['ipopt_p99_ms']:.3f} | 1 |",
        f"| SQP (full) | {ip['sqp_p50_ms']:.3f} | {ip['sqp_p99_ms']:.3f} "
        f"| {ip['speedup_sqp_vs_ipopt_p50']:.1f}× |",
        f"| RTI | {ip['rti_p50_ms']:.3f} | {ip['rti_p99_ms']:.3f} "
        f"| {ip['speedup_rti_vs_ipopt_p50']:.1f}× |",
        "",
        "Largest first-input difference SQP vs IPOPT "
        f"{ip['max_abs_u_difference_sqp_vs_ipopt']:.1e}, "
        f"median relative cost difference {ip['median_rel_cost_difference_sqp_vs_ipopt']:.1e}.",
        "",
        f"Batch labels/s ({result['batch_size']} states, cold starts, all cores): "
        + ", ".join(f"{k} {v:.0f}" for k, v in result["batch_labels_per_s"].items())
        + ".",
    ]
    if "trajectory_labels" in result:
        out += ["", trajectory_markdown(result["trajectory_labels"])]
    return "\n".join(out)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--ipopt-steps", type=int, default=150)
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--json", default=str(Path(__file__).parent / "results" / "bench_nmpc.json")
    )
    parser.add_argument("--markdown", default=None, help="also write the tables as Markdown")
    parser.add_argument("--labels-only", action="store_true", help="only the label benchmarks")
    args = parser.parse_args(argv)
    if args.labels_only:
        return labels_only(args)

    rows, runs = closed_loop_rows(args.duration)
    print("\nPer-step solve time over 30 s closed loops (Rust-internal timing)")
    print(
        f"{'preset':6} {'mode':4} {'scenario':18} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}"
        f" {'rms err m':>10} {'RTI-full rms mm':>16} {'pointwise gap mm':>17}"
    )
    for r in rows:
        extra = r.get("rms_error_minus_full_mm")
        gap = r.get("pointwise_max_error_gap_mm")
        extra_s = f"{extra:16.2f} {gap:17.2f}" if extra is not None else f"{'':16} {'':17}"
        print(
            f"{r['preset']:6} {r['mode']:4} {r['scenario']:18} {r['p50_ms']:8.3f}"
            f" {r['p99_ms']:8.3f} {r['max_ms']:8.3f} {r['rms_error_m']:10.4f}{extra_s}"
        )

    states = np.asarray(runs[("paper", "full", "figure8")].states)
    ip = ipopt_comparison(states, args.ipopt_steps)
    print(f"\nSame OCP sequence ({ip['steps']} steps of the paper preset's figure-8), warm-started")
    for key, value in ip.items():
        print(f"  {key:42} {value:.4g}")

    thr, conv = batch_throughput(args.batch, args.repeats)
    print(f"\nBatch labels/s ({args.batch} states, {os.cpu_count()} cores)")
    for key, value in thr.items():
        print(f"  {key:16} {value:10.0f}   converged {conv[key]:.3f}")

    result = {
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "closed_loop": rows,
        "ipopt": ip,
        "batch_labels_per_s": thr,
        "batch_converged": conv,
        "batch_size": args.batch,
        "trajectory_labels": trajectory_throughput(args.repeats),
    }
    print(trajectory_markdown(result["trajectory_labels"]))
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    print(f"\nwrote {path}")
    if args.markdown:
        Path(args.markdown).write_text(markdown(result) + "\n")
        print(f"wrote {args.markdown}")


def labels_only(args) -> None:
    path = Path(args.json)
    result = json.loads(path.read_text()) if path.exists() else {}
    rates, conv = batch_throughput(args.batch, args.repeats)
    result["batch_labels_per_s"], result["batch_converged"] = rates, conv
    result["batch_size"] = args.batch
    result["trajectory_labels"] = trajectory_throughput(args.repeats)
    print(f"Batch labels/s ({args.batch} states):")
    for key, value in rates.items():
        print(f"  {key:16} {value:10.0f}   converged {conv[key]:.3f}")
    print(trajectory_markdown(result["trajectory_labels"]))
    path.write_text(json.dumps(result, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
