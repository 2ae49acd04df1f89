"""The Rust-batched Gymnasium vector env (quadnmpc.vector.QuadVectorEnv)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from quadnmpc.envs import QuadEnv
from quadnmpc.vector import QuadVectorEnv

# Every random quantity on, short episodes (several autoresets) and some terminations.
RANDOM_KW = dict(
    task="figure8",
    randomize_init=True,
    disturbance=["step", "wind", "gusts"],
    step_disturbance=(0.5, (5.0, 0.0, 0.0)),
    domain_randomization={"mass": (0.8, 1.2), "inertia": (0.8, 1.2), "drag_coeff": (0.5, 1.5)},
    max_episode_steps=12,
    max_tilt=0.6,
)


def _actions(rng, n):
    return rng.uniform(-0.3, 0.3, size=(n, 4)).astype(np.float32)


def test_make_vec_uses_the_vector_entry_point():
    env = gym.make_vec("quadnmpc/Figure8-v0", num_envs=3)
    assert isinstance(env, QuadVectorEnv)
    assert env.config["max_episode_steps"] == 300
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert env.observation_space.shape == (3, 27) and env.action_space.shape == (3, 4)
    env2 = gym.make_vec("quadnmpc/Spiral-v0", num_envs=2, autoreset_mode=AutoresetMode.SAME_STEP)
    assert env2.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    env.close()
    env2.close()


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_equals_n_single_envs_bit_for_bit(mode):
    n = 5
    ours = QuadVectorEnv(n, autoreset_mode=mode, **RANDOM_KW)
    peer = SyncVectorEnv([lambda: QuadEnv(**RANDOM_KW) for _ in range(n)], autoreset_mode=mode)
    oa, _ = ours.reset(seed=123)
    ob, _ = peer.reset(seed=123)
    np.testing.assert_array_equal(oa, ob)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(60):
        act = _actions(rng, n)
        ra, rb = ours.step(act), peer.step(act)
        for x, y in zip(ra[:4], rb[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        if mode == AutoresetMode.SAME_STEP and (ra[2] | ra[3]).any():
            ends += 1
            np.testing.assert_array_equal(ra[4]["_final_obs"], rb[4]["_final_obs"])
            for i in np.flatnonzero(ra[4]["_final_obs"]):
                np.testing.assert_array_equal(ra[4]["final_obs"][i], rb[4]["final_obs"][i])
                np.testing.assert_array_equal(
                    ra[4]["final_info"]["state"][i], rb[4]["final_info"]["state"][i]
                )
        np.testing.assert_array_equal(ra[4]["state"], rb[4]["state"])
    assert ends > 0 or mode == AutoresetMode.NEXT_STEP
    # An unseeded reset continues every sub-env's generator alike.
    oa, _ = ours.reset()
    ob, _ = peer.reset()
    np.testing.assert_array_equal(oa, ob)


def test_equals_single_envs_reset_with_seed_plus_index():
    n = 4
    vec = QuadVectorEnv(n, **RANDOM_KW)
    obs, _ = vec.reset(seed=7)
    for i in range(n):
        single = QuadEnv(**RANDOM_KW)
        o, _ = single.reset(seed=7 + i)
        np.testing.assert_array_equal(obs[i], o)
    obs_list, _ = vec.reset(seed=[7, None, 9, None])
    np.testing.assert_array_equal(obs_list[0], obs[0])
    np.testing.assert_array_equal(obs_list[2], QuadEnv(**RANDOM_KW).reset(seed=9)[0])


def test_reset_is_reproducible():
    vec = QuadVectorEnv(3, **RANDOM_KW)
    rng = np.random.default_rng(1)
    acts = [_actions(rng, 3) for _ in range(30)]
    runs = []
    for _ in range(2):
        obs, _ = vec.reset(seed=5)
        trace = [obs]
        for a in acts:
            trace.append(vec.step(a)[0])
        runs.append(np.stack(trace))
    np.testing.assert_array_equal(runs[0], runs[1])
    other, _ = vec.reset(seed=6)
    assert not np.array_equal(other, runs[0][0])


def test_next_step_autoreset_semantics():
    vec = QuadVectorEnv(2, task="hover", max_episode_steps=3)
    vec.reset(seed=0)
    zero = np.zeros((2, 4), np.float32)
    for _ in range(3):
        obs, rew, term, trunc, _ = vec.step(zero)
    assert trunc.all() and not term.any()
    obs, rew, term, trunc, info = vec.step(np.ones((2, 4), np.float32))  # ignored: reset step
    np.testing.assert_array_equal(rew, [0.0, 0.0])
    assert not (term | trunc).any()
    np.testing.assert_array_equal(info["time"], [0.0, 0.0])
    np.testing.assert_array_equal(info["state"], np.zeros((2, 12)))


def test_same_step_autoreset_semantics():
    vec = QuadVectorEnv(
        3, task="hover", max_episode_steps=3, autoreset_mode=AutoresetMode.SAME_STEP
    )
    vec.reset(seed=0)
    act = np.zeros((3, 4), np.float32)
    act[1] = 0.5  # env 1 climbs
    for _ in range(2):
        _, _, _, _, info = vec.step(act)
        assert "final_obs" not in info
    obs, rew, term, trunc, info = vec.step(act)
    assert trunc.all()
    assert info["_final_obs"].all() and info["final_obs"].dtype == object
    final = np.stack(info["final_obs"])
    assert final[1, 2] > final[0, 2]  # the climbing env ended higher
    np.testing.assert_array_equal(obs[:, 2], [-1.0, -1.0, -1.0])  # reset obs: X(0) = 0
    assert (rew < 0).all()
    assert info["final_info"]["state"][1, 2] > 0.0 and info["final_info"]["_state"].all()


def test_disabled_autoreset_with_reset_mask():
    vec = QuadVectorEnv(3, task="hover", max_episode_steps=2, autoreset_mode=AutoresetMode.DISABLED)
    vec.reset(seed=0)
    for _ in range(2):
        vec.step(np.full((3, 4), 0.2, np.float32))
    before = vec.states
    obs, _ = vec.reset(options={"reset_mask": np.array([True, False, True])})
    after = vec.states
    np.testing.assert_array_equal(after[1], before[1])
    np.testing.assert_array_equal(after[[0, 2]], np.zeros((2, 12)))
    with pytest.raises(ValueError):
        vec.reset(options={"reset_mask": [True]})


def test_bad_action_for_one_sub_env_changes_no_sub_env():
    vec = QuadVectorEnv(4, **RANDOM_KW)
    vec.reset(seed=0)
    vec.step(np.zeros((4, 4), np.float32))
    before = vec.states
    bad = np.zeros((4, 4), np.float32)
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="env 2"):
        vec.step(bad)
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((3, 4), np.float32))
    with pytest.raises(ValueError, match="dtype"):
        vec.step(np.zeros((4, 4), np.complex64))
    np.testing.assert_array_equal(vec.states, before)
    np.testing.assert_array_equal(vec.core.step_counts(), [1, 1, 1, 1])


def test_out_of_range_actions_are_clipped_per_sub_env():
    vec = QuadVectorEnv(2)
    vec.reset(seed=0)
    *_, info = vec.step(np.array([[3, -3, 0, 1], [1, -1, 0, 1]], np.float32))
    np.testing.assert_array_equal(info["u"][0], info["u"][1])


def test_step_before_reset_and_after_close():
    vec = QuadVectorEnv(2)
    with pytest.raises(RuntimeError, match="reset"):
        vec.step(np.zeros((2, 4), np.float32))
    vec.reset(seed=0)
    vec.close()
    with pytest.raises(RuntimeError, match="closed"):
        vec.step(np.zeros((2, 4), np.float32))


def test_expert_actions_for_every_sub_env():
    vec = QuadVectorEnv(3, randomize_init=True, expert_in_info=True)
    obs, info = vec.reset(seed=0)
    a = vec.expert_actions()
    assert a.shape == (3, 4) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
    np.testing.assert_array_equal(info["expert_action"].shape, (3, 4))
    # The same as each single env's expert up to the solver tolerance (warm start differs).
    for i in range(3):
        single = QuadEnv(randomize_init=True)
        single.reset(seed=i)
        np.testing.assert_allclose(single.expert_action(), a[i], atol=1e-3)
    pid = vec.expert_actions("pid")
    assert pid.shape == (3, 4)


def test_parallel_batch_matches_sequential():
    kw = dict(RANDOM_KW, max_episode_steps=30)
    big = QuadVectorEnv(300, **kw)  # above the parallel threshold (256)
    small = QuadVectorEnv(300, parallel_threshold=100000, **kw)
    big.reset(seed=0)
    small.reset(seed=0)
    rng = np.random.default_rng(3)
    for _ in range(10):
        a = _actions(rng, 300)
        np.testing.assert_array_equal(big.step(a)[0], small.step(a)[0])
