"""``Nmpc.label_trajectory`` / ``label_trajectories``: states along rollouts labelled with warm
starts give the cold solves' labels to the solver's tolerance, in fewer SQP iterations."""

from __future__ import annotations

import numpy as np
import pytest

import quadnmpc as q

#: Labels compared at a tolerance tighter than the preset's 1e-5 (where the cold and the warm
#: solve may stop on either side of the optimum by a few 1e-4 relative).
TIGHT = {"tol_kkt": 1e-6, "max_sqp_iterations": 20}


@pytest.fixture(scope="module")
def rollouts():
    """Three 20 s trajectories on the figure-8: tuned NMPC, PID, and the PID from an offset."""
    trajs = []
    for ctrl, x0 in ((q.Nmpc("tuned"), None), (q.Pid(), None), (q.Pid(), [0.3, -0.2, 0.5])):
        kw = {} if x0 is None else {"initial_state": np.r_[x0, np.zeros(9)]}
        r = q.simulate(ctrl, "figure8", duration=20.0, **kw)
        trajs.append((r.states[:-1], r.t[:-1]))
    return trajs


def relative_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a - b).max(axis=1) / np.abs(b).max(axis=1)


@pytest.mark.parametrize("preset", ["tuned", "paper"])
def test_warm_labels_equal_cold_labels_to_the_tolerance(rollouts, preset):
    nmpc = q.Nmpc(preset, **TIGHT)
    for states, t in rollouts:
        warm = nmpc.label_trajectory(states, t, "figure8")
        cold = nmpc.solve_batch(states, t, "figure8")
        both = np.array([w == c == "converged" for w, c in zip(warm.status, cold.status,
                                                               strict=True)])  # fmt: skip
        assert both.mean() > 0.95
        assert relative_gap(warm.u, cold.u)[both].max() <= 1e-4
        # The warm start is used: fewer SQP iterations than from cold.
        assert warm.iterations.mean() < 0.75 * cold.iterations.mean()
        assert np.isfinite(warm.u).all() and not warm.fallback.any()


def test_the_estimator_does_not_leak_between_states(rollouts):
    """The tuned preset's disturbance observer is on: a trajectory flown under a 5 N push would
    make it estimate a force, which cold labels do not have."""
    r = q.simulate(q.Nmpc("tuned"), "figure8", duration=20.0,
                   disturbance=q.Disturbance.seed_step(t_start=5.0))  # fmt: skip
    states, t = r.states[:-1], r.t[:-1]
    nmpc = q.Nmpc("tuned", **TIGHT)
    warm = nmpc.label_trajectory(states, t, "figure8")
    cold = nmpc.solve_batch(states, t, "figure8")
    both = np.array([w == c == "converged" for w, c in zip(warm.status, cold.status,
                                                           strict=True)])  # fmt: skip
    assert relative_gap(warm.u, cold.u)[both].max() <= 1e-4


def test_many_trajectories_in_parallel_equal_one_by_one(rollouts):
    nmpc = q.Nmpc("tuned")
    states = np.concatenate([s for s, _ in rollouts])
    t = np.concatenate([t for _, t in rollouts])
    lengths = [len(s) for s, _ in rollouts]
    many = nmpc.label_trajectories(states, t, lengths, "figure8")
    one = [nmpc.label_trajectory(s, tt, "figure8") for s, tt in rollouts]
    np.testing.assert_array_equal(many.u, np.concatenate([o.u for o in one]))
    np.testing.assert_array_equal(many.iterations, np.concatenate([o.iterations for o in one]))
    assert list(many.status) == [s for o in one for s in o.status]
    # One trajectory of all rows: each start (time going back to 0) starts cold.
    whole = nmpc.label_trajectory(states, t, "figure8")
    np.testing.assert_array_equal(whole.u, many.u)


def test_bad_lengths_and_shapes_raise(rollouts):
    nmpc = q.Nmpc("tuned")
    states, t = rollouts[0]
    with pytest.raises(q.ShapeError, match="sum to"):
        nmpc.label_trajectories(states, t, [len(t) - 1], "figure8")
    for bad in ([-1, len(t) + 1], [0.5, len(t) - 0.5]):
        with pytest.raises(q.InvalidParameterError, match="non-negative integers"):
            nmpc.label_trajectories(states, t, bad, "figure8")
    with pytest.raises(q.ShapeError):
        nmpc.label_trajectory(states[:, :11], t, "figure8")
    with pytest.raises(q.ShapeError):
        nmpc.label_trajectory(states, t[:-1], "figure8")
    # Empty trajectories are allowed (a zero length) and label nothing.
    out = nmpc.label_trajectories(states, t, [0, len(t), 0], "figure8")
    assert len(out) == len(t)
