import numpy as np
import pytest

import quadnmpc
from quadnmpc import Disturbance, Pid, Plant, QuadParams, Reference, simulate

METRIC_NAMES = {
    "max_error_after_settling_m",
    "settled",
    "settling_time_s",
    "rms_error_m",
    "max_error_m",
    "final_error_m",
    "final_settling_time_s",
    "settled_at_end",
    "max_error_after_final_settling_m",
    "left_box_time_s",
    "peak_error_after_disturbance_m",
    "recovery_time_s",
    "effort_mean_norm",
    "effort_frobenius",
    "effort_integral",
    "u_min",
    "u_max",
    "bound_violations",
    "steps",
    "diverged",
}


def test_pid_tracks_figure8():
    r = simulate(Pid(), "figure8")
    assert len(r) == 300 and r.states.shape == (301, 12) and r.inputs.shape == (300, 4)
    assert r.t[0] == 0.0 and r.t[-1] == pytest.approx(30.0)
    assert r.reference.shape == (301, 12) and r.control_time.shape == (300,)
    assert r.controller == "pid" and r.reference_name == "figure8" and not r.diverged
    np.testing.assert_allclose(r.reference[:, :3], Reference.figure8().position(r.t), atol=1e-14)
    m = r.metrics()
    assert METRIC_NAMES <= set(m)
    assert m["settled"] and m["max_error_after_settling_m"] < 0.05
    assert m["bound_violations"] == 0 and 0.0 <= m["u_min"] <= m["u_max"] <= 100.0
    assert m["peak_error_after_disturbance_m"] is None and m["recovery_time_s"] is None
    np.testing.assert_allclose(
        r.position_errors, np.linalg.norm(r.states[:, :3] - r.reference[:, :3], axis=1)
    )
    assert set(r.info) == {"iterations", "qp_iterations", "fallback", "converged"}


def test_disturbed_run_reports_rejection_metrics():
    r = simulate(Pid(), "figure8", disturbance=Disturbance.seed_step())
    m = r.metrics()
    assert m["peak_error_after_disturbance_m"] is not None
    assert r.wrench.shape == (300, 6)
    assert r.wrench[149, 0] == 0.0 and r.wrench[150, 0] == 5.0
    assert m != simulate(Pid(), "figure8").metrics()


def test_metric_settings():
    r = simulate(Pid(), "spiral", duration=10.0)
    loose = r.metrics(threshold=0.5)
    assert loose["settling_time_s"] <= r.metrics()["settling_time_s"]
    with pytest.raises(quadnmpc.InvalidParameterError, match="threshhold"):
        r.metrics(threshhold=0.5)
    with pytest.raises(quadnmpc.InvalidParameterError):
        r.metrics(threshold=-1.0)


def test_python_callable_equals_pid_bit_for_bit():
    inner = Pid()
    seen = []

    def policy(t, state, reference):
        seen.append(reference)
        assert isinstance(state, np.ndarray) and state.shape == (12,)
        return inner.control(t, state, reference)

    ref = Reference.figure8()
    a = simulate(policy, ref, duration=5.0)
    b = simulate(Pid(), ref, duration=5.0)
    assert a.controller == "policy"
    assert np.array_equal(a.states, b.states) and np.array_equal(a.inputs, b.inputs)
    assert len(seen) == 50 and all(s is ref for s in seen)


def test_pid_is_callable_and_stateful_object_reset_is_called():
    class Hover:
        name = "hover-ff"

        def __init__(self):
            self.resets = 0

        def reset(self):
            self.resets += 1

        def __call__(self, t, state, reference):
            return np.full(4, QuadParams().hover_input)

    h = Hover()
    r = simulate(h, "hover", duration=1.0)
    assert h.resets == 1 and r.controller == "hover-ff"
    np.testing.assert_allclose(r.states, 0.0, atol=1e-12)
    u = Pid()(0.0, np.zeros(12), Reference.hover())
    assert u.shape == (4,)


def test_callable_exception_propagates_unchanged():
    class Boom(Exception):
        pass

    raised = Boom("policy failed at step 3")
    calls = []

    def policy(t, state, reference):
        calls.append(t)
        if len(calls) == 3:
            raise raised
        return np.full(4, 4.905)

    with pytest.raises(Boom) as info:
        simulate(policy, "hover", duration=2.0)
    assert info.value is raised and len(calls) == 3


@pytest.mark.parametrize(
    "ret,err",
    [
        ([1.0, 2.0, 3.0], quadnmpc.ShapeError),
        ([1.0, np.nan, 1.0, 1.0], quadnmpc.NonFiniteError),
        ("four", quadnmpc.ShapeError),
    ],
)
def test_callable_bad_output(ret, err):
    with pytest.raises(err):
        simulate(lambda t, x, r: ret, "hover", duration=1.0)


@pytest.mark.parametrize(
    "kwargs,err",
    [
        ({"task": "circle"}, quadnmpc.InvalidReferenceError),
        ({"task": 42}, quadnmpc.InvalidReferenceError),
        ({"duration": -1.0}, quadnmpc.InvalidParameterError),
        ({"dt": 0.0}, quadnmpc.InvalidParameterError),
        ({"initial_state": np.zeros(3)}, quadnmpc.ShapeError),
        ({"initial_state": np.full(12, np.nan)}, quadnmpc.NonFiniteError),
        ({"metrics": {"bogus": 1.0}}, quadnmpc.InvalidParameterError),
    ],
)
def test_simulate_bad_arguments(kwargs, err):
    args = {"task": "figure8", **kwargs}
    with pytest.raises(err):
        simulate(Pid(), **args)


def test_non_controller_is_rejected():
    with pytest.raises(quadnmpc.ControllerError):
        simulate(3.0, "hover")


def test_pid_gains_and_errors():
    pid = Pid(kp_xy=1.5, attitude_feedforward=False)
    assert pid.gains["kp_xy"] == 1.5 and pid.gains["attitude_feedforward"] is False
    assert pid.name == "pid" and pid.params == QuadParams()
    with pytest.raises(quadnmpc.InvalidParameterError, match="unknown PID gain"):
        Pid(kp=1.0)
    with pytest.raises(quadnmpc.InvalidParameterError):
        Pid(max_tilt=3.0)
    with pytest.raises(quadnmpc.InvalidParameterError):
        Pid(params=QuadParams(), kp_xy="fast")


def test_custom_plant_initial_state_and_dt():
    x0 = np.zeros(12)
    x0[2] = 1.0
    r = simulate(Pid(), "hover", duration=2.0, dt=0.05, initial_state=x0, plant=Plant(substeps=2))
    assert len(r) == 40 and r.dt == 0.05 and r.duration == 2.0
    np.testing.assert_allclose(r.states[:, :3], np.tile([0, 0, 1.0], (41, 1)), atol=1e-9)


def test_measurement_noise_reaches_the_controller_not_the_plant():
    import quadnmpc as q

    seen = []
    pid = q.Pid()

    def policy(t, x, reference):
        seen.append(np.array(x))
        return pid.control(t, x, reference)

    sigma = np.array([0.01] * 3 + [0.01] * 3 + [0.02] * 3 + [0.02] * 3)
    r = q.simulate(policy, "hover", duration=40.0, measurement_noise=sigma, noise_seed=3)
    noise = np.array(seen) - r.states[:-1]
    np.testing.assert_allclose(noise.std(axis=0), sigma, rtol=0.15)
    assert np.abs(noise.mean(axis=0)).max() < 0.25 * sigma.min()
    # Independent across components and periods.
    assert np.abs(np.corrcoef(noise.T) - np.eye(12)).max() < 0.15
    # Same seed, same run; another seed, another run; no noise, the exact state.
    again = q.simulate(q.Pid(), "hover", duration=40.0, measurement_noise=sigma, noise_seed=3)
    clean = q.simulate(q.Pid(), "hover", duration=40.0)
    other = q.simulate(q.Pid(), "hover", duration=40.0, measurement_noise=sigma, noise_seed=4)
    np.testing.assert_array_equal(again.states, r.states)
    assert not np.array_equal(other.states, r.states)
    assert not np.array_equal(clean.states, r.states)
    np.testing.assert_array_equal(
        q.simulate(q.Pid(), "hover", duration=40.0, measurement_noise=0.0).states, clean.states
    )
    # One float is σ for every component.
    scalar = q.simulate(q.Pid(), "hover", duration=5.0, measurement_noise=0.01, noise_seed=3)
    full = q.simulate(q.Pid(), "hover", duration=5.0, measurement_noise=[0.01] * 12, noise_seed=3)
    np.testing.assert_array_equal(scalar.states, full.states)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), [0.01] * 11, [0.01] * 11 + [-1.0]])
def test_bad_measurement_noise_is_a_typed_error(bad):
    import quadnmpc as q

    with pytest.raises((q.InvalidParameterError, q.ShapeError, q.NonFiniteError)):
        q.simulate(q.Pid(), "hover", duration=1.0, measurement_noise=bad)


def test_max_error_from_is_the_largest_error_from_t0_on():
    """One definition of "max error from t0 on" (metrics.rs), checked against NumPy."""
    import quadnmpc as q

    r = q.simulate(q.Pid(), "figure8", duration=6.0)
    e, t = np.asarray(r.position_errors), np.asarray(r.t)
    for t0 in (0.0, 0.05, 3.0, 5.9, 6.0):
        assert r.max_error_from(t0) == e[t >= t0 - 1e-9].max()
    assert r.max_error_from(3.0) < r.max_error_from(0.0)  # the start's 1 m error is excluded
    assert np.isnan(r.max_error_from(6.5))


def _whole_flight(t, e, threshold=0.05, transient=3.0, box=5.0):
    """A NumPy transcription of the whole-flight metrics' definitions (quadnmpc_plant::metrics)."""
    bad = np.flatnonzero(e >= threshold)
    if len(bad) == 0:
        settle = 0
    elif bad[-1] + 1 < len(e):
        settle = bad[-1] + 1
    else:
        settle = None
    if settle is None:
        late = t >= transient
        worst = e[late].max() if late.any() else e.max()
    else:
        worst = e[settle:].max()
    out = np.flatnonzero(e >= box)
    return {
        "final_settling_time_s": None if settle is None else float(t[settle]),
        "settled_at_end": settle is not None,
        "max_error_after_final_settling_m": float(worst),
        "left_box_time_s": float(t[out[0]]) if len(out) else None,
    }


class _GiveUp:
    """The PID until the error passes 0.2 m after 10 s, then zero thrust: it falls after the
    5 N step (which lifts the PID's error to about 0.3 m) and flies the nominal figure-8."""

    def __init__(self):
        self.pid, self.gone = Pid(), False

    def __call__(self, t, x, ref):
        u = self.pid(t, x, ref)
        e = np.linalg.norm(np.asarray(x)[:3] - np.asarray(ref.position(t)))
        self.gone = self.gone or (t > 10.0 and e > 0.2)
        return [0.0] * 4 if self.gone else u


@pytest.mark.parametrize(
    "make,disturbance",
    [(Pid, Disturbance.seed_step), (Pid, Disturbance.none), (_GiveUp, Disturbance.seed_step)],
    ids=["pid-step", "pid", "gives-up"],
)
def test_whole_flight_metrics_match_their_numpy_transcription(make, disturbance):
    r = simulate(make(), "figure8", disturbance=disturbance(), duration=25.0)
    m = r.metrics()
    expect = _whole_flight(np.asarray(r.t), np.asarray(r.position_errors))
    for key, value in expect.items():
        assert m[key] == pytest.approx(value, abs=1e-12) if value is not None else m[key] is None
    if make is _GiveUp:
        # Settled before the step (the window the seed's metric sees), gone after it.
        assert m["settled"] and m["max_error_after_settling_m"] < 0.05
        assert not m["settled_at_end"] and m["left_box_time_s"] > 15.0
        assert m["recovery_time_s"] is None
