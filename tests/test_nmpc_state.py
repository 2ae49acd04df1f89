"""Pickle and deepcopy of ``Nmpc``: configuration and full state, so that a copy solves bit for bit
as the original would on the same subsequent calls."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

import quadnmpc
from quadnmpc import Nmpc, Plant, Reference

T = 0.1
FIELDS = ("u", "x_pred", "u_pred", "cost", "kkt_residual", "disturbance")


def assert_same(a, b) -> None:
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for name in ("status", "iterations", "qp_iterations", "fallback"):
        assert getattr(a, name) == getattr(b, name), name


def closed_loop(n: Nmpc, steps: int, x: np.ndarray, k0: int, ref=None) -> np.ndarray:
    plant = Plant()
    for k in range(k0, k0 + steps):
        u = n.solve(x, k * T, ref).u
        x = plant.step(x, u, T)
    return x


def compare_after_history(make, ref, copier, before: int = 15, after: int = 10) -> None:
    a = make()
    x = closed_loop(a, before, np.zeros(12), 0, ref)
    b = copier(a)
    assert b is not a and b.settings == a.settings and b.name == a.name
    np.testing.assert_array_equal(a.disturbance_estimate, b.disturbance_estimate)
    plant = Plant()
    for k in range(before, before + after):
        ra, rb = a.solve(x, k * T, ref), b.solve(x, k * T, ref)
        assert_same(ra, rb)
        x = plant.step(x, ra.u, T)


def via_pickle(n: Nmpc) -> Nmpc:
    return pickle.loads(pickle.dumps(n))


COPIERS = {"pickle": via_pickle, "deepcopy": copy.deepcopy}


@pytest.mark.parametrize("copier", COPIERS.values(), ids=COPIERS.keys())
@pytest.mark.parametrize(
    "make,ref",
    [
        # Exact Hessian from warm starts (Hessian memory and multipliers carry over).
        (lambda: Nmpc("paper"), Reference.figure8()),
        # Offset-free estimator state, flat references.
        (lambda: Nmpc("tuned"), Reference.spiral()),
        # Saturated rotors: the shortcut's working set carries over; rate limits read the last
        # applied input.
        (
            lambda: Nmpc("tuned", u_max=[15.0] * 4, soft={"input_rate_max": 80.0}),
            Reference.figure8(),
        ),
        (lambda: Nmpc("paper", mode="rti"), Reference.spiral()),
    ],
    ids=["paper", "tuned", "bounds-rate", "paper-rti"],
)
def test_copy_solves_bit_for_bit(make, ref, copier):
    compare_after_history(make, ref, copier)


def test_copy_is_independent_and_keeps_the_default_reference():
    ref = Reference.from_samples([0.0, 1.0, 2.0, 3.0], [[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 2]])
    a = Nmpc("tuned", reference=ref)
    x = closed_loop(a, 5, np.zeros(12), 0)
    b = via_pickle(a)
    # The default reference was restored: solves without a reference agree.
    assert_same(a.solve(x, 0.5), b.solve(x, 0.5))
    # Independent: resetting one leaves the other's warm start alone.
    c = copy.deepcopy(a)
    c.reset()
    assert_same(a.solve(x, 0.6), b.solve(x, 0.6))
    fresh = Nmpc("tuned", reference=ref).solve(x, 0.6)
    assert_same(c.solve(x, 0.6), fresh)


def test_copy_after_a_fallback():
    a = Nmpc("tuned")
    ref = Reference.figure8()
    x = closed_loop(a, 5, np.zeros(12), 0, ref)
    bad = a.solve(np.full(12, np.nan), 0.5, ref)
    assert bad.fallback and np.isnan(bad.cost)
    b = via_pickle(a)
    assert_same(a.solve(x, 0.6, ref), b.solve(x, 0.6, ref))


def test_bad_state_is_a_typed_error():
    n = Nmpc("paper")
    with pytest.raises(quadnmpc.InvalidParameterError):
        n.__setstate__(b"not a state")
    with pytest.raises(quadnmpc.InvalidParameterError):
        n.__setstate__("text")  # type: ignore[arg-type]
    # A failed restore leaves the controller as it was.
    assert n.name == "nmpc-paper"
    assert not n.solve(np.zeros(12), 0.0, "figure8").fallback
