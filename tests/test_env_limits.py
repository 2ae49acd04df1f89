"""Oversized or degenerate environment requests are typed errors, never panics or aborts."""

from __future__ import annotations

import gc
import sys

import numpy as np
import pytest

import quadnmpc
from quadnmpc.envs import QuadEnv
from quadnmpc.vector import QuadVectorEnv


@pytest.mark.parametrize("n", [2**40, 2**62])
def test_huge_batches_are_rejected(n):
    with pytest.raises(quadnmpc.InvalidParameterError, match="num_envs"):
        QuadVectorEnv(n)


def test_a_rejected_vector_env_is_collected_without_an_error():
    """The half-built env of a rejected constructor is closed by ``VectorEnv.__del__``; that
    must not raise (an "Exception ignored in __del__" for every rejected config)."""
    seen = []
    old, sys.unraisablehook = sys.unraisablehook, seen.append
    try:
        with pytest.raises(quadnmpc.InvalidParameterError):
            QuadVectorEnv(1 << 40)
        gc.collect()
    finally:
        sys.unraisablehook = old
    assert seen == []


@pytest.mark.parametrize(
    "kwargs,name",
    [
        ({"dt": 1e6}, "dt"),
        ({"max_episode_steps": 4_000_000_000}, "max_episode_steps"),
        ({"dt": 10.0, "max_episode_steps": 100_000_000, "disturbance": "gusts"}, "gusts"),
    ],
)
def test_degenerate_configs_are_rejected(kwargs, name):
    with pytest.raises(quadnmpc.InvalidParameterError, match=name):
        QuadEnv(**kwargs)


def test_action_maps_reject_non_finite_values():
    env = QuadEnv()
    env.reset(seed=0)
    core = env.unwrapped.core
    np.testing.assert_allclose(core.action_to_input([0.0] * 4), [2.0 * 9.81 / 4] * 4)
    with pytest.raises(quadnmpc.NonFiniteError):
        core.action_to_input([np.nan, 0.0, 0.0, 0.0])
    with pytest.raises(quadnmpc.NonFiniteError):
        core.input_to_action([np.inf, 0.0, 0.0, 0.0])
