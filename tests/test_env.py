"""Behaviour of the single Gymnasium environment (quadnmpc.envs.QuadEnv)."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import quadnmpc
from oracles.numpy_model import spiral
from quadnmpc.envs import ENV_IDS, QuadEnv, observation_names
from quadnmpc.envs._common import make_core
from quadnmpc.policies import PidPolicy

IDS = list(ENV_IDS)


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env_passes(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped)
    check_env(env)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env_passes_with_every_option_on(env_id):
    env = gym.make(
        env_id,
        randomize_init=True,
        disturbance=["step", "wind", "gusts"],
        domain_randomization={"mass": (0.8, 1.2), "inertia": (0.9, 1.1)},
        lookahead=3,
        expert_in_info=True,
    )
    check_env(env.unwrapped)


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_check_env_passes(env_id):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3's checker reports problems as warnings
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        sb3_checker.check_env(gym.make(env_id).unwrapped)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*symmetric and normalized Box action space.*")
        sb3_checker.check_env(gym.make(env_id, randomize_init=True, action_mode="raw"))


def test_ids_register_on_import_and_through_the_module_prefix():
    assert all(env_id in gym.registry for env_id in IDS)
    env = gym.make("quadnmpc:quadnmpc/Spiral-v0")
    assert isinstance(env.unwrapped, QuadEnv) and env.unwrapped.task == "spiral"
    assert env.spec.max_episode_steps == 300
    assert gym.spec("quadnmpc/Figure8-v0").vector_entry_point == "quadnmpc.vector:QuadVectorEnv"
    quadnmpc.register_envs()  # idempotent


def test_spaces_and_types():
    env = QuadEnv(lookahead=4)
    assert env.observation_space.shape == (24,) and env.observation_space.dtype == np.float32
    assert env.action_space == gym.spaces.Box(-1, 1, (4,), np.float32)
    assert len(observation_names(4)) == 24
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (24,)
    obs2, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert obs2 is not obs
    obs3, *_ = env.step(np.zeros(4, np.float32))
    assert not np.shares_memory(obs2, obs3)
    for key in ("time", "state", "reference", "u", "cost_position", "cost_attitude", "cost_input"):
        assert key in info
    assert info["state"].shape == (12,) and info["reference"].shape == (12,)
    assert info["time"] == pytest.approx(0.1)


def test_seed_start_is_the_papers_and_hover_action_holds_it():
    env = QuadEnv(task="figure8")
    obs, info = env.reset(seed=3)
    np.testing.assert_array_equal(info["state"], np.zeros(12))
    # The figure-8 starts at (0, 0, 1): the vehicle is 1 m below it.
    np.testing.assert_allclose(obs[:3], [0.0, 0.0, -1.0])
    _, reward, *_, info = env.step(np.zeros(4, np.float32))
    np.testing.assert_allclose(info["state"], np.zeros(12), atol=1e-12)
    np.testing.assert_allclose(info["u"], [4.905] * 4)
    total = info["cost_position"] + info["cost_attitude"] + info["cost_input"]
    assert reward == pytest.approx(-0.01 * total)
    assert info["cost_input"] == pytest.approx(0.1 * 4 * 4.905**2)


def test_observation_against_a_numpy_transcription():
    env = QuadEnv(task="spiral", randomize_init=True, lookahead=2)
    obs, info = env.reset(seed=11)
    for _ in range(7):
        obs, *_, info = env.step(env.action_space.sample() * 0.1)
    x, t, phase = info["state"], info["time"], env.core.phase(0)
    tr = phase + t
    p_ref, v_ref = spiral(tr)
    expected = np.concatenate(
        [x[:3] - p_ref, x[3:6], x[6:9] - v_ref, x[9:12]]
        + [spiral(tr + 0.1 * j)[0] - x[:3] for j in (1, 2)]
    )
    np.testing.assert_allclose(obs, expected, rtol=1e-5, atol=1e-5)


def test_same_seed_same_episode_and_unseeded_resets_continue():
    kwargs = dict(
        randomize_init=True, disturbance="gusts", domain_randomization={"mass": (0.5, 1.5)}
    )
    a, b = QuadEnv(**kwargs), QuadEnv(**kwargs)
    oa, _ = a.reset(seed=42)
    ob, _ = b.reset(seed=42)
    np.testing.assert_array_equal(oa, ob)
    actions = [a.action_space.sample() for _ in range(20)]
    for act in actions:
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1] == rb[1]
    oa2, _ = a.reset()
    ob2, _ = b.reset()
    np.testing.assert_array_equal(oa2, ob2)
    assert not np.array_equal(oa2, oa)
    assert a.core.params(0) == b.core.params(0)
    oc, _ = QuadEnv(**kwargs).reset(seed=43)
    assert not np.array_equal(oc, oa)


def test_bad_actions_raise_value_errors_naming_the_problem():
    env = QuadEnv()
    env.reset(seed=0)
    before = env.state
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((1, 4), np.float32))
    with pytest.raises(ValueError, match="dtype"):
        env.step(np.zeros(4, np.complex128))
    with pytest.raises(ValueError, match="dtype"):
        env.step(np.array(["a", "b", "c", "d"]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(5, np.int64))
    with pytest.raises(ValueError, match="dtype"):
        env.step("abcd")
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([0, np.nan, 0, 0], np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([0, 0, np.inf, 0]))
    with pytest.raises(quadnmpc.NonFiniteError):
        env.step(np.array([0, 0, 0, -np.inf], np.float32))
    np.testing.assert_array_equal(env.state, before)
    assert env.time == 0.0
    env.step([0.0, 0.0, 0.0, 0.0])  # a list of floats is accepted


@pytest.mark.parametrize("dtype", [np.int8, np.int64, np.uint16, np.bool_, np.float16])
def test_integer_bool_and_half_arrays_step_as_the_list_of_their_values(dtype):
    """One rule for arrays and lists: an integer, boolean or float16 action array steps exactly
    as the list of the same numbers (converted to float64), in a single env and a batch."""
    values = [1, 0, -1, 0] if np.issubdtype(dtype, np.signedinteger) else [1, 0, 0, 1]
    a, b = QuadEnv(), QuadEnv()
    a.reset(seed=3)
    b.reset(seed=3)
    oa, ra, *_ = a.step(np.array(values, dtype=dtype))
    ob, rb, *_ = b.step([float(v) for v in values])
    np.testing.assert_array_equal(oa, ob)
    assert ra == rb
    core, other = make_core(2, task="figure8"), make_core(2, task="figure8")
    for c in (core, other):
        c.seed([5, 6])
        c.reset()
    batch = np.array([values, values[::-1]], dtype=dtype)
    np.testing.assert_array_equal(core.step(batch)[0], other.step(batch.astype(float).tolist())[0])


def test_out_of_range_actions_are_clipped():
    a, b = QuadEnv(), QuadEnv()
    a.reset(seed=0)
    b.reset(seed=0)
    oa, *_, ia = a.step(np.array([5.0, -7.0, 1.0, 0.5], np.float32))
    ob, *_, ib = b.step(np.array([1.0, -1.0, 1.0, 0.5], np.float32))
    np.testing.assert_array_equal(oa, ob)
    np.testing.assert_allclose(ia["u"][:2], [100.0, 0.0])


def test_action_map_is_piecewise_linear_and_raw_mode_takes_u():
    env = QuadEnv()
    np.testing.assert_allclose(
        env.action_to_input([-1, 0, 1, 0.5]), [0, 4.905, 100, 4.905 + 0.5 * 95.095]
    )
    np.testing.assert_allclose(
        env.input_to_action([0, 4.905, 100, 2.4525]), [-1, 0, 1, -0.5], atol=1e-6
    )
    raw = QuadEnv(action_mode="raw")
    assert raw.action_space == gym.spaces.Box(0, 100, (4,), np.float32)
    raw.reset(seed=0)
    *_, info = raw.step(np.array([4.905, 4.905, 200.0, -3.0], np.float32))
    np.testing.assert_allclose(info["u"], [4.905, 4.905, 100.0, 0.0], rtol=1e-6)


def test_step_before_reset_and_after_close_raise():
    env = QuadEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4, np.float32))
    env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros(4, np.float32))
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()


def test_termination_limits_and_truncation():
    env = QuadEnv(task="hover", max_tilt=0.5)
    env.reset(seed=0, options={"state": [0, 0, 1, 0.6, 0, 0, 0, 0, 0, 0, 0, 0]})
    _, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
    assert terminated and not truncated and info["done_reason"] == "tilt"
    assert reward < -299.0  # includes the termination penalty: 1 per remaining step
    env.reset(seed=0, options={"state": [6, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0]})
    *_, terminated, _, info = env.step(np.zeros(4, np.float32))
    assert terminated and info["done_reason"] == "position_error"
    short = QuadEnv(task="hover", max_episode_steps=5)
    short.reset(seed=0)
    flags = [short.step(np.zeros(4, np.float32))[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]


def test_gym_make_truncates_at_300_steps():
    env = gym.make("quadnmpc/Hover-v0")
    env.reset(seed=0)
    policy = PidPolicy(env)
    steps, done = 0, False
    obs = None
    while not done:
        action, _ = policy.predict(obs if obs is not None else np.zeros(27, np.float32))
        obs, _, terminated, truncated, _ = env.step(action)
        steps += 1
        done = terminated or truncated
    assert steps == 300 and truncated and not terminated


def test_seed_disturbance_pushes_along_x_at_15_s():
    env = QuadEnv(task="hover", disturbance="step")
    env.reset(seed=0, options={"state": [0, 0, 1] + [0] * 9})
    for _ in range(150):
        *_, info = env.step(np.zeros(4, np.float32))
    assert info["state"][6] == pytest.approx(0.0, abs=1e-9)
    *_, info = env.step(np.zeros(4, np.float32))
    assert info["state"][6] == pytest.approx(5.0 / 2.0 * 0.1, rel=1e-9)  # F/m · T


def test_domain_randomization_draws_parameters_within_the_ranges():
    env = QuadEnv(domain_randomization={"mass": (0.8, 1.2), "thrust_coeff": (0.9, 1.1)})
    masses = []
    for seed in range(20):
        env.reset(seed=seed)
        p = env.core.params(0)
        masses.append(p["mass"])
        assert 0.9 <= p["thrust_coeff"] <= 1.1 and p["ixx"] == 1.2
    assert min(masses) >= 1.6 and max(masses) <= 2.4 and np.std(masses) > 0.05
    with pytest.raises(ValueError, match="domain_randomization"):
        QuadEnv(domain_randomization={"length": (1, 2)})
    with pytest.raises(ValueError):
        QuadEnv(domain_randomization={"mass": (1.2, 0.8)})


def test_render_rgb_array_shows_an_image():
    env = gym.make("quadnmpc/Figure8-v0", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    image = env.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert image.std() > 1.0  # something was drawn
    env.close()


def test_expert_in_info_gives_the_nmpc_action_for_the_new_state():
    env = QuadEnv(expert_in_info=True)
    obs, info = env.reset(seed=0)
    action = info["expert_action"]
    assert action.shape == (4,) and action.dtype == np.float32
    assert np.all(np.abs(action) <= 1.0)
    *_, info = env.step(action)
    assert "expert_action" in info


def test_invalid_arguments_are_rejected():
    with pytest.raises(ValueError):
        QuadEnv(task="circle")
    with pytest.raises(ValueError):
        QuadEnv(render_mode="ascii")
    with pytest.raises(ValueError):
        QuadEnv(dt=-0.1)
    with pytest.raises(ValueError):
        QuadEnv(disturbance="tornado")
    with pytest.raises(ValueError):
        QuadEnv(expert="lqr")
