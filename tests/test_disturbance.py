import numpy as np
import pytest

import quadnmpc
from quadnmpc import Disturbance


def test_none():
    d = Disturbance.none()
    assert d.is_none() and d.onset is None
    np.testing.assert_array_equal(d.wrench_at(100.0), np.zeros(6))


def test_seed_step():
    d = Disturbance.seed_step()
    assert d.onset == 15.0
    np.testing.assert_array_equal(d.wrench_at(14.99), np.zeros(6))
    np.testing.assert_array_equal(d.wrench_at(15.0), [5, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(d.force_at(29.0), [5, 0, 0])
    w = d.wrench_at(np.array([0.0, 15.0, 20.0]))
    assert w.shape == (3, 6) and w[0, 0] == 0 and w[2, 0] == 5
    d = Disturbance.seed_step(axis=(0, 3, 4), amplitude=10.0, t_start=2.0)
    np.testing.assert_allclose(d.force_at(2.0), [0, 6, 8], atol=1e-12)


def test_constant_and_piecewise():
    d = Disturbance.constant([1, 2, 3], torque=[0.1, 0.2, 0.3])
    np.testing.assert_array_equal(d.wrench_at(-5.0), [1, 2, 3, 0.1, 0.2, 0.3])
    d = Disturbance.piecewise([(1.0, [1, 0, 0]), (2.0, [0, 0, 0, 0, 0, 1]), (3.0, [0, 0, 0])])
    np.testing.assert_array_equal(d.wrench_at(0.5), np.zeros(6))
    np.testing.assert_array_equal(d.wrench_at(1.5), [1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(d.wrench_at(2.5), [0, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(d.wrench_at(9.0), np.zeros(6))
    assert d.onset == 1.0 and len(d.segments) == 3


@pytest.mark.parametrize(
    "call,err",
    [
        (lambda: Disturbance.seed_step(axis=(0, 0, 0)), quadnmpc.InvalidParameterError),
        (lambda: Disturbance.seed_step(amplitude=float("nan")), quadnmpc.InvalidParameterError),
        (lambda: Disturbance.seed_step(t_start=float("inf")), quadnmpc.NonFiniteError),
        (lambda: Disturbance.constant([1, 2]), quadnmpc.ShapeError),
        (lambda: Disturbance.constant([1, 2, np.nan]), quadnmpc.NonFiniteError),
        (lambda: Disturbance.piecewise([]), quadnmpc.InvalidParameterError),
        (lambda: Disturbance.piecewise([(2.0, [1, 0, 0]), (1.0, [0, 0, 0])]),
         quadnmpc.InvalidParameterError),
        (lambda: Disturbance.piecewise([(1.0, [1, 0])]), quadnmpc.ShapeError),
    ],
)
def test_errors(call, err):
    with pytest.raises(err):
        call()
