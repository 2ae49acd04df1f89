"""``task=`` takes a :class:`quadnmpc.Reference` as well as a name, in every env class: the
envs fly it (observation, reward, reference state, the expert), pickle with it, and a
``Reference`` of a seed's task is that task bit for bit."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import quadnmpc as q
from quadnmpc import _core
from quadnmpc.envs import QuadEnv
from quadnmpc.sb3 import QuadVecEnv
from quadnmpc.vector import QuadVectorEnv


def _wavy() -> q.Reference:
    t = np.linspace(0.0, 40.0, 401)
    pos = np.c_[0.8 * np.sin(0.4 * t), 0.5 * np.sin(0.3 * t), 1.0 + 0.2 * np.sin(0.2 * t)]
    return q.Reference.from_samples(t, pos, yaw=0.3 * np.sin(0.1 * t))


def _episode(env, steps=40, seed=3):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-0.2, 0.2, 4).astype(np.float32))
        out.append(np.r_[obs, r, term, trunc])
        if term or trunc:
            break
    return np.concatenate(out)


@pytest.mark.parametrize("name", ["spiral", "figure8", "hover"])
def test_a_reference_of_a_seed_task_is_that_task_bit_for_bit(name):
    by_name = QuadEnv(task=name, randomize_init=True)
    by_ref = QuadEnv(task=q.Reference.by_name(name), randomize_init=True)
    np.testing.assert_array_equal(_episode(by_name), _episode(by_ref))


def test_the_env_flies_the_samples_it_is_given():
    ref = _wavy()
    core = _core.BatchEnv({"task": ref}, 2)
    core.reset()
    for _ in range(25):
        core.step(np.zeros((2, 4)))
        t = float(core.times()[0])
        r = np.asarray(core.reference_states())[0]
        np.testing.assert_allclose(r[:3], ref.position(t), atol=1e-12)
        np.testing.assert_allclose(r[6:9], ref.velocity(t), atol=1e-12)
        assert r[5] == pytest.approx(0.3 * np.sin(0.1 * t), abs=1e-3)  # yaw, interpolated
    # The observation's first look-ahead block is the reference ahead, relative to the vehicle.
    obs = np.asarray(core.observations())[0]
    x = np.asarray(core.states())[0]
    assert obs[:3] == pytest.approx(x[:3] - ref.position(t), abs=1e-5)
    assert core.config()["task"]["samples"]["times"][0] == 0.0


def test_every_env_class_takes_a_reference_and_pickles_with_it():
    ref = _wavy()
    env = QuadEnv(task=ref, expert="tuned")
    env.reset(seed=0)
    a = env.expert_action()
    assert a.shape == (4,) and np.all(np.isfinite(a))
    back = pickle.loads(pickle.dumps(env))
    np.testing.assert_array_equal(_episode(back), _episode(QuadEnv(task=ref, expert="tuned")))
    vec = QuadVectorEnv(num_envs=3, task=ref)
    assert vec.reset(seed=0)[0].shape == (3, env.observation_space.shape[0])
    sb3 = QuadVecEnv(num_envs=2, task=ref)
    assert sb3.reset().shape == (2, env.observation_space.shape[0])


def test_a_reference_that_is_no_task_is_refused():
    with pytest.raises(q.InvalidParameterError, match="hover"):
        QuadEnv(task=q.Reference.hover([1.0, 2.0, 3.0]))
    with pytest.raises(q.InvalidParameterError, match="task name, a Reference"):
        QuadEnv(task=3)


def test_over_shared_memory_the_reference_travels_with_the_config():
    from quadnmpc.shm import Server

    ref = _wavy()
    with Server() as srv:
        remote = _core.ShmBatchEnv({"task": ref}, 2, server=srv.name, copy=True)
        local = _core.BatchEnv({"task": ref}, 2)
        np.testing.assert_array_equal(remote.reset(), local.reset())
        a = np.full((2, 4), 0.1)
        for _ in range(10):
            np.testing.assert_array_equal(remote.step(a)[0], local.step(a)[0])
        remote.close()


def test_a_turning_reference_is_observed_as_a_yaw_error():
    ref = _wavy()
    core = _core.BatchEnv({"task": ref}, 1)
    core.reset()
    for _ in range(30):
        core.step(np.zeros((1, 4)))
    x, r = np.asarray(core.states())[0], np.asarray(core.reference_states())[0]
    assert abs(r[5]) > 0.05  # the reference has turned
    assert np.asarray(core.observations())[0][5] == np.float32(x[5] - r[5])
