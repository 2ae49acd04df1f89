"""``history=k``: the last k actions taken and the observation changes they made, at the end of
every observation, newest first, in every env class; ``set_state`` re-takes the newest change."""

from __future__ import annotations

import numpy as np
import pytest

import quadnmpc as q
from quadnmpc.envs import QuadEnv
from quadnmpc.envs.quad_env import observation_names
from quadnmpc.vector import QuadVectorEnv


def test_the_history_lines_up_with_the_actions_taken() -> None:
    k = 3
    env = QuadEnv(task="figure8", history=k, action_mode="relative", randomize_init=True)
    plain = QuadEnv(task="figure8", action_mode="relative", randomize_init=True)
    obs, _ = env.reset(seed=2)
    base, _ = plain.reset(seed=2)
    names = observation_names(5, history=k)
    assert obs.shape == (27 + 16 * k,) == (len(names),)
    assert names[27] == "h1_a1" and names[31] == "h1_d_x_err" and names[-1] == "h3_d_yaw_rate"
    assert not obs[27:].any()
    rng = np.random.default_rng(0)
    seen, taken = [base], []
    for step in range(8):
        a = rng.uniform(-1.4, 1.4, 4).astype(np.float32)  # partly clipped by the action map
        obs, *_ = env.step(a)
        base, *_ = plain.step(a)
        np.testing.assert_array_equal(obs[:27], base)
        seen.append(base)
        taken.append(np.clip(a, -1.0, 1.0))
        blocks = obs[27:].reshape(k, 16)
        for j in range(k):
            if j > step:
                assert not blocks[j].any()
                continue
            np.testing.assert_allclose(blocks[j, :4], taken[step - j], atol=1e-6)
            change = seen[step + 1 - j][:12] - seen[step - j][:12]
            np.testing.assert_array_equal(blocks[j, 4:], change)


def test_a_push_shows_in_the_history_and_not_in_the_state_alone() -> None:
    """Two envs, the same actions; one is pushed by the 5 N step from t = 0: its velocity
    changes differ by about F/m·T while its actions are the same."""
    kw = dict(task="hover", history=1, action_mode="relative")
    calm, pushed = QuadEnv(**kw), QuadEnv(**kw, step_disturbance=(0.0, [5.0, 0.0, 0.0]))
    calm.reset(seed=0)
    pushed.reset(seed=0)
    a = np.zeros(4, np.float32)
    oc, *_ = calm.step(a)
    op, *_ = pushed.step(a)
    np.testing.assert_array_equal(oc[27:31], op[27:31])
    dv = op[27 + 4 + 6] - oc[27 + 4 + 6]  # the change of vx_err
    assert dv == pytest.approx(5.0 / 2.0 * 0.1, rel=1e-3)  # F/m·T, m = 2 kg


def test_the_vector_and_shared_memory_envs_carry_the_history() -> None:
    from support import assert_same

    from quadnmpc.shm import Server, ShmVectorEnv

    kw = dict(task="track", history=2, randomize_init=True, max_episode_steps=40)
    with Server() as srv:
        shm = ShmVectorEnv(3, server=srv, **kw)
        ref = QuadVectorEnv(3, **kw)
        assert_same(shm.reset(seed=1), ref.reset(seed=1))
        rng = np.random.default_rng(4)
        for k in range(90):
            a = rng.uniform(-0.4, 0.4, (3, 4)).astype(np.float32)
            assert_same(shm.step(a), ref.step(a), f"step {k}")
        shm.close()
        ref.close()


def test_bad_history_is_a_typed_error() -> None:
    with pytest.raises(q.InvalidParameterError, match="history"):
        QuadEnv(history=65)
    with pytest.raises(q.InvalidParameterError, match="history"):
        QuadEnv(history=-1)
