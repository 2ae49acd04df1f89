"""The bindings against the independent NumPy transcription of the seed's equations.

The transcription, :mod:`oracles.numpy_model`, is written from the paper
(shared/seed/nmpc-quadcopter-paper.md), not from the Rust code: thrust and moments, the six
second-order equations (z up, gravity along -z), plus the external wrench added to the right-hand
side; RK4 and Euler with substeps under a zero-order hold.
"""

import numpy as np
import pytest

import quadnmpc
from oracles.numpy_model import SEED_PARAMS, euler, rhs, rk4
from quadnmpc import QuadParams


def random_case(rng):
    X = rng.normal(size=12) * np.array([3, 3, 3, 0.6, 0.6, 3, 2, 2, 2, 1, 1, 1])
    U = rng.uniform(0.0, 30.0, size=4)
    F = rng.normal(scale=5.0, size=3)
    return X, U, F


def random_params(rng):
    return {k: v * rng.uniform(0.5, 1.5) for k, v in SEED_PARAMS.items()}


def test_dynamics_matches_transcription_on_random_states():
    rng = np.random.default_rng(1)
    for _ in range(200):
        X, U, F = random_case(rng)
        got = quadnmpc.dynamics(X, U, force=F)
        np.testing.assert_allclose(got, rhs(X, U, force=F), rtol=1e-12, atol=1e-12)


def test_dynamics_with_random_params_and_wrench():
    rng = np.random.default_rng(2)
    for _ in range(100):
        X, U, F = random_case(rng)
        T = rng.normal(size=3)
        p = random_params(rng)
        got = quadnmpc.dynamics(X, U, QuadParams(**p), np.concatenate([F, T]))
        np.testing.assert_allclose(got, rhs(X, U, p, force=F, torque=T), rtol=1e-12, atol=1e-12)


def test_transcription_batches_rows_and_takes_the_seed_defaults():
    rng = np.random.default_rng(7)
    X = rng.normal(size=(9, 12))
    U = rng.uniform(0.0, 30.0, size=(9, 4))
    F, T = rng.normal(size=(9, 3)), rng.normal(size=(9, 3))
    for f in (lambda x, u, force, torque: rhs(x, u, force=force, torque=torque),
              lambda x, u, force, torque: rk4(x, u, 0.1, 3, force=force, torque=torque),
              lambda x, u, force, torque: euler(x, u, 0.1, 2, force=force, torque=torque)):
        batch = f(X, U, F, T)
        assert batch.shape == (9, 12)
        rows = np.stack([f(X[i], U[i], F[i], T[i]) for i in range(9)])
        assert np.array_equal(batch, rows)
    assert np.array_equal(rhs(X, U, {"mass": 2.0}), rhs(X, U))
    assert SEED_PARAMS == QuadParams().to_dict()
    with pytest.raises(KeyError, match="masss"):
        rhs(X, U, {"masss": 1.0})


def test_hover_is_an_equilibrium():
    p = QuadParams()
    xdot = quadnmpc.dynamics(np.zeros(12), np.full(4, p.hover_input))
    np.testing.assert_allclose(xdot, 0.0, atol=1e-14)


def test_dynamics_accepts_lists_and_returns_fresh_float_array():
    out = quadnmpc.dynamics([0.0] * 12, [1, 2, 3, 4])
    assert isinstance(out, np.ndarray) and out.dtype == np.float64 and out.shape == (12,)


@pytest.mark.parametrize("substeps", [1, 4, 7])
def test_plant_step_matches_transcribed_rk4(substeps):
    rng = np.random.default_rng(3 + substeps)
    p = random_params(rng)
    plant = quadnmpc.Plant(QuadParams(**p), substeps=substeps)
    for _ in range(50):
        X, U, F = random_case(rng)
        got = plant.step(X, U, 0.1, force=F)
        np.testing.assert_allclose(got, rk4(X, U, 0.1, substeps, p, force=F), rtol=1e-12,
                                   atol=1e-12)


def test_euler_plant_matches_transcribed_euler():
    rng = np.random.default_rng(4)
    plant = quadnmpc.Plant(substeps=1, integrator="euler")
    for _ in range(20):
        X, U, _ = random_case(rng)
        np.testing.assert_allclose(plant.step(X, U, 0.1), euler(X, U, 0.1), rtol=1e-12,
                                   atol=1e-12)


def fd_jacobian(f, z, eps=1e-6):
    cols = []
    for i in range(len(z)):
        dz = np.zeros_like(z)
        dz[i] = eps
        cols.append((f(z + dz) - f(z - dz)) / (2 * eps))
    return np.stack(cols, axis=1)


def test_dynamics_jacobians_vs_finite_differences():
    rng = np.random.default_rng(5)
    for _ in range(20):
        X, U, _ = random_case(rng)
        A, B = quadnmpc.dynamics_jacobians(X, U)
        assert A.shape == (12, 12) and B.shape == (12, 4)
        np.testing.assert_allclose(A, fd_jacobian(lambda x, U=U: rhs(x, U), X), atol=1e-6)
        np.testing.assert_allclose(B, fd_jacobian(lambda u, X=X: rhs(X, u), U), atol=1e-6)


@pytest.mark.parametrize("method,substeps", [("euler", 1), ("rk4", 1), ("rk4", 3)])
def test_step_jacobians_vs_finite_differences(method, substeps):
    rng = np.random.default_rng(6)
    dt = 0.1

    def step(x, u):
        if method == "euler":
            return euler(x, u, dt)
        return rk4(x, u, dt, substeps)

    for _ in range(10):
        X, U, _ = random_case(rng)
        xn, A, B = quadnmpc.step_jacobians(X, U, dt, method=method, substeps=substeps)
        np.testing.assert_allclose(xn, step(X, U), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(A, fd_jacobian(lambda x, U=U: step(x, U), X), atol=1e-6)
        np.testing.assert_allclose(B, fd_jacobian(lambda u, X=X: step(X, u), U), atol=1e-6)


def test_step_jacobians_rejects_bad_method_and_dt():
    with pytest.raises(quadnmpc.InvalidParameterError, match="method"):
        quadnmpc.step_jacobians(np.zeros(12), np.zeros(4), 0.1, method="rk45")
    with pytest.raises(quadnmpc.InvalidParameterError, match="dt"):
        quadnmpc.step_jacobians(np.zeros(12), np.zeros(4), -0.1)
    with pytest.raises(quadnmpc.InvalidParameterError, match="substeps"):
        quadnmpc.step_jacobians(np.zeros(12), np.zeros(4), 0.1, substeps=0)


@pytest.mark.parametrize(
    "state,u,err",
    [
        (np.zeros(11), np.zeros(4), quadnmpc.ShapeError),
        (np.zeros((1, 12)), np.zeros(4), quadnmpc.ShapeError),
        (np.zeros(12), np.zeros(5), quadnmpc.ShapeError),
        (np.full(12, np.nan), np.zeros(4), quadnmpc.NonFiniteError),
        (np.zeros(12), [0, np.inf, 0, 0], quadnmpc.NonFiniteError),
        ("not an array", np.zeros(4), quadnmpc.ShapeError),
    ],
)
def test_dynamics_bad_input_raises_typed_errors(state, u, err):
    with pytest.raises(err):
        quadnmpc.dynamics(state, u)
    assert issubclass(err, quadnmpc.QuadnmpcError) and issubclass(err, ValueError)


def test_dynamics_bad_force_shape():
    with pytest.raises(quadnmpc.ShapeError, match="force"):
        quadnmpc.dynamics(np.zeros(12), np.zeros(4), force=np.zeros(4))
