"""Obstacle envs: the ids, a scene per episode from the env's seed, the observation of the
nearest surfaces against ``Scene.nearest``, collision termination, ``info["cost"]`` and
``info["clearance"]`` in the single and vector envs, and typed errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import quadnmpc as q
from quadnmpc.envs import OBSTACLE_KWARGS
from quadnmpc.envs.quad_env import QuadEnv, observation_names

IDS = list(OBSTACLE_KWARGS)


@pytest.mark.parametrize("env_id", IDS)
def test_obstacle_ids_pass_gymnasiums_checker_and_observe_the_surfaces(env_id) -> None:
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs.shape == (12 + 3 * 5 + 4 * 4,)
    names = observation_names(5, obstacles=4)
    assert len(names) == obs.size and names[-1] == "obs4_clearance" and names[27] == "obs1_dx"
    core = env.unwrapped._core
    scene = core.scene(0)
    assert isinstance(scene, q.Scene) and len(scene) > 0
    for _ in range(30):
        obs, _, term, trunc, info = env.step(env.action_space.sample() * 0.1)
        state = info["state"]
        index, clearance, gradient = scene.nearest(state[:3], k=4, reach=3.0)
        block = obs[-16:].reshape(4, 4)
        m = len(index)
        np.testing.assert_allclose(block[:m, 3], clearance, atol=1e-5)
        to = -gradient * (clearance + scene.vehicle_radius)[:, None]
        np.testing.assert_allclose(block[:m, :3], to, atol=1e-5)
        np.testing.assert_array_equal(block[m:], np.tile([0, 0, 0, 3.0], (4 - m, 1)))
        assert info["clearance"] == pytest.approx(scene.clearance(state[:3]), abs=1e-12)
        assert info["cost"] == float(info["clearance"] < 0)
        if term or trunc:
            break


def test_each_episode_draws_its_scene_from_the_seed() -> None:
    env = gym.make("quadnmpc/Forest-v1")
    env.reset(seed=5)
    a = env.unwrapped._core.scene(0)
    env.reset()
    b = env.unwrapped._core.scene(0)
    env.reset(seed=5)
    assert env.unwrapped._core.scene(0) == a
    assert a != b


def test_a_collision_terminates_with_cost_one() -> None:
    ball = q.Scene([{"kind": "sphere", "center": (0.0, 0.0, 0.2), "radius": 0.3}])
    env = QuadEnv(task="hover", obstacles=ball)
    env.reset(seed=0)
    for _ in range(30):
        _, _, term, _, info = env.step(-np.ones(4, dtype=np.float32))  # no thrust: it falls
        if term:
            break
        assert info["cost"] == 0.0 and info["clearance"] >= 0.0
    assert term and info["done_reason"] == "collision"
    assert info["cost"] == 1.0 and info["clearance"] < 0.0
    # Without termination the flight goes on in collision, paying the cost.
    env = QuadEnv(task="hover", obstacles={"scene": ball, "terminate_on_collision": False})
    env.reset(seed=0)
    costs = [env.step(-np.ones(4, dtype=np.float32))[4]["cost"] for _ in range(15)]
    assert sum(costs) >= 2


def test_the_vector_env_carries_cost_and_clearance() -> None:
    envs = gym.make_vec("quadnmpc/Figure8Pillars-v1", num_envs=3)
    obs, infos = envs.reset(seed=7)
    assert obs.shape == (3, 12 + 15 + 16)
    for _ in range(5):
        obs, _, _, _, infos = envs.step(envs.action_space.sample() * 0.1)
    assert infos["cost"].shape == (3,) and infos["clearance"].shape == (3,)
    assert np.all(np.isfinite(infos["clearance"]))
    envs.close()


def test_obstacle_free_envs_report_an_infinite_clearance() -> None:
    env = gym.make("quadnmpc/Figure8-v1")
    _, info = env.reset(seed=0)
    assert info["clearance"] == np.inf and info["cost"] == 0.0
    assert env.unwrapped._core.scene(0) is None


def test_bad_obstacles_are_typed_errors() -> None:
    with pytest.raises(q.InvalidParameterError, match="volcano"):
        QuadEnv(obstacles="volcano")
    with pytest.raises(q.InvalidParameterError, match="obstacles"):
        QuadEnv(obstacles=3)
    inside = q.Scene([{"kind": "sphere", "center": (0.0, 0.0, 1.0), "radius": 0.2}])
    with pytest.raises(q.InvalidParameterError, match="task start"):
        QuadEnv(task="figure8", obstacles=inside)
    with pytest.raises(q.InvalidParameterError, match="range"):
        QuadEnv(obstacles={"scene": "forest", "range": -1.0})
    with pytest.raises(q.InvalidParameterError, match="radius"):
        QuadEnv(obstacles={"scene": {"forest": {"spec": {"radius": [-1.0, 0.2]}}}})
    for margin in (-0.1, 1.5, float("nan")):
        with pytest.raises(q.InvalidParameterError, match="obstacles.expert_margin"):
            QuadEnv(obstacles={"scene": "forest", "expert_margin": margin})


def fly_the_expert(env, seed: int) -> tuple[list[float], list[str], bool]:
    """One episode of ``env`` flown by its expert from ``reset(seed=seed)``: each step's
    clearance and done reason, and whether it ended by truncation."""
    env.reset(seed=seed)
    clearances, reasons = [], []
    while True:
        _, _, term, trunc, info = env.step(env.unwrapped.expert_action())
        clearances.append(info["clearance"])
        reasons.append(info["done_reason"])
        if term or trunc:
            return clearances, reasons, bool(trunc)


def test_the_experts_margin_is_the_envs_expert_margin() -> None:
    """``expert_margin`` is the clearance the env's NMPC expert keeps: the default (the NMPC's
    0.1 m) is held to the solver's tolerance through the forest; asked for 0.2 m it keeps that
    and still gets through; asked for 0.3 m, more than the forest's gaps leave, it keeps the
    margin and falls behind the reference (the env ends the episode on the position error)
    rather than squeeze through on its slack (which it did, at 0.20-0.21 m, when the slack's
    price was 1e4)."""
    def least(margin=None):
        extra = {} if margin is None else {"expert_margin": margin}
        env = gym.make("quadnmpc/Forest-v1", max_episode_steps=150,
                       obstacles={"scene": "forest", **extra})  # fmt: skip
        out = []
        for seed in (0, 1):
            clearances, reasons, truncated = fly_the_expert(env, seed)
            out.append((min(clearances), truncated, reasons[-1]))
        return out

    for margin in (None, 0.2):
        kept = least(margin)
        want = 0.1 if margin is None else margin
        assert all(t and want - 0.005 < c < want + 0.01 for c, t, _ in kept), kept
    wide = least(0.3)
    assert all(c > 0.295 and r == "position_error" for c, _, r in wide), wide


@pytest.mark.parametrize("env_id", ["quadnmpc/Forest-v1", "quadnmpc/Figure8Pillars-v1"])
def test_the_envs_nmpc_expert_avoids_the_episodes_obstacles(env_id) -> None:
    """The expert is built with each episode's scene: flying its actions never collides."""
    env = gym.make(env_id, max_episode_steps=150)
    for seed in (0, 1):
        clearances, reasons, truncated = fly_the_expert(env, seed)
        assert "collision" not in reasons
        assert truncated and min(clearances) > 0.0


def test_the_shared_memory_env_carries_the_obstacles_bit_for_bit() -> None:
    from support import assert_same

    from quadnmpc.shm import Server, ShmVectorEnv
    from quadnmpc.vector import QuadVectorEnv

    kw = dict(task=q.Reference.line([0, 0, 1], [1, 0, 0], 20.0), obstacles="forest",
              randomize_init=True, max_episode_steps=80, expert_in_info=True)  # fmt: skip
    with Server() as srv:
        shm = ShmVectorEnv(3, server=srv, **kw)
        ref = QuadVectorEnv(3, **kw)
        assert_same(shm.reset(seed=4), ref.reset(seed=4))
        rng = np.random.default_rng(1)
        for k in range(120):
            a = rng.uniform(-0.5, 0.5, (3, 4)).astype(np.float32)
            got, want = shm.step(a), ref.step(a)
            assert_same(got, want, f"step {k}")
        assert np.isfinite(want[4]["clearance"]).all()
        shm.close()
        ref.close()
