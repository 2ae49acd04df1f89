"""``estimator=``: the tuned NMPC's disturbance observer run in the env, its estimate at the end
of every observation, in every env class."""

from __future__ import annotations

import numpy as np
import pytest

import quadnmpc as q
from quadnmpc.envs import QuadEnv
from quadnmpc.envs.quad_env import observation_names
from quadnmpc.vector import QuadVectorEnv

PUSH = (0.0, [5.0, 0.0, 0.0])


def _fly(env: QuadEnv, steps: int, seed: int = 0) -> np.ndarray:
    env.reset(seed=seed)
    for _ in range(steps):
        obs, *_ = env.step(np.zeros(4, np.float32))
    return obs


def test_the_estimate_ends_the_row_and_reads_the_push() -> None:
    env = QuadEnv(task="hover", estimator=True, step_disturbance=PUSH, history=1)
    plain = QuadEnv(task="hover", step_disturbance=PUSH, history=1)
    names = observation_names(5, history=1, estimate=True)
    assert env.observation_space.shape == (27 + 16 + 10,) == (len(names),)
    assert names[43] == "est_fx" and names[-1] == "est_k_yaw"
    obs, _ = env.reset(seed=0)
    base, _ = plain.reset(seed=0)
    assert not obs[43:].any()
    np.testing.assert_array_equal(obs[:43], base)
    for _ in range(20):
        obs, *_ = env.step(np.zeros(4, np.float32))
        base, *_ = plain.step(np.zeros(4, np.float32))
        np.testing.assert_array_equal(obs[:43], base)
    est = dict(zip(names[43:], obs[43:], strict=True))
    assert est["est_fx"] == pytest.approx(5.0 / 2.0, abs=0.05)  # F/m, m = 2 kg
    assert abs(est["est_fy"]) < 0.05
    # The tuned observer estimates no torque.
    assert est["est_tx"] == est["est_ty"] == est["est_tz"] == 0.0
    # A reset starts afresh.
    obs, _ = env.reset()
    assert not obs[43:].any()


def test_the_estimate_reads_a_heavier_plant_as_a_weaker_thrust() -> None:
    """A vehicle 20 % heavier than the nominal model, at the nominal hover input: it falls at
    g·(1/1.2 − 1). The observer splits that between a thrust factor below 1 and a downward force
    (at a constant input the two cannot be told apart); the model it predicts with (mass over
    the factor) falls as the plant does."""
    kw = dict(task="hover", estimator=True, domain_randomization={"mass": (1.2, 1.2)})
    obs = _fly(QuadEnv(**kw), 20)
    k, fz = 1.0 + obs[27 + 6], obs[27 + 2]
    assert k < 0.9
    # The predicted vertical acceleration mismatch: k·g + k·F_z/m − g.
    assert (k - 1.0) * 9.81 + k * fz == pytest.approx(9.81 * (1.0 / 1.2 - 1.0), abs=1e-3)
    nominal = _fly(QuadEnv(task="hover", estimator=True), 40)
    assert abs(nominal[27 + 6]) < 0.01


def test_a_mapping_sets_the_observer() -> None:
    default = _fly(QuadEnv(task="hover", estimator=True, step_disturbance=PUSH), 2)
    deadbeat = _fly(QuadEnv(task="hover", estimator={"gain": 1.0}, step_disturbance=PUSH), 2)
    assert deadbeat[27] != default[27]
    no_gains = _fly(
        QuadEnv(task="hover", estimator={"estimate_input_gains": False},
                domain_randomization={"mass": (1.2, 1.2)}), 10)  # fmt: skip
    assert not no_gains[33:].any()
    # Its force estimate takes the heavier vehicle's weight instead: about −g/6 along z.
    assert no_gains[29] == pytest.approx(-9.81 * (1 - 1 / 1.2), abs=0.1)


def test_the_estimate_sees_the_measured_state() -> None:
    """With measurement noise the observer runs on the noisy states the observation shows."""
    kw = dict(task="hover", estimator={"estimate_input_gains": False})
    calm = _fly(QuadEnv(**kw), 10)
    noisy = _fly(QuadEnv(**kw, measurement_noise=0.02), 10)
    assert abs(calm[27]) < 1e-6
    assert abs(noisy[27]) > 1e-3


def test_the_vector_and_shared_memory_envs_carry_the_estimate() -> None:
    from support import assert_same

    from quadnmpc.shm import Server, ShmVectorEnv

    kw = dict(task="track", estimator=True, randomize_init=True, max_episode_steps=40,
              gusts={"max_force": 4.0})  # fmt: skip
    with Server() as srv:
        shm = ShmVectorEnv(3, server=srv, **kw)
        ref = QuadVectorEnv(3, **kw)
        assert_same(shm.reset(seed=1), ref.reset(seed=1))
        assert ref.single_observation_space.shape == (37,)
        rng = np.random.default_rng(4)
        for k in range(90):
            a = rng.uniform(-0.4, 0.4, (3, 4)).astype(np.float32)
            assert_same(shm.step(a), ref.step(a), f"step {k}")
        shm.close()
        ref.close()


@pytest.mark.parametrize(
    ("estimator", "match"),
    [
        ({"gain": 0.0}, "estimator.gain"),
        ({"max_force": -1.0}, "estimator.max_force"),
        ({"bogus": 1}, "bogus"),
        (3, "estimator"),
        ("tuned", "estimator"),
    ],
)
def test_bad_observer_settings_are_typed_errors(estimator, match) -> None:
    with pytest.raises(q.InvalidParameterError, match=match):
        QuadEnv(estimator=estimator)
