"""The native SB3 VecEnv (quadnmpc.sb3.QuadVecEnv), with assertions ported from SB3's own
``tests/test_vec_envs.py`` (done flags, terminal observations, reset obs, seeding, attribute and
method access with indices), and short PPO/SAC runs."""

import warnings

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO, SAC  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import (  # noqa: E402
    DummyVecEnv,
    VecMonitor,
    VecNormalize,
)

from quadnmpc.envs import QuadEnv  # noqa: E402
from quadnmpc.sb3 import QuadVecEnv  # noqa: E402

N_ENVS = 3
KW = dict(task="figure8", randomize_init=True, disturbance="gusts", max_episode_steps=5)
WRAPPERS = [None, VecNormalize, VecMonitor]


def _wrap(venv, wrapper):
    return venv if wrapper is None else wrapper(venv)


@pytest.mark.parametrize("wrapper", WRAPPERS)
def test_vecenv_custom_calls(wrapper):
    """Sub-env attributes and methods with indices (SB3's test_vecenv_custom_calls)."""
    vec_env = _wrap(QuadVecEnv(N_ENVS, **KW), wrapper)
    vec_env.seed(0)
    vec_env.reset()

    env_method_results = vec_env.env_method("expert_action", "pid", indices=None)
    setattr_results = [vec_env.set_attr("current_step", i, indices=i) for i in range(N_ENVS)]
    getattr_results = vec_env.get_attr("current_step")
    assert len(env_method_results) == N_ENVS
    assert len(setattr_results) == N_ENVS
    assert len(getattr_results) == N_ENVS
    for i in range(N_ENVS):
        assert env_method_results[i].shape == (4,)
        assert setattr_results[i] is None
        assert getattr_results[i] == i

    subset = vec_env.env_method("expert_action", "pid", indices=[0, 2])
    assert len(subset) == 2
    all_actions = vec_env.env_method("expert_action", "pid")
    np.testing.assert_array_equal(subset[1], all_actions[2])

    assert vec_env.set_attr("current_step", 42, indices=None) is None
    assert vec_env.get_attr("current_step") == [42] * N_ENVS

    vec_env.reset()
    vec_env.set_attr("current_step", 0)
    assert vec_env.set_attr("current_step", 12, indices=[0, 1]) is None
    assert vec_env.get_attr("current_step") == [12, 12] + [0] * (N_ENVS - 2)
    assert vec_env.get_attr("current_step", indices=[0, 1]) == [12, 12]
    assert vec_env.get_attr("current_step", indices=[0, 2]) == [12, 0]

    vec_env.reset()
    vec_env.set_attr("current_step", 0)
    vec_env.set_attr("current_step", 12, indices=[0, -1])
    assert vec_env.get_attr("current_step") == [12] + [0] * (N_ENVS - 2) + [12]
    assert vec_env.get_attr("current_step", indices=[-1]) == [12]

    # Real per-sub-env attributes, read-only.
    assert vec_env.get_attr("step_count") == [0] * N_ENVS
    assert vec_env.get_attr("render_mode") == [None] * N_ENVS
    states = vec_env.get_attr("state", indices=[1])
    assert states[0].shape == (12,)
    with pytest.raises(AttributeError):
        vec_env.set_attr("state", np.zeros(12))
    with pytest.raises(AttributeError):
        vec_env.get_attr("no_such_attribute")
    assert vec_env.env_is_wrapped(Monitor) == [False] * N_ENVS
    assert vec_env.env_is_wrapped(Monitor, indices=[1]) == [False]
    with pytest.warns(UserWarning):
        assert vec_env.render() is None
    vec_env.close()


@pytest.mark.parametrize("wrapper", WRAPPERS)
def test_vecenv_terminal_obs(wrapper):
    """'terminal_observation' is added to info upon termination (SB3's test_vecenv_terminal_obs)."""
    steps = KW["max_episode_steps"]
    vec_env = _wrap(QuadVecEnv(N_ENVS, **dict(KW, disturbance=None, randomize_init=False)), wrapper)
    zero = np.zeros((N_ENVS, 4), np.float32)
    prev_obs_b = vec_env.reset()
    for step_num in range(1, 2 * steps + 1):
        obs_b, _, done_b, info_b = vec_env.step(zero)
        assert len(obs_b) == len(done_b) == len(info_b) == N_ENVS
        for prev_obs, obs, done, info in zip(prev_obs_b, obs_b, done_b, info_b, strict=True):
            assert done == (step_num % steps == 0)
            if not done:
                assert "terminal_observation" not in info
            else:
                terminal_obs = info["terminal_observation"]
                assert info["TimeLimit.truncated"] is True
                assert terminal_obs.shape == obs.shape
                assert not np.array_equal(prev_obs, terminal_obs)  # one step further on
                if wrapper is not VecNormalize:
                    # Hover input from X(0) = 0 stays at rest: the terminal position error is the
                    # reference's displacement; the reset obs is the start obs again.
                    assert not np.array_equal(terminal_obs, obs)
                    np.testing.assert_array_equal(obs[:3], [0.0, 0.0, -1.0])
                    np.testing.assert_allclose(terminal_obs[2], -1.0)
        prev_obs_b = obs_b
    vec_env.close()


def test_matches_dummy_vec_env_over_quad_env_bit_for_bit():
    ours = QuadVecEnv(N_ENVS, **KW)
    peer = DummyVecEnv([lambda: QuadEnv(**KW) for _ in range(N_ENVS)])
    ours.seed(17)
    peer.seed(17)
    np.testing.assert_array_equal(ours.reset(), peer.reset())
    rng = np.random.default_rng(0)
    for _ in range(23):
        act = rng.uniform(-0.3, 0.3, (N_ENVS, 4)).astype(np.float32)
        oa, ra, da, ia = ours.step(act)
        ob, rb, db, ib = peer.step(act)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)
        assert ra.dtype == rb.dtype == np.float32
        np.testing.assert_array_equal(da, db)
        for i in np.flatnonzero(da):
            np.testing.assert_array_equal(
                ia[i]["terminal_observation"], ib[i]["terminal_observation"]
            )
            assert ia[i]["TimeLimit.truncated"] == ib[i]["TimeLimit.truncated"]


def test_vecenv_spaces():
    """Observations belong to the observation space (SB3's check_vecenv_spaces)."""
    vec_env = QuadVecEnv(N_ENVS, **KW)
    space = vec_env.observation_space
    obs = vec_env.reset()
    assert obs.shape[0] == N_ENVS and all(space.contains(o) for o in obs)
    dones = np.zeros(N_ENVS, bool)
    while not dones.any():
        actions = np.stack([vec_env.action_space.sample() for _ in range(N_ENVS)])
        obs, _, dones, _ = vec_env.step(actions)
        assert all(space.contains(o) for o in obs)


def test_vec_seeding():
    """Seeds are used at the next reset; seed() without an argument differs per env."""
    vec_env = QuadVecEnv(N_ENVS, **KW)
    vec_env.seed(3)
    obs = vec_env.reset()
    vec_env.seed(3)
    np.testing.assert_array_equal(vec_env.reset(), obs)
    unseeded = vec_env.reset()  # seeds are used once: the generators continue
    assert not np.array_equal(unseeded, obs)
    assert vec_env.seed(5) == [5, 6, 7]

    vec_env.seed()
    obs = vec_env.reset()
    _, rewards, _, _ = vec_env.step(
        np.stack([vec_env.action_space.sample() for _ in range(N_ENVS)])
    )
    assert not np.allclose(obs[0], obs[1]) and not np.allclose(obs[1], obs[2])
    assert not np.allclose(rewards[0], rewards[1]) and not np.allclose(rewards[1], rewards[2])


def test_set_options_apply_once():
    vec_env = QuadVecEnv(2, task="hover")
    start = [1.0, 2.0, 3.0] + [0.0] * 9
    vec_env.set_options({"state": start})
    obs = vec_env.reset()
    np.testing.assert_allclose(obs[:, :3], [[1.0, 2.0, 2.0]] * 2)
    obs = vec_env.reset()
    np.testing.assert_allclose(obs[:, :3], [[0.0, 0.0, -1.0]] * 2)
    vec_env.set_options([{"state": start}, {}])
    obs = vec_env.reset()
    np.testing.assert_allclose(obs[:, :3], [[1.0, 2.0, 2.0], [0.0, 0.0, -1.0]])
    vec_env.set_options({"phase": 1.0})
    with pytest.raises(ValueError, match="phase"):
        vec_env.reset()


def test_vec_monitor_episode_statistics():
    vec_env = VecMonitor(QuadVecEnv(2, **KW))
    vec_env.reset()
    total = np.zeros(2)
    for _ in range(KW["max_episode_steps"]):
        _, rewards, dones, infos = vec_env.step(np.zeros((2, 4), np.float32))
        total += rewards
    assert dones.all()
    for i in range(2):
        assert infos[i]["episode"]["l"] == KW["max_episode_steps"]
        assert infos[i]["episode"]["r"] == pytest.approx(total[i], rel=1e-5)


def test_vec_normalize_runs_and_normalizes():
    vec_env = VecNormalize(QuadVecEnv(4, **KW))
    vec_env.reset()
    for _ in range(20):
        obs, rewards, _, _ = vec_env.step(np.zeros((4, 4), np.float32))
        assert np.isfinite(obs).all() and np.isfinite(rewards).all()
    assert np.abs(obs).max() <= vec_env.clip_obs


def test_bad_actions_raise_and_change_nothing():
    vec_env = QuadVecEnv(3, **KW)
    vec_env.reset()
    before = vec_env.states
    bad = np.zeros((3, 4), np.float32)
    bad[0, 0] = np.inf
    with pytest.raises(ValueError):
        vec_env.step(bad)
    with pytest.raises(ValueError):
        vec_env.step(np.zeros((3, 3), np.float32))
    np.testing.assert_array_equal(vec_env.states, before)


def test_ppo_learns_a_few_thousand_steps_and_saves_a_loadable_model(tmp_path):
    vec_env = VecNormalize(VecMonitor(QuadVecEnv(4, task="figure8", randomize_init=True)))
    model = PPO("MlpPolicy", vec_env, n_steps=256, batch_size=256, n_epochs=2, seed=0, device="cpu")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=UserWarning)
        model.learn(total_timesteps=3072)
    assert model.num_timesteps >= 3072
    path = tmp_path / "ppo_quad.zip"
    model.save(path)
    loaded = PPO.load(path, device="cpu")
    obs = vec_env.reset()
    a1, _ = model.predict(obs, deterministic=True)
    a2, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(a1, a2, atol=1e-6)
    assert a1.shape == (4, 4)


def test_sac_learn_runs():
    vec_env = QuadVecEnv(2, task="hover", randomize_init=True)
    model = SAC("MlpPolicy", vec_env, learning_starts=50, batch_size=32, seed=0, device="cpu")
    model.learn(total_timesteps=200)
    assert model.num_timesteps >= 200
