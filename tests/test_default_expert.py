"""The tuned preset is the expert wherever "the expert" is implied (envs, vector envs, the SB3
VecEnv, the Rust batch, policies); the paper preset is one argument away."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import quadnmpc as q
from quadnmpc.envs import QuadEnv
from quadnmpc.envs._common import make_core
from quadnmpc.policies import NmpcPolicy
from quadnmpc.sb3 import QuadVecEnv
from quadnmpc.vector import QuadVectorEnv


def _started(env, seed=1):
    env.reset(seed=seed)
    return env


def test_the_single_env_defaults_to_the_tuned_expert():
    env = _started(QuadEnv())
    assert env.expert == "tuned"
    tuned = _started(QuadEnv()).expert_action("tuned")
    paper = _started(QuadEnv()).expert_action("paper")
    assert not np.array_equal(tuned, paper)
    np.testing.assert_array_equal(env.expert_action(), tuned)
    # The paper preset is one argument away.
    np.testing.assert_array_equal(_started(QuadEnv(expert="paper")).expert_action(), paper)


def test_registered_ids_and_expert_in_info_use_the_tuned_expert():
    env = gym.make("quadnmpc/Figure8-v1", expert_in_info=True)
    _, info = env.reset(seed=2)
    _, _, _, _, info = env.step(np.zeros(4, np.float32))
    want = env.unwrapped.expert_action("tuned")
    np.testing.assert_array_equal(info["expert_action"], want)


def _vector(make, **kwargs):
    env = make(3, **kwargs)
    if isinstance(env, QuadVecEnv):
        env.seed(4)
        env.reset()
    else:
        env.reset(seed=4)
    return env


@pytest.mark.parametrize("make", [QuadVectorEnv, QuadVecEnv])
def test_vector_envs_default_to_the_tuned_expert(make):
    """(Each query on a fresh env: an expert keeps its warm start between calls.)"""
    assert make(1).expert == "tuned"
    envs = [_vector(make) for _ in range(3)] + [_vector(make, expert="paper")]
    default = envs[0].expert_actions()
    tuned = envs[1].core.expert_actions("tuned")
    paper = envs[2].core.expert_actions("paper")
    np.testing.assert_array_equal(default, tuned)
    assert not np.array_equal(tuned, paper)
    np.testing.assert_array_equal(envs[3].expert_actions(), paper)


def _core():
    core = make_core(2, task="figure8")
    core.seed([6, 7])
    core.reset()
    return core


def test_the_rust_batch_and_the_nmpc_policy_default_to_the_tuned_preset():
    np.testing.assert_array_equal(_core().expert_actions(), _core().expert_actions("tuned"))
    env = QuadEnv()
    policy = NmpcPolicy(env)
    assert policy.preset == "tuned"
    obs, _ = env.reset(seed=5)
    action, _ = policy.predict(obs)
    np.testing.assert_array_equal(action, _started(QuadEnv(), 5).expert_action("tuned"))


def test_the_nmpc_class_itself_keeps_the_seed_preset_by_default():
    """``Nmpc()`` is the seed's controller (the paper's OCP), not "the expert"."""
    x = np.zeros(12)
    np.testing.assert_array_equal(
        q.Nmpc().solve(x, 0.0, q.Reference.figure8()).u,
        q.Nmpc("paper").solve(x, 0.0, q.Reference.figure8()).u,
    )
