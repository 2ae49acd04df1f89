"""Independent check of the NMPC: the seed's OCP (paper preset) solved by CasADi + IPOPT.

Our SQP (Gauss–Newton, Clarabel QPs) and IPOPT (exact Hessian, interior point) share nothing but
the problem statement; at a converged solution both must give the same first input and cost.
"""

from __future__ import annotations

import numpy as np
import pytest

import quadnmpc

casadi_ocp = pytest.importorskip("oracles.casadi_ocp")
pytest.importorskip("casadi")

N = 18
T = 0.1


def reference_window(task: str, t0: float) -> np.ndarray:
    """X_r(k+1..k+N) of the seed's task with the seed's zero attitude reference."""
    ref = quadnmpc.Reference.spiral() if task == "spiral" else quadnmpc.Reference.figure8()
    return np.array([ref.state(t0 + (i + 1) * T, attitude="zero") for i in range(N)])


def cases():
    rng = np.random.default_rng(20261214)
    out = []
    for k in range(6):
        task = "spiral" if k % 2 == 0 else "figure8"
        t0 = float(rng.uniform(0.0, 25.0))
        ref = quadnmpc.Reference.spiral() if task == "spiral" else quadnmpc.Reference.figure8()
        x0 = np.asarray(ref.state(t0, attitude="zero"), dtype=float)
        x0[0:3] += rng.uniform(-0.3, 0.3, 3)
        x0[3:6] += rng.uniform(-0.15, 0.15, 3)
        x0[6:9] += rng.uniform(-0.3, 0.3, 3)
        x0[9:12] += rng.uniform(-0.1, 0.1, 3)
        out.append((task, t0, x0))
    # The seed's own start: X(0) = 0 on the spiral.
    out.append(("spiral", 0.0, np.zeros(12)))
    return out


@pytest.fixture(scope="module")
def ipopt():
    return casadi_ocp.CasadiOcp(tol=1e-12)


def converged_paper_nmpc() -> quadnmpc.Nmpc:
    """The paper preset solved to convergence: the solver settings every IPOPT comparison uses."""
    return quadnmpc.Nmpc(
        preset="paper",
        # The scaled KKT residual floors near 1e-9 (Clarabel's dual accuracy): ask for 1e-8.
        tol_kkt=1e-8,
        tol_step=1e-10,
        max_sqp_iterations=200,
        qp={"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 200},
    )


@pytest.mark.parametrize("task,t0,x0", cases())
def test_paper_preset_matches_ipopt(ipopt, task, t0, x0):
    window = reference_window(task, t0)
    ref_sol = ipopt.solve(x0, window)
    assert ref_sol.success, ref_sol.status

    sol = converged_paper_nmpc().solve(x0, t0, window)
    assert sol.status == "converged", sol.status
    assert not sol.fallback

    u_rel = np.linalg.norm(sol.u - ref_sol.u) / np.linalg.norm(ref_sol.u)
    cost_rel = abs(sol.cost - ref_sol.cost) / abs(ref_sol.cost)
    assert u_rel <= 1e-3, (sol.u, ref_sol.u)
    assert cost_rel <= 1e-5, (sol.cost, ref_sol.cost)
    # The whole plans agree too (a looser check on every stage).
    u_scale = np.abs(ref_sol.u_pred).max()
    x_scale = 1.0 + np.abs(ref_sol.x_pred).max()
    np.testing.assert_allclose(sol.u_pred, ref_sol.u_pred, atol=1e-2 * u_scale)
    np.testing.assert_allclose(sol.x_pred, ref_sol.x_pred, atol=1e-3 * x_scale)


def test_ipopt_transcription_matches_seed_dynamics():
    """The CasADi model is itself checked against the bindings' dynamics on random points."""
    import casadi as ca

    rng = np.random.default_rng(7)
    xs = ca.SX.sym("x", 12)
    us = ca.SX.sym("u", 4)
    f = ca.Function("f", [xs, us], [casadi_ocp.seed_dynamics(xs, us, casadi_ocp.SEED_PARAMS)])
    for _ in range(20):
        x = rng.normal(size=12)
        u = rng.uniform(0, 100, 4)
        np.testing.assert_allclose(
            np.asarray(f(x, u)).ravel(), quadnmpc.dynamics(x, u), rtol=1e-12, atol=1e-12
        )
