"""SB3's own VecEnv contract on ``QuadVecEnv``, checked side by side with ``DummyVecEnv`` over
``QuadEnv`` (plain and under ``VecNormalize`` / ``VecFrameStack``): custom calls, attributes by
index (negative ones too), wrapper attributes, terminal observations and both episode flags."""

import numpy as np
import pytest

from quadnmpc.envs import QuadEnv

sb3 = pytest.importorskip("stable_baselines3")
from stable_baselines3.common.vec_env import (  # noqa: E402
    DummyVecEnv,
    VecFrameStack,
    VecNormalize,
)

from quadnmpc.sb3 import QuadVecEnv  # noqa: E402

N = 3
WRAPPERS = [None, VecNormalize, lambda v: VecFrameStack(v, n_stack=2)]


def _make(kind: str):
    if kind == "quad":
        return QuadVecEnv(N, task="hover", max_episode_steps=5)
    return DummyVecEnv([lambda: QuadEnv(task="hover", max_episode_steps=5) for _ in range(N)])


@pytest.mark.parametrize("wrapper", WRAPPERS, ids=["plain", "VecNormalize", "VecFrameStack"])
@pytest.mark.parametrize("kind", ["quad", "dummy"])
def test_custom_calls_and_attributes_by_index(kind, wrapper):
    vec = _make(kind)
    if wrapper is not None:
        vec = wrapper(vec)
    vec.seed(0)
    vec.reset()
    assert vec.env_method("expert_action", "pid", indices=[0, 2])[0].shape == (4,)
    for i in range(N):
        assert vec.set_attr("current_step", i, indices=i) is None
    assert vec.get_attr("current_step") == list(range(N))
    assert vec.set_attr("current_step", 42) is None
    assert vec.get_attr("current_step") == [42] * N
    vec.set_attr("current_step", 12, indices=[0, -1])
    assert vec.get_attr("current_step") == [12, 42, 12]
    assert vec.get_attr("current_step", indices=[-1]) == [12]
    assert vec.env_method("set_wrapper_attr", "tag", "x", indices=[1]) == [True]
    assert vec.env_method("get_wrapper_attr", "tag", indices=1) == ["x"]
    assert vec.get_attr("time") == [0.0] * N
    vec.close()


@pytest.mark.parametrize("kind", ["quad", "dummy"])
def test_terminal_observation_and_episode_flags(kind):
    vec = _make(kind)
    vec.seed(1)
    prev = vec.reset()
    climb = np.full((N, 4), 0.05, np.float32)  # a little above hover: the state moves
    for step in range(1, 8):
        obs, _, done, infos = vec.step(climb)
        assert done.tolist() == [step == 5] * N
        for i, info in enumerate(infos):
            assert info["TimeLimit.truncated"] is (step == 5)
            assert ("terminal_observation" in info) is (step == 5)
            if step == 5:
                assert info["done_reason"] == "time_limit" and info["step"] == 5
                assert not np.array_equal(info["terminal_observation"], obs[i])
                assert info["terminal_observation"][2] > obs[i][2]  # climbed, then reset
                assert vec.reset_infos[i]["step"] == 0
        prev = obs
    assert prev.shape == (N, 27)


def test_indices_out_of_range_are_typed():
    import quadnmpc

    vec = QuadVecEnv(2)
    with pytest.raises(quadnmpc.IndexOutOfRangeError):
        vec.get_attr("time", indices=[2])
    with pytest.raises(AttributeError, match="read-only"):
        vec.set_attr("state", np.zeros(12))
