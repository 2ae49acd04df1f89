"""The NMPC and PID policies behind SB3's predict interface."""

import gymnasium as gym
import numpy as np
import pytest

import quadnmpc
from quadnmpc.envs import QuadEnv
from quadnmpc.policies import NmpcPolicy, PidPolicy, find_cores
from quadnmpc.vector import QuadVectorEnv


def _fly(env, policy, steps=300):
    obs, _ = env.reset(seed=0)
    total, errors = 0.0, []
    for _ in range(steps):
        action, state = policy.predict(obs, state=None, episode_start=None, deterministic=True)
        assert state is None and action.shape == (4,) and action.dtype == np.float32
        assert env.action_space.contains(action)
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        errors.append(float(np.linalg.norm(obs[:3])))
        assert not terminated
        if truncated:
            break
    return total, np.array(errors)


@pytest.mark.parametrize("preset", ["paper", "tuned"])
def test_nmpc_policy_flies_the_figure8(preset):
    env = gym.make("quadnmpc/Figure8-v0")
    total, errors = _fly(env, NmpcPolicy(env, preset=preset))
    assert len(errors) == 300
    # After the 1 m initial offset is flown out, the vehicle stays near the figure-8.
    # Measured: 0.344 m (paper, the preset's documented offset) and 2e-4 m (tuned).
    assert errors[50:].max() < (0.4 if preset == "paper" else 0.005)


def test_paper_preset_earns_the_best_return():
    """The reward is the seed's stage cost, which the paper preset minimises: in closed loop its
    return beats both the tuned preset (which optimises another cost) and the PID."""
    totals = {}
    for name, make in {
        "paper": lambda env: NmpcPolicy(env, preset="paper"),
        "tuned": lambda env: NmpcPolicy(env, preset="tuned"),
        "pid": PidPolicy,
    }.items():
        env = gym.make("quadnmpc/Figure8-v0")
        totals[name], _ = _fly(env, make(env))
    assert totals["paper"] > totals["tuned"]
    assert totals["paper"] > totals["pid"]


def test_pid_policy_flies_the_figure8():
    env = gym.make("quadnmpc/Figure8-v0")
    _, errors = _fly(env, PidPolicy(env))
    # Measured: 0.145 m after 5 s, 0.019 m after 10 s.
    assert errors[50:].max() < 0.2
    assert errors[100:].max() < 0.03


def test_nmpc_policy_through_evaluate_policy_without_termination():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    env = Monitor(gym.make("quadnmpc/Figure8-v0"))
    policy = NmpcPolicy(env)
    rewards, lengths = evaluate_policy(
        policy, env, n_eval_episodes=1, deterministic=True, return_episode_rewards=True
    )
    assert lengths == [300]  # no termination: truncated at 30 s
    assert np.isfinite(rewards[0]) and rewards[0] < 0
    # The return is −scale·J of the flown episode: the NMPC's own cost scale.
    assert -rewards[0] / 0.01 > 300 * 0.1 * 4 * 4.905**2 * 0.9


def test_policies_predict_batches_on_vector_envs():
    vec = QuadVectorEnv(4, randomize_init=True)
    obs, _ = vec.reset(seed=0)
    for policy in (NmpcPolicy(vec), PidPolicy(vec)):
        actions, _ = policy.predict(obs)
        assert actions.shape == (4, 4)
        # A second solve at the same state, warm-started: equal to the solver tolerance.
        np.testing.assert_allclose(actions, vec.expert_actions(policy.kind), atol=1e-3)
    with pytest.raises(quadnmpc.ShapeError):
        NmpcPolicy(vec).predict(obs[0])


def test_policies_work_on_sb3_vec_envs_and_wrappers():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

    from quadnmpc.sb3 import QuadVecEnv

    venv = VecNormalize(VecMonitor(QuadVecEnv(3)))
    obs = venv.reset()
    actions, _ = NmpcPolicy(venv).predict(obs)
    assert actions.shape == (3, 4)
    dummy = DummyVecEnv([lambda: QuadEnv() for _ in range(2)])
    obs = dummy.reset()
    assert len(find_cores(dummy)) == 2
    actions, _ = PidPolicy(dummy).predict(obs)
    assert actions.shape == (2, 4)


def test_expert_action_maps_back_onto_the_nmpc_input():
    env = QuadEnv()
    env.reset(seed=0)
    action = env.expert_action("paper")
    u = env.core.expert_inputs("paper")[0]
    np.testing.assert_allclose(env.action_to_input(action), u, rtol=1e-5, atol=1e-4)
    raw = QuadEnv(action_mode="raw")
    raw.reset(seed=0)
    np.testing.assert_allclose(raw.expert_action("paper"), u, rtol=1e-5, atol=1e-4)


def test_policy_needs_a_quadnmpc_env():
    with pytest.raises(quadnmpc.InvalidParameterError, match="not .a wrapper of. a quadnmpc"):
        NmpcPolicy(gym.make("CartPole-v1"))
    with pytest.raises(quadnmpc.InvalidParameterError, match="preset"):
        NmpcPolicy(QuadEnv(), preset="fast")
