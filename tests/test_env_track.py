"""``task="track"`` (``quadnmpc/Track-v1``): a new reference every episode, drawn from the env's
seed, observed and rewarded against, flown by the env's expert, in every env class (single,
vector, SB3, shared memory), pickled with its episode."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import quadnmpc as q
from quadnmpc import _core
from quadnmpc.envs import QuadEnv
from quadnmpc.sb3 import QuadVecEnv
from quadnmpc.vector import QuadVectorEnv


def _is_seed_task(r: q.Reference) -> bool:
    return any(r == q.Reference.by_name(n) for n in ("spiral", "figure8", "hover"))


def test_the_track_id_passes_gymnasiums_checker_and_draws_a_reference_per_episode() -> None:
    env = gym.make("quadnmpc/Track-v1")
    check_env(env.unwrapped, skip_render_check=True)
    core = env.unwrapped._core
    seen = []
    for k in range(12):
        env.reset(seed=100 + k)
        seen.append(core.episode_reference(0))
    assert env.unwrapped.task == "track"
    random = [r for r in seen if not _is_seed_task(r)]
    assert len(random) >= 6  # three quarters are random references
    assert all(a != b for i, a in enumerate(random) for b in random[:i])
    # A seed reproduces its episode's reference.
    env.reset(seed=105)
    assert core.episode_reference(0) == seen[5]


def test_a_random_reference_is_reference_random_of_the_drawn_seed() -> None:
    """The draw order is documented: a unit draw against ``seed_tasks``, then the seed of
    ``Reference.random`` (the next 64 random bits of the env's xoshiro256++)."""
    from support import xoshiro256pp

    core = _core.BatchEnv({"task": {"track": {"seed_tasks": 0.0}}}, 1)
    core.seed([42])
    core.reset()
    rng = xoshiro256pp(42)
    rng()  # the unit draw against seed_tasks
    assert core.episode_reference(0) == q.Reference.random(rng())


def test_the_observation_is_against_the_episodes_reference() -> None:
    env = QuadEnv(task="track", randomize_init=True, expert="tuned")
    env.reset(seed=7)
    ref = env._core.episode_reference(0)
    for _ in range(25):
        obs, _, term, _, info = env.step(env.expert_action())
        assert not term
        t = info["time"] + env._core.phase(0)
        np.testing.assert_allclose(info["reference"][:3], ref.position(t), atol=1e-12)
        np.testing.assert_allclose(obs[:3], info["state"][:3] - ref.position(t), atol=1e-5)
        np.testing.assert_allclose(obs[12:15], ref.position(t + 0.1) - info["state"][:3],
                                   atol=1e-5)  # fmt: skip


def test_track_options_change_the_distribution_and_bad_ones_are_typed_errors() -> None:
    slow = QuadEnv(task={"track": {"seed_tasks": 0.0, "max_speed": 0.5, "start": [1, 2, 3]}})
    assert slow.config["task"]["track"]["limits"]["max_speed"] == 0.5
    for seed in range(5):
        slow.reset(seed=seed)
        r = slow._core.episode_reference(0)
        t = np.arange(0.0, 30.0, 0.05)
        assert np.linalg.norm(r.velocity(t), axis=1).max() <= 0.5 + 1e-6
        np.testing.assert_allclose(r.position(0.0), [1, 2, 3], atol=1e-12)
    only_seed = QuadEnv(task={"track": {"seed_tasks": 1.0}})
    for seed in range(10):
        only_seed.reset(seed=seed)
        assert _is_seed_task(only_seed._core.episode_reference(0))
    with pytest.raises(q.InvalidParameterError, match="unknown track option 'speed'"):
        QuadEnv(task={"track": {"speed": 1.0}})
    with pytest.raises(q.InvalidParameterError, match="seed_tasks"):
        QuadEnv(task={"track": {"seed_tasks": 2.0}})
    with pytest.raises(q.InvalidParameterError, match="max_jerk"):
        QuadEnv(task={"track": {"max_jerk": 0.0}})
    with pytest.raises(q.InvalidParameterError, match="task name, a Reference"):
        QuadEnv(task={"spiral": {}})


def test_the_experts_fly_each_episodes_reference() -> None:
    """Random references only, from the seed's ``X(0) = 0`` (1 m below their start): an expert
    that flew the task's stand-in (the figure-8) would end far from them."""
    task = {"track": {"seed_tasks": 0.0}}
    vec = QuadVectorEnv(4, task=task, max_episode_steps=150, expert_in_info=True)
    obs, info = vec.reset(seed=3)
    late = []
    for k in range(150):
        obs, _, term, trunc, info = vec.step(info["expert_action"])
        assert not term.any(), k
        if k >= 100:
            late.append(np.linalg.norm(info["state"][:, :3] - info["reference"][:, :3], axis=1))
    assert np.max(late) < 0.1


def test_a_batch_equals_single_envs_and_pickles_with_its_episode() -> None:
    vec = QuadVectorEnv(3, task="track", randomize_init=True)
    vec.reset(seed=[11, 12, 13])
    single = QuadEnv(task="track", randomize_init=True)
    single.reset(seed=12)
    a = np.full((3, 4), 0.05, np.float32)
    for _ in range(10):
        o, *_ = vec.step(a)
        s, *_ = single.step(a[1])
    np.testing.assert_array_equal(o[1], s)
    back = pickle.loads(pickle.dumps(single))
    assert back._core.episode_reference(0) == single._core.episode_reference(0)
    for _ in range(10):
        np.testing.assert_array_equal(back.step(a[0])[0], single.step(a[0])[0])
    sb3 = QuadVecEnv(num_envs=2, task="track")
    assert sb3.reset().shape == (2, single.observation_space.shape[0])
    assert sb3.get_attr("task") == ["track", "track"]


def test_the_shared_memory_env_flies_the_same_track_episodes() -> None:
    from support import assert_same

    from quadnmpc.shm import Server, ShmVectorEnv

    kw = dict(task="track", randomize_init=True, max_episode_steps=60, expert_in_info=True)
    with Server() as srv:
        shm = ShmVectorEnv(3, server=srv, **kw)
        ref = QuadVectorEnv(3, **kw)
        assert_same(shm.reset(seed=4), ref.reset(seed=4))
        rng = np.random.default_rng(1)
        for k in range(130):  # two autoresets: new references on both sides
            a = rng.uniform(-0.3, 0.3, (3, 4)).astype(np.float32)
            assert_same(shm.step(a), ref.step(a), f"step {k}")
        shm.close()
        ref.close()
