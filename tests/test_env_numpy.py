"""QuadEnv against an independent NumPy transcription of the same environment
(:class:`oracles.numpy_env.NumpyQuadEnv`, built on :mod:`oracles.numpy_model`; also the speed
peer of ``benchmarks/bench_env.py``)."""

import numpy as np

from oracles.numpy_env import NumpyQuadEnv
from quadnmpc.envs import QuadEnv


def test_rust_env_matches_the_numpy_transcription():
    ours, peer = QuadEnv(task="figure8"), NumpyQuadEnv()
    oa, _ = ours.reset(seed=0)
    ob, _ = peer.reset(seed=0)
    np.testing.assert_allclose(oa, ob, atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(100):
        a = rng.uniform(-0.05, 0.05, 4).astype(np.float32)
        oa, ra, ta, _, ia = ours.step(a)
        ob, rb, tb, _, _ = peer.step(a)
        np.testing.assert_allclose(oa, ob, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(ia["state"], peer.x, rtol=1e-9, atol=1e-9)
        assert ra == np.float64(rb) or abs(ra - rb) < 1e-9 * max(1.0, abs(rb))
        assert ta == tb
