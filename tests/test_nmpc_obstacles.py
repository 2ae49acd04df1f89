"""The NMPC with a scene: the first input and plan of random constrained OCPs against CasADi +
IPOPT on the same problem (hard clearance constraints), closed loops that keep out of the
obstacles, pickling with the scene, and typed errors."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import quadnmpc as q

N, T, MARGIN, VEHICLE = 18, 0.1, 0.1, 0.3


def _converged(scene: q.Scene) -> q.Nmpc:
    """The paper preset with ``scene``, solved to convergence (as the obstacle-free IPOPT check),
    on the sampled OCP the oracle states: clearance >= margin at the stages, without the chord
    tightening of ``between_samples`` (a lagged term the oracle does not model)."""
    return q.Nmpc(
        "paper",
        scene=scene,
        soft={"obstacles": {"between_samples": False}},
        tol_kkt=1e-9,
        tol_step=1e-11,
        max_sqp_iterations=300,
        qp={"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 200},
    )


def _cases(count: int = 20):
    """Random states flying at a pillar or a ball standing on a straight-line reference."""
    rng = np.random.default_rng(20261223)
    out = []
    for i in range(count):
        speed = rng.uniform(0.5, 1.5)
        heading = rng.uniform(-np.pi, np.pi)
        d = np.array([np.cos(heading), np.sin(heading), 0.0])
        start = np.array([0.0, 0.0, 1.0]) + rng.uniform(-0.3, 0.3, 3)
        ahead = start + d * rng.uniform(1.0, 1.8) + rng.uniform(-0.15, 0.15, 3) * [1, 1, 0]
        if i % 2 == 0:
            radius = rng.uniform(0.1, 0.3)
            obstacle = {"kind": "cylinder", "center": tuple(ahead[:2]), "radius": radius}
        else:
            obstacle = {"kind": "sphere", "center": tuple(ahead), "radius": rng.uniform(0.2, 0.4)}
        line = q.Reference.line(start, speed * d, 10.0)
        x0 = np.zeros(12)
        x0[:3] = start
        x0[6:9] = speed * d + rng.uniform(-0.2, 0.2, 3)
        out.append((x0, line, obstacle))
    return out


def test_first_input_matches_ipopt_on_random_constrained_ocps() -> None:
    """IPOPT starts from our plan. On 19 of the 20 OCPs it stays there (first inputs agree to
    ~1e-7); on one it walks to a nearby plan that touches the margin at one stage instead of two,
    at a 9e-5 lower cost: our point is a KKT point (residual 5e-12 at tighter tolerances) that
    the missing curvature of the clearance constraints in our QPs does not let us leave."""
    casadi_ocp = pytest.importorskip("oracles.casadi_ocp")
    pytest.importorskip("casadi")
    matched = 0
    active = 0
    for x0, line, obstacle in _cases():
        scene = q.Scene([obstacle], vehicle_radius=VEHICLE)
        window = np.array([line.state((k + 1) * T, attitude="zero") for k in range(N)])
        sol = _converged(scene).solve(x0, 0.0, window)
        assert sol.status == "converged", sol.status
        clearance = scene.clearance(sol.x_pred[1:, :3])
        assert clearance.min() >= MARGIN - 1e-6  # the slack is zero: the hard problem's optimum
        active += int(clearance.min() < MARGIN + 1e-6)
        ipopt = casadi_ocp.CasadiOcp(
            tol=1e-12, obstacles=[obstacle], vehicle_radius=VEHICLE, margin=MARGIN
        )
        # From our plan, so that IPOPT answers for the same side of the obstacle.
        ref = ipopt.solve(x0, window, x_guess=sol.x_pred, u_guess=sol.u_pred)
        assert ref.success, ref.status
        rel = np.linalg.norm(sol.u - ref.u) / np.linalg.norm(ref.u)
        if rel <= 1e-4:
            matched += 1
            assert sol.cost == pytest.approx(ref.cost, rel=1e-6)
        else:  # another local solution: ours may not be worse by more than 1e-4
            assert sol.cost <= ref.cost * (1 + 1e-4), (sol.cost, ref.cost)
    assert matched >= 19, matched
    # Most cases have the obstacle constraint active somewhere on the plan.
    assert active >= 15, active


def _fly(nmpc: q.Nmpc, reference: q.Reference, duration: float) -> np.ndarray:
    x0 = np.zeros(12)
    x0[:3] = reference.position(0.0)
    r = q.simulate(nmpc, reference, duration=duration, initial_state=x0)
    return np.asarray(r.states)


def test_forest_and_pillars_are_flown_without_contact() -> None:
    line = q.Reference.line([0, 0, 1], [1, 0, 0], 15.0)
    forest = q.Scene.forest(line, 7, span=(2.0, 15.0), count=12)
    states = _fly(q.Nmpc("tuned", scene=forest), line, 18.0)
    assert forest.clearance(states[:, :3]).min() > 0.0
    assert np.linalg.norm(states[-1, :3] - line.position(18.0)) < 0.05
    fig8 = q.Reference.figure8()
    pillars = q.Scene.random_pillars_on(fig8, 1)
    assert pillars.clearance(_fly(q.Nmpc("tuned"), fig8, 10.0)[:, :3]).min() < 0  # blind: hits
    assert pillars.clearance(_fly(q.Nmpc("tuned", scene=pillars), fig8, 10.0)[:, :3]).min() > 0


def test_scene_pickles_with_the_controller_and_can_be_replaced() -> None:
    line = q.Reference.line([0, 0, 1], [1, 0, 0], 10.0)
    scene = q.Scene([{"kind": "cylinder", "center": (2.0, 0.05), "radius": 0.2}])
    nmpc = q.Nmpc("tuned", scene=scene, reference=line)
    x = np.zeros(12)
    x[2] = 1.0
    for k in range(8):
        x = q.Plant().step(x, nmpc.solve(x, k * T).u, T)
    copy = pickle.loads(pickle.dumps(nmpc))
    assert copy.scene == scene
    a, b = nmpc.solve(x, 0.8), copy.solve(x, 0.8)
    np.testing.assert_array_equal(a.u, b.u)
    other = q.Scene([{"kind": "sphere", "center": (3.0, 0.0, 1.0), "radius": 0.3}])
    nmpc.set_scene(other)
    assert nmpc.scene == other
    assert q.Nmpc("tuned").scene is None
    with pytest.raises(q.InvalidParameterError, match="scene"):
        q.Nmpc("tuned").set_scene(other)
    with pytest.raises(q.InvalidParameterError, match="margin"):
        q.Nmpc("tuned", scene=scene, soft={"obstacles": {"margin": -1.0}})
    with pytest.raises(q.InvalidParameterError, match="slots"):
        q.Nmpc("tuned", scene=scene, soft={"obstacles": {"slots": 0}})
