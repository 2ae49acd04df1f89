"""``measurement_noise``: observations are built from a noisy measurement of the state; the
true state, rewards and terminations are those of the noise-free env."""

from __future__ import annotations

import numpy as np
import pytest

import quadnmpc as q
from quadnmpc.envs import QuadEnv
from quadnmpc.vector import QuadVectorEnv

SIGMA = np.array([0.01] * 3 + [0.01] * 3 + [0.02] * 3 + [0.02] * 3)


def test_observations_carry_the_noise_and_nothing_else_does():
    kw = dict(task="hover", randomize_init=True, max_episode_steps=-1, action_mode="relative")
    noisy = QuadEnv(measurement_noise=SIGMA, **kw)
    clean = QuadEnv(**kw)
    o1, i1 = noisy.reset(seed=4)
    o0, i0 = clean.reset(seed=4)
    np.testing.assert_array_equal(i1["state"], i0["state"])  # same draw of the start
    rng = np.random.default_rng(0)
    diffs = [o1 - o0]
    for _ in range(400):
        a = clean.expert_action("pid") + rng.uniform(-0.02, 0.02, 4).astype(np.float32)
        o1, r1, te1, tr1, i1 = noisy.step(a)
        o0, r0, te0, tr0, i0 = clean.step(a)
        np.testing.assert_array_equal(i1["state"], i0["state"])
        assert (r1, te1, tr1) == (r0, te0, tr0)
        diffs.append(o1 - o0)
        if te0:
            break
    d = np.array(diffs, dtype=np.float64)
    assert len(d) > 100
    # Observation = state error / attitude / velocity error / rates, then look-ahead offsets
    # (reference minus position): the noise, and minus its position part.
    np.testing.assert_allclose(d[:, :12].std(axis=0), SIGMA, rtol=0.2)
    np.testing.assert_allclose(d[:, 12:15], -d[:, :3], atol=1e-6)
    assert np.abs(np.corrcoef(d[:, :12].T) - np.eye(12)).max() < 0.2


def test_noise_is_seeded_and_per_env_in_the_batch():
    a = QuadVectorEnv(3, measurement_noise=0.05)
    b = QuadVectorEnv(3, measurement_noise=0.05)
    oa, _ = a.reset(seed=1)
    ob, _ = b.reset(seed=1)
    np.testing.assert_array_equal(oa, ob)
    assert not np.array_equal(oa[0], oa[1])  # X(0) = 0 for all: only the noise differs
    actions = np.zeros((3, 4), np.float32)
    np.testing.assert_array_equal(a.step(actions)[0], b.step(actions)[0])
    assert list(QuadVectorEnv(1, measurement_noise=0.05).config["measurement_noise"]) == [0.05] * 12


@pytest.mark.parametrize("bad", [-0.01, float("nan"), [0.01] * 11, "loud", [0.1] * 11 + [-1]])
def test_bad_noise_is_a_typed_error(bad):
    with pytest.raises((q.InvalidParameterError, q.ShapeError)):
        QuadEnv(measurement_noise=bad)
