import numpy as np
import pytest

import quadnmpc
from oracles.numpy_model import figure8, spiral, thrust_direction
from quadnmpc import Reference

T = np.linspace(-3.0, 40.0, 97)


def test_spiral_matches_the_seed_formulas():
    r = Reference.spiral()
    p, v = spiral(T)
    np.testing.assert_allclose(r.position(T), p, atol=1e-14)
    np.testing.assert_allclose(r.velocity(T), v, atol=1e-14)
    s, c = np.sin(T), np.cos(T)  # the acceleration, which the transcription does not carry
    np.testing.assert_allclose(r.acceleration(T), np.stack([-s, -c, 0 * T], 1), atol=1e-14)
    np.testing.assert_array_equal(r.yaw(T), np.zeros_like(T))
    assert r.name == "spiral" and repr(r) == "Reference.spiral()"


def test_figure8_matches_the_seed_formulas():
    r = Reference.figure8()
    p, v = figure8(T)
    np.testing.assert_allclose(r.position(T), p, atol=1e-14)
    np.testing.assert_allclose(r.velocity(T), v, atol=1e-14)
    s, c = np.sin(T), np.cos(T)  # the acceleration, which the transcription does not carry
    np.testing.assert_allclose(r.acceleration(T), np.stack([-s, -4 * s * c, 0 * T], 1),
                               atol=1e-14)


def test_scalar_and_vector_evaluation_agree():
    r = Reference.figure8()
    many = r.position(T)
    assert many.shape == (len(T), 3)
    for i in (0, 10, 50):
        np.testing.assert_array_equal(r.position(float(T[i])), many[i])
    assert r.position(1.0).shape == (3,)
    assert isinstance(r.yaw(1.0), float)
    assert r.state(T).shape == (len(T), 12)
    assert r.position(np.float64(0.5)).shape == (3,)
    assert r.position([0.1, 0.2]).shape == (2, 3)


def test_zero_attitude_state():
    r = Reference.spiral()
    x = r.state(2.0)
    np.testing.assert_array_equal(x[0:3], r.position(2.0))
    np.testing.assert_array_equal(x[6:9], r.velocity(2.0))
    np.testing.assert_array_equal(x[3:6], 0.0)
    np.testing.assert_array_equal(x[9:12], 0.0)


def test_flat_attitude_points_thrust_along_required_acceleration():
    r = Reference.figure8()
    g = quadnmpc.QuadParams().gravity
    for t in np.linspace(0.0, 6.0, 13):
        x = r.state(t, attitude="flat")
        d = np.array(thrust_direction(*x[3:6]))
        need = r.acceleration(t) + np.array([0, 0, g])
        np.testing.assert_allclose(np.cross(d, need), 0.0, atol=1e-12)
        assert d @ need > 0
    with pytest.raises(quadnmpc.InvalidParameterError, match="attitude"):
        r.state(0.0, attitude="upside-down")


def test_hover():
    r = Reference.hover()
    np.testing.assert_array_equal(r.position(5.0), [0, 0, 1])
    r = Reference.hover(position=(1, 2, 3), yaw=0.5)
    np.testing.assert_array_equal(r.position(T)[-1], [1, 2, 3])
    np.testing.assert_array_equal(r.velocity(1.0), 0.0)
    assert r.yaw(3.0) == 0.5 and r.state(1.0)[5] == 0.5
    with pytest.raises(quadnmpc.ShapeError):
        Reference.hover(position=(1, 2))
    with pytest.raises(quadnmpc.NonFiniteError):
        Reference.hover(yaw=float("nan"))


def test_by_name():
    assert Reference.by_name("figure8").name == "figure8"
    assert Reference.by_name("spiral").name == "spiral"
    with pytest.raises(quadnmpc.InvalidReferenceError, match="circle"):
        Reference.by_name("circle")


def test_from_samples_reproduces_linear_motion_and_knots():
    times = np.array([0.0, 1.0, 2.5, 4.0])
    v = np.array([0.5, -1.0, 2.0])
    pos = np.array([1.0, 2.0, 3.0]) + times[:, None] * v
    r = Reference.from_samples(times, pos, yaw=[0.0, 0.1, 0.2, 0.4])
    tt = np.linspace(0.05, 3.95, 11)
    np.testing.assert_allclose(r.position(tt), np.array([1.0, 2.0, 3.0]) + tt[:, None] * v,
                               atol=1e-12)
    np.testing.assert_allclose(r.velocity(tt), np.broadcast_to(v, (len(tt), 3)), atol=1e-12)
    np.testing.assert_allclose(r.acceleration(tt), 0.0, atol=1e-12)
    assert r.yaw(1.75) == pytest.approx(0.15, abs=1e-12)
    # Held constant outside the sampled span.
    np.testing.assert_array_equal(r.position(-1.0), pos[0])
    np.testing.assert_array_equal(r.position(10.0), pos[-1])
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(6, 3))
    times = np.cumsum(rng.uniform(0.5, 1.5, size=6))
    r = Reference.from_samples(times, pos)
    np.testing.assert_allclose(r.position(times[1:-1]), pos[1:-1], atol=1e-12)
    assert r.name == "samples"


@pytest.mark.parametrize(
    "times,positions,err",
    [
        ([0.0], [[0, 0, 0]], quadnmpc.InvalidReferenceError),
        ([0.0, 0.0], [[0, 0, 0], [1, 1, 1]], quadnmpc.InvalidReferenceError),
        ([1.0, 0.0], [[0, 0, 0], [1, 1, 1]], quadnmpc.InvalidReferenceError),
        ([0.0, 1.0], [[0, 0, np.nan], [1, 1, 1]], quadnmpc.InvalidReferenceError),
        ([0.0, 1.0], [[0, 0, 0]], quadnmpc.ShapeError),
        ([0.0, 1.0], [[0, 0], [1, 1]], quadnmpc.ShapeError),
    ],
)
def test_from_samples_errors(times, positions, err):
    with pytest.raises(err):
        Reference.from_samples(times, positions)


def test_bad_times():
    r = Reference.spiral()
    with pytest.raises(quadnmpc.NonFiniteError):
        r.position(float("nan"))
    with pytest.raises(quadnmpc.NonFiniteError):
        r.position([0.0, np.inf])
    with pytest.raises(quadnmpc.ShapeError):
        r.position(np.zeros((2, 2)))
