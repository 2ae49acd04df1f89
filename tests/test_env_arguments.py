"""One test per env argument that checks its effect, every wrapper forwarding every argument, and
the env's experts equal to the controllers they name."""


import gymnasium as gym
import numpy as np
import pytest

import quadnmpc
from quadnmpc.envs import QuadEnv
from quadnmpc.vector import QuadVectorEnv

ZERO = np.zeros(4, np.float32)
HOVER = quadnmpc.QuadParams().hover_input


def _reset(seed: int = 0, **kw) -> tuple[QuadEnv, dict]:
    env = QuadEnv(**kw)
    _, info = env.reset(seed=seed)
    return env, info


#: A non-default value of every constructor argument (``render_mode`` and the experts are
#: tested below).
NON_DEFAULT = {
    "task": "spiral",
    "lookahead": 2,
    "lookahead_stride": 3,
    "action_mode": "raw",
    "randomize_init": True,
    "init_noise": {"position": 0.1, "attitude": 0.05, "velocity": 0.2, "rates": 0.01},
    "random_phase": False,
    "seed_start_probability": 0.5,
    "disturbance": ["wind", "gusts"],
    "step_disturbance": (2.0, (0.0, 1.5, -0.5)),
    "wind_range": (1.0, 1.5),
    "gusts": {"max_force": 2.0, "min_duration": 0.3, "max_duration": 0.9, "calm_probability": 0.2},
    "domain_randomization": {"mass": (0.9, 1.1), "inertia": (0.8, 1.2),
                             "thrust_coeff": (0.95, 1.05), "drag_coeff": (0.5, 2.0)},
    "substeps": 3,
    "integrator": "euler",
    "dt": 0.05,
    "max_episode_steps": 77,
    "q_position": (1.0, 2.0, 3.0),
    "q_attitude": (0.5, 0.25, 0.125),
    "r_input": 0.03,
    "reward_scale": 0.2,
    "termination_penalty": 3.0,
    "max_tilt": 1.0,
    "max_position_error": 7.0,
    "u_min": 1.0,
    "u_max": 60.0,
    "params": {"mass": 2.5, "ixx": 1.3},
}  # fmt: skip


@pytest.mark.parametrize("name", list(NON_DEFAULT))
def test_every_wrapper_forwards_every_argument_to_rust(name):
    kw = {name: NON_DEFAULT[name]}
    single = QuadEnv(**kw).config
    assert single != QuadEnv().config, f"{name} changed nothing"
    assert QuadVectorEnv(2, **kw).config == single | {"autoreset": "next_step"}
    made = gym.make("quadnmpc/Figure8-v0", **kw)
    made.reset(seed=0)  # under gym.make the episode length is TimeLimit's, read at reset
    assert made.unwrapped.config == single
    pytest.importorskip("stable_baselines3")
    from quadnmpc.sb3 import QuadVecEnv

    assert QuadVecEnv(2, **kw).config == single | {"autoreset": "same_step"}


def test_task_sets_the_reference():
    for task, at in (("spiral", lambda t: (np.sin(t), np.cos(t), t)),
                     ("figure8", lambda t: (np.sin(t), np.sin(t) * np.cos(t), 1.0)),
                     ("hover", lambda t: (0.0, 0.0, 1.0))):  # fmt: skip
        env, _ = _reset(task=task)
        for _ in range(7):
            info = env.step(ZERO)[4]
        np.testing.assert_allclose(info["reference"][:3], at(0.7), atol=1e-12)


def test_lookahead_and_its_stride_set_the_reference_points():
    env, _ = _reset(task="figure8", lookahead=3, lookahead_stride=2)
    obs, *_, info = env.step(ZERO)
    assert obs.shape == (12 + 9,) and env.observation_space.shape == (21,)
    x = info["state"]
    for j in range(1, 4):
        t = 0.1 + j * 2 * 0.1
        pj = np.array([np.sin(t), np.sin(t) * np.cos(t), 1.0])
        np.testing.assert_allclose(obs[12 + 3 * (j - 1):15 + 3 * (j - 1)], pj - x[:3], atol=1e-6)


def test_action_mode_raw_takes_the_input_itself():
    env, _ = _reset(action_mode="raw")
    u = np.array([1.0, 2.0, 3.0, 250.0], np.float32)
    np.testing.assert_array_equal(env.step(u)[4]["u"], [1.0, 2.0, 3.0, 100.0])
    assert env.action_space.low[0] == 0.0 and env.action_space.high[0] == 100.0
    normalized, _ = _reset()
    np.testing.assert_allclose(normalized.step(ZERO)[4]["u"], [HOVER] * 4)


def test_u_min_and_u_max_bound_the_map():
    env, _ = _reset(u_min=1.0, u_max=60.0)
    u = env.step(np.array([-1, 1, -0.5, 0.5], np.float32))[4]["u"]
    expected = [1.0, 60.0, 1.0 + 0.5 * (HOVER - 1.0), HOVER + 0.5 * (60 - HOVER)]
    np.testing.assert_allclose(u, expected)


def test_randomize_init_init_noise_and_random_phase():
    _, fixed = _reset(task="spiral")
    np.testing.assert_array_equal(fixed["state"], np.zeros(12))
    env, a = _reset(1, task="spiral", randomize_init=True)
    _, b = _reset(2, task="spiral", randomize_init=True)
    assert not np.array_equal(a["state"], b["state"]) and env.core.phase(0) != 0.0
    noise = {"position": 0.0, "attitude": 0.0, "velocity": 0.0, "rates": 0.0}
    env, c = _reset(3, task="spiral", randomize_init=True, init_noise=noise, random_phase=False)
    assert env.core.phase(0) == 0.0
    np.testing.assert_allclose(c["state"], c["reference"], atol=1e-15)
    widths = {"position": 0.0, "attitude": 0.3, "velocity": 0.0, "rates": 0.0}
    for seed in range(20):
        _, d = _reset(seed, task="hover", randomize_init=True, init_noise=widths)
        assert np.all(np.abs(d["state"][3:6]) <= 0.3) and np.any(d["state"][3:6] != 0.0)
        np.testing.assert_allclose(d["state"][:3], [0, 0, 1], atol=0)


def test_seed_start_probability_mixes_the_seeds_start_into_random_starts():
    zero = [np.array_equal(_reset(s, randomize_init=True, seed_start_probability=0.3)[1]["state"],
                           np.zeros(12)) for s in range(300)]  # fmt: skip
    assert 60 <= sum(zero) <= 120  # Binomial(300, 0.3): mean 90, sd 7.9
    env, info = _reset(next(s for s, z in enumerate(zero) if z), randomize_init=True,
                       seed_start_probability=0.3)  # fmt: skip
    assert env.core.phase(0) == 0.0
    np.testing.assert_array_equal(info["reference"][:3], [0.0, 0.0, 1.0])
    # Always the seed's start with p = 1.
    for s in range(5):
        np.testing.assert_array_equal(
            _reset(s, randomize_init=True, seed_start_probability=1.0)[1]["state"], np.zeros(12)
        )
    # p = 0 draws nothing: the random starts of every seed are those without the argument.
    for s in range(5):
        np.testing.assert_array_equal(
            _reset(s, randomize_init=True, seed_start_probability=0.0)[1]["state"],
            _reset(s, randomize_init=True)[1]["state"],
        )
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(quadnmpc.InvalidParameterError, match="seed_start_probability"):
            QuadEnv(randomize_init=True, seed_start_probability=bad)


def test_step_disturbance_and_its_full_direction():
    env, _ = _reset(task="hover", step_disturbance=(0.3, (0.0, 1.5, -0.5)))
    forces = []
    for _ in range(5):
        forces.append(env.core.disturbance_forces()[0].copy())
        env.step(ZERO)
    np.testing.assert_array_equal(forces[:3], np.zeros((3, 3)))
    np.testing.assert_array_equal(forces[3:], [[0.0, 1.5, -0.5]] * 2)
    env, _ = _reset(task="hover", disturbance="step")
    for _ in range(150):
        env.step(ZERO)
    np.testing.assert_array_equal(env.core.disturbance_forces()[0], [5.0, 0.0, 0.0])


def test_wind_range_sets_the_horizontal_wind_magnitude():
    for seed in range(10):
        env, _ = _reset(seed, task="hover", wind_range=(1.25, 1.25))
        f = env.core.disturbance_forces()[0]
        assert f[2] == 0.0 and np.isclose(np.hypot(f[0], f[1]), 1.25, atol=1e-12)
    env, _ = _reset(task="hover", disturbance="wind")
    lo, hi = quadnmpc._core.DEFAULT_WIND_RANGE
    assert lo <= np.linalg.norm(env.core.disturbance_forces()[0]) <= hi


def test_gusts_follow_their_settings():
    calm, _ = _reset(task="hover", gusts={"max_force": 0.0})
    strong, _ = _reset(task="hover", gusts={"max_force": 4.0, "calm_probability": 0.0,
                                           "min_duration": 0.2, "max_duration": 0.2})  # fmt: skip
    seen = []
    for _ in range(30):
        assert np.all(calm.core.disturbance_forces()[0] == 0.0)
        seen.append(strong.core.disturbance_forces()[0].copy())
        calm.step(ZERO)
        strong.step(ZERO)
    norms = np.linalg.norm(seen, axis=1)
    assert np.all(norms <= 4.0) and np.all(norms > 0.0)
    # A new segment every 0.2 s = 2 steps: about 15 changes in 30 steps, never two in a row.
    changes = np.flatnonzero(np.any(np.diff(seen, axis=0) != 0.0, axis=1))
    assert 13 <= len(changes) <= 15 and np.all(np.diff(changes) >= 2)


def test_domain_randomization_scales_each_parameter():
    nominal = quadnmpc.QuadParams().to_dict()
    dr = {"mass": (1.5, 1.5), "inertia": (0.5, 0.5), "thrust_coeff": (2.0, 2.0),
          "drag_coeff": (3.0, 3.0)}  # fmt: skip
    env, _ = _reset(domain_randomization=dr)
    p = env.core.params(0)
    assert p["mass"] == 1.5 * nominal["mass"]
    assert (p["ixx"], p["iyy"], p["izz"]) == tuple(0.5 * nominal[k] for k in ("ixx", "iyy", "izz"))
    assert p["thrust_coeff"] == 2.0 * nominal["thrust_coeff"]
    assert p["drag_coeff"] == 3.0 * nominal["drag_coeff"]


@pytest.mark.parametrize("integrator,substeps", [("rk4", 4), ("rk4", 2), ("euler", 3)])
def test_substeps_integrator_and_dt_set_the_plant(integrator, substeps):
    x0 = np.array([0.1, -0.2, 1.0, 0.05, -0.04, 0.3, 0.2, 0.1, -0.1, 0.02, 0.01, -0.03])
    env = QuadEnv(task="hover", substeps=substeps, integrator=integrator, dt=0.05)
    env.reset(seed=0, options={"state": x0})
    a = np.array([0.1, -0.05, 0.2, 0.0], np.float32)
    info = env.step(a)[4]
    plant = quadnmpc.Plant(substeps=substeps, integrator=integrator)
    # The same formulas; the env's scalar path and the plant's lane kernel may round apart.
    np.testing.assert_allclose(info["state"], plant.step(x0, info["u"], 0.05), rtol=1e-13)
    other = quadnmpc.Plant(substeps=substeps + 1, integrator=integrator)
    assert not np.allclose(info["state"], other.step(x0, info["u"], 0.05), rtol=1e-13, atol=0)
    assert info["time"] == 0.05


def test_reward_weights_and_scale():
    base, _ = _reset()
    weighted, _ = _reset(q_position=(2.0, 4.0, 6.0), q_attitude=(3.0, 3.0, 3.0), r_input=0.2,
                         reward_scale=0.5)  # fmt: skip
    x0 = [0.3, -0.2, 0.9, 0.1, -0.1, 0.2, 0, 0, 0, 0, 0, 0]
    base.reset(options={"state": x0})
    weighted.reset(options={"state": x0})
    b, w = base.step(ZERO)[4], weighted.step(ZERO)[4]
    e = b["state"][:3] - b["reference"][:3]
    assert np.isclose(w["cost_position"], 2 * e[0] ** 2 + 4 * e[1] ** 2 + 6 * e[2] ** 2, rtol=1e-12)
    assert np.isclose(w["cost_attitude"], 3 * b["cost_attitude"], rtol=1e-12)
    assert np.isclose(w["cost_input"], 2 * b["cost_input"], rtol=1e-12)
    assert w["reward_position"] == -0.5 * w["cost_position"]
    assert b["reward_input"] == -0.01 * b["cost_input"]


def test_termination_limits_and_penalty():
    tilted = [0, 0, 1, 0.5, 0, 0, 0, 0, 0, 0, 0, 0]
    env, _ = _reset(task="hover", max_tilt=0.4, termination_penalty=3.0)
    env.reset(options={"state": tilted})
    *_, term, _, info = env.step(ZERO)
    assert term and info["done_reason"] == "tilt" and info["reward_termination"] == -3.0 * 299
    default, _ = _reset(task="hover")
    default.reset(options={"state": tilted})
    assert not default.step(ZERO)[2]
    far, _ = _reset(task="figure8", max_position_error=0.5)  # X(0) = 0 is 1 m off
    *_, term, _, info = far.step(ZERO)
    assert term and info["done_reason"] == "position_error"
    assert not _reset(task="figure8")[0].step(ZERO)[2]


def test_params_set_the_vehicle():
    env, _ = _reset(params={"mass": 3.0})
    u = env.step(ZERO)[4]["u"]
    np.testing.assert_allclose(u, [3.0 * 9.81 / 4] * 4)
    assert env.core.params(0)["mass"] == 3.0
    env, _ = _reset(params=quadnmpc.QuadParams(mass=2.5))
    assert env.core.params(0)["mass"] == 2.5


@pytest.mark.parametrize("preset,atol", [("paper", 0.0), ("tuned", 1e-5)])
def test_the_envs_nmpc_expert_is_the_nmpc_it_names(preset, atol):
    """Along a rollout flown by the expert, its actions are those of ``Nmpc(preset).solve``
    (the same warm-started sequence of OCPs). Bit for bit for the paper preset; the tuned one's
    disturbance observer is told the input the env applied (the float32 action's), which
    ``Nmpc.control`` cannot know, so it agrees to 1e-5 there."""
    env = QuadEnv(task="figure8", expert_in_info=True, expert=preset)
    _, info = env.reset(seed=0)
    nmpc = quadnmpc.Nmpc(preset)
    ref = quadnmpc.Reference.figure8()
    for _ in range(25):
        u = nmpc.control(info["time"], info["state"], ref)
        np.testing.assert_allclose(info["expert_action"], env.input_to_action(u), atol=atol, rtol=0)
        info = env.step(info["expert_action"])[4]
    other = quadnmpc.Nmpc("tuned" if preset == "paper" else "paper")
    u = other.control(info["time"], info["state"], ref)
    assert not np.allclose(info["expert_action"], env.input_to_action(u), atol=1e-3)


def test_the_envs_pid_expert_is_the_pid():
    env = QuadEnv(task="spiral", expert_in_info=True, expert="pid")
    _, info = env.reset(seed=0)
    pid = quadnmpc.Pid()
    ref = quadnmpc.Reference.spiral()
    for _ in range(25):
        u = pid.control(info["time"], info["state"], ref)
        np.testing.assert_array_equal(info["expert_action"], env.input_to_action(u))
        info = env.step(info["expert_action"])[4]
    assert "expert_action" not in QuadEnv().reset(seed=0)[1]


def test_policies_read_a_dummy_vec_env_in_order():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from quadnmpc.policies import PidPolicy

    envs = DummyVecEnv([lambda t=t: QuadEnv(task=t) for t in ("spiral", "figure8", "hover")])
    obs = envs.reset()
    actions, _ = PidPolicy(envs).predict(obs)
    for i, task in enumerate(("spiral", "figure8", "hover")):
        single = QuadEnv(task=task)
        u = quadnmpc.Pid().control(0.0, np.zeros(12), _reference(task))
        np.testing.assert_allclose(actions[i], single.input_to_action(u), atol=1e-6)
    assert not np.allclose(actions[0], actions[2], atol=1e-3)


def _reference(task: str) -> quadnmpc.Reference:
    return {"spiral": quadnmpc.Reference.spiral(), "figure8": quadnmpc.Reference.figure8(),
            "hover": quadnmpc.Reference.hover([0.0, 0.0, 1.0])}[task]  # fmt: skip
