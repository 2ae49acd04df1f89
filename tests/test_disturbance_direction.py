"""The seed's disturbance, whole vector: 5 N along +x from 15 s, nothing before, nothing else.

``test_disturbance.py`` checks the x component at a few times; these check every component on a
fine grid, the torque, and the environment's force schedule step by step.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import quadnmpc

T_GRID = np.round(np.arange(0.0, 30.0 + 1e-9, 0.01), 10)


def test_seed_step_is_plus_x_only():
    d = quadnmpc.Disturbance.seed_step()
    assert d.onset == 15.0
    wrench = d.wrench_at(T_GRID)
    before, after = T_GRID < 15.0, T_GRID >= 15.0
    assert before.sum() == 1500 and after.sum() == 1501
    np.testing.assert_array_equal(wrench[before], 0.0)
    np.testing.assert_array_equal(wrench[after], np.tile([5.0, 0.0, 0.0, 0.0, 0.0, 0.0], (1501, 1)))
    for t in (0.0, 14.999999, 15.0, 15.000001, 29.9):
        expected = [5.0, 0.0, 0.0] if t >= 15.0 else [0.0, 0.0, 0.0]
        np.testing.assert_array_equal(d.force_at(t), expected)
    [(t0, w0)] = [(t, w) for t, w in d.segments if np.any(w != 0)]
    assert t0 == 15.0
    np.testing.assert_array_equal(w0, [5.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def test_simulate_applies_the_step_along_plus_x():
    res = quadnmpc.simulate(
        quadnmpc.Nmpc("tuned"), "figure8", disturbance=quadnmpc.Disturbance.seed_step()
    )
    k = np.arange(len(res.wrench))
    expected = np.where((k >= 150)[:, None], [5.0, 0, 0, 0, 0, 0], 0.0)
    np.testing.assert_array_equal(res.wrench, expected)


def test_env_step_disturbance_is_5n_plus_x_from_15s():
    env = gym.make("quadnmpc/Figure8-v0", disturbance="step")
    env.reset(seed=0)
    core = env.unwrapped.core
    forces, times = [], []
    for _ in range(200):
        forces.append(core.disturbance_forces()[0].copy())
        times.append(env.unwrapped.time)
        _, _, terminated, truncated, _ = env.step(env.unwrapped.expert_action())
        assert not (terminated or truncated)
    env.close()
    forces, times = np.array(forces), np.array(times)
    k = np.arange(200)
    np.testing.assert_allclose(times, 0.1 * k, atol=1e-9)
    np.testing.assert_array_equal(forces[k < 150], 0.0)
    np.testing.assert_array_equal(forces[k >= 150], np.tile([5.0, 0.0, 0.0], (50, 1)))


def test_env_without_disturbance_has_no_force():
    env = gym.make("quadnmpc/Figure8-v0")
    env.reset(seed=0)
    core = env.unwrapped.core
    for _ in range(160):
        np.testing.assert_array_equal(core.disturbance_forces()[0], 0.0)
        env.step(env.unwrapped.expert_action())
    env.close()
