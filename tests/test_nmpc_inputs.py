"""NMPC inputs and outputs from Python: NumPy scalars as settings, typed errors, bounded solves,
the status names of the stub's ``Literal`` types, and the batch's own fallback flags."""

from __future__ import annotations

import typing

import numpy as np
import pytest

import quadnmpc
from quadnmpc import Nmpc, Reference


def stub_literal(name: str) -> tuple[str, ...]:
    """The values of a ``Literal`` alias of ``_core.pyi`` (parsed from the stub's text)."""
    import ast
    from pathlib import Path

    tree = ast.parse((Path(quadnmpc.__file__).parent / "_core.pyi").read_text())
    for node in tree.body:
        if isinstance(node, ast.AnnAssign) and getattr(node.target, "id", None) == name:
            sub = node.value
            assert isinstance(sub, ast.Subscript)
            elts = sub.slice.elts if isinstance(sub.slice, ast.Tuple) else [sub.slice]
            return tuple(typing.cast(ast.Constant, e).value for e in elts)
    raise AssertionError(f"{name} not in the stub")


def test_numpy_scalars_and_0d_arrays_are_their_python_values():
    plain = Nmpc(
        "tuned",
        horizon=12,
        dt=0.05,
        line_search=False,
        q_diag=[1.0] * 12,
        qp={"max_iter": 30},
        estimator={"gain": 0.5},
    ).settings
    numpy = Nmpc(
        "tuned",
        horizon=np.array(12),
        dt=np.float64(0.05),
        line_search=np.bool_(False),
        q_diag=np.ones(12, dtype=np.float32),
        qp={"max_iter": np.int32(30)},
        estimator={"gain": np.array(0.5)},
    ).settings
    assert numpy == plain
    assert Nmpc(horizon=np.int64(5)).horizon == 5
    assert Nmpc(mode=np.str_("rti")).name == "nmpc-paper-rti"


@pytest.mark.parametrize(
    "kwargs",
    [
        {"qp": {1: 2}},
        {"horizon": np.array([5, 6])},
        {"horizon": np.array(5.5)},
        {"dt": np.array("x")},
        {"q_diag": np.zeros((2, 2))},
        {"line_search": object()},
        {"max_sqp_iterations": 1001},
        {"qp": {"max_iter": 5000}},
        {"tol_kkt": 1e-15},
        {"qp": {"tol_feas": 0.0}},
    ],
)
def test_bad_settings_are_typed_errors(kwargs):
    with pytest.raises(quadnmpc.InvalidParameterError):
        Nmpc("paper", **kwargs)


def test_status_names_are_the_stubs_literals():
    statuses = stub_literal("_NmpcStatus")
    assert "insufficient_decrease" in statuses and "interrupted" in statuses
    assert stub_literal("_NmpcPreset") == ("paper", "tuned")
    assert stub_literal("_NmpcMode") == ("full", "rti")
    for mode in stub_literal("_NmpcMode"):
        assert Nmpc(mode=mode).settings["mode"] == mode
    names = stub_literal("_NmpcName")
    assert Nmpc("paper").name in names and Nmpc("tuned", mode="rti").name in names
    assert Nmpc("paper", horizon=10).name in names
    for kwargs in ({}, {"qp": {"max_iter": 1, "unconstrained_shortcut": False}}):
        r = Nmpc("paper", **kwargs).solve(np.zeros(12), 0.0, "spiral")
        assert r.status in statuses


def test_insufficient_decrease_is_reported():
    """1 m off the reference from hover, the full step increases the l1 merit; with min_step = 1
    the line search cannot backtrack and the solve (one iteration) ends on that step."""
    x = np.zeros(12)
    x[2] = 1.0
    ref = Reference.hover([1.0, 0.0, 1.0])
    r = Nmpc("paper", min_step=1.0, max_sqp_iterations=1).solve(x, 0.0, ref)
    assert r.status == "insufficient_decrease" and not r.fallback and r.iterations == 1
    full = Nmpc("paper", line_search=False, max_sqp_iterations=1).solve(x, 0.0, ref)
    np.testing.assert_array_equal(r.u_pred, full.u_pred)
    assert full.status == "max_iterations"
    backtracked = Nmpc("paper", max_sqp_iterations=1).solve(x, 0.0, ref)
    assert backtracked.status == "max_iterations"


@pytest.mark.parametrize("fail_at", [0, 1])
def test_batch_fallback_is_the_solvers_own_flag(fail_at):
    """A QP failure on the first SQP iteration is a fallback; on a later one the solve keeps its
    iterate. Both report status "qp_failure": the batch must carry the solver's flag."""
    ref = Reference.figure8()
    states = np.zeros((3, 12))
    states[:, 2] = [0.5, 1.0, 1.5]
    n = Nmpc("paper", qp={"fail_at_iteration": fail_at})
    singles = [Nmpc("paper", qp={"fail_at_iteration": fail_at}).solve(x, 0.0, ref) for x in states]
    batch = n.solve_batch(states, 0.0, ref)
    assert [s.status for s in singles] == ["qp_failure"] * 3 == batch.status
    np.testing.assert_array_equal(batch.fallback, [s.fallback for s in singles])
    assert batch.fallback.tolist() == [fail_at == 0] * 3
    np.testing.assert_array_equal(batch.u, [s.u for s in singles])
    if fail_at == 1:
        assert all(s.iterations == 1 and np.isfinite(s.cost) for s in singles)
