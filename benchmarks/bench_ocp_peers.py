"""quadnmpc's NMPC against two structure-exploiting OCP solvers (a harness: it measures and prints,
it asserts nothing).

The seed paper's OCP (the paper preset: explicit Euler, T = 0.1 s, Q = diag(5,5,5,1,1,1,0..) on
X_1..X_N, R = 0.1 I on U_0..U_{N-1} around U_ref = 0, 0 <= U <= 100, zero attitude reference),
written once more in CasADi stage by stage — variables ``X_0, U_0, X_1, U_1, .., X_N``,
constraints ``X_1 - F(X_0, U_0)``, ``X_0 - x0``, ``X_2 - F(X_1, U_1)``, .., in stage order, with
``seed_dynamics`` and ``SEED_PARAMS`` of ``oracles/casadi_ocp.py`` — and solved by:

1. ``fatrop`` (CasADi's nlpsol plugin; structure detected by ``structure_detection="auto"``, all
   rows tagged as equalities; exact Hessian; ``tol`` 1e-6; ``mu_init`` 1e-5 — fatrop's interface
   in CasADi takes no multipliers as a warm start, only the primal point, and a small initial
   barrier parameter is what lets that warm point count: 8 iterations instead of 11 here);
2. ``sqp-hpipm``: CasADi's ``sqpmethod`` with HPIPM as its QP solver, given the stage structure
   (``N``, ``nx``, ``nu``, ``ng``); the exact Hessian of the Lagrangian convexified block by block
   (``convexify_strategy="eigen-clip"``: HPIPM's Riccati recursion needs a convex QP, and with the
   raw exact Hessian the SQP stalls at a dual infeasibility of ~1e-1), or the Gauss-Newton
   Hessian (the cost's, constant; 2 to 4 times the SQP iterations) with
   ``--sqp-hessian gauss-newton``; HPIPM in its ``"speed"`` mode with up to 100 iterations
   (its default cap of 15 fails the first QPs); ``tol_pr = tol_du = 1e-6``;
3. ``quadnmpc``: ``Nmpc("paper", horizon=N)`` with its default settings (KKT tolerance 1e-5,
   scaled), one ``solve`` call per state.

For each horizon N the OCP sequence is the states of ``Nmpc("paper", horizon=N)``'s own figure-8
closed loop (``simulate``, from X(0) = 0), ``--states`` consecutive states (default 100) from
t = ``--start`` s (5 s; one more state before them is solved untimed by every solver, so the timed
solves are all warm). Each solver solves the states in order, warm-started from its own previous
solution shifted by one stage (quadnmpc by itself: it is called with increasing t; the CasADi
solvers from the shifted primal iterate, and the SQP also from the shifted multipliers). The
solvers are interleaved: at each state all three solve one after another (in an order rotated from
state to state), so all see the same machine load. The sequence is run ``--repeats`` times (3;
warm starts reset in between) and the per-solve times pooled.

Recorded per solve: the wall time of the call (``time.perf_counter``; for the CasADi solvers also
``stats()["t_wall_total"]``, for quadnmpc the Rust-side ``solve_time``), the solver's own success
flag (quadnmpc: status ``"converged"``), iterations, and the first input's largest absolute
difference to quadnmpc's. Printed: a Markdown table per (N, solver) with p50 / p90 wall time, the
success share, the largest first-input gap to quadnmpc, the ratio of the p50 to quadnmpc's, and
the p50 of the solver's own timer.
Before the sequences, the preset's settings are printed and checked against this transcription,
and all three solvers are compared on one test state (cold).

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_ocp_peers.py`` (writes
benchmarks/results/bench_ocp_peers.json).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import time
from pathlib import Path

import _repo_path  # noqa: F401  (the repository root, for oracles/)
import casadi as ca
import numpy as np

import quadnmpc
from oracles.casadi_ocp import NU, NX, SEED_PARAMS, seed_dynamics

T = 0.1
Q_DIAG = (5.0, 5.0, 5.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
R_DIAG = (0.1, 0.1, 0.1, 0.1)
U_MIN, U_MAX = 0.0, 100.0
HOVER = SEED_PARAMS["mass"] * SEED_PARAMS["gravity"] / (4 * SEED_PARAMS["thrust_coeff"])
SOLVERS = ("quadnmpc", "fatrop", "sqp-hpipm")
HPIPM_MODE = "speed"

#: What this transcription assumes of ``Nmpc("paper").settings`` (checked before the run).
EXPECTED_SETTINGS = {
    "dt": T,
    "integrator": "euler",
    "substeps": 1,
    "q_diag": list(Q_DIAG),
    "r_diag": list(R_DIAG),
    "u_min": [U_MIN] * NU,
    "u_max": [U_MAX] * NU,
    "input_cost_ref": "zero",
    "attitude_ref": "zero",
    "terminal_scale": 1.0,
}


def pct(values, q):
    return float(np.percentile(np.asarray(values), q)) * 1e3


def window(ref, t: float, n: int) -> np.ndarray:
    """Xr_1..Xr_N, as ``bench_nmpc.py``'s ``window``."""
    return np.array([ref.state(t + (i + 1) * T, attitude="zero") for i in range(n)])


def same(a, b) -> bool:
    if isinstance(b, str) or a is None:
        return a == b
    return bool(np.allclose(np.asarray(a, dtype=float), b))


def check_settings() -> dict:
    settings = quadnmpc.Nmpc("paper").settings
    print("Nmpc('paper').settings:")
    print(json.dumps(settings, indent=1))
    mismatched = {
        key: settings.get(key)
        for key, value in EXPECTED_SETTINGS.items()
        if not same(settings.get(key), value)
    }
    soft = settings.get("soft", {})
    extras = {
        "soft_constraints_off": all(
            soft.get(k) is None for k in ("altitude_min", "input_rate_max", "tilt_max")
        ),
        "estimator_off": not settings["estimator"]["enabled"],
        "transient_off": settings.get("transient") is None,
    }
    ok = not mismatched and all(extras.values())
    print(f"settings match the transcription: {ok}", mismatched or "", extras)
    return {"match": ok, "mismatched": mismatched, **extras, "quadnmpc_settings": settings}


class StageOcp:
    """The OCP as a stage-wise CasADi NLP: ``w = [X_0, U_0, .., X_{N-1}, U_{N-1}, X_N]``,
    ``g = [X_1 - F(X_0, U_0), X_0 - x0, X_2 - F(X_1, U_1), .., X_N - F(X_{N-1}, U_{N-1})]``
    (= 0), parameters ``p = [x0, Xr_1, .., Xr_N]``."""

    def __init__(self, n: int) -> None:
        self.n = n
        xs, us = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
        step = ca.Function("F", [xs, us], [xs + T * seed_dynamics(xs, us, SEED_PARAMS)])
        xv = [ca.SX.sym(f"X{k}", NX) for k in range(n + 1)]
        uv = [ca.SX.sym(f"U{k}", NU) for k in range(n)]
        x0 = ca.SX.sym("x0", NX)
        xr = ca.SX.sym("Xr", NX, n)
        qm, rm = ca.diag(ca.DM(Q_DIAG)), ca.diag(ca.DM(R_DIAG))
        w, g, cost = [], [], 0
        for k in range(n):
            w += [xv[k], uv[k]]
            g.append(xv[k + 1] - step(xv[k], uv[k]))
            if k == 0:
                g.append(xv[0] - x0)
            e = xv[k + 1] - xr[:, k]
            cost += ca.mtimes([e.T, qm, e]) + ca.mtimes([uv[k].T, rm, uv[k]])
        w.append(xv[n])
        self.nlp = {"x": ca.vertcat(*w), "f": cost, "g": ca.vertcat(*g),
                    "p": ca.vertcat(x0, ca.vec(xr))}  # fmt: skip
        self.cost = cost
        self.nw = (NX + NU) * n + NX
        self.ng = NX * (n + 1)
        self.lbx = np.full(self.nw, -np.inf)
        self.ubx = np.full(self.nw, np.inf)
        for k in range(n):
            self.lbx[self.u_slice(k)] = U_MIN
            self.ubx[self.u_slice(k)] = U_MAX

    @staticmethod
    def u_slice(k: int) -> slice:
        return slice(k * (NX + NU) + NX, (k + 1) * (NX + NU))

    def cold_guess(self, x: np.ndarray) -> np.ndarray:
        """X_k = x, U_k = hover thrust (the IPOPT oracle's cold start)."""
        return np.concatenate([np.tile(np.concatenate([x, np.full(NU, HOVER)]), self.n), x])

    def shift_w(self, w: np.ndarray) -> np.ndarray:
        """One stage on: ``[X_1, U_1, .., X_N, U_{N-1}, X_N]``."""
        return np.concatenate([w[NX + NU :], w[-(NX + NU) :]])

    def shift_lam_g(self, lam: np.ndarray) -> np.ndarray:
        """The multipliers of ``g`` one stage on: the gaps' shifted (the last repeated), the
        initial-state rows' those of the old first gap (the costate of the new X_0)."""
        gaps = np.concatenate([lam[:NX], lam[2 * NX :]]).reshape(self.n, NX)
        gaps = np.vstack([gaps[1:], gaps[-1:]])
        return np.concatenate([gaps[0], lam[:NX], gaps[1:].reshape(-1)])

    def shift_lam_x(self, lam: np.ndarray) -> np.ndarray:
        return self.shift_w(lam)


class CasadiPeer:
    """One CasADi nlpsol on the stage-wise NLP, warm-started from its own shifted solution."""

    def __init__(self, name: str, ocp: StageOcp, solver, shift_duals: bool) -> None:
        self.name, self.ocp, self.solver, self.shift_duals = name, ocp, solver, shift_duals
        self.reset()

    def reset(self) -> None:
        self.w = self.lam_g = self.lam_x = None

    def solve(self, x: np.ndarray, xr: np.ndarray) -> dict:
        ocp = self.ocp
        w0 = ocp.cold_guess(x) if self.w is None else ocp.shift_w(self.w)
        args = {"x0": w0, "p": np.concatenate([x, xr.reshape(-1)]), "lbx": ocp.lbx,
                "ubx": ocp.ubx, "lbg": 0.0, "ubg": 0.0}  # fmt: skip
        if self.shift_duals and self.lam_g is not None:
            args["lam_g0"] = ocp.shift_lam_g(self.lam_g)
            args["lam_x0"] = ocp.shift_lam_x(self.lam_x)
        start = time.perf_counter()
        sol = self.solver(**args)
        wall = time.perf_counter() - start
        stats = self.solver.stats()
        w = np.asarray(sol["x"]).reshape(-1)
        success = bool(stats.get("success", False))
        if np.all(np.isfinite(w)):
            self.w = w
            self.lam_g = np.asarray(sol["lam_g"]).reshape(-1)
            self.lam_x = np.asarray(sol["lam_x"]).reshape(-1)
        else:
            self.reset()
        return {
            "u": w[ocp.u_slice(0)].copy(),
            "cost": float(sol["f"]),
            "wall": wall,
            "t_wall_total": stats.get("t_wall_total"),
            "success": success,
            "iterations": int(stats.get("iter_count", -1)),
            "status": str(stats.get("return_status", "")),
        }


def fatrop_peer(ocp: StageOcp, tol: float, mu_init: float | None) -> CasadiPeer:
    fatrop = {"print_level": 0, "tol": tol}
    if mu_init is not None:
        fatrop["mu_init"] = mu_init
    opts = {
        "structure_detection": "auto",
        "equality": [True] * ocp.ng,
        "print_time": False,
        "record_time": True,
        "fatrop": fatrop,
    }
    return CasadiPeer("fatrop", ocp, ca.nlpsol("fatrop_ocp", "fatrop", ocp.nlp, opts), False)


def sqp_hpipm_peer(ocp: StageOcp, tol: float, hessian: str) -> CasadiPeer:
    n = ocp.n
    qp_opts = {
        # The stage structure: stage k has 12 states, 4 inputs (none at N), and 12 non-dynamic
        # rows at k = 0 (X_0 = x0), placed after the first gap as the interface expects.
        "N": n,
        "nx": [NX] * (n + 1),
        "nu": [NU] * n + [0],
        "ng": [NX] + [0] * n,
        "print_problem": False,
        # HPIPM's default iteration cap (15) is too small for the first QPs; a QP that fails
        # anyway ends the SQP with a failure status (recorded) instead of an exception.
        "error_on_fail": False,
        "hpipm": {"iter_max": 100, "mode": HPIPM_MODE},
    }
    opts = {
        "qpsol": "hpipm",
        "qpsol_options": qp_opts,
        "tol_pr": tol,
        "tol_du": tol,
        "max_iter": 50,
        "print_time": False,
        "record_time": True,
        "print_header": False,
        "print_iteration": False,
        "print_status": False,
    }
    if hessian == "gauss-newton":
        w, p = ocp.nlp["x"], ocp.nlp["p"]
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", ocp.ng)
        h = ca.triu(lam_f * ca.hessian(ocp.cost, w)[0])
        opts["hess_lag"] = ca.Function(
            "hess_gn", [w, p, lam_f, lam_g], [h], ["x", "p", "lam_f", "lam_g"],
            ["triu_hess_gamma_x_x"],
        )  # fmt: skip
    else:
        opts["convexify_strategy"] = hessian
    solver = ca.nlpsol("sqp_hpipm_ocp", "sqpmethod", ocp.nlp, opts)
    return CasadiPeer("sqp-hpipm", ocp, solver, True)


def quadnmpc_solve(nmpc: quadnmpc.Nmpc, x: np.ndarray, t: float, xr: np.ndarray) -> dict:
    start = time.perf_counter()
    res = nmpc.solve(x, t, xr)
    wall = time.perf_counter() - start
    return {
        "u": np.asarray(res.u).copy(),
        "cost": float(res.cost),
        "wall": wall,
        "t_rust": float(res.solve_time),
        "success": res.status == "converged",
        "iterations": int(res.iterations),
        "status": str(res.status),
    }


def closed_loop(n: int, duration: float) -> tuple[np.ndarray, np.ndarray]:
    res = quadnmpc.simulate(quadnmpc.Nmpc("paper", horizon=n), "figure8", duration=duration)
    return np.asarray(res.states), np.asarray(res.t)


def make_peers(ocp: StageOcp, args) -> dict[str, CasadiPeer]:
    return {
        "fatrop": fatrop_peer(ocp, args.tol, args.fatrop_mu_init),
        "sqp-hpipm": sqp_hpipm_peer(ocp, args.tol, args.sqp_hessian),
    }


def test_state_check(args, n: int = 18) -> dict:
    """All three solvers, cold, on one state of the paper preset's figure-8 closed loop."""
    states, times = closed_loop(n, args.start + 1.0)
    i = int(np.argmin(np.abs(times - args.start)))
    x, t = states[i], float(times[i])
    xr = window(quadnmpc.Reference.figure8(), t, n)
    ours = quadnmpc_solve(quadnmpc.Nmpc("paper", horizon=n), x, t, xr)
    out = {"horizon": n, "t": t, "state": x.tolist(), "quadnmpc": {
        "u": ours["u"].tolist(), "cost": ours["cost"], "status": ours["status"]}}  # fmt: skip
    print(f"\nTest state (N = {n}, t = {t:.1f} s of the figure-8 closed loop), cold starts:")
    print(
        f"  {'quadnmpc':10} u = {np.array2string(ours['u'], precision=6)} "
        f"cost {ours['cost']:.8g} ({ours['status']})"
    )
    for name, peer in make_peers(StageOcp(n), args).items():
        r = peer.solve(x, xr)
        gap = float(np.abs(r["u"] - ours["u"]).max())
        out[name] = {"u": r["u"].tolist(), "cost": r["cost"], "success": r["success"],
                     "max_abs_u_gap_to_quadnmpc": gap}  # fmt: skip
        print(
            f"  {name:10} u = {np.array2string(r['u'], precision=6)} cost {r['cost']:.8g} "
            f"(success {r['success']}), max abs(u - u_quadnmpc) = {gap:.1e}"
        )
    out["max_abs_u_gap"] = max(out[s]["max_abs_u_gap_to_quadnmpc"] for s in SOLVERS[1:])
    return out


def run_horizon(n: int, args) -> list[dict]:
    """The interleaved sequence at horizon ``n``; one row per solver."""
    xs, times = closed_loop(n, args.start + (args.states + 1) * T + 1.0)
    i0 = int(np.argmin(np.abs(times - args.start)))
    ref = quadnmpc.Reference.figure8()
    build = time.perf_counter()
    peers = make_peers(StageOcp(n), args)
    build = time.perf_counter() - build
    nmpc = quadnmpc.Nmpc("paper", horizon=n)
    records: dict[str, list[dict]] = {s: [] for s in SOLVERS}
    for rep in range(args.repeats):
        nmpc.reset()
        for peer in peers.values():
            peer.reset()
        for k in range(i0 - 1, i0 + args.states):
            x, t = xs[k], float(times[k])
            xr = window(ref, t, n)
            shift = (k - i0 + rep) % len(SOLVERS)
            out = {}
            for name in SOLVERS[shift:] + SOLVERS[:shift]:
                if name == "quadnmpc":
                    out[name] = quadnmpc_solve(nmpc, x, t, xr)
                else:
                    out[name] = peers[name].solve(x, xr)
            if k < i0:
                continue  # the untimed warm-up solve
            ours = out["quadnmpc"]
            for name, r in out.items():
                r["u_gap"] = float(np.abs(r["u"] - ours["u"]).max())
                r["rel_cost_gap"] = abs(r["cost"] - ours["cost"]) / max(abs(ours["cost"]), 1e-12)
                records[name].append(r)
    p50_ours = np.median([r["wall"] for r in records["quadnmpc"]])
    rows = []
    for name in SOLVERS:
        rec = records[name]
        wall = [r["wall"] for r in rec]
        both = [r["u_gap"] for r, o in zip(rec, records["quadnmpc"], strict=True)
                if r["success"] and o["success"]]  # fmt: skip
        if name == "quadnmpc":
            internal, internal_what = [r["t_rust"] for r in rec], "NmpcResult.solve_time"
        else:
            internal, internal_what = [r["t_wall_total"] for r in rec], "stats()['t_wall_total']"
        row = {
            "horizon": n,
            "solver": name,
            "states": args.states,
            "repeats": args.repeats,
            "solves": len(rec),
            "t_first_s": float(times[i0]),
            "p50_ms": pct(wall, 50),
            "p90_ms": pct(wall, 90),
            "max_ms": float(np.max(wall)) * 1e3,
            "internal_p50_ms": pct(internal, 50),
            "internal_timer": internal_what,
            "success_share": float(np.mean([r["success"] for r in rec])),
            "mean_iterations": float(np.mean([r["iterations"] for r in rec])),
            "max_abs_u_gap_to_quadnmpc": float(max(r["u_gap"] for r in rec)),
            "max_abs_u_gap_both_succeeded": float(max(both)) if both else None,
            "median_rel_cost_gap_to_quadnmpc": float(np.median([r["rel_cost_gap"] for r in rec])),
            "p50_ratio_to_quadnmpc": float(np.median(wall) / p50_ours),
            "statuses": sorted({r["status"] for r in rec}),
            "wall_ms": [w * 1e3 for w in wall],
        }
        if name != "quadnmpc":
            row["build_s"] = build
        rows.append(row)
    return rows


def markdown(rows: list[dict]) -> str:
    out = [
        "| N | solver | p50 [ms] | p90 [ms] | success | max abs(u0 − u0 quadnmpc) "
        "| p50 / quadnmpc p50 | internal p50 [ms] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        gap = "—" if r["solver"] == "quadnmpc" else f"{r['max_abs_u_gap_to_quadnmpc']:.1e}"
        out.append(
            f"| {r['horizon']} | {r['solver']} | {r['p50_ms']:.3f} | {r['p90_ms']:.3f} "
            f"| {r['success_share']:.3f} | {gap} | {r['p50_ratio_to_quadnmpc']:.1f}× "
            f"| {r['internal_p50_ms']:.3f} |"
        )
    return "\n".join(out)


def extension_info() -> dict:
    """Which build of the extension was measured (it may be rebuilt between runs)."""
    so = Path(quadnmpc._core.__file__)
    return {
        "quadnmpc_version": getattr(quadnmpc, "__version__", None),
        "extension": str(so),
        "extension_mtime": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(so.stat().st_mtime)),
        "extension_sha256": hashlib.sha256(so.read_bytes()).hexdigest(),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", type=int, nargs="+", default=[18, 50, 100, 150])
    parser.add_argument("--states", type=int, default=100, help="timed states per horizon")
    parser.add_argument(
        "--repeats", type=int, default=3,
        help="passes over each sequence (warm starts reset), per-solve times pooled",
    )  # fmt: skip
    parser.add_argument("--start", type=float, default=5.0, help="time of the first state [s]")
    parser.add_argument("--tol", type=float, default=1e-6, help="fatrop tol, SQP tol_pr/tol_du")
    parser.add_argument(
        "--fatrop-mu-init", type=float, default=1e-5,
        help="fatrop's initial barrier parameter (a negative value: fatrop's default)",
    )  # fmt: skip
    parser.add_argument(
        "--sqp-hessian", default="eigen-clip",
        choices=["eigen-clip", "eigen-reflect", "regularize", "gauss-newton"],
    )  # fmt: skip
    parser.add_argument(
        "--json", default=str(Path(__file__).parent / "results" / "bench_ocp_peers.json")
    )
    args = parser.parse_args(argv)
    if args.fatrop_mu_init is not None and args.fatrop_mu_init < 0:
        args.fatrop_mu_init = None

    started = time.perf_counter()
    settings = check_settings()
    test = test_state_check(args)
    rows = []
    for n in args.horizons:
        t0 = time.perf_counter()
        rows += run_horizon(n, args)
        print(
            f"N = {n}: {args.repeats} x {args.states} states in {time.perf_counter() - t0:.1f} s",
            flush=True,
        )
    table = markdown(rows)
    print("\nSame OCP sequence per N (figure-8 closed-loop states), each solver warm-started:\n")
    print(table)
    print(
        f"\nTest state (cold): largest first-input gap to quadnmpc {test['max_abs_u_gap']:.1e}; "
        "over the sequences: "
        f"{max(r['max_abs_u_gap_to_quadnmpc'] for r in rows if r['solver'] != 'quadnmpc'):.1e}"
    )

    result = {
        "benchmark": "bench_ocp_peers",
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "casadi": ca.__version__,
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
            **extension_info(),
        },
        "settings": {
            "ocp": "paper preset: explicit Euler, T = 0.1 s, Q = diag(5,5,5,1,1,1,0,..) on "
            "X_1..X_N, R = 0.1 I on U_0..U_{N-1} around U_ref = 0, 0 <= U <= 100, zero attitude "
            "reference",
            "sequence": "states of Nmpc('paper', horizon=N)'s figure-8 closed loop from X(0) = 0, "
            f"{args.states} consecutive states from t = {args.start} s; one untimed warm-up "
            "solve on the state before",
            "horizons": args.horizons,
            "states_per_horizon": args.states,
            "repeats": args.repeats,
            "states_reduced": False,
            "timing": "time.perf_counter around each solve call; solvers interleaved per state "
            "(order rotated); p50/p90 over all solves of all repeats (each repeat resets the "
            "warm starts and redoes the warm-up)",
            "quadnmpc": "Nmpc('paper', horizon=N), default settings (tol_kkt 1e-5 scaled, "
            "max_sqp_iterations 10); warm-started by itself (calls with increasing t); "
            "success = status 'converged'",
            "fatrop": {
                "structure_detection": "auto",
                "equality": "all constraint rows",
                "tol": args.tol,
                "mu_init": args.fatrop_mu_init,
                "hessian": "exact",
                "warm_start": "shifted primal (the interface takes no dual warm start)",
            },
            "sqp_hpipm": {
                "method": "sqpmethod",
                "hessian": args.sqp_hessian,
                "tol_pr": args.tol,
                "tol_du": args.tol,
                "max_iter": 50,
                "qpsol": "hpipm",
                "hpipm": {"mode": HPIPM_MODE, "iter_max": 100},
                "structure": "N, nx = 12 (N+1), nu = 4 (N) + 0, ng = 12 at stage 0 else 0",
                "warm_start": "shifted primal and multipliers",
            },
            "check": settings,
        },
        "test_state": test,
        "rows": rows,
        "markdown": table,
        "run_s": time.perf_counter() - started,
    }
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    print(f"\nwrote {path} ({result['run_s']:.0f} s)")


if __name__ == "__main__":
    main()
