"""The same mistake raises the same exception, class and message, in process and over shared
memory: for every error the server itself answers (its status is mapped to the class by the one
``status_kind`` the in-process errors use), and for the ones the shm client checks before
sending (with the in-process checking code)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import quadnmpc as q
from quadnmpc import _core
from quadnmpc.shm import Server

CONFIG = {"task": "figure8"}


@pytest.fixture(scope="module")
def srv():
    with Server() as s:
        yield s


def _local(reset: bool = True, **config: Any) -> _core.BatchEnv:
    env = _core.BatchEnv({**CONFIG, **config}, 2)
    if reset:
        env.reset()
    return env


def _remote(srv, reset: bool = True, **config: Any) -> _core.ShmBatchEnv:
    env = _core.ShmBatchEnv({**CONFIG, **config}, 2, server=srv.name, timeout=10.0)
    if reset:
        env.reset()
    return env


BIG = np.full(12, 1e39)
STATES = np.zeros((2, 12))

#: name -> (whether the server answers it, the call on a fresh batch of either kind)
ENV_CASES: dict[str, tuple[bool, Callable[[Any], Any]]] = {
    "params index": (True, lambda e: e.params(5)),
    "phase index": (True, lambda e: e.phase(7)),
    "set_state index": (True, lambda e: e.set_state(2, np.zeros(12))),
    "set_state float32 overflow": (True, lambda e: e.set_state(0, BIG)),
    "expert_inputs before a query": (True, lambda e: e.expert_inputs("tuned")),
    "set_state shape": (False, lambda e: e.set_state(0, np.zeros(11))),
    "set_state nan": (False, lambda e: e.set_state(0, np.full(12, np.nan))),
    "step shape": (False, lambda e: e.step(np.zeros((3, 4)))),
    "step nan": (False, lambda e: e.step(np.full((2, 4), np.nan))),
    "unknown expert": (False, lambda e: e.expert_actions("mpc")),
    "autoreset mode": (False, lambda e: e.set_autoreset("sometimes")),
    "max episode steps": (False, lambda e: e.set_max_episode_steps(0)),
    "info index": (False, lambda e: e.info(9)),
}


def _raised(fn: Callable[[], Any]) -> BaseException:
    with pytest.raises(q.QuadnmpcError) as info:
        fn()
    return info.value


@pytest.mark.parametrize("name", sorted(ENV_CASES))
def test_env_errors_are_the_same_in_process_and_over_shm(srv, name):
    _, call = ENV_CASES[name]
    local = _raised(lambda: call(_local()))
    remote_env = _remote(srv)
    remote = _raised(lambda: call(remote_env))
    assert type(remote) is type(local), (remote, local)
    if name != "unknown expert":  # the shm client names its own experts (no "-privileged")
        assert str(remote) == str(local)
    # The batch keeps working after the refused call.
    assert remote_env.step(np.zeros((2, 4)))[0].shape == (2, remote_env.obs_dim)
    remote_env.close()


def test_the_server_answers_with_every_status_the_envs_raise():
    """Which of the cases above reach the server (the rest are refused by the client): each
    class the server answers with is covered."""
    answered = {name for name, (server, _) in ENV_CASES.items() if server}
    classes = {type(_raised(lambda c=ENV_CASES[n][1]: c(_local()))).__name__ for n in answered}
    assert classes == {"IndexOutOfRangeError", "InvalidParameterError", "StateError"}


def test_step_before_reset_is_a_state_error_both_ways(srv):
    local = _raised(lambda: _local(reset=False).step(np.zeros((2, 4))))
    remote = _raised(lambda: _remote(srv, reset=False).step(np.zeros((2, 4))))
    assert type(local) is type(remote) is q.StateError


@pytest.mark.parametrize(
    "config",
    [{"task": "nope"}, {"max_episode_steps": 0}, {"reward": {"alive": "x"}}, {"bogus": 1}],
    ids=["task", "steps", "type", "unknown"],
)
def test_config_errors_are_the_same(srv, config):
    local = _raised(lambda: _core.BatchEnv(config, 2))
    remote = _raised(lambda: _core.ShmBatchEnv(config, 2, server=srv.name))
    assert type(remote) is type(local) and str(remote) == str(local)


@pytest.mark.parametrize(
    "reference,times",
    [
        ("nope", np.zeros(2)),  # answered by the server: an unknown task
        (np.zeros((2, 5, 3)), np.zeros(2)),  # a window of the wrong horizon
        ("figure8", np.array([0.0, np.nan])),  # a non-finite time
    ],
    ids=["task", "window", "nan"],
)
def test_label_errors_are_the_same_as_solve_batch(srv, reference, times):
    nmpc = q.Nmpc("tuned")
    local = _raised(lambda: nmpc.solve_batch(STATES, times, reference))
    expert = _core.ShmExpert(server=srv.name, timeout=30.0)
    remote = _raised(lambda: expert.label(STATES, times, nmpc, reference))
    assert type(remote) is type(local), (remote, local)
    if isinstance(reference, str) and np.isfinite(times).all():
        # (a non-finite time is named by each call's own argument, and only solve_batch takes
        # a Reference object besides names and windows)
        assert str(remote) == str(local)
    else:
        assert str(remote).split("`")[0] == str(local).split("`")[0]
