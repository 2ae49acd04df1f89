"""An independent CasADi + IPOPT transcription of the seed's optimal control problem.

This module is the cross-check and the speed peer of :class:`quadnmpc.Nmpc`: it writes the seed's
model and OCP again, symbolically, with nothing shared with the Rust code, and solves it with IPOPT.
It needs ``casadi`` (``pip install 'quadnmpc[test]'``); importing :mod:`quadnmpc` does not.

The problem (the seed's, with the paper preset's numbers as defaults)::

    min   Σ_{i=1..N} ‖X_i − Xr_i‖²_Q + Σ_{j=0..N−1} ‖U_j − U_ref‖²_R
    s.t.  X_0 = x0,  X_{k+1} = F(X_k, U_k),  U_min ≤ U_k ≤ U_max

with ``F`` one explicit Euler (or RK4) step of length ``T`` of the seed's Newton–Euler model and
``U_ref = 0`` in the paper preset.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from quadnmpc._core import InvalidParameterError

NX = 12
NU = 4

#: The seed's parameter table.
SEED_PARAMS = {
    "mass": 2.0,
    "gravity": 9.81,
    "ixx": 1.2,
    "iyy": 1.2,
    "izz": 2.3,
    "arm_length": 0.25,
    "thrust_coeff": 1.0,
    "drag_coeff": 0.2,
}


def seed_dynamics(x, u, params: dict[str, float], force=None):
    """The seed's continuous dynamics on CasADi symbols (z up, as the seed's equations)."""
    import casadi as ca

    m, g = params["mass"], params["gravity"]
    ix, iy, iz = params["ixx"], params["iyy"], params["izz"]
    arm, a, b = params["arm_length"], params["thrust_coeff"], params["drag_coeff"]
    phi, th, psi = x[3], x[4], x[5]
    p, q, r = x[9], x[10], x[11]
    fz = a * (u[0] + u[1] + u[2] + u[3])
    mx = arm * a * (u[3] - u[1])
    my = arm * a * (u[0] - u[2])
    mz = b * (u[0] - u[1] + u[2] - u[3])
    fx_ext = 0.0 if force is None else force[0]
    fy_ext = 0.0 if force is None else force[1]
    fz_ext = 0.0 if force is None else force[2]
    ax = ((ca.cos(phi) * ca.sin(th) * ca.cos(psi) + ca.sin(phi) * ca.sin(psi)) * fz + fx_ext) / m
    ay = ((ca.cos(phi) * ca.sin(th) * ca.sin(psi) - ca.sin(phi) * ca.cos(psi)) * fz + fy_ext) / m
    az = (ca.cos(phi) * ca.cos(th) * fz + fz_ext) / m - g
    pdd = (q * r * (iy - iz) + mx) / ix
    qdd = (p * r * (iz - ix) + my) / iy
    rdd = (p * q * (ix - iy) + mz) / iz
    return ca.vertcat(x[6], x[7], x[8], p, q, r, ax, ay, az, pdd, qdd, rdd)


def discrete_step(pars: dict[str, float], h: float, integrator: str):
    """One step of length ``h`` of :func:`seed_dynamics` as a CasADi function ``F(x, u)``:
    explicit Euler (``"euler"``, the seed's) or classic RK4 (``"rk4"``)."""
    import casadi as ca

    xs, us = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    f = ca.Function("f", [xs, us], [seed_dynamics(xs, us, pars)])
    if integrator == "euler":
        x_next = xs + h * f(xs, us)
    else:
        k1 = f(xs, us)
        k2 = f(xs + h / 2 * k1, us)
        k3 = f(xs + h / 2 * k2, us)
        k4 = f(xs + h * k3, us)
        x_next = xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("F", [xs, us], [x_next])


@dataclass
class CasadiSolution:
    """One IPOPT solve."""

    u: np.ndarray
    """First input U_0, shape (4,)."""
    cost: float
    """Optimal objective value."""
    x_pred: np.ndarray
    """Predicted states X_0..X_N, shape (N+1, 12)."""
    u_pred: np.ndarray
    """Inputs U_0..U_{N−1}, shape (N, 4)."""
    solve_time: float
    """Wall time of the IPOPT call [s]."""
    success: bool
    """IPOPT's own success flag."""
    status: str = field(default="")
    """IPOPT's return status."""


class CasadiOcp:
    """The seed's OCP in CasADi, solved by IPOPT; the solver is built once and reused.

    Arguments:
        horizon: prediction horizon N (default 18, the seed's).
        dt: sampling time T [s] (default 0.1).
        q: diagonal of Q over the 12 states (default the seed's (5,5,5,1,1,1) and 0 on rates).
        r: diagonal of R over the 4 inputs (default 0.1 each).
        u_min, u_max: input bounds (default 0 and 100).
        u_ref: input around which R penalises (default 0: the seed's absolute-U cost).
        integrator: ``"euler"`` (the seed's) or ``"rk4"``.
        params: overrides of the seed's parameter table.
        tol: IPOPT's convergence tolerance.
        obstacles: spheres and unbounded vertical cylinders (``Scene.obstacles`` mappings) the
            predicted positions ``p_1..p_N`` keep a clearance of at least ``margin`` from, as
            hard constraints ``|p - c|^2 >= (radius + vehicle_radius + margin)^2`` (the
            horizontal distance for a cylinder): the feasible set of ``clearance >= margin``.
        vehicle_radius, margin: of those constraints [m].
    """

    def __init__(
        self,
        horizon: int = 18,
        dt: float = 0.1,
        q: Sequence[float] = (5, 5, 5, 1, 1, 1, 0, 0, 0, 0, 0, 0),
        r: Sequence[float] = (0.1, 0.1, 0.1, 0.1),
        u_min: float = 0.0,
        u_max: float = 100.0,
        u_ref: float = 0.0,
        integrator: str = "euler",
        params: dict[str, float] | None = None,
        tol: float = 1e-10,
        obstacles: Sequence[dict] = (),
        vehicle_radius: float = 0.3,
        margin: float = 0.1,
    ) -> None:
        import casadi as ca

        if integrator not in ("euler", "rk4"):
            raise InvalidParameterError(
                f"integrator must be 'euler' or 'rk4', got {integrator!r}"
            )
        self.horizon = n = int(horizon)
        self.dt = float(dt)
        self.u_min, self.u_max = float(u_min), float(u_max)
        pars = dict(SEED_PARAMS, **(params or {}))

        step = discrete_step(pars, self.dt, integrator)

        xv = ca.SX.sym("X", NX, n + 1)
        uv = ca.SX.sym("U", NU, n)
        x0 = ca.SX.sym("x0", NX)
        xr = ca.SX.sym("Xr", NX, n)
        qm = ca.diag(ca.DM(list(q)))
        rm = ca.diag(ca.DM(list(r)))
        cost = 0
        g = [xv[:, 0] - x0]
        for k in range(n):
            e = xv[:, k + 1] - xr[:, k]
            du = uv[:, k] - u_ref
            cost += ca.mtimes([e.T, qm, e]) + ca.mtimes([du.T, rm, du])
            g.append(xv[:, k + 1] - step(xv[:, k], uv[:, k]))
        # Obstacle rows after the defects: g_obs >= 0.
        g_obs = []
        for k in range(1, n + 1):
            p = xv[0:3, k]
            for o in obstacles:
                reach = (o["radius"] + vehicle_radius + margin) ** 2
                if o["kind"] == "sphere":
                    d = p - ca.DM(list(o["center"]))
                    g_obs.append(ca.dot(d, d) - reach)
                elif o["kind"] == "cylinder" and o.get("height") is None:
                    d = p[0:2] - ca.DM(list(o["center"]))
                    g_obs.append(ca.dot(d, d) - reach)
                else:
                    raise InvalidParameterError(f"the oracle has no {o['kind']} constraint")
        g.extend(g_obs)
        w = ca.vertcat(ca.vec(xv), ca.vec(uv))
        p = ca.vertcat(x0, ca.vec(xr))
        nlp = {"x": w, "f": cost, "g": ca.vertcat(*g), "p": p}
        opts = {
            "print_time": False,
            "ipopt": {"print_level": 0, "tol": tol, "acceptable_tol": tol, "sb": "yes"},
        }
        self._solver = ca.nlpsol("seed_ocp", "ipopt", nlp, opts)
        nw = NX * (n + 1) + NU * n
        self._lbw = np.full(nw, -np.inf)
        self._ubw = np.full(nw, np.inf)
        self._lbw[NX * (n + 1) :] = self.u_min
        self._ubw[NX * (n + 1) :] = self.u_max
        self._ng = NX * (n + 1)
        self._nobs = len(g_obs)
        self._hover = pars["mass"] * pars["gravity"] / (4 * pars["thrust_coeff"])

    def solve(
        self,
        x0: np.ndarray,
        x_ref: np.ndarray,
        x_guess: np.ndarray | None = None,
        u_guess: np.ndarray | None = None,
    ) -> CasadiSolution:
        """Solve from ``x0`` (12,) tracking ``x_ref`` (N, 12) = Xr_1..Xr_N.

        Without a guess, IPOPT starts from X_k = x0 and U_k = hover thrust.
        """
        n = self.horizon
        x0 = np.asarray(x0, dtype=float).reshape(NX)
        x_ref = np.asarray(x_ref, dtype=float).reshape(n, NX)
        if x_guess is None:
            x_guess = np.tile(x0, (n + 1, 1))
        if u_guess is None:
            u_guess = np.full((n, NU), self._hover)
        # CasADi's vec() is column-major over (rows, cols) = (state, time): time-major flattening.
        w0 = np.concatenate([np.asarray(x_guess).reshape(-1), np.asarray(u_guess).reshape(-1)])
        p = np.concatenate([x0, x_ref.reshape(-1)])
        start = time.perf_counter()
        lbg = np.zeros(self._ng + self._nobs)
        ubg = np.concatenate([np.zeros(self._ng), np.full(self._nobs, np.inf)])
        sol = self._solver(x0=w0, p=p, lbx=self._lbw, ubx=self._ubw, lbg=lbg, ubg=ubg)
        elapsed = time.perf_counter() - start
        stats = self._solver.stats()
        w = np.asarray(sol["x"]).reshape(-1)
        x_pred = w[: NX * (n + 1)].reshape(n + 1, NX)
        u_pred = w[NX * (n + 1) :].reshape(n, NU)
        return CasadiSolution(
            u=u_pred[0].copy(),
            cost=float(sol["f"]),
            x_pred=x_pred,
            u_pred=u_pred,
            solve_time=elapsed,
            success=bool(stats.get("success", False)),
            status=str(stats.get("return_status", "")),
        )


class CasadiSwarmOcp:
    """The centralised reference of the multi-vehicle NMPC: ``m`` vehicles' seed OCPs (each as
    :class:`CasadiOcp`'s, on its own reference) in one NLP, coupled by hard separation
    constraints ``|p_i,k − p_j,k|² ≥ separation²`` at every predicted stage ``k = 1..N`` of every
    pair, solved by IPOPT (built once, warm-started by the caller's guess).

    Arguments:
        m: vehicles.
        separation: smallest centre distance of two predicted positions [m] (two vehicle
            radii plus the margin: 0.3 + 0.3 + 0.1 for the swarm expert's defaults).
        Every other argument as :class:`CasadiOcp`'s.
    """

    def __init__(
        self,
        m: int,
        horizon: int = 18,
        dt: float = 0.1,
        q: Sequence[float] = (5, 5, 5, 1, 1, 1, 0, 0, 0, 0, 0, 0),
        r: Sequence[float] = (0.1, 0.1, 0.1, 0.1),
        u_min: float = 0.0,
        u_max: float = 100.0,
        u_ref: float = 0.0,
        integrator: str = "euler",
        params: dict[str, float] | None = None,
        tol: float = 1e-8,
        separation: float = 0.7,
    ) -> None:
        import casadi as ca

        self.m, self.horizon = int(m), int(horizon)
        n = self.horizon
        self.dt = float(dt)
        pars = dict(SEED_PARAMS, **(params or {}))
        if integrator not in ("euler", "rk4"):
            raise InvalidParameterError(f"integrator must be 'euler' or 'rk4', got {integrator!r}")
        step = discrete_step(pars, self.dt, integrator)
        qm, rm = ca.diag(ca.DM(list(q))), ca.diag(ca.DM(list(r)))
        xv = [ca.SX.sym(f"X{i}", NX, n + 1) for i in range(m)]
        uv = [ca.SX.sym(f"U{i}", NU, n) for i in range(m)]
        x0 = ca.SX.sym("x0", NX, m)
        xr = [ca.SX.sym(f"Xr{i}", NX, n) for i in range(m)]
        cost, g = 0, []
        for i in range(m):
            g.append(xv[i][:, 0] - x0[:, i])
            for k in range(n):
                e = xv[i][:, k + 1] - xr[i][:, k]
                du = uv[i][:, k] - u_ref
                cost += ca.mtimes([e.T, qm, e]) + ca.mtimes([du.T, rm, du])
                g.append(xv[i][:, k + 1] - step(xv[i][:, k], uv[i][:, k]))
        g_sep = []
        for k in range(1, n + 1):
            for i in range(m):
                for j in range(i + 1, m):
                    d = xv[i][0:3, k] - xv[j][0:3, k]
                    g_sep.append(ca.dot(d, d) - separation**2)
        w = ca.vertcat(*[ca.vec(x) for x in xv], *[ca.vec(u) for u in uv])
        p = ca.vertcat(ca.vec(x0), *[ca.vec(x) for x in xr])
        nlp = {"x": w, "f": cost, "g": ca.vertcat(*g, *g_sep), "p": p}
        opts = {
            "print_time": False,
            "ipopt": {"print_level": 0, "tol": tol, "acceptable_tol": tol, "sb": "yes"},
        }
        self._solver = ca.nlpsol("swarm_ocp", "ipopt", nlp, opts)
        nxw, nuw = m * NX * (n + 1), m * NU * n
        self._lbw = np.concatenate([np.full(nxw, -np.inf), np.full(nuw, float(u_min))])
        self._ubw = np.concatenate([np.full(nxw, np.inf), np.full(nuw, float(u_max))])
        self._ng, self._nsep = m * NX * (n + 1), len(g_sep)
        self._hover = pars["mass"] * pars["gravity"] / (4 * pars["thrust_coeff"])

    def solve(
        self,
        x0: np.ndarray,
        x_ref: np.ndarray,
        x_guess: np.ndarray | None = None,
        u_guess: np.ndarray | None = None,
    ) -> CasadiSolution:
        """Solve from ``x0`` (m, 12) tracking ``x_ref`` (m, N, 12). Returns a
        :class:`CasadiSolution` whose arrays have a leading vehicle axis: ``u`` (m, 4),
        ``x_pred`` (m, N+1, 12), ``u_pred`` (m, N, 4). Without a guess each vehicle starts
        from X_k = x0 and the hover input."""
        m, n = self.m, self.horizon
        x0 = np.asarray(x0, dtype=float).reshape(m, NX)
        x_ref = np.asarray(x_ref, dtype=float).reshape(m, n, NX)
        if x_guess is None:
            x_guess = np.repeat(x0[:, None], n + 1, axis=1)
        if u_guess is None:
            u_guess = np.full((m, n, NU), self._hover)
        w0 = np.concatenate([np.asarray(x_guess).reshape(-1), np.asarray(u_guess).reshape(-1)])
        p = np.concatenate([x0.reshape(-1), x_ref.reshape(-1)])
        lbg = np.zeros(self._ng + self._nsep)
        ubg = np.concatenate([np.zeros(self._ng), np.full(self._nsep, np.inf)])
        start = time.perf_counter()
        sol = self._solver(x0=w0, p=p, lbx=self._lbw, ubx=self._ubw, lbg=lbg, ubg=ubg)
        elapsed = time.perf_counter() - start
        stats = self._solver.stats()
        w = np.asarray(sol["x"]).reshape(-1)
        nxw = m * NX * (n + 1)
        x_pred = w[:nxw].reshape(m, n + 1, NX)
        u_pred = w[nxw:].reshape(m, n, NU)
        return CasadiSolution(
            u=u_pred[:, 0].copy(),
            cost=float(sol["f"]),
            x_pred=x_pred,
            u_pred=u_pred,
            solve_time=elapsed,
            success=bool(stats.get("success", False)),
            status=str(stats.get("return_status", "")),
        )
