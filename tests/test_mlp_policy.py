"""``quadnmpc.MlpPolicy`` / ``TrainedPolicy.to_mlp``: the Rust forward pass of a trained SB3
policy gives SB3's deterministic ``predict`` (normalisation, activations, action clipping), is a
snapshot, refuses what it cannot represent, and is what the leaderboard flies."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from stable_baselines3 import PPO, SAC  # noqa: E402

from quadnmpc import InvalidParameterError, MlpPolicy, ShapeError  # noqa: E402
from quadnmpc.envs import V1_KWARGS  # noqa: E402
from quadnmpc.learn.imitate import _Normalizer, fit  # noqa: E402
from quadnmpc.learn.leaderboard import LearnedController  # noqa: E402
from quadnmpc.learn.train import TrainedPolicy, make_vec_env, mlp_from_sb3  # noqa: E402

SETTINGS = {"task": "figure8", **V1_KWARGS}


def model(arch: list[int], activation: type = torch.nn.Tanh, seed: int = 0) -> PPO:
    kwargs = {"net_arch": arch, "activation_fn": activation}
    m = PPO("MlpPolicy", make_vec_env(SETTINGS, 1, seed), seed=seed, device="cpu",
            policy_kwargs=kwargs)  # fmt: skip
    # Weights far from the small initial ones, so that tanh saturates and actions clip.
    with torch.no_grad():
        for p in m.policy.parameters():
            p.mul_(3.0)
        m.policy.action_net.weight.mul_(100.0)  # SB3 initialises it at gain 0.01
    return m


def observations(m: PPO, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    dim = m.observation_space.shape[0]
    o = rng.normal(0.0, 2.0, (n, dim)).astype(np.float32)
    o[: n // 4] *= 50.0  # far out: the normalised observation's clip binds
    return o


@pytest.mark.parametrize("activation", [torch.nn.Tanh, torch.nn.ReLU])
@pytest.mark.parametrize("arch", [[64, 64], [32], []])
def test_the_rust_forward_pass_equals_sb3_predict(arch, activation):
    m = model(arch, activation)
    obs = observations(m, 400)
    rms = _Normalizer(observations(m, 1000, seed=1) * 0.1).rms
    policy = TrainedPolicy(m, rms, 5.0, 1e-8, SETTINGS, {})
    fast = policy.to_mlp()
    assert isinstance(fast, MlpPolicy)
    assert (fast.obs_dim, fast.action_dim) == (obs.shape[1], 4)
    want = policy.predict(obs)
    got = fast(obs)
    assert got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_allclose(got, want, atol=3e-5, rtol=0)  # float32 sums in another order
    # both clip to the action space somewhere, and not everywhere
    high = m.action_space.high
    assert 0 < np.mean(np.abs(want) == high) < 1
    # one observation at a time (the single-sample path) gives the same
    for o, w in zip(obs[::37], want[::37], strict=True):
        np.testing.assert_allclose(fast(o), w, atol=3e-5, rtol=0)  # float32 sums in another order
    # without VecNormalize statistics
    raw = TrainedPolicy(m, None, 10.0, 1e-8, SETTINGS, {})
    np.testing.assert_allclose(raw.to_mlp()(obs * 0.01), raw.predict(obs * 0.01), atol=3e-5)


def test_to_mlp_is_a_snapshot_and_other_policies_are_refused():
    m = model([32, 32])
    obs = observations(m, 64)
    rms = _Normalizer(obs).rms
    policy = TrainedPolicy(m, rms, 10.0, 1e-8, SETTINGS, {})
    fast = policy.to_mlp()
    before = fast(obs)
    fit(m, rms, obs, np.zeros((64, 4), np.float32), epochs=3)
    assert np.abs(policy.predict(obs) - before).max() > 1e-3  # the model moved
    np.testing.assert_array_equal(fast(obs), before)  # the snapshot did not
    np.testing.assert_allclose(policy.to_mlp()(obs), policy.predict(obs), atol=3e-5)
    sac = SAC("MlpPolicy", make_vec_env(SETTINGS, 1, 0), device="cpu", buffer_size=10)
    assert mlp_from_sb3(sac) is None  # a squashed actor is not this forward pass
    gelu = model([8], torch.nn.GELU)
    assert mlp_from_sb3(gelu) is None


def test_the_leaderboard_flies_the_rust_forward_pass():
    m = model([32, 32])
    rms = _Normalizer(observations(m, 200) * 0.1).rms
    policy = TrainedPolicy(m, rms, 10.0, 1e-8, SETTINGS, {})
    ctrl = LearnedController(policy, "figure8")
    assert isinstance(ctrl.act, MlpPolicy)
    state = np.zeros(12)
    obs = ctrl.observation(state)
    np.testing.assert_allclose(ctrl.act(obs), policy.predict(obs), atol=3e-5)


def test_bad_layers_and_statistics_are_typed_errors():
    w, b = [np.ones((5, 3)), np.ones((2, 5))], [np.zeros(5), np.zeros(2)]
    with pytest.raises(ShapeError):
        MlpPolicy([np.ones((5, 3)), np.ones((2, 4))], b)  # sizes do not chain
    with pytest.raises(ShapeError):
        MlpPolicy(w, b[:1])
    with pytest.raises(ShapeError):
        MlpPolicy(w, b, obs_mean=np.zeros(4), obs_var=np.ones(4))
    with pytest.raises(InvalidParameterError):
        MlpPolicy(w, b, obs_mean=np.zeros(3))  # var missing
    with pytest.raises(InvalidParameterError):
        MlpPolicy(w, b, obs_mean=np.zeros(3), obs_var=-np.ones(3))
    with pytest.raises(InvalidParameterError):
        MlpPolicy(w, b, activation="gelu")
    with pytest.raises(InvalidParameterError):
        MlpPolicy(w, b, low=np.ones(2), high=np.zeros(2))
    with pytest.raises(InvalidParameterError):
        MlpPolicy([np.full((5, 3), np.nan), w[1]], b)
    p = MlpPolicy(w, b)
    with pytest.raises(ShapeError):
        p(np.zeros(4))
    with pytest.raises(ShapeError):
        p(np.zeros((2, 2, 3)))
