import numpy as np
import pytest

import quadnmpc
from oracles.numpy_model import euler, rk4
from quadnmpc import Plant, QuadParams


def batch(n, seed=0):
    rng = np.random.default_rng(seed)
    states = rng.normal(scale=0.3, size=(n, 12))
    u = QuadParams().hover_input + rng.normal(scale=0.5, size=(n, 4))
    force = rng.normal(scale=2.0, size=(n, 3))
    return states, u, force


def test_defaults():
    p = Plant()
    assert p.substeps == quadnmpc._core.DEFAULT_SUBSTEPS >= 1
    assert p.integrator == "rk4" and p.params == QuadParams()
    assert f"substeps={p.substeps}" in repr(p)


@pytest.mark.parametrize("n", [1, 3, 64, 700])
def test_batch_equals_single_bit_for_bit(n):
    plant = Plant()
    states, u, force = batch(n)
    out = plant.step(states, u, 0.1, force)
    assert out.shape == (n, 12) and out is not states
    singles = np.stack([plant.step(states[i], u[i], 0.1, force[i]) for i in range(n)])
    assert np.array_equal(out, singles)
    out_nf = plant.step(states, u, 0.1)
    assert np.array_equal(out_nf[0], plant.step(states[0], u[0], 0.1))


@pytest.mark.parametrize("integrator,substeps", [("rk4", 8), ("rk4", 1), ("euler", 3)])
def test_batch_matches_the_numpy_transcription(integrator, substeps):
    plant = Plant(substeps=substeps, integrator=integrator)
    states, u, force = batch(37, seed=3)
    method = rk4 if integrator == "rk4" else euler
    expected = method(states, u, 0.1, substeps, force=force)
    np.testing.assert_allclose(plant.step(states, u, 0.1, force), expected, rtol=1e-12,
                               atol=1e-12)


def test_parallel_batches_equal_serial_bit_for_bit():
    states, u, force = batch(1500, seed=1)
    serial = Plant(parallel_threshold=10**9).step(states, u, 0.05, force)
    parallel = Plant(parallel_threshold=1).step(states, u, 0.05, force)
    assert np.array_equal(serial, parallel)


def test_step_does_not_modify_its_input():
    states, u, _ = batch(5)
    before = states.copy()
    Plant().step(states, u, 0.1)
    assert np.array_equal(states, before)


def test_step_inplace_writes_into_the_given_array():
    plant = Plant()
    states, u, force = batch(100, seed=2)
    expected = plant.step(states, u, 0.1, force)
    buf = states.copy()
    ptr = buf.__array_interface__["data"][0]
    assert plant.step_inplace(buf, u, 0.1, force) is None
    assert buf.__array_interface__["data"][0] == ptr
    assert np.array_equal(buf, expected)
    # A view into a larger contiguous buffer is written through.
    big = np.zeros((4, 12))
    view = big[1:3]
    plant.step_inplace(view, u[:2], 0.1)
    assert np.array_equal(big[1:3], plant.step(np.zeros((2, 12)), u[:2], 0.1))
    assert not big[0].any() and not big[3].any()


def test_step_inplace_single_state():
    plant = Plant()
    x = np.zeros(12)
    u = np.full(4, QuadParams().hover_input + 1.0)
    expected = plant.step(x, u, 0.1)
    plant.step_inplace(x, u, 0.1)
    assert np.array_equal(x, expected)


@pytest.mark.parametrize(
    "make,match",
    [
        (lambda s: s[:, ::2], "C-contiguous|shape"),
        (lambda s: np.asfortranarray(s), "C-contiguous"),
        (lambda s: s.astype(np.float32), "float64"),
        (lambda s: s.astype(np.int64), "float64"),
        (lambda s: s.tolist(), "ndarray"),
    ],
)
def test_step_inplace_rejects_bad_buffers(make, match):
    states, u, _ = batch(3)
    bad = make(states.copy())
    with pytest.raises(quadnmpc.ShapeError, match=match):
        Plant().step_inplace(bad, u, 0.1)


def test_step_inplace_rejects_read_only_array():
    states, u, _ = batch(3)
    states.flags.writeable = False
    before = states.copy()
    with pytest.raises(quadnmpc.ShapeError, match="writeable"):
        Plant().step_inplace(states, u, 0.1)
    assert np.array_equal(states, before)


@pytest.mark.parametrize(
    "mutate,err",
    [
        (lambda s, u, f: (s, u[:2], f), quadnmpc.ShapeError),
        (lambda s, u, f: (s, u[:, :3], f), quadnmpc.ShapeError),
        (lambda s, u, f: (s, u, f[:, :2]), quadnmpc.ShapeError),
        (lambda s, u, f: (s, np.where(np.eye(3, 4) > 0, np.nan, u), f), quadnmpc.NonFiniteError),
        (lambda s, u, f: (s, u, np.full_like(f, np.inf)), quadnmpc.NonFiniteError),
        (lambda s, u, f: (np.where(np.eye(3, 12) > 0, np.nan, s), u, f), quadnmpc.NonFiniteError),
    ],
)
def test_bad_input_raises_and_leaves_state_unchanged(mutate, err):
    states, u, force = batch(3)
    s, u2, f2 = mutate(states.copy(), u, force)
    s = np.ascontiguousarray(s)
    before = s.copy()
    with pytest.raises(err):
        Plant().step_inplace(s, u2, 0.1, f2)
    assert np.array_equal(s, before, equal_nan=True)
    with pytest.raises(err):
        Plant().step(s, u2, 0.1, f2)


@pytest.mark.parametrize(
    "dt,err",
    [
        (0.0, quadnmpc.InvalidParameterError),
        (-0.1, quadnmpc.InvalidParameterError),
        (float("nan"), quadnmpc.NonFiniteError),
        (float("inf"), quadnmpc.NonFiniteError),
    ],
)
def test_bad_dt(dt, err):
    states, u, _ = batch(2)
    before = states.copy()
    with pytest.raises(err):
        Plant().step_inplace(states, u, dt)
    assert np.array_equal(states, before)


def test_bad_state_shapes():
    with pytest.raises(quadnmpc.ShapeError, match="state"):
        Plant().step(np.zeros((2, 11)), np.zeros((2, 4)), 0.1)
    with pytest.raises(quadnmpc.ShapeError, match="state"):
        Plant().step(np.zeros((2, 3, 12)), np.zeros((2, 4)), 0.1)
    with pytest.raises(quadnmpc.ShapeError, match="u"):
        Plant().step(np.zeros(12), np.zeros((1, 4)), 0.1)


@pytest.mark.parametrize(
    "kwargs", [{"substeps": 0}, {"substeps": -3}, {"integrator": "rk45"},
               {"parallel_threshold": -1}]
)
def test_bad_plant_settings(kwargs):
    with pytest.raises(quadnmpc.InvalidParameterError):
        Plant(**kwargs)


def test_empty_batch():
    out = Plant().step(np.zeros((0, 12)), np.zeros((0, 4)), 0.1)
    assert out.shape == (0, 12)


def test_non_contiguous_inputs_are_accepted_by_step():
    states, u, _ = batch(4)
    wide = np.zeros((4, 8))
    wide[:, ::2] = u
    assert np.array_equal(Plant().step(states, wide[:, ::2], 0.1), Plant().step(states, u, 0.1))
    assert np.array_equal(
        Plant().step(np.asfortranarray(states), u, 0.1), Plant().step(states, u, 0.1)
    )


def test_bench_helper_runs_the_rust_kernel():
    states, u, _ = batch(16)
    assert quadnmpc._core._bench_step_batch(16, 3) >= 0.0
    assert quadnmpc._core._bench_step_batch(16, 2, states=states, u=u, plant=Plant()) >= 0.0
    with pytest.raises(quadnmpc.ShapeError):
        quadnmpc._core._bench_step_batch(16, 1, states=states[:3])
