"""``Reference.random``: a seed gives the same reference in Rust and in an independent Python
transcription of its generator, and the reference keeps its stated limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support import xoshiro256pp

import quadnmpc as q


def _transcribed(seed, t, max_speed=1.5, max_accel=2.5, max_jerk=5.0, start=(0, 0, 1), vs=0.4):
    nxt = xoshiro256pp(seed)
    unit = lambda: (nxt() >> 11) * (1.0 / (1 << 53))  # noqa: E731
    waves = [[((0.3 + 0.7 * unit()) * (vs if axis == 2 else 1.0), 0.2 + 0.8 * unit(),
               2 * math.pi * unit()) for _ in range(3)] for axis in range(3)]  # fmt: skip
    bound = lambda k: math.sqrt(sum(sum(a * w**k for a, w, _ in row) ** 2 for row in waves))  # noqa: E731
    gain = min(max_speed / bound(1), max_accel / bound(2), max_jerk / bound(3))
    return np.array(start) + gain * np.stack(
        [sum(a * (np.sin(w * t + ph) - np.sin(ph)) for a, w, ph in row) for row in waves], axis=1
    )


@pytest.mark.parametrize("seed", [0, 7, 2**63 + 5])
def test_a_seed_gives_the_same_reference_as_the_python_transcription(seed):
    t = np.arange(0.0, 40.0, 0.02)  # the knots
    np.testing.assert_allclose(q.Reference.random(seed).position(t), _transcribed(seed, t),
                               atol=1e-12)  # fmt: skip
    r = q.Reference.random(seed, max_speed=1.0, start=[1.0, 2.0, 3.0])
    np.testing.assert_allclose(r.position(t), _transcribed(seed, t, max_speed=1.0,
                                                           start=(1.0, 2.0, 3.0)), atol=1e-12)


def test_the_limits_hold_and_bad_ones_are_refused():
    t = np.arange(0.0, 40.0, 0.01)
    for seed in range(10):
        r = q.Reference.random(seed, max_speed=1.2, max_accel=2.0)
        assert np.linalg.norm(r.velocity(t), axis=1).max() <= 1.2 * 1.01
        assert np.linalg.norm(r.acceleration(t), axis=1).max() <= 2.0 * 1.01
    with pytest.raises(q.InvalidParameterError, match="max_speed"):
        q.Reference.random(0, max_speed=-1.0)
    with pytest.raises(q.InvalidParameterError, match="unknown random-reference limit"):
        q.Reference.random(0, speed=1.0)
    a, b = q.Reference.random(3), q.Reference.random(4)
    assert not np.allclose(a.position(t), b.position(t))
