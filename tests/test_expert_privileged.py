"""The privileged experts (``"tuned-privileged"`` …): each sub-env's controller uses that env's
true, domain-randomised parameters, rebuilt at every episode start."""

from __future__ import annotations

import numpy as np
import pytest

import quadnmpc as q
from quadnmpc.vector import QuadVectorEnv

KW = dict(
    task="hover",
    randomize_init=True,
    max_episode_steps=5,
    domain_randomization={"mass": (0.7, 1.3), "inertia": (0.8, 1.2)},
    action_mode="relative",
    action_scale=1.0,
)


def first_solve(core, i: int, preset: str, params: q.QuadParams) -> np.ndarray:
    """The action of a fresh NMPC for ``params`` at env ``i``'s state (its first solve)."""
    lo, hi = core.input_bounds
    nmpc = q.Nmpc(preset, params, dt=core.config()["dt"], u_min=[lo] * 4, u_max=[hi] * 4)
    t = core.phase(i) + core.times()[i]
    return np.array(core.input_to_action(nmpc.solve(core.states()[i], t, "hover").u), np.float32)


@pytest.mark.parametrize("preset", ["tuned", "paper"])
def test_each_env_is_flown_with_its_own_parameters(preset):
    env = QuadVectorEnv(4, **KW)
    env.reset(seed=3)
    core = env.core
    masses = [core.params(i)["mass"] for i in range(4)]
    assert len(set(masses)) == 4 and all(1.4 <= m <= 2.6 for m in masses)
    true = env.expert_actions(f"{preset}-privileged")
    nominal = env.expert_actions(preset)
    for i in range(4):
        own = q.QuadParams(**core.params(i))
        np.testing.assert_array_equal(true[i], first_solve(core, i, preset, own))
        np.testing.assert_array_equal(nominal[i], first_solve(core, i, preset, q.QuadParams()))
    assert not np.allclose(true, nominal, atol=1e-3)
    # New episodes draw new parameters; the controllers are rebuilt for them (the first call
    # of an episode is that controller's first solve).
    actions = np.zeros((4, 4), np.float32)
    compared = 0
    for _ in range(13):
        env.step(actions)
        now = env.expert_actions(f"{preset}-privileged")
        for i in np.flatnonzero(core.step_counts() == 0):  # NEXT_STEP: reset in this step
            own = q.QuadParams(**core.params(i))
            np.testing.assert_array_equal(now[i], first_solve(core, i, preset, own))
            compared += 1
    assert compared >= 8
    assert [core.params(i)["mass"] for i in range(4)] != masses


def test_privileged_pid_and_expert_in_info_and_pickle():
    import pickle

    env = QuadVectorEnv(3, expert="pid-privileged", expert_in_info=True, **KW)
    _, info = env.reset(seed=1)
    assert info["expert_action"].shape == (3, 4)
    assert not np.array_equal(info["expert_action"], env.expert_actions("pid"))
    core = env.core
    copy = pickle.loads(pickle.dumps(core))
    a = np.zeros((3, 4), np.float32)
    for _ in range(7):
        core.step(a)
        copy.step(a)
        np.testing.assert_array_equal(core.expert_actions("tuned-privileged"),
                                      copy.expert_actions("tuned-privileged"))  # fmt: skip
    with pytest.raises(q.InvalidParameterError, match="privileged"):
        env.expert_actions("fast-privileged")
