"""The ``"tuned-steady"`` expert: the tuned NMPC without its transient weights, so that after a
force step its action is not a function of a timer no observation holds (what a learner
imitating it under random force steps would otherwise have to guess)."""

from __future__ import annotations

import numpy as np
import pytest

import quadnmpc as q
from quadnmpc.vector import QuadVectorEnv

KW = dict(
    task="figure8",
    randomize_init=False,
    disturbance="step",
    step_disturbance=(1.5, (5.0, 0.0, 0.0)),
    action_mode="relative",
    action_scale=1.0,
)


def fresh_solve(core, i: int, **overrides) -> np.ndarray:
    """The action of a fresh tuned NMPC (with ``overrides``) at env ``i``'s state."""
    lo, hi = core.input_bounds
    nmpc = q.Nmpc("tuned", dt=core.config()["dt"], u_min=[lo] * 4, u_max=[hi] * 4, **overrides)
    t = core.phase(i) + core.times()[i]
    return np.array(core.input_to_action(nmpc.solve(core.states()[i], t, "figure8").u),
                    np.float32)  # fmt: skip


def test_steady_is_the_tuned_nmpc_without_transient_weights():
    env = QuadVectorEnv(2, **KW)
    env.reset(seed=1)
    core = env.core
    steady = env.expert_actions("tuned-steady")
    for i in range(2):
        np.testing.assert_array_equal(steady[i], fresh_solve(core, i, transient=None))
    # Before the step the transient weights never switch on: the two experts agree bit for
    # bit along a flight of the tuned expert's actions; after it they part (the tuned one's
    # heavier weights for its 2.5 s), and the steady one still flies the step out.
    # (An expert asked twice at one state answers from its warm start the second time: a new
    # env for the flight.)
    env = QuadVectorEnv(2, **KW)
    env.reset(seed=1)
    core = env.core
    before = after = 0
    differs = False
    for _ in range(60):
        tuned = env.expert_actions("tuned")
        steady = env.expert_actions("tuned-steady")
        t = core.times()[0]
        if t < 1.5:
            np.testing.assert_array_equal(steady, tuned)
            before += 1
        else:
            differs |= not np.array_equal(steady, tuned)
            after += 1
        env.step(steady)
    assert before >= 10 and after >= 30
    assert differs
    err = np.linalg.norm(np.asarray(core.infos()["state"])[:, :3]
                         - np.asarray(core.infos()["reference"])[:, :3], axis=1)  # fmt: skip
    assert np.all(err < 0.5)


def test_steady_privileged_and_unknown_names():
    env = QuadVectorEnv(2, **{**KW, "domain_randomization": {"mass": (0.7, 1.3)}})
    env.reset(seed=4)
    core = env.core
    true = env.expert_actions("tuned-steady-privileged")
    for i in range(2):
        own = q.QuadParams(**core.params(i))
        lo, hi = core.input_bounds
        nmpc = q.Nmpc("tuned", own, dt=core.config()["dt"], u_min=[lo] * 4, u_max=[hi] * 4,
                      transient=None)  # fmt: skip
        t = core.phase(i) + core.times()[i]
        expected = core.input_to_action(nmpc.solve(core.states()[i], t, "figure8").u)
        np.testing.assert_array_equal(true[i], np.array(expected, np.float32))
    for bad in ("steady", "tuned-steady-", "paper-steady", "tuned-privileged-steady"):
        with pytest.raises(q.InvalidParameterError, match="tuned-steady"):
            env.expert_actions(bad)
