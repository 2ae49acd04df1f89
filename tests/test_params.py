import pickle

import numpy as np
import pytest

import quadnmpc
from quadnmpc import QuadParams

SEED = {
    "mass": 2.0,
    "gravity": 9.81,
    "ixx": 1.2,
    "iyy": 1.2,
    "izz": 2.3,
    "arm_length": 0.25,
    "thrust_coeff": 1.0,
    "drag_coeff": 0.2,
}


def test_defaults_are_the_seed_table():
    p = QuadParams()
    assert p.to_dict() == SEED
    assert list(p.to_dict()) == QuadParams.fields == list(SEED)
    for k, v in SEED.items():
        assert getattr(p, k) == v
    assert p.hover_input == pytest.approx(2.0 * 9.81 / 4.0, abs=1e-15)


def test_overrides_replace_and_repr():
    p = QuadParams(mass=1.5, drag_coeff=0)
    assert p.mass == 1.5 and p.drag_coeff == 0.0 and p.ixx == 1.2
    q = p.replace(mass=3)
    assert q.mass == 3.0 and p.mass == 1.5
    assert repr(QuadParams()).startswith("QuadParams(mass=2.0, gravity=9.81")
    assert QuadParams(mass=2.0) == QuadParams() and QuadParams(mass=2.5) != QuadParams()


def test_pickle_roundtrip():
    p = QuadParams(mass=3.25)
    assert pickle.loads(pickle.dumps(p)) == p


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"mass": -1.0}, "mass"),
        ({"mass": 0.0}, "mass"),
        ({"ixx": float("nan")}, "ixx"),
        ({"gravity": -9.81}, "gravity"),
        ({"arm_length": float("inf")}, "arm_length"),
        ({"mas": 1.0}, "unknown parameter `mas`"),
        ({"mass": "heavy"}, "mass"),
    ],
)
def test_invalid_parameters(kwargs, match):
    with pytest.raises(quadnmpc.InvalidParameterError, match=match):
        QuadParams(**kwargs)


def test_exception_hierarchy():
    for cls in (
        quadnmpc.InvalidParameterError,
        quadnmpc.ShapeError,
        quadnmpc.NonFiniteError,
        quadnmpc.InvalidReferenceError,
    ):
        assert issubclass(cls, quadnmpc.QuadnmpcError) and issubclass(cls, ValueError)
    assert issubclass(quadnmpc.ControllerError, quadnmpc.QuadnmpcError)
    assert issubclass(quadnmpc.ControllerError, RuntimeError)
    assert issubclass(quadnmpc.QuadnmpcError, Exception)
    assert quadnmpc.QuadnmpcError.__module__ == "quadnmpc._core"


def test_params_are_immutable():
    p = QuadParams()
    with pytest.raises(AttributeError):
        p.mass = 3.0  # type: ignore[misc]


def test_public_api_is_explicit():
    assert set(quadnmpc.__all__) <= set(dir(quadnmpc))
    for name in ("QuadParams", "Plant", "Reference", "Disturbance", "Pid", "simulate",
                 "dynamics", "dynamics_jacobians", "step_jacobians", "QuadnmpcError"):
        assert name in quadnmpc.__all__
    assert np.isfinite(QuadParams().hover_input)
