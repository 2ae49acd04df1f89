"""The SB3 client of the shared-memory server: the same episodes as the in-process QuadVecEnv,
and PPO with a fixed seed fills the same rollout buffer on both."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import VecNormalize  # noqa: E402

from quadnmpc import _core  # noqa: E402
from quadnmpc.sb3 import QuadVecEnv  # noqa: E402
from quadnmpc.shm import Server, ShmVecEnv  # noqa: E402

KW = dict(task="figure8", randomize_init=True, max_episode_steps=40)


@pytest.fixture(scope="module")
def srv():
    with Server() as s:
        yield s


def same_infos(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            if isinstance(x[k], np.ndarray):
                np.testing.assert_array_equal(x[k], y[k], strict=True)
            else:
                assert type(x[k]) is type(y[k]) and x[k] == y[k], k


def test_shm_vec_env_equals_quad_vec_env_for_1000_steps(srv):
    ours, ref = ShmVecEnv(4, server=srv, **KW), QuadVecEnv(4, **KW)
    ours.seed(17)
    ref.seed(17)
    np.testing.assert_array_equal(ours.reset(), ref.reset())
    same_infos(ours.reset_infos, ref.reset_infos)
    rng = np.random.default_rng(0)
    dones = 0
    for _ in range(1000):
        act = rng.uniform(-0.3, 0.3, (4, 4)).astype(np.float32)
        ours.step_async(act)
        oa, ra, da, ia = ours.step_wait()
        ob, rb, db, ib = ref.step(act)
        np.testing.assert_array_equal(oa, ob, strict=True)
        np.testing.assert_array_equal(ra, rb, strict=True)
        np.testing.assert_array_equal(da, db, strict=True)
        same_infos(ia, ib)
        same_infos(ours.reset_infos, ref.reset_infos)
        dones += int(db.sum())
    assert dones > 50
    assert ours.get_attr("step_count") == ref.get_attr("step_count")
    assert ours.env_method("expert_action", "pid", indices=[1])[0].tolist() == (
        ref.env_method("expert_action", "pid", indices=[1])[0].tolist()
    )
    ours.set_options({"state": np.r_[0.1, 0.2, 1.0, np.zeros(9)]})
    ref.set_options({"state": np.r_[0.1, 0.2, 1.0, np.zeros(9)]})
    np.testing.assert_array_equal(ours.reset(), ref.reset())


def test_step_wait_without_step_async_is_a_state_error(srv):
    env = ShmVecEnv(2, server=srv)
    env.reset()
    with pytest.raises(_core.StateError):
        env.step_wait()


def test_ppo_fills_the_same_rollout_buffer(srv):
    def buffer(env):
        model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=3, device="cpu")
        model.learn(total_timesteps=64 * 4 * 2)
        return model.rollout_buffer

    a = buffer(VecNormalize(ShmVecEnv(4, server=srv, **KW)))
    b = buffer(VecNormalize(QuadVecEnv(4, **KW)))
    for name in ("observations", "actions", "rewards", "episode_starts", "values", "returns"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
