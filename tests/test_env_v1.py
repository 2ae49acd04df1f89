"""The ``-v1`` envs: a symmetric action map around hover and a tracking reward whose terms sum to
the reward; ``-v0`` keeps the seed's problem."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import quadnmpc  # noqa: F401  (registers the ids)
from oracles.numpy_model import hover_input
from quadnmpc import InvalidParameterError
from quadnmpc.envs import V1_KWARGS, V2_KWARGS, QuadEnv, task_settings
from quadnmpc.vector import QuadVectorEnv

UH = hover_input()
TERMS = (
    "reward_position",
    "reward_attitude",
    "reward_input",
    "reward_termination",
    "reward_velocity",
    "reward_alive",
)


def sat(e: np.ndarray) -> np.ndarray:
    return e / (1.0 + e)


@pytest.mark.parametrize("task", ["hover", "figure8", "spiral"])
def test_v1_ids_use_the_relative_map_the_tracking_reward_and_random_starts(task):
    name = {"hover": "Hover", "figure8": "Figure8", "spiral": "Spiral"}[task]
    v1 = gym.make(f"quadnmpc/{name}-v1").unwrapped
    v0 = gym.make(f"quadnmpc/{name}-v0").unwrapped
    assert v1.config["action_mode"] == "relative" and v1.config["reward"]["kind"] == "tracking"
    assert v1.config["init"]["randomize"] and v1.config["reward"]["termination_penalty"] == 0.0
    assert v0.config["action_mode"] == "normalized" and v0.config["reward"]["kind"] == "cost"
    assert not v0.config["init"]["randomize"]
    assert set(V1_KWARGS) <= set(gym.spec(f"quadnmpc/{name}-v1").kwargs)


@pytest.mark.parametrize("name", ["Hover", "Figure8", "Spiral", "Track"])
def test_v2_ids_are_v1_with_the_action_map_bent_near_hover(name):
    v1 = gym.make(f"quadnmpc/{name}-v1").unwrapped.config
    v2 = gym.make(f"quadnmpc/{name}-v2").unwrapped.config
    assert v1["action_gain"] == 1.0 and v2["action_gain"] == V2_KWARGS["action_gain"] == 0.25
    assert {**v2, "action_gain": 1.0} == v1
    assert task_settings(f"quadnmpc/{name}-v2") == gym.spec(f"quadnmpc/{name}-v2").kwargs
    with pytest.raises(InvalidParameterError, match="-v0"):
        task_settings("quadnmpc/Hover-v0")


@pytest.mark.parametrize("scale", [0.5, 0.2])
def test_relative_action_map_is_symmetric_around_hover_and_clipped(scale):
    env = QuadEnv(task="hover", action_mode="relative", action_scale=scale)
    env.reset(seed=0)
    for a, u in (
        (0.0, UH),
        (1.0, UH * (1 + scale)),
        (-1.0, UH * (1 - scale)),
        (3.0, UH * (1 + scale)),
    ):
        _, _, _, _, info = env.step(np.full(4, a, np.float32))
        np.testing.assert_allclose(info["u"], u, rtol=1e-12)
        env.reset(seed=0)
    # One unit up adds what one unit down removes (v0's map: 95 against 4.9).
    _, _, _, _, up = env.step(np.full(4, 0.3, np.float32))
    env.reset(seed=0)
    _, _, _, _, down = env.step(np.full(4, -0.3, np.float32))
    np.testing.assert_allclose(up["u"] - UH, UH - down["u"], rtol=1e-6)


def test_action_to_input_inverts_the_relative_map():
    env = QuadVectorEnv(1, action_mode="relative", action_scale=0.25)  # kept: closing frees core
    core = env.core
    for a in (-1.0, -0.4, 0.0, 0.7, 1.0):
        u = core.action_to_input(np.full(4, a, np.float32))
        np.testing.assert_allclose(u, UH * (1 + 0.25 * a), rtol=1e-6)
        np.testing.assert_allclose(core.input_to_action(u), a, atol=1e-6)
    # Inputs beyond the relative range map onto its ends.
    np.testing.assert_array_equal(core.input_to_action(np.full(4, 100.0)), 1.0)


def test_action_gain_bends_the_relative_map_and_inverts():
    env = QuadVectorEnv(1, action_mode="relative", action_scale=0.8, action_gain=0.25)
    core = env.core
    for a in (-1.0, -0.6, -0.1, 0.0, 0.05, 0.5, 1.0):
        u = core.action_to_input(np.full(4, a, np.float32))
        want = UH * (1 + 0.8 * (0.25 * a + 0.75 * a**3))
        np.testing.assert_allclose(u, want, rtol=1e-6)
        np.testing.assert_allclose(core.input_to_action(u), a, atol=1e-6)
    # The ends and the experts' bounds are the linear map's.
    assert core.input_bounds == pytest.approx((UH * 0.2, UH * 1.8))
    for bad in (0.0, -0.5, 1.5, float("nan")):
        with pytest.raises(InvalidParameterError, match="action_gain"):
            QuadEnv(action_mode="relative", action_gain=bad)


def test_tracking_reward_terms_sum_to_the_reward_and_follow_the_formula():
    n = 64
    env = QuadVectorEnv(n, task="figure8", **V1_KWARGS, autoreset_mode="SameStep")
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(60):
        a = rng.normal(0, 0.6, (n, 4)).astype(np.float32)
        _, rew, term, trunc, info = env.step(a)
        total = info[TERMS[0]]
        for key in TERMS[1:]:
            total = total + info[key]  # the reward's order of addition
        live = ~(term | trunc)
        ended += int((~live).sum())
        # Rows of ended envs hold the reset in `info`: compare the formula on the others.
        np.testing.assert_array_equal(total[live], rew[live])
        x, ref, u = info["state"][live], info["reference"][live], info["u"][live]
        e_p = np.linalg.norm(x[:, :3] - ref[:, :3], axis=1)
        e_v = np.linalg.norm(x[:, 6:9] - ref[:, 6:9], axis=1)
        e_a = np.linalg.norm(x[:, 3:6] - ref[:, 3:6], axis=1)
        du = ((u / UH - 1.0) ** 2).mean(axis=1)
        np.testing.assert_allclose(info["reward_position"][live], -0.6 * sat(e_p), atol=1e-12)
        np.testing.assert_allclose(info["reward_velocity"][live], -0.15 * sat(e_v), atol=1e-12)
        np.testing.assert_allclose(info["reward_attitude"][live], -0.15 * sat(e_a), atol=1e-12)
        np.testing.assert_allclose(info["reward_input"][live], -0.1 * du, atol=1e-12)
        np.testing.assert_array_equal(info["reward_alive"][live], 1.0)
        # Flying always pays: the default weights keep every step's reward above 0.
        assert (rew[live] > 0).all()
    assert ended > 0, "the test should see episodes end"


def test_position_scale_steepens_the_position_term():
    n = 16
    weights = {"position": 0.5, "position_scale": 0.1}
    env = QuadVectorEnv(n, task="hover", **V1_KWARGS, tracking_weights=weights)
    env.reset(seed=3)
    _, _, _, _, info = env.step(np.zeros((n, 4), np.float32))
    e_p = np.linalg.norm(info["state"][:, :3] - info["reference"][:, :3], axis=1)
    assert (e_p > 0.01).all()
    # σ(e / 0.1) = e / (0.1 + e): half the weight at 0.1 m.
    np.testing.assert_allclose(info["reward_position"], -0.5 * e_p / (0.1 + e_p), atol=1e-12)
    assert env.core.config()["reward"]["position_scale"] == 0.1
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(InvalidParameterError, match="position_scale"):
            QuadEnv(reward="tracking", tracking_weights={"position_scale": bad})


def test_cost_reward_keeps_the_new_terms_at_zero():
    env = QuadEnv(task="figure8")
    env.reset(seed=0)
    _, rew, _, _, info = env.step(np.full(4, 0.1, np.float32))
    assert info["reward_velocity"] == 0.0 and info["reward_alive"] == 0.0
    assert sum(info[k] for k in TERMS) == rew


def test_tracking_weights_are_checked():
    env = QuadEnv(reward="tracking", tracking_weights={"alive": 2.0, "position": 0.1})
    assert env.config["reward"]["alive"] == 2.0 and env.config["reward"]["w_position"] == 0.1
    with pytest.raises(InvalidParameterError, match="tracking_weights"):
        QuadEnv(reward="tracking", tracking_weights={"speed": 1.0})
    with pytest.raises(InvalidParameterError, match="reward"):
        QuadEnv(reward="fun")
    with pytest.raises(InvalidParameterError):
        QuadEnv(reward="tracking", tracking_weights={"alive": float("nan")})
    with pytest.raises(InvalidParameterError, match="action_scale"):
        QuadEnv(action_mode="relative", action_scale=0.0)
