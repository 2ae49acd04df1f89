"""The NMPC expert from Python: settings, reference forms, closed loop, failures, batch solves."""

from __future__ import annotations

import numpy as np
import pytest

import quadnmpc
from quadnmpc import Disturbance, Nmpc, Reference

N = 18
T = 0.1


def in_bounds(u: np.ndarray, lo: float = 0.0, hi: float = 100.0) -> bool:
    return bool(np.all(np.isfinite(u)) and np.all(u >= lo) and np.all(u <= hi))


def test_presets_and_overrides():
    paper = Nmpc("paper")
    s = paper.settings
    assert s["horizon"] == N and s["dt"] == T and s["integrator"] == "euler"
    assert s["q_diag"] == [5, 5, 5, 1, 1, 1, 0, 0, 0, 0, 0, 0]
    assert s["r_diag"] == [0.1] * 4 and s["u_min"] == [0] * 4 and s["u_max"] == [100] * 4
    assert paper.name == "nmpc-paper" and Nmpc("tuned").name == "nmpc-tuned"

    tuned = Nmpc("tuned")
    custom = Nmpc("tuned", qp={"max_iter": 17}, horizon=12)
    # A nested override changes only the named field; the rest keeps the preset's values.
    expected_qp = dict(tuned.settings["qp"], max_iter=17)
    assert custom.settings["qp"] == expected_qp
    assert custom.horizon == 12
    assert custom.settings["estimator"] == tuned.settings["estimator"]


def test_rti_mode_selects_the_rti_variant():
    for preset in ("paper", "tuned"):
        full = Nmpc(preset).settings
        rti = Nmpc(preset, mode="rti")
        s = rti.settings
        assert rti.name == f"nmpc-{preset}-rti"
        assert s["mode"] == "rti" and s["hessian"] == "gauss_newton"
        assert s["qp_input_step_max"] is None
        assert s["qp"]["tol_gap_abs"] == 1e-5 and full["qp"]["tol_gap_abs"] == 1e-6
        assert s["q_diag"] == full["q_diag"] and s["integrator"] == full["integrator"]
    # Other overrides still apply on top of the RTI variant.
    s = Nmpc("paper", mode="rti", hessian="exact", qp={"tol_gap_abs": 1e-7}).settings
    assert s["hessian"] == "exact" and s["qp"]["tol_gap_abs"] == 1e-7
    assert s["qp"]["tol_feas"] == 1e-5


@pytest.mark.parametrize(
    "kwargs",
    [
        {"bogus": 1},
        {"qp": {"bogus": 1}},
        {"horizon": 0},
        {"dt": -0.1},
        {"mode": "sometimes"},
        {"q_diag": [1.0, 2.0]},
        {"u_min": [50.0] * 4, "u_max": [10.0] * 4},
        {"horizon": 101, "qp": {"condensing": True}},
    ],
)
def test_bad_settings_raise_typed_errors(kwargs):
    with pytest.raises(quadnmpc.InvalidParameterError):
        Nmpc("paper", **kwargs)


def test_transient_weights_setting():
    """The tuned preset's peak-aware weights: listed in its settings, off in the paper preset,
    switched off by `transient=None`, validated by name; on the seed's step they lower the peak
    and the recovery time (both 30 s flights, so a weight set that never switches on fails)."""
    tw = Nmpc("tuned").settings["transient"]
    assert tw["trigger_force"] == 2.5 and tw["hold"] == 2.5 and tw["ignore_first_updates"] == 3
    assert tw["q_diag"][:3] == [400.0] * 3 and tw["r_diag"] == [0.01] * 4
    assert tw["deadline"] == 1.4 and tw["deadline_q_diag"][:3] == [32000.0] * 3
    assert Nmpc("paper").settings["transient"] is None
    off = Nmpc("tuned", transient=None)
    assert off.settings["transient"] is None and off.name == "nmpc-custom"
    assert Nmpc("tuned", transient={"hold": 1.0}).settings["transient"]["trigger_force"] == 2.5
    bads = ({"hold": -1.0}, {"trigger_force": 0.0}, {"r_diag": [0.0] * 4}, {"deadline": 0.0})
    for bad in (*bads, {"deadline_q_diag": [-1.0] * 12}, {"bogus": 1}):
        with pytest.raises(quadnmpc.InvalidParameterError, match="transient"):
            Nmpc("tuned", transient=bad)

    def step_metrics(nmpc):
        res = quadnmpc.simulate(nmpc, "figure8", disturbance=Disturbance.seed_step(), duration=30.0)
        return res.metrics()

    # On 0.9 s after the step (it first shows at 15.1 s), off again 15 s after it.
    nmpc = Nmpc("tuned")
    quadnmpc.simulate(nmpc, "figure8", disturbance=Disturbance.seed_step(), duration=16.0)
    assert nmpc.transient_weights_on
    quadnmpc.simulate(nmpc, "figure8", disturbance=Disturbance.seed_step(), duration=30.0)
    assert not nmpc.transient_weights_on
    assert nmpc.transient_deadline_stage is None
    # Without their recovery deadline they lower the peak; with it (the default) the recovery
    # even on a plant 0.8x the model's mass (the lighter vehicle's larger excursion).
    on, off = step_metrics(Nmpc("tuned")), step_metrics(Nmpc("tuned", transient=None))
    peak_only = step_metrics(Nmpc("tuned", transient={"deadline": None}))
    peak = "peak_error_after_disturbance_m"
    assert peak_only[peak] < off[peak] - 0.005
    assert on["recovery_time_s"] < off["recovery_time_s"] - 0.15
    assert on["max_error_after_settling_m"] <= 0.03
    light = quadnmpc.Plant(quadnmpc.QuadParams(mass=1.6))

    def light_recovery(nmpc):
        res = quadnmpc.simulate(
            nmpc, "figure8", plant=light, disturbance=Disturbance.seed_step(), duration=30.0
        )
        return res.metrics()["recovery_time_s"]

    no_deadline = Nmpc("tuned", transient={"deadline": None})
    assert light_recovery(Nmpc("tuned")) < light_recovery(no_deadline) - 0.3


def test_unknown_preset():
    with pytest.raises(quadnmpc.InvalidParameterError, match="preset"):
        Nmpc("fastest")


def test_reference_forms_agree():
    """A Reference, its (N, 12) window and (for the paper preset's zero attitude) the solution."""
    ref = Reference.figure8()
    t = 2.0
    rng = np.random.default_rng(3)
    x0 = np.asarray(ref.state(t), dtype=float) + rng.normal(scale=0.05, size=12)
    window = np.array([ref.state(t + (i + 1) * T, attitude="zero") for i in range(N)])
    a = Nmpc("paper").solve(x0, t, ref)
    b = Nmpc("paper").solve(x0, t, window)
    np.testing.assert_allclose(a.u, b.u, rtol=1e-9, atol=1e-9)
    assert a.x_pred.shape == (N + 1, 12) and a.u_pred.shape == (N, 4)
    np.testing.assert_array_equal(a.x_pred[0], x0)
    # Positions only: accepted, and the plan tracks them.
    c = Nmpc("paper").solve(x0, t, window[:, :3])
    assert c.status in ("converged", "max_iterations") and in_bounds(c.u)
    # A default reference given at construction.
    d = Nmpc("paper", reference="figure8").solve(x0, t)
    np.testing.assert_allclose(a.u, d.u, rtol=1e-12, atol=1e-12)


def test_reference_errors():
    n = Nmpc("paper")
    with pytest.raises(quadnmpc.ShapeError):
        n.solve(np.zeros(12), 0.0, np.zeros((N - 1, 3)))
    with pytest.raises(quadnmpc.ShapeError):
        n.solve(np.zeros(11), 0.0, Reference.spiral())
    with pytest.raises(quadnmpc.NonFiniteError):
        n.solve(np.zeros(12), 0.0, np.full((N, 3), np.nan))
    with pytest.raises(quadnmpc.InvalidReferenceError):
        n.solve(np.zeros(12), 0.0)
    with pytest.raises(quadnmpc.InvalidReferenceError):
        n.solve(np.zeros(12), 0.0, "circle")


def test_result_fields():
    ref = Reference.spiral()
    x0 = np.asarray(ref.state(2.0, attitude="flat"), dtype=float)
    x0[:3] += 0.02
    r = Nmpc("tuned").solve(x0, 2.0, ref)
    assert r.status == "converged" and not r.fallback
    # Near the reference no bound is active: every QP is solved by the unconstrained shortcut.
    assert r.iterations >= 1 and r.qp_iterations == 0
    ipm = Nmpc("tuned", qp={"unconstrained_shortcut": False}).solve(x0, 2.0, ref)
    assert ipm.qp_iterations >= ipm.iterations >= 1
    np.testing.assert_allclose(ipm.u, r.u, rtol=1e-4)
    assert r.solve_time > 0 and np.isfinite(r.cost) and r.cost > 0
    assert r.kkt_residual <= Nmpc("tuned").settings["tol_kkt"] * 10
    assert in_bounds(r.u) and in_bounds(r.u_pred)
    np.testing.assert_array_equal(r.u, r.u_pred[0])
    assert r.disturbance.shape == (6,)


@pytest.mark.parametrize("preset", ["paper", "tuned"])
@pytest.mark.parametrize(
    "task,disturbance", [("spiral", None), ("figure8", None), ("figure8", "seed")]
)
def test_closed_loop_stays_in_bounds(preset, task, disturbance):
    dist = Disturbance.seed_step() if disturbance else None
    res = quadnmpc.simulate(Nmpc(preset), task, disturbance=dist)
    m = res.metrics()
    assert res.controller == f"nmpc-{preset}"
    assert not res.diverged and len(res) == 300
    assert m["bound_violations"] == 0 and in_bounds(res.inputs)
    assert not res.info["fallback"].any()


def test_tuned_preset_meets_tracking_targets():
    spiral = quadnmpc.simulate(Nmpc("tuned"), "spiral").metrics()
    fig8 = quadnmpc.simulate(Nmpc("tuned"), "figure8").metrics()
    dist = quadnmpc.simulate(
        Nmpc("tuned"), "figure8", disturbance=Disturbance.seed_step()
    ).metrics()
    assert spiral["max_error_after_settling_m"] <= 0.02
    assert fig8["max_error_after_settling_m"] <= 0.03
    assert spiral["settling_time_s"] <= 3.0 and fig8["settling_time_s"] <= 3.0
    # Offset-free: back under 0.03 m within 2 s of the 5 N step, and no steady-state error.
    assert dist["recovery_time_s"] is not None and dist["recovery_time_s"] <= 2.0
    assert dist["final_error_m"] <= 0.005


def test_paper_preset_misses_the_seed_table_as_documented():
    """The seed's stated OCP does not reach its printed 0.05 m (see rust/nmpc/ABLATION.md)."""
    m = quadnmpc.simulate(Nmpc("paper"), "spiral").metrics()
    assert not m["settled"]
    assert 0.15 <= m["max_error_after_settling_m"] <= 0.4


def test_failures_give_flagged_fallbacks():
    ref = Reference.spiral()
    n = Nmpc("paper")
    r = n.solve(np.full(12, np.nan), 0.0, ref)
    assert r.status == "non_finite_data" and r.fallback and in_bounds(r.u)
    r = n.solve(np.zeros(12), float("inf"), ref)
    assert r.status == "non_finite_data" and r.fallback and in_bounds(r.u)
    # A QP that cannot finish (one interior-point iteration allowed).
    r = Nmpc("paper", qp={"max_iter": 1, "unconstrained_shortcut": False}).solve(
        np.zeros(12), 0.0, ref
    )
    assert r.status == "qp_failure" and r.fallback and in_bounds(r.u)
    # An absurd reference 1e6 m away: whatever happens, the input is safe.
    far = np.zeros((N, 3))
    far[:, 0] = 1e6
    r = Nmpc("tuned").solve(np.zeros(12), 0.0, far)
    assert in_bounds(r.u)
    # After failures the controller still works.
    r = n.solve(np.zeros(12), 0.0, ref)
    assert in_bounds(r.u) and not r.fallback


def test_batch_equals_cold_single_solves():
    ref = Reference.figure8()
    rng = np.random.default_rng(11)
    t = rng.uniform(0, 20, 6)
    states = np.array([ref.state(ti) for ti in t]) + rng.normal(scale=0.05, size=(6, 12))
    for preset in ("paper", "tuned"):
        batch = Nmpc(preset).solve_batch(states, t, ref)
        assert batch.u.shape == (6, 4) and len(batch) == 6
        assert not batch.fallback.any()
        single = np.array(
            [Nmpc(preset).solve(x, ti, ref).u for x, ti in zip(states, t, strict=True)]
        )
        np.testing.assert_array_equal(batch.u, single)


def test_jacobian_reuse_setting():
    """`jacobian_reuse` (on in both presets, 0 turns it off, not a negative count) changes the
    cold iterations but not the labels: converged tightly, the first inputs with and without it
    agree to 1e-6 relative on random states near the figure-8."""
    for preset in ("paper", "tuned"):
        assert Nmpc(preset).settings["jacobian_reuse"] == 10
    assert Nmpc("tuned", jacobian_reuse=0).settings["jacobian_reuse"] == 0
    with pytest.raises(quadnmpc.InvalidParameterError, match="jacobian_reuse|u32"):
        Nmpc("tuned", jacobian_reuse=-1)
    ref = Reference.figure8()
    rng = np.random.default_rng(5)
    t = rng.uniform(0, 25, 24)
    states = np.array([ref.state(ti, attitude="zero") for ti in t])
    states[:, [0, 1, 2, 6, 7, 8]] += rng.uniform(-0.2, 0.2, (24, 6))
    tight = {"tol_kkt": 1e-8, "max_sqp_iterations": 60}
    for preset in ("paper", "tuned"):
        on = Nmpc(preset, **tight).solve_batch(states, t, ref)
        off = Nmpc(preset, jacobian_reuse=0, **tight).solve_batch(states, t, ref)
        both = (np.asarray(on.status) == "converged") & (np.asarray(off.status) == "converged")
        assert both.sum() >= 20
        gap = np.abs(on.u - off.u).max(axis=1) / np.abs(off.u).max(axis=1)
        assert gap[both].max() < 1e-6
    # Short of convergence the iterates differ: the option is taken (tuned: the second QP of
    # most cold solves is the reused one).
    two = {"max_sqp_iterations": 2}
    a = Nmpc("tuned", **two).solve_batch(states, t, ref).u
    b = Nmpc("tuned", jacobian_reuse=0, **two).solve_batch(states, t, ref).u
    assert (np.abs(a - b).max(axis=1) > 1e-9).sum() >= 18


def test_batch_reference_arrays_and_errors():
    ref = Reference.spiral()
    states = np.zeros((3, 12))
    t = np.zeros(3)
    windows = np.array([[ref.state((i + 1) * T, attitude="zero") for i in range(N)]] * 3)
    a = Nmpc("paper").solve_batch(states, t, windows)
    b = Nmpc("paper").solve_batch(states, 0.0, ref)
    np.testing.assert_allclose(a.u, b.u, rtol=1e-9, atol=1e-9)
    Nmpc("paper").solve_batch(states, t, windows[:, :, :3])
    with pytest.raises(quadnmpc.ShapeError):
        Nmpc("paper").solve_batch(np.zeros((3, 11)), t, ref)
    with pytest.raises(quadnmpc.ShapeError):
        Nmpc("paper").solve_batch(states, np.zeros(2), ref)
    with pytest.raises(quadnmpc.ShapeError):
        Nmpc("paper").solve_batch(states, t, windows[:2])


def test_input_gains_learn_a_lighter_plant_and_set_the_model_mass():
    """Flying a plant 25 % lighter than its model, the tuned preset's thrust gain k_T goes to
    m_model / m_plant = 4/3 and its prediction model's mass to the plant's; the paper preset (no
    estimator) keeps gains 1 and the nominal model."""
    light = quadnmpc.Plant(quadnmpc.QuadParams(mass=1.5))
    tuned, paper = Nmpc("tuned"), Nmpc("paper")
    np.testing.assert_array_equal(tuned.input_gains, np.ones(4))
    quadnmpc.simulate(tuned, "figure8", plant=light, duration=10.0)
    quadnmpc.simulate(paper, "figure8", plant=light, duration=2.0)
    k = tuned.input_gains
    assert k.shape == (4,)
    assert abs(k[0] - 4 / 3) < 0.03, k
    np.testing.assert_allclose(k[1:], 1.0, atol=1e-3)
    assert abs(tuned.model_params.mass - 1.5) < 0.03
    assert tuned.model_params.mass == pytest.approx(tuned.params.mass / k[0], rel=1e-12)
    assert tuned.params.mass == 2.0
    np.testing.assert_array_equal(paper.input_gains, np.ones(4))
    assert paper.model_params == paper.params
    tuned.reset()
    np.testing.assert_array_equal(tuned.input_gains, np.ones(4))


def test_disturbance_estimate_feeds_the_model():
    """Told a 5 N +x force, the plan leans into it: the first input pitches against +x."""
    n = Nmpc("paper")
    base = n.solve(np.zeros(12), 0.0, Reference.hover()).u
    n2 = Nmpc("paper")
    n2.set_disturbance_estimate([5.0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(n2.disturbance_estimate, [5.0, 0, 0, 0, 0, 0])
    pushed = n2.solve(np.zeros(12), 0.0, Reference.hover()).u
    # My = L·α·(U1 − U3): a negative pitch moment tilts the thrust towards −x.
    assert (pushed[0] - pushed[2]) < (base[0] - base[2]) - 1e-3
    with pytest.raises(quadnmpc.ShapeError):
        n2.set_disturbance_estimate([1.0, 2.0])
