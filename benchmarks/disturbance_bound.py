"""Lower bound on the peak position error after the seed's 5 N step gust, by an oracle OCP.

Run: ``python benchmarks/disturbance_bound.py`` (about a few minutes; ``--quick`` for fewer
starts). Prints a table and writes ``benchmarks/results/disturbance_bound.json``.

The question: after a known 5 N force along +x (inertial frame), what is the smallest peak of the
position error that *any* input sequence can achieve, with the seed's model and input box
0 <= U <= 100 held constant over each control period T? The problem solved is the epigraph form::

    min_{U, s}  s
    s.t.  X(0) = x0,  RK4 substeps of the seed's model (plus the force) under a ZOH on U,
          ||p(t_j) - p_ref(t_j)||^2 <= s^2 at every RK4 substep t_j of the 3 s horizon,
          0 <= U <= 100,
          end: "free" (a valid lower bound over the horizon) or "rest" (velocity and body rates
          zero at the end: an achievable recovery, not a bound).

It is multiple shooting with one state node per RK4 substep, built on
:func:`oracles.casadi_ocp.seed_dynamics`, solved by IPOPT from several initial guesses; the best
solution is re-simulated with an independent NumPy RK4 at a 1 ms step and its peak measured on that
fine grid. Scenario A: hover at rest at the origin. Scenario B: the seed's figure-8 at t = 15 s,
from the reference state with the flatness attitude.

A caveat on rigour: the exact OCP value is a lower bound for every causal controller with the same
period T (the controller cannot do better than an oracle choosing the whole input sequence). IPOPT
returns a local optimum, whose value is >= the exact one; the several starts are what stand between
the two. The free-end value at T = 0.02 s and 0.01 s shows how much a faster control rate buys.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import _repo_path  # noqa: F401  (the repository root, for oracles/)
import casadi as ca
import numpy as np

import quadnmpc
from oracles.casadi_ocp import NU, NX, SEED_PARAMS, seed_dynamics
from oracles.numpy_model import figure8, rk4

FORCE = (5.0, 0.0, 0.0)
HORIZON = 3.0
T_GUST = 15.0
TARGET = 0.10
RECOVERY_BAND = 0.03


def np_simulate(x0, u_seq, dt, p, f, h_fine=1e-3):
    """RK4 at step ~``h_fine`` under a ZOH of period ``dt``; returns times and states."""
    sub = max(1, round(dt / h_fine))
    h = dt / sub
    x = np.array(x0, dtype=float)
    ts, xs = [0.0], [x.copy()]
    t = 0.0
    for u in u_seq:
        for _ in range(sub):
            x = rk4(x, u, h, 1, p, force=f)
            t += h
            ts.append(t)
            xs.append(x.copy())
    return np.array(ts), np.array(xs)


def p_ref_np(scenario: str, t: np.ndarray) -> np.ndarray:
    """Reference position at times ``t`` since the gust (origin for A, the figure-8 for B)."""
    t = np.asarray(t, dtype=float)
    if scenario == "A":
        return np.zeros((t.size, 3))
    return figure8(T_GUST + t)[0].reshape(t.size, 3)


def initial_state(scenario: str, p: dict[str, float]) -> np.ndarray:
    if scenario == "A":
        return np.zeros(NX)
    x0 = np.asarray(quadnmpc.Reference.figure8().state(T_GUST, attitude="flat"), dtype=float)
    return x0.reshape(NX)


class BoundOcp:
    """Epigraph OCP: min s s.t. ||p - p_ref||^2 <= s^2 at every RK4 substep."""

    def __init__(
        self,
        scenario: str,
        dt: float,
        substeps: int,
        end: str,
        p: dict[str, float],
        blind: np.ndarray | None = None,
        recover_at: float | None = None,
    ):
        self.scenario, self.dt, self.substeps, self.end, self.p = scenario, dt, substeps, end, p
        self.n = n = round(HORIZON / dt)
        self.ns = ns = n * substeps
        h = dt / substeps
        xs = ca.SX.sym("x", NX)
        us = ca.SX.sym("u", NU)
        fdyn = ca.Function("f", [xs, us], [seed_dynamics(xs, us, p, force=FORCE)])
        k1 = fdyn(xs, us)
        k2 = fdyn(xs + h / 2 * k1, us)
        k3 = fdyn(xs + h / 2 * k2, us)
        k4 = fdyn(xs + h * k3, us)
        step = ca.Function("F", [xs, us], [xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
        stepm = step.map(ns, "serial")

        xv = ca.MX.sym("X", NX, ns + 1)
        uv = ca.MX.sym("U", NU, n)
        s = ca.MX.sym("s")
        x0 = ca.MX.sym("x0", NX)
        t_sub = np.arange(1, ns + 1) * h
        pref = p_ref_np(scenario, t_sub).T  # (3, ns)
        u_sub = ca.repmat(uv, substeps, 1)  # stack then reshape to repeat each column
        u_sub = ca.reshape(u_sub, NU, ns)
        dyn = xv[:, 1:] - stepm(xv[:, :-1], u_sub)
        e = xv[0:3, 1:] - ca.DM(pref)
        path = ca.sum1(e * e) - s**2  # (1, ns) <= 0
        g = [xv[:, 0] - x0, ca.vec(dyn), path.T]
        lbg = [np.zeros(NX), np.zeros(NX * ns), np.full(ns, -np.inf)]
        ubg = [np.zeros(NX), np.zeros(NX * ns), np.zeros(ns)]
        if recover_at is not None:
            # back in the recovery band at every sample from recover_at on (the metric's
            # definition, checked at the sampling instants only: a necessary condition)
            first = max(1, int(np.ceil(recover_at / dt - 1e-9)))
            cols = [k * substeps - 1 for k in range(first, n + 1)]
            band = ca.sum1(e[:, cols] * e[:, cols])
            g.append(band.T)
            lbg.append(np.full(len(cols), -np.inf))
            ubg.append(np.full(len(cols), RECOVERY_BAND**2))
        if end == "rest":
            g.append(xv[6:9, -1])
            g.append(xv[9:12, -1])
            lbg += [np.zeros(3), np.zeros(3)]
            ubg += [np.zeros(3), np.zeros(3)]
        w = ca.vertcat(ca.vec(xv), ca.vec(uv), s)
        nlp = {"x": w, "f": s, "g": ca.vertcat(*g), "p": x0}
        opts = {
            "print_time": False,
            "expand": True,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "tol": 1e-9,
                "max_iter": 1500,
                "mu_strategy": "adaptive",
            },
        }
        self.solver = ca.nlpsol("bound", "ipopt", nlp, opts)
        nxw = NX * (ns + 1)
        nw = nxw + NU * n + 1
        self.lbw = np.full(nw, -np.inf)
        self.ubw = np.full(nw, np.inf)
        self.lbw[nxw : nxw + NU * n] = 0.0
        self.ubw[nxw : nxw + NU * n] = 100.0
        self.lbw[-1] = 0.0
        if blind is not None:
            # the first len(blind) inputs are pinned: a causal controller cannot react before it
            # has measured the force (column-major U: interval k is entries k*NU .. k*NU+3)
            pinned = np.asarray(blind, dtype=float).reshape(-1)
            self.lbw[nxw : nxw + pinned.size] = pinned
            self.ubw[nxw : nxw + pinned.size] = pinned
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        self.nxw = nxw

    def solve(self, x0: np.ndarray, u_guess: np.ndarray, x_guess: np.ndarray):
        e = x_guess[1:, 0:3] - p_ref_np(
            self.scenario, np.arange(1, self.ns + 1) * self.dt / self.substeps
        )
        s0 = float(np.sqrt((e**2).sum(axis=1).max())) + 1e-3
        w0 = np.concatenate([x_guess.reshape(-1), u_guess.reshape(-1), [s0]])
        t0 = time.perf_counter()
        sol = self.solver(x0=w0, p=x0, lbx=self.lbw, ubx=self.ubw, lbg=self.lbg, ubg=self.ubg)
        el = time.perf_counter() - t0
        st = self.solver.stats()
        w = np.asarray(sol["x"]).reshape(-1)
        g = np.asarray(sol["g"]).reshape(-1)
        viol = float(max(np.max(g - self.ubg), np.max(self.lbg - g), 0.0))
        u = w[self.nxw : self.nxw + NU * self.n].reshape(self.n, NU)
        return {
            "s": float(w[-1]),
            "u": u,
            "success": bool(st.get("success", False)),
            "status": str(st.get("return_status", "")),
            "viol": viol,
            "time": el,
            "iters": int(st.get("iter_count", -1)),
        }


def guesses(scenario, dt, n, substeps, x0, p, n_random, rng):
    """Input guesses and the state trajectories they produce at the OCP's substep grid."""
    hover = p["mass"] * p["gravity"] / (4 * p["thrust_coeff"])
    out = []
    base = np.full((n, NU), hover)
    out.append(("hover", base.copy()))
    # a hand-made pitch-back: U3 > U1 for ~0.3 s, then the reverse, then tilted hover
    tilt = base.copy()
    k1 = max(1, round(0.3 / dt))
    tilt[:k1, 2] += 8.0
    tilt[:k1, 0] -= 8.0
    tilt[k1 : 2 * k1, 2] -= 8.0
    tilt[k1 : 2 * k1, 0] += 8.0
    tilt[:, :] *= 1.03
    out.append(("pitch-back", np.clip(tilt, 0, 100)))
    for i in range(n_random):
        r = base + rng.normal(scale=3.0, size=(n, NU))
        out.append((f"random{i}", np.clip(r, 0, 100)))
    res = []
    f = np.array(FORCE)
    for name, u in out:
        # guess states: reference positions with the initial attitude, not the open-loop drift
        ts = np.arange(n * substeps + 1) * dt / substeps
        xg = np.tile(x0, (ts.size, 1))
        xg[:, 0:3] = p_ref_np(scenario, ts)
        if scenario == "B":
            xg[:, 6:8] = figure8(T_GUST + ts)[1][:, 0:2]
        if name.startswith("random") and int(name[6:]) % 2 == 1:
            # odd random starts: open-loop simulated states (consistent but drifting)
            _, xs = np_simulate(x0, u, dt, p, f, h_fine=dt / substeps)
            xg = xs
        res.append((name, u, xg))
    return res


def undisturbed_input(scenario: str, p: dict[str, float]) -> np.ndarray:
    """The input a controller applies at the onset, before it can have measured the force: the
    hover input for A; for B the tuned NMPC's input at t = 15 s of its undisturbed figure-8."""
    if scenario == "A":
        return np.full(NU, p["mass"] * p["gravity"] / (4 * p["thrust_coeff"]))
    plant = quadnmpc.Plant(quadnmpc.QuadParams(**{k: v for k, v in p.items() if k != "gravity"}))
    run = quadnmpc.simulate(quadnmpc.Nmpc("tuned"), "figure8", plant=plant)
    k = int(np.argmin(np.abs(np.asarray(run.t) - T_GUST)))
    return np.asarray(run.inputs)[k]


def run_case(scenario, dt, substeps, end, n_random, p, seed=0, blind=0, recover_at=None):
    rng = np.random.default_rng(seed)
    pinned = None
    if blind:
        pinned = np.tile(undisturbed_input(scenario, p), (blind, 1))
    ocp = BoundOcp(scenario, dt, substeps, end, p, blind=pinned, recover_at=recover_at)
    x0 = initial_state(scenario, p)
    best, tries = None, []
    for name, u, xg in guesses(scenario, dt, ocp.n, substeps, x0, p, n_random, rng):
        if pinned is not None:
            u = u.copy()
            u[: len(pinned)] = pinned
        r = ocp.solve(x0, u, xg)
        ok = r["viol"] < 1e-6
        tries.append(
            {
                "guess": name,
                "s": r["s"],
                "status": r["status"],
                "viol": r["viol"],
                "iters": r["iters"],
                "time_s": round(r["time"], 2),
            }
        )
        print(
            f"  {scenario} T={dt:g} end={end:4s} {name:11s} s={r['s']:.4f} "
            f"viol={r['viol']:.1e} {r['status']} ({r['time']:.1f}s)",
            flush=True,
        )
        if ok and (best is None or r["s"] < best["s"]):
            best = r
    meta = {"scenario": scenario, "dt": dt, "substeps": substeps, "end": end,
            "blind_s": blind * dt, "recover_at_s": recover_at}  # fmt: skip
    if best is None:
        return {**meta, "tries": tries, "best": None}
    u = np.clip(best["u"], 0.0, 100.0)
    ts, xs = np_simulate(x0, u, dt, p, np.array(FORCE), h_fine=1e-3)
    err = np.linalg.norm(xs[:, 0:3] - p_ref_np(scenario, ts), axis=1)
    k = int(np.argmax(err))
    # a minimax solution rides the bound over long arcs: also report when it first gets there
    k99 = int(np.argmax(err >= 0.99 * err[k]))
    return {
        **meta,
        "pinned_input": None if pinned is None else pinned[0].tolist(),
        "horizon_s": HORIZON,
        "ocp_peak_m": best["s"],
        "resim_peak_m": float(err[k]),
        "resim_peak_time_s": float(ts[k]),
        "resim_first_99pct_time_s": float(ts[k99]),
        "resim_peak_error_xyz": (xs[k, 0:3] - p_ref_np(scenario, ts[k : k + 1])[0]).tolist(),
        "resim_end_speed_mps": float(np.linalg.norm(xs[-1, 6:9])),
        "resim_final_pitch_deg": float(np.degrees(xs[-1, 4])),
        "max_abs_pitch_deg": float(np.degrees(np.abs(xs[:, 4]).max())),
        "u_min_used": float(u.min()),
        "u_max_used": float(u.max()),
        "thrust_range_N": [
            float(u.sum(axis=1).min() * p["thrust_coeff"]),
            float(u.sum(axis=1).max() * p["thrust_coeff"]),
        ],
        "below_target": bool(err[k] <= TARGET),
        "best_guess_status": best["status"],
        "u_opt": u.tolist(),
        "tries": tries,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer random starts, A only")
    ap.add_argument("--random", type=int, default=4, help="random initial guesses per case")
    ap.add_argument("--only", default="", help="comma list of case labels, e.g. A0.1free")
    ap.add_argument(
        "--blind",
        type=int,
        default=0,
        help="pin the first K inputs (K periods T) to the undisturbed input: the "
        "sampling delay of a causal controller that measures the force",
    )
    ap.add_argument(
        "--recover-at",
        default="",
        help="comma list of times [s] after the step: also require the error back "
        f"under {RECOVERY_BAND} m at every sample from then on (infeasible = "
        "no controller recovers that fast)",
    )
    ap.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="plant parameter override, e.g. mass=1.6 (the pinned input is the tuned "
        "NMPC's on that plant)",
    )
    ap.add_argument(
        "--json",
        type=Path,
        default=Path(__file__).resolve().parent / "results" / "disturbance_bound.json",
    )
    args = ap.parse_args()
    p = dict(SEED_PARAMS)
    for item in args.param:
        name, _, value = item.partition("=")
        if name not in p:
            ap.error(f"--param {item}: unknown parameter {name!r} (one of {sorted(p)})")
        p[name] = float(value)
    nr = 1 if args.quick else args.random
    cases = [
        ("A", 0.1, 5, "free"),
        ("A", 0.1, 5, "rest"),
        ("A", 0.02, 5, "free"),
        ("A", 0.02, 5, "rest"),
        ("A", 0.01, 4, "free"),
    ]
    if not args.quick:
        cases += [
            ("B", 0.1, 5, "free"),
            ("B", 0.1, 5, "rest"),
            ("B", 0.02, 5, "free"),
            ("B", 0.02, 5, "rest"),
        ]
    if args.only:
        keep = set(args.only.split(","))
        cases = [c for c in cases if f"{c[0]}{c[1]:g}{c[3]}" in keep]
    rows = []
    recover = [float(v) for v in args.recover_at.split(",") if v] or [None]
    for sc, dt, sub, end in cases:
        for tr in recover:
            rows.append(run_case(sc, dt, sub, end, nr, p, blind=args.blind, recover_at=tr))
    hdr = (
        f"{'scen':>4} {'T [s]':>6} {'end':>5} {'blind':>5} {'rec by':>6} | "
        f"{'OCP peak':>9} {'resim peak':>10} "
        f"{'t_99%':>6} {'t_peak':>6} | {'U used':>13} {'thrust [N]':>13} {'max|th|':>8} | "
        f"{'<=0.10?':>7}"
    )
    print(
        "\noracle OCP: min over inputs of the peak ||p - p_ref|| after a 5 N +x step "
        f"(horizon {HORIZON:g} s)"
    )
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        if r.get("best") is None and "ocp_peak_m" not in r:
            print(
                f"{r['scenario']:>4} {r['dt']:>6g} {r['end']:>5} {r['blind_s']:>5g} "
                f"{r['recover_at_s'] or '-':>6} | no feasible solution"
            )
            continue
        print(
            f"{r['scenario']:>4} {r['dt']:>6g} {r['end']:>5} {r['blind_s']:>5g} "
            f"{r['recover_at_s'] or '-':>6} | {r['ocp_peak_m']:>9.4f} "
            f"{r['resim_peak_m']:>10.4f} {r['resim_first_99pct_time_s']:>6.2f} "
            f"{r['resim_peak_time_s']:>6.2f} | "
            f"{r['u_min_used']:>5.1f}..{r['u_max_used']:>6.1f} "
            f"{r['thrust_range_N'][0]:>5.1f}..{r['thrust_range_N'][1]:>6.1f} "
            f"{r['max_abs_pitch_deg']:>7.1f}d | {'yes' if r['below_target'] else 'no':>7}"
        )
    out = {
        "benchmark": "disturbance_bound",
        "command": " ".join(["python benchmarks/disturbance_bound.py", *sys.argv[1:]]),
        "force_N": FORCE,
        "target_m": TARGET,
        "params": p,
        "load_average_1m_at_end": os.getloadavg()[0],
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "casadi": ca.__version__,
        },
        "rows": rows,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
