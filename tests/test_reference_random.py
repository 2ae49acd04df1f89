"""``Reference.random``: a seed gives the same reference in Rust and in an independent Python
transcription of its generator, and the reference keeps its stated limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

import quadnmpc as q

M64 = (1 << 64) - 1


def _xoshiro(seed: int):
    """xoshiro256++ seeded as rand_xoshiro's ``seed_from_u64`` (SplitMix64), in plain Python."""
    sm = seed & M64
    state = []
    for _ in range(4):
        sm = (sm + 0x9E3779B97F4A7C15) & M64
        z = sm
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
        state.append(z ^ (z >> 31))
    rotl = lambda x, k: ((x << k) | (x >> (64 - k))) & M64  # noqa: E731

    def next_u64() -> int:
        s0, s1, s2, s3 = state
        out = (rotl((s0 + s3) & M64, 23) + s0) & M64
        t = (s1 << 17) & M64
        s2 ^= s0
        s3 ^= s1
        s1 ^= s2
        s0 ^= s3
        s2 ^= t
        s3 = rotl(s3, 45)
        state[:] = [s0, s1, s2, s3]
        return out

    return next_u64


def _transcribed(seed, t, max_speed=1.5, max_accel=2.5, max_jerk=5.0, start=(0, 0, 1), vs=0.4):
    nxt = _xoshiro(seed)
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
