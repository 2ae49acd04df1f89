"""Garbage in, typed (or argument-parsing) exceptions out: nothing may panic across the FFI.

pyo3 turns a Rust panic into ``pyo3_runtime.PanicException``, a ``BaseException`` that is not an
``Exception``. Every call below catches ``BaseException`` and checks the type: a panic always
fails; any other error must be one of :data:`ALLOWED` (a ``quadnmpc.QuadnmpcError``, or what
pyo3's argument parsing raises: ``TypeError``, ``OverflowError`` for an int out of the target
range); ``BatchEnv``'s out-of-order calls and bad indices are typed too (``StateError``,
``IndexOutOfRangeError``).

:data:`SITES` lists every public function, constructor and method of every class of
``quadnmpc._core``; :func:`test_every_public_name_is_fuzzed` fails when one is added without a
site here. Each site is called with each argument replaced in turn by every value of
:data:`GARBAGE` (or of the site's own list for that argument).

The shared-memory classes talk to one ``quadnmpc serve`` child of this module
(:func:`_shm_server`, started by the first site that needs it and stopped at exit); a site of
theirs may reuse one client across its garbage calls (:data:`_SHM_HELD`), as connecting costs
about 0.1 s. A valid :func:`quadnmpc._core.serve` never returns, so its site only ever passes an
invalid name. :func:`test_raw_requests_get_a_status` sends malformed raw requests to both services
of the server: each must be answered with a status.
"""

from __future__ import annotations

import atexit
import itertools
import json
import os
import pickle
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import quadnmpc as q
from quadnmpc import _core

BAD = [
    None,
    "abc",
    3,
    -1,
    2**80,
    float("nan"),
    [],
    [[1, 2], [3]],
    np.zeros(0),
    np.zeros((0, 12)),
    np.zeros((2, 0)),
    np.array(1.0),
    np.zeros((3, 3, 3)),
    np.zeros(12, dtype=np.complex128),
    np.zeros(12, dtype=object),
    np.array(["a"] * 12),
    np.zeros(12, dtype=np.float32),
    np.full(12, np.inf),
]


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


#: Wrong types, huge and negative ints, non-finite floats, empty and mis-shaped arrays, odd
#: dtypes and memory layouts, NaN arrays of the right shapes.
GARBAGE: list[Any] = BAD + [
    True,
    0,
    2**31,
    2**63,
    -(2**63),
    2**64,
    np.int64(-1),
    1e308,
    -1e308,
    float("inf"),
    float("-inf"),
    "",
    "\x00",
    "x" * 10_000,
    {},
    {"a": 1},
    (1.0, "a"),
    object(),
    lambda *a: None,
    np.zeros(4),
    np.full(3, np.nan),
    np.full(4, np.nan),
    np.full(6, np.nan),
    np.full((2, 12), np.nan),
    np.zeros((2, 4)),
    np.zeros((12, 2))[:, 0],  # strided
    np.zeros(24)[::-2],  # negative stride
    np.zeros(12, dtype=">f8"),  # big-endian
    _readonly(np.zeros(12)),
    np.zeros(12, dtype=np.int64),
    np.zeros(12, dtype=bool),
    np.zeros((1, 12), order="F"),
    np.full((18, 3), np.nan),
    np.zeros((18, 13)),
    np.zeros((2, 18, 3)),
]

#: Garbage for an iteration count: no value that is valid but would run for minutes.
GARBAGE_COUNT = [v for v in GARBAGE if not (isinstance(v, int) and 100 < v < 2**64)]

#: Broken environment configurations (``BatchEnv``'s mapping; the strings that parse as JSON are
#: passed as the objects they describe, the others as themselves).
_BROKEN_CONFIGS = [
    "{",
    "[]",
    "null",
    '{"task": 3}',
    '{"task": "loop"}',
    '{"dt": -1}',
    '{"dt": 1e-300}',
    '{"dt": "nan"}',
    '{"u_min": 200, "u_max": 100}',
    '{"lookahead": -1}',
    '{"lookahead": 1e30}',
    '{"lookahead_stride": 0}',
    '{"substeps": 0}',
    '{"substeps": 18446744073709551616}',
    '{"max_episode_steps": -5}',
    '{"reward_scale": 1e400}',
    '{"unknown": 1}',
    '{"params": {"mass": -1}}',
    '{"params": {"mass": 0}}',
    '{"disturbance": {"step": [15.0, [1e308, 1e308, 1e308]]}}',
    '{"disturbance": {"step": [15.0]}}',
    '{"disturbance": {"wind": [5.0, 1.0]}}',
    '{"disturbance": {"gusts": {"rate": -1}}}',
    '{"domain_randomization": {"mass": [2.0, 1.0]}}',
    '{"domain_randomization": {"mass": [-1.0, 0.0]}}',
    '{"init": {"randomize": true, "position": 1e308}}',
    '{"autoreset": "sometimes"}',
    '{"parallel_threshold": 0}',
]


def _as_config(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        return text


GARBAGE_CONFIG = GARBAGE + [_as_config(t) for t in _BROKEN_CONFIGS] + [{"task": object()}]

PARSING = (TypeError, OverflowError)
ALLOWED: tuple[type[BaseException], ...] = (q.QuadnmpcError, *PARSING)
BATCH_ENV_ALLOWED = ALLOWED

N = 18
ENV_CONFIG = {"task": "figure8"}


def fresh_env(reset: bool = True, **config: Any) -> _core.BatchEnv:
    env = _core.BatchEnv({**ENV_CONFIG, **config}, 2)
    if reset:
        env.seed([1, 2])
        env.reset()
    return env


def nmpc_result() -> _core.NmpcResult:
    return q.Nmpc("paper").solve(np.zeros(12), 0.0, "figure8")


def _env_accessors(env: _core.BatchEnv) -> list[Any]:
    """Every argument-free accessor of a ``BatchEnv``."""
    names = ("config", "observations", "states", "rewards", "reward_terms", "terminated",
             "truncated", "times", "step_counts", "costs", "inputs", "reference_states",
             "done_reasons", "disturbance_forces", "info_list", "infos")  # fmt: skip
    if env.config()["autoreset"] == "same_step":
        names += ("final_observations", "final_states")
    return [getattr(env, name)() for name in names] + [
        env.num_envs,
        env.obs_dim,
        env.hover_input,
        env.input_bounds,
        env.closed,
    ]


@dataclass
class Site:
    """A call: ``make()`` returns the callable (fresh, with its object, except the shm clients
    of :data:`_SHM_HELD`), then it is called with ``args`` / ``kwargs`` in which one entry at a
    time is replaced by garbage."""

    make: Callable[[], Callable[..., Any]]
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)
    garbage: dict[int | str, list[Any]] = field(default_factory=dict)
    allowed: tuple[type[BaseException], ...] = ALLOWED
    #: The unmodified call raises (an allowed error) by design; otherwise it must succeed, so
    #: that every garbage call reaches past the valid arguments.
    base_raises: bool = False


Z12, Z4, Z3 = np.zeros(12), np.full(4, 4.905), np.zeros(3)
REF = q.Reference.figure8()

SITES: dict[str, Site] = {
    # -- module functions
    "dynamics": Site(lambda: q.dynamics, (Z12, Z4), {"params": None, "force": Z3}),
    "dynamics_jacobians": Site(lambda: q.dynamics_jacobians, (Z12, Z4), {"params": None}),
    "step_jacobians": Site(
        lambda: q.step_jacobians,
        (Z12, Z4, 0.1),
        {"params": None, "method": "rk4", "force": Z3, "substeps": 1},
    ),
    "_params_from_dict": Site(lambda: _core._params_from_dict, ({"mass": 2.0},)),
    "_params_from_dict.value": Site(lambda: lambda v: _core._params_from_dict({"mass": v}), (2.0,)),
    "_bench_step_batch": Site(
        lambda: _core._bench_step_batch,
        (2, 1),
        {"states": np.zeros((2, 12)), "u": np.full((2, 4), 4.9), "dt": 0.01, "plant": None},
        garbage={1: GARBAGE_COUNT},
    ),
    "simulate": Site(
        lambda: q.simulate,
        (q.Pid(), "hover"),
        {
            "disturbance": None,
            "duration": 0.3,
            "dt": 0.1,
            "initial_state": Z12,
            "plant": None,
            "metrics": None,
            "measurement_noise": np.full(12, 0.01),
            "noise_seed": 1,
        },  # fmt: skip
        garbage={"duration": [v for v in GARBAGE if not (isinstance(v, int) and v > 100)]},
    ),
    "simulate.nmpc": Site(
        lambda: q.simulate,
        (q.Nmpc("tuned"), "figure8"),
        {"duration": 0.3, "initial_state": Z12},
        garbage={"duration": [v for v in GARBAGE if not (isinstance(v, int) and v > 100)]},
    ),
    "simulate.metrics": Site(
        lambda: lambda v: q.simulate(q.Pid(), "hover", duration=0.3, metrics={"threshold": v}),
        (0.05,),
    ),
    "simulate.policy_output": Site(
        lambda: lambda v: q.simulate(lambda t, x, r: v, "hover", duration=0.3), (Z4,)
    ),
    # -- QuadParams
    "QuadParams": Site(lambda: lambda v: q.QuadParams(mass=v), (2.0,)),
    "QuadParams.replace": Site(lambda: lambda v: q.QuadParams().replace(gravity=v), (9.81,)),
    "QuadParams.to_dict": Site(lambda: q.QuadParams().to_dict),
    "QuadParams.eq": Site(lambda: q.QuadParams().__eq__, (q.QuadParams(),)),
    # -- Plant
    "Plant": Site(
        lambda: q.Plant,
        (),
        {"params": None, "substeps": 8, "integrator": "rk4", "parallel_threshold": 64},
        garbage={"substeps": GARBAGE_COUNT, "parallel_threshold": GARBAGE},
    ),
    "Plant.step": Site(
        lambda: q.Plant().step,
        (np.zeros((2, 12)), np.full((2, 4), 4.9), 0.1),
        {"force": np.zeros((2, 3))},
    ),  # fmt: skip
    "Plant.step.single": Site(lambda: q.Plant().step, (Z12, Z4, 0.1), {"force": Z3}),
    "Plant.step_inplace": Site(
        lambda: q.Plant().step_inplace,
        (np.zeros((2, 12)), np.full((2, 4), 4.9), 0.1),
        {"force": np.zeros((2, 3))},
    ),
    # -- Reference
    "Reference.hover": Site(lambda: q.Reference.hover, (), {"position": Z3, "yaw": 0.0}),
    "Reference.from_samples": Site(
        lambda: q.Reference.from_samples,
        (np.array([0.0, 1.0, 2.0]), np.zeros((3, 3))),
        {"yaw": np.zeros(3)},
    ),
    "Reference.by_name": Site(lambda: q.Reference.by_name, ("spiral",)),
    "Reference.spiral": Site(lambda: q.Reference.spiral),
    "Reference.figure8": Site(lambda: q.Reference.figure8),
    "Reference.position": Site(lambda: REF.position, (1.0,)),
    "Reference.velocity": Site(lambda: REF.velocity, (1.0,)),
    "Reference.acceleration": Site(lambda: REF.acceleration, (1.0,)),
    "Reference.yaw": Site(lambda: REF.yaw, (1.0,)),
    "Reference.state": Site(lambda: REF.state, (1.0,), {"attitude": "flat", "params": None}),
    "Reference.samples.position": Site(
        lambda: q.Reference.from_samples([0.0, 1.0], np.zeros((2, 3))).position, (0.5,)
    ),
    # -- Disturbance
    "Disturbance.none": Site(lambda: q.Disturbance.none),
    "Disturbance.seed_step": Site(
        lambda: q.Disturbance.seed_step, (), {"axis": [1, 0, 0], "amplitude": 5.0, "t_start": 15.0}
    ),
    "Disturbance.constant": Site(lambda: q.Disturbance.constant, (Z3,), {"torque": Z3}),
    "Disturbance.piecewise": Site(lambda: q.Disturbance.piecewise, ([(1.0, Z3)],)),
    "Disturbance.piecewise.segment": Site(
        lambda: lambda t, w: q.Disturbance.piecewise([(t, w), (2.0, np.zeros(6))]), (1.0, Z3)
    ),
    "Disturbance.wrench_at": Site(lambda: q.Disturbance.seed_step().wrench_at, (1.0,)),
    "Disturbance.force_at": Site(lambda: q.Disturbance.seed_step().force_at, (1.0,)),
    "Disturbance.is_none": Site(lambda: q.Disturbance.seed_step().is_none),
    "Disturbance.properties": Site(
        lambda: lambda t: (lambda d: (d.segments, d.onset))(q.Disturbance.seed_step(t_start=t)),
        (15.0,),
    ),
    # -- Pid
    "Pid": Site(lambda: lambda v: q.Pid(kp_xy=v), (1.0,)),
    "Pid.params": Site(lambda: lambda v: q.Pid(params=v), (q.QuadParams(),)),
    "Pid.control": Site(lambda: q.Pid().control, (0.0, Z12, REF)),
    "Pid.call": Site(lambda: q.Pid(), (0.0, Z12, REF)),
    "Pid.reset": Site(lambda: q.Pid().reset),
    # -- Nmpc
    "Nmpc": Site(lambda: q.Nmpc, ("paper",), {"params": None, "reference": "figure8"}),
    "Nmpc.overrides": Site(
        lambda: lambda name, v: q.Nmpc("tuned", **{name: v}),
        ("horizon", 10),
        garbage={
            0: GARBAGE_COUNT,
            1: [v for v in GARBAGE if not (isinstance(v, int) and 100 < v < 2**64)],
        },
    ),
    "Nmpc.solve": Site(lambda: q.Nmpc("tuned").solve, (Z12, 0.0, "figure8")),
    "Nmpc.solve.no_reference": Site(lambda: q.Nmpc("paper").solve, (Z12, 0.0), base_raises=True),
    "Nmpc.solve_batch": Site(lambda: q.Nmpc("paper").solve_batch, (np.zeros((2, 12)), 0.0, REF)),
    "Nmpc.solve_batch.arrays": Site(
        lambda: q.Nmpc("paper", mode="rti").solve_batch,
        (np.zeros((2, 12)), np.zeros(2), np.zeros((2, N, 3))),
    ),
    "Nmpc.label_trajectory": Site(
        lambda: q.Nmpc("tuned").label_trajectory, (np.zeros((3, 12)), np.arange(3) * 0.1, REF)
    ),
    "Nmpc.label_trajectories": Site(
        lambda: q.Nmpc("tuned").label_trajectories,
        (np.zeros((3, 12)), np.arange(3) * 0.1, [2, 1], REF),
    ),
    "Nmpc.control": Site(lambda: q.Nmpc("paper").control, (0.0, Z12, REF)),
    "Nmpc.call": Site(lambda: q.Nmpc("paper"), (0.0, Z12, REF)),
    "Nmpc.set_disturbance_estimate": Site(
        lambda: q.Nmpc("tuned").set_disturbance_estimate, (np.zeros(6),)
    ),
    "Nmpc.reset": Site(lambda: q.Nmpc("tuned").reset),
    # -- the Rust forward pass of a trained MLP policy (obs_dim, action_dim read below)
    "MlpPolicy.new": Site(
        lambda: q.MlpPolicy,
        ([np.ones((5, 3)), np.ones((2, 5))], [np.zeros(5), np.zeros(2)]),
        {
            "activation": "relu",
            "obs_mean": np.zeros(3),
            "obs_var": np.ones(3),
            "epsilon": 1e-8,
            "clip_obs": 10.0,
            "low": -np.ones(2),
            "high": np.ones(2),
        },
    ),  # fmt: skip
    "MlpPolicy.call": Site(
        lambda: q.MlpPolicy([np.ones((5, 3)), np.ones((2, 5))], [np.zeros(5), np.zeros(2)]),
        (np.zeros((4, 3)),),
    ),
    # -- results: not constructible from Python; their accessors on real and fallback results
    "NmpcResult.new": Site(lambda: _core.NmpcResult, base_raises=True),
    "NmpcResult.fields": Site(
        lambda: (
            lambda state: [
                getattr(q.Nmpc("paper").solve(state, 0.0, "figure8"), name)
                for name in (
                    "u",
                    "status",
                    "cost",
                    "iterations",
                    "qp_iterations",
                    "solve_time",
                    "kkt_residual",
                    "fallback",
                    "x_pred",
                    "u_pred",
                    "disturbance",
                )
            ]
        ),  # fmt: skip
        (Z12,),
    ),
    "NmpcBatchResult.new": Site(lambda: _core.NmpcBatchResult, base_raises=True),
    "NmpcBatchResult.fields": Site(
        lambda: (
            lambda states: (lambda r: (r.u, r.status, r.fallback, len(r)))(
                q.Nmpc("paper").solve_batch(states, 0.0, "figure8")
            )
        ),
        (np.zeros((2, 12)),),
    ),
    "SimResult.new": Site(lambda: _core.SimResult, base_raises=True),
    "SimResult.fields": Site(
        lambda: (
            lambda x0: (
                lambda r: (
                    r.t,
                    r.states,
                    r.inputs,
                    r.reference,
                    r.wrench,
                    r.control_time,
                    r.position_errors,
                    r.info,
                    r.controller,
                    r.reference_name,
                    r.diverged,
                    r.dt,
                    r.duration,
                    len(r),
                    r.metrics(),
                )
            )(q.simulate(q.Pid(), "hover", duration=0.5, initial_state=x0))
        ),  # fmt: skip
        (Z12,),
    ),
    # -- BatchEnv
    "BatchEnv": Site(lambda: _core.BatchEnv, (ENV_CONFIG, 2), garbage={0: GARBAGE_CONFIG, 1: BAD}),
    "BatchEnv.seed": Site(lambda: fresh_env(False).seed, ([1, 2],)),
    "BatchEnv.seed_env": Site(lambda: fresh_env(False).seed_env, (0, 1), allowed=BATCH_ENV_ALLOWED),
    "BatchEnv.reset": Site(lambda: fresh_env().reset, (np.array([True, False]),)),
    "BatchEnv.reset1": Site(lambda: _core.BatchEnv(ENV_CONFIG, 1).reset1),
    "BatchEnv.reset1.batch": Site(lambda: fresh_env().reset1, allowed=BATCH_ENV_ALLOWED),
    "BatchEnv.step": Site(lambda: fresh_env().step, (np.zeros((2, 4), dtype=np.float32),)),
    "BatchEnv.step.before_reset": Site(
        lambda: fresh_env(False).step,
        (np.zeros((2, 4)),),
        allowed=BATCH_ENV_ALLOWED,
        base_raises=True,
    ),
    "BatchEnv.step1": Site(
        lambda: (lambda e: (e.reset1(), e.step1)[1])(_core.BatchEnv(ENV_CONFIG, 1)), (np.zeros(4),)
    ),
    "BatchEnv.info": Site(lambda: fresh_env().info, (0,), allowed=BATCH_ENV_ALLOWED),
    "BatchEnv.reference_positions": Site(
        lambda: fresh_env().reference_positions, (0, [0.0, 1.0]), allowed=BATCH_ENV_ALLOWED
    ),
    "BatchEnv.params": Site(lambda: fresh_env().params, (0,), allowed=BATCH_ENV_ALLOWED),
    "BatchEnv.phase": Site(lambda: fresh_env().phase, (0,), allowed=BATCH_ENV_ALLOWED),
    "BatchEnv.set_state": Site(
        lambda: fresh_env().set_state, (0, [0.0] * 12), allowed=BATCH_ENV_ALLOWED
    ),
    "BatchEnv.set_autoreset": Site(lambda: fresh_env().set_autoreset, ("same_step",)),
    "BatchEnv.action_to_input": Site(lambda: fresh_env().action_to_input, ([0.0] * 4,)),
    "BatchEnv.input_to_action": Site(lambda: fresh_env().input_to_action, ([4.9] * 4,)),
    "BatchEnv.expert_actions": Site(lambda: fresh_env().expert_actions, ("tuned",)),
    "BatchEnv.expert_inputs": Site(
        lambda: (lambda e: (e.expert_actions("pid"), e.expert_inputs)[1])(fresh_env()),
        ("pid",),
    ),  # fmt: skip
    "BatchEnv.accessors": Site(lambda: lambda: _env_accessors(fresh_env())),
    "BatchEnv.accessors.same_step": Site(
        lambda: lambda: _env_accessors(fresh_env(autoreset="same_step"))
    ),
    "BatchEnv.accessors.before_reset": Site(
        lambda: lambda: _env_accessors(fresh_env(False)), allowed=BATCH_ENV_ALLOWED
    ),
    "BatchEnv.after_close": Site(
        lambda: lambda v: (lambda e: (e.close(), e.step(v)))(fresh_env()),
        (np.zeros((2, 4)),),
        allowed=BATCH_ENV_ALLOWED,
        base_raises=True,
    ),
    "BatchEnv.infos": Site(lambda: fresh_env().infos, (False, np.array([True, False]))),
    "BatchEnv.infos.terminal": Site(lambda: fresh_env().infos, (True,), base_raises=True),
    "BatchEnv.info_list": Site(lambda: fresh_env().info_list, (False,)),
    "BatchEnv.set_max_episode_steps": Site(lambda: fresh_env().set_max_episode_steps, (50,)),
    "BatchEnv.from_bytes": Site(lambda: _core.BatchEnv.from_bytes, (fresh_env().to_bytes(),)),
    "BatchEnv.to_bytes": Site(lambda: fresh_env().to_bytes),
    "BatchEnv.reward_terms": Site(lambda: fresh_env().reward_terms),
    "BatchEnv.close_twice": Site(lambda: (lambda e: (e.close(), e.close))(fresh_env())[1]),
}


# -- shared memory: one server for the module, started on first use (never at import)

SHM_NAME = f"nopanic-{os.getpid()}"
_SHM_SERVER: Any = None


def _shm_server() -> Any:
    """The module's ``quadnmpc serve`` child (``quadnmpc.shm.Server``), started on first use and
    stopped at exit."""
    global _SHM_SERVER
    if _SHM_SERVER is None:
        from quadnmpc.shm import Server

        _SHM_SERVER = Server(SHM_NAME).start()
        atexit.register(_SHM_SERVER.stop)
    return _SHM_SERVER


SHM = {"server": SHM_NAME, "timeout": 5.0}

#: Objects one shm site reuses across its calls (each connection to the server costs ~0.1 s, so
#: a fresh client per garbage value would make this file take minutes); released after each
#: test by :func:`_release_shm`.
_SHM_HELD: dict[str, Any] = {}


@pytest.fixture(autouse=True)
def _release_shm():
    yield
    for obj in _SHM_HELD.values():
        if hasattr(obj, "close"):
            obj.close()
    _SHM_HELD.clear()


def fresh_shm(reset: bool = True, copy: bool = False, **config: Any) -> _core.ShmBatchEnv:
    env = _core.ShmBatchEnv(
        {**ENV_CONFIG, **config}, 2, server=_shm_server().name, timeout=5.0, copy=copy
    )
    if reset:
        env.seed([1, 2])
        env.reset()
    return env


def held_shm(key: str, reset: bool = True, **config: Any) -> _core.ShmBatchEnv:
    """The env of site ``key`` (see :data:`_SHM_HELD`)."""
    if key not in _SHM_HELD:
        _SHM_HELD[key] = fresh_shm(reset, **config)
    return _SHM_HELD[key]


def _received(env: _core.ShmBatchEnv) -> _core.ShmBatchEnv:
    """``env`` with no step in flight (receives the one a previous garbage call sent)."""
    try:
        env.recv()
    except q.StateError:
        pass
    return env


def _shm_accessors(env: _core.ShmBatchEnv) -> list[Any]:
    """Every argument-free accessor of a ``ShmBatchEnv``."""
    names = ("config", "observations", "states", "rewards", "reward_terms", "terminated",
             "truncated", "times", "step_counts", "costs", "inputs", "reference_states",
             "done_reasons", "disturbance_forces", "info_list", "infos")  # fmt: skip
    if env.config()["autoreset"] == "same_step":
        names += ("final_observations", "final_states")
    return [getattr(env, name)() for name in names] + [
        env.num_envs,
        env.obs_dim,
        env.hover_input,
        env.closed,
        env.session,
        env.server,
        env.timeout,
        env.copy,
    ]


def _set_timeout(env: _core.ShmBatchEnv, seconds: Any) -> float:
    env.timeout = seconds
    return env.timeout


def held_expert(key: str) -> _core.ShmExpert:
    """The expert client of site ``key`` (see :data:`_SHM_HELD`)."""
    if key not in _SHM_HELD:
        _SHM_HELD[key] = _core.ShmExpert(server=_shm_server().name, timeout=5.0)
    return _SHM_HELD[key]


STREAM = {"expert": "pid", "chunk_steps": 2, "noise": 0.1, "seed": 0, "max_chunks": 1,
          "server": SHM_NAME, "timeout": 5.0, "copy": False}  # fmt: skip


def fresh_stream(**kwargs: Any) -> _core.ShmStream:
    _shm_server()
    return _core.ShmStream(ENV_CONFIG, 2, **{**STREAM, **kwargs})


def _stream_first_chunk(*args: Any, **kwargs: Any) -> Any:
    """Open a stream, read its first chunk (so that the garbage reaches the rollout on the
    server too) and close it."""
    _shm_server()
    s = _core.ShmStream(*args, **kwargs)
    chunk = s.next()
    s.close()
    return chunk


class _OpenStream:
    """Stands for the id of a stream open on the module's server (resolved at call time)."""


def _attach(stream: Any, **kwargs: Any) -> _core.ShmStream:
    if stream is _OpenStream:
        # A finished one-chunk stream: its owner never reads it, and no chunk will follow, so
        # an unread subscription cannot hold up the server's rollout thread.
        if "attach" not in _SHM_HELD:
            _SHM_HELD["attach"] = fresh_stream(max_chunks=1)
        stream = _SHM_HELD["attach"].stream
    return _core.ShmStream.attach(stream, **kwargs)


def _attached_chunk() -> int:
    """Read a chunk of a running stream through a second subscriber."""
    owner = fresh_stream(max_chunks=None)
    reader = _core.ShmStream.attach(owner.stream, server=SHM_NAME, timeout=5.0)
    for _ in range(4):  # the owner reads too, so the stream does not wait for it
        owner.next()
    chunk = reader.next()
    reader.close()
    owner.close()
    return chunk["chunk"]


def _reply_of(a: np.ndarray) -> _core.ShmReply:
    """The ``ShmReply`` at the end of a view's chain of bases."""
    while isinstance(a, np.ndarray):
        a = a.base
    assert isinstance(a, _core.ShmReply), a
    return a


def _live_views(env: _core.ShmBatchEnv) -> list[Any]:
    """Keep one view of every response alive until the client's limit refuses a step."""
    return [env.step(np.zeros((2, 4)))[0] for _ in range(_core.SHM_MAX_LIVE + 1)]


def _header(op: int, *, magic: int = 0x504D4E51, version: int = 1, seq: int = 0,
            session: int = 0, client: tuple[int, int] = (0, 0), arg: int = 0, count: int = 0,
            flags: int = 0, body: bytes = b"", body_len: int | None = None) -> bytes:  # fmt: skip
    """A raw request: the 64-byte ``RequestHeader`` (native = little-endian order) and ``body``."""
    n = len(body) if body_len is None else body_len
    return struct.pack("<IHHQQQQQIIQ", magic, version, op, seq, session, *client, arg, count,
                       flags, n) + body  # fmt: skip


def _label_body(horizon: int, reference: str = "states", floats: int = 13) -> tuple[bytes, int]:
    spec = json.dumps({"settings": {**q.Nmpc("paper").settings, "horizon": horizon},
                       "reference": reference}).encode()  # fmt: skip
    padded = spec + b" " * (-len(spec) % 8)
    return padded + np.zeros(floats).tobytes(), len(spec)


def _raw_payloads() -> list[bytes]:
    """Malformed requests: short, random, every op with zero, maximal and inconsistent fields,
    mismatched body lengths, wrong magic and version, and label requests whose settings make the
    body-size arithmetic overflow."""
    rng = np.random.default_rng(7)
    out = [b"", b"\x00", b"\xff" * 63, b"\x00" * 64, b"\xff" * 64]
    out += [rng.bytes(k) for k in (1, 63, 64, 65, 1000, 100_000)]
    out += [_header(1, magic=0), _header(1, version=0), _header(1, version=2)]
    m64, m32 = 2**64 - 1, 2**32 - 1
    for op in [0, *range(1, 12), 12, 0xFFFF]:
        out.append(_header(op))
        out.append(_header(op, seq=m64, session=m64, client=(m64, m64), arg=m64, count=m32,
                           flags=m32))  # fmt: skip
        out.append(_header(op, count=2, body=rng.bytes(256)))
        out.append(_header(op, session=1, count=1, body_len=m64))
    out += [
        _header(2, count=2, body=b"{}"),  # open, owned by no live client
        _header(2, count=m32, body=b"{}"),
        _header(2, count=1, body=b'{"dt": -1}'),
        _header(4, session=1, arg=m64),  # reset someone else's session, seeds past the body
        _header(5, session=1, body=np.zeros(8, dtype=np.float32).tobytes()),
        _header(7, session=1, body=b'{"method": "params", "args": {"i": 0}}'),
        _header(7, body=b'{"method": 3}'),
        _header(9, count=1, body=b'{"chunk_steps": 1}'),  # a stream of no live client
        _header(9, count=1, arg=m64, body=b'{"chunk_steps": 1}'),
        _header(9, count=1, body=b'{"chunk_steps": 0}'),
        _header(10, arg=m64),
        _header(11, arg=0),
        _header(8, count=2**31, arg=2),
        _header(8, count=1, arg=m64),
    ]
    labels = [(18, "task"), (0, "task"), (2**62, "states"), (2**61, "positions"), (17, "x")]
    for horizon, reference in labels:
        body, json_len = _label_body(horizon, reference)
        out.append(_header(8, count=1, arg=json_len, body=body))
    return out


RAW_PAYLOADS = _raw_payloads()


def _session_op(payload: bytes) -> bool:
    """A well-formed header of an op other than ping (1) and label (8)."""
    if len(payload) < 64:
        return False
    magic, version, op = struct.unpack_from("<IHH", payload)
    return magic == 0x504D4E51 and version == 1 and op in (2, 3, 4, 5, 6, 7, 9, 10, 11)


#: What the label service gets: it refuses every op but ping and label by one check, so only the
#: malformed headers, unknown ops, pings and labels (halves the time of its test).
LABEL_PAYLOADS = [p for p in RAW_PAYLOADS if not _session_op(p)]

#: Garbage for a server name of :func:`serve`: never a valid name (a valid call blocks forever).
BAD_SERVER_NAMES = [None, 3, True, "", "x" * 10_000, "a" * 65, "a b", "bad name!", "\x00",
                    "a/b", "../x", "é", b"abc", [], object()]  # fmt: skip

SITES.update(
    {
        # -- ShmBatchEnv (sites whose object is held reuse it across their garbage calls)
        "ShmBatchEnv": Site(
            lambda: (_shm_server(), _core.ShmBatchEnv)[1],
            (ENV_CONFIG, 2),
            {**SHM, "copy": False},
            garbage={0: GARBAGE_CONFIG, 1: BAD},
        ),
        "ShmBatchEnv.seed": Site(lambda: held_shm("seed", False).seed, ([1, 2],)),
        "ShmBatchEnv.seed_env": Site(lambda: held_shm("seed_env", False).seed_env, (0, 1)),
        "ShmBatchEnv.reset": Site(lambda: held_shm("reset").reset, (np.array([True, False]),)),
        "ShmBatchEnv.step": Site(
            lambda: held_shm("step").step, (np.zeros((2, 4), dtype=np.float32),)
        ),
        "ShmBatchEnv.step.before_reset": Site(
            lambda: held_shm("step.before_reset", False).step, (np.zeros((2, 4)),), base_raises=True
        ),
        "ShmBatchEnv.send": Site(
            lambda: _received(held_shm("send")).send, (np.zeros((2, 4)),), {"expert": "pid"}
        ),
        "ShmBatchEnv.send.twice": Site(
            lambda: (lambda e: (e.send(np.zeros((2, 4))), e.send)[1])(
                _received(held_shm("send.twice"))
            ),
            (np.zeros((2, 4)),),
            base_raises=True,
        ),
        "ShmBatchEnv.send.before_reset": Site(
            lambda: held_shm("send.before_reset", False).send, (np.zeros((2, 4)),), base_raises=True
        ),
        "ShmBatchEnv.recv": Site(
            lambda: (lambda e: (e.send(np.zeros((2, 4)), "tuned"), e.recv)[1])(fresh_shm())
        ),
        "ShmBatchEnv.recv.without_send": Site(lambda: fresh_shm().recv, base_raises=True),
        "ShmBatchEnv.live_views": Site(lambda: lambda: _live_views(fresh_shm()), base_raises=True),
        "ShmBatchEnv.info": Site(lambda: held_shm("info").info, (0,), {"terminal": False}),
        "ShmBatchEnv.infos": Site(
            lambda: held_shm("infos").infos, (False, np.array([True, False]))
        ),
        "ShmBatchEnv.infos.terminal": Site(
            lambda: held_shm("infos.terminal").infos, (True,), base_raises=True
        ),
        "ShmBatchEnv.info_list": Site(lambda: held_shm("info_list").info_list, (False,)),
        "ShmBatchEnv.params": Site(lambda: held_shm("params").params, (0,)),
        "ShmBatchEnv.phase": Site(lambda: held_shm("phase").phase, (0,)),
        "ShmBatchEnv.set_state": Site(lambda: held_shm("set_state").set_state, (0, [0.0] * 12)),
        "ShmBatchEnv.set_autoreset": Site(
            lambda: held_shm("set_autoreset").set_autoreset, ("same_step",)
        ),
        "ShmBatchEnv.set_max_episode_steps": Site(
            lambda: held_shm("set_max_episode_steps").set_max_episode_steps, (50,)
        ),
        "ShmBatchEnv.action_to_input": Site(
            lambda: held_shm("action_to_input", False).action_to_input, ([0.0] * 4,)
        ),
        "ShmBatchEnv.input_to_action": Site(
            lambda: held_shm("input_to_action", False).input_to_action, ([4.9] * 4,)
        ),
        "ShmBatchEnv.expert_actions": Site(
            lambda: held_shm("expert_actions").expert_actions, ("tuned",)
        ),
        "ShmBatchEnv.expert_actions.sent": Site(
            lambda: (lambda e: (e.send(np.zeros((2, 4)), "pid"), e.recv(), e.expert_actions)[2])(
                held_shm("expert_actions.sent")
            ),
            ("pid",),
        ),
        "ShmBatchEnv.expert_inputs": Site(
            lambda: (lambda e: (e.expert_actions("pid"), e.expert_inputs)[1])(
                held_shm("expert_inputs")
            ),
            ("pid",),
        ),  # fmt: skip
        "ShmBatchEnv.expert_inputs.not_queried": Site(
            lambda: held_shm("expert_inputs.not_queried").expert_inputs, ("pid",), base_raises=True
        ),
        "ShmBatchEnv.accessors": Site(lambda: lambda: _shm_accessors(fresh_shm())),
        "ShmBatchEnv.accessors.same_step": Site(
            lambda: lambda: _shm_accessors(fresh_shm(autoreset="same_step"))
        ),
        "ShmBatchEnv.accessors.copy": Site(lambda: lambda: _shm_accessors(fresh_shm(copy=True))),
        "ShmBatchEnv.accessors.before_reset": Site(
            lambda: lambda: _shm_accessors(fresh_shm(False)), base_raises=True
        ),
        "ShmBatchEnv.after_close": Site(
            lambda: lambda v: (lambda e: (e.close(), e.step(v)))(held_shm("after_close")),
            (np.zeros((2, 4)),),
            base_raises=True,
        ),
        "ShmBatchEnv.close_twice": Site(lambda: (lambda e: (e.close(), e.close))(fresh_shm())[1]),
        "ShmBatchEnv.timeout": Site(
            lambda: lambda v: _set_timeout(held_shm("timeout", False), v), (1.0,)
        ),  # fmt: skip
        # -- ShmReply: not constructible from Python; the base of a response's views
        "ShmReply.new": Site(lambda: _core.ShmReply, base_raises=True),
        "ShmReply.nbytes": Site(lambda: lambda: held_shm("nbytes").reset().base.nbytes),
        "ShmReply.nbytes.chunk": Site(
            lambda: lambda: _reply_of(fresh_stream().next()["obs"]).nbytes
        ),
        # -- ShmExpert
        "ShmExpert": Site(lambda: (_shm_server(), _core.ShmExpert)[1], (), dict(SHM)),
        "ShmExpert.label": Site(
            lambda: held_expert("label").label,
            (np.zeros((2, 12)), np.zeros(2), q.Nmpc("paper")),
            {"reference": "figure8"},
        ),
        "ShmExpert.label.windows": Site(
            lambda: held_expert("label.windows").label,
            (np.zeros((2, 12)), np.zeros(2), q.Nmpc("tuned"), np.zeros((2, N, 12))),
        ),
        "ShmExpert.server_info": Site(lambda: held_expert("server_info").server_info),
        # -- ShmStream (every valid call opens a one-chunk stream of 2 steps of 2 envs under PID)
        "ShmStream": Site(
            lambda: _stream_first_chunk,
            (ENV_CONFIG, 2),
            STREAM,
            garbage={0: GARBAGE_CONFIG},
        ),
        "ShmStream.next": Site(lambda: fresh_stream().next),
        "ShmStream.next.after_last": Site(
            lambda: (lambda s: (s.next(), s.next)[1])(fresh_stream())
        ),
        "ShmStream.next.after_close": Site(
            lambda: (lambda s: (s.close(), s.next)[1])(fresh_stream()), base_raises=True
        ),
        "ShmStream.properties": Site(
            lambda: lambda: (lambda s: (s.stream, s.finished, s.next(), s.finished))(fresh_stream())
        ),
        "ShmStream.stream.after_close": Site(
            lambda: lambda: (lambda s: (s.close(), s.finished, s.stream))(fresh_stream()),
            base_raises=True,
        ),
        "ShmStream.attach": Site(lambda: _attach, (_OpenStream,), {**SHM, "copy": False}),
        "ShmStream.attach.next": Site(lambda: _attached_chunk),
        "ShmStream.close_twice": Site(lambda: (lambda s: (s.close(), s.close))(fresh_stream())[1]),
        # -- functions
        "cleanup": Site(lambda: _core.cleanup),
        "_shm_request": Site(
            lambda: (_shm_server(), _core._shm_request)[1],
            (SHM_NAME, _header(1)),
            {"label": False, "timeout": 5.0},
            garbage={1: GARBAGE + RAW_PAYLOADS[:12]},
        ),
        # A valid `serve` runs a server until SIGTERM: every call here has an invalid name.
        "serve": Site(
            lambda: _core.serve,
            ("bad name!",),
            {
                "threads": 1,
                "max_clients": None,
                "max_envs_per_session": None,
                "max_total_envs": None,
                "max_payload_bytes": None,
                "ready": None,
            },  # fmt: skip
            garbage={0: BAD_SERVER_NAMES},
            base_raises=True,
        ),
    }
)


def _config_garbage() -> list[Any]:
    """Garbage values for one key of the environment's configuration mapping."""
    return [None, "abc", "", 3, -1, 0, 2**64, 2**80, 1e308, -1e308, True, [], {}, [[1, 2], [3]],
            [1e308] * 3, [-1.0] * 3, [-1.0, 2.0], [2.0, -1.0], [0.0, 0.0], {"a": 1}]  # fmt: skip


def _set_path(cfg: dict[str, Any], path: tuple[str, ...], value: Any) -> dict[str, Any]:
    node = cfg
    for key in path[:-1]:
        node = node.setdefault(key, {})
    node[path[-1]] = value
    return cfg


def _env_with(path: tuple[str, ...]) -> Callable[[Any], Any]:
    def run(value: Any) -> Any:
        env = _core.BatchEnv(_set_path({}, path, value), 2)
        env.seed([1, 2])
        env.reset()
        env.step(np.zeros((2, 4), dtype=np.float32))
        env.expert_actions("pid")
        return env.observations()

    return run


def _leaves(d: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for key, value in d.items():
        if isinstance(value, dict) and value:
            out += _leaves(value, (*prefix, key))
        out.append((*prefix, key))
    return out


def _generated_sites() -> dict[str, Site]:
    """One site per named setting: every field, gain, NMPC setting, metric and env config key."""
    sites: dict[str, Site] = {}
    for name, value in q.QuadParams().to_dict().items():
        sites[f"QuadParams.{name}"] = Site(
            lambda n=name: lambda v: q.QuadParams(**{n: v}), (value,)
        )
    sites["QuadParams.unknown"] = Site(
        lambda: lambda v: q.QuadParams(unknown=v), (1.0,), base_raises=True
    )
    for name, value in q.Pid().gains.items():
        sites[f"Pid.gain.{name}"] = Site(
            lambda n=name: lambda v: q.Pid(**{n: v}).control(0.0, Z12, REF), (value,)
        )
    settings = q.Nmpc("tuned").settings
    for path in _leaves(settings):
        value = settings
        for key in path:
            value = value[key]

        def solve_with(v: Any, path: tuple[str, ...] = path) -> Any:
            nmpc = q.Nmpc("tuned", **_set_path({}, path, v))
            nmpc.solve(Z12, 0.0, "figure8")
            return nmpc.solve(Z12, 0.1, "figure8").u

        sites["Nmpc.setting." + ".".join(path)] = Site(
            lambda f=solve_with: f, (value,), garbage={0: GARBAGE_COUNT}
        )
    result = q.simulate(q.Pid(), "figure8", duration=1.0)
    for name in ("threshold", "recovery_threshold", "transient_s", "u_lo", "u_hi",
                 "disturbance_onset", "unknown"):  # fmt: skip
        sites[f"SimResult.metrics.{name}"] = Site(
            lambda n=name: lambda v: result.metrics(**{n: v}),
            (0.05,),
            base_raises=name == "unknown",
        )
    sites["SimResult.max_error_from"] = Site(lambda: result.max_error_from, (0.5,))
    config = _core.BatchEnv({}, 1).config()
    for path in _leaves(config):
        default = config
        for key in path:
            default = default[key]
        sites["BatchEnv.config." + ".".join(path)] = Site(
            lambda p=path: _env_with(p),
            (default,),
            garbage={0: _config_garbage() + [float("nan"), float("inf"), object()]},
        )
    return sites


SITES.update(_generated_sites())


#: Pickling every class (``__reduce__``): works, or a TypeError for the unpicklable ones.
PICKLED = {
    "QuadParams": q.QuadParams,
    "Plant": q.Plant,
    "Reference": q.Reference.spiral,
    "Disturbance": q.Disturbance.seed_step,
    "Pid": q.Pid,
    "Nmpc": q.Nmpc,
    "NmpcResult": nmpc_result,
    "NmpcBatchResult": lambda: q.Nmpc().solve_batch(np.zeros((1, 12)), 0.0, REF),
    "SimResult": lambda: q.simulate(q.Pid(), "hover", duration=0.3),
    "BatchEnv": fresh_env,
    "ShmBatchEnv": fresh_shm,
    "ShmReply": lambda: held_shm("pickle").reset().base,
    "ShmExpert": lambda: held_expert("pickle"),
    "ShmStream": fresh_stream,
}


def _cases(site: Site):
    slots: list[int | str] = [*range(len(site.args)), *site.kwargs]
    for slot in slots:
        for value in site.garbage.get(slot, GARBAGE):
            yield slot, value


def _call(site: Site, slot: int | str, value: Any):
    args, kwargs = list(site.args), dict(site.kwargs)
    if isinstance(slot, int):
        args[slot] = value
    else:
        kwargs[slot] = value
    return site.make()(*args, **kwargs)


def _outcome(fn: Callable[[], Any], allowed) -> str | None:
    """None if ``fn`` returned or raised an allowed exception, else a description."""
    try:
        fn()
    except BaseException as e:  # noqa: BLE001 - a PanicException is a BaseException
        name = type(e).__name__
        if name == "PanicException" or not isinstance(e, Exception):
            return f"PANIC {name}: {e}"
        if not isinstance(e, allowed):
            return f"untyped {type(e).__module__}.{name}: {e}"
    return None


def _problems(name: str, allowed: tuple[type[BaseException], ...]) -> list[str]:
    site = SITES[name]
    calls: list[tuple[int | str | None, Any]] = [(None, None), *_cases(site)]
    bad = []
    if not site.base_raises:
        try:
            site.make()(*site.args, **site.kwargs)
        except Exception as e:  # a miswired site: its garbage would never get past this error
            bad.append(f"{name}: the valid call raised {type(e).__name__}: {e}")
    for slot, value in calls:
        if slot is None:
            fn = lambda: site.make()(*site.args, **site.kwargs)  # noqa: E731
        else:
            fn = lambda slot=slot, value=value: _call(site, slot, value)  # noqa: E731
        problem = _outcome(fn, allowed)
        if problem:
            bad.append(f"{name}[{slot}={value!r:.40}]: {problem[:200]}")
    return bad


@pytest.mark.filterwarnings("ignore::numpy.exceptions.ComplexWarning")
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("name", list(SITES))
def test_no_panic_and_typed_errors(name):
    site = SITES[name]
    allowed = site.allowed
    bad = _problems(name, allowed)
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("name", list(PICKLED))
def test_pickling_does_not_panic(name):
    obj = PICKLED[name]()
    problem = _outcome(lambda: pickle.loads(pickle.dumps(obj)), ALLOWED)
    assert problem is None, problem


@pytest.mark.parametrize("label", [False, True], ids=["step", "label"])
def test_raw_requests_get_a_status(label):
    """Every malformed request to either service of the server is answered with a status (no
    answer within the timeout would be a request the server dropped or choked on), and the
    server lives on."""
    server = _shm_server()
    unanswered = []
    for k, payload in enumerate(LABEL_PAYLOADS if label else RAW_PAYLOADS):
        try:
            status, body = _core._shm_request(server.name, payload, label, timeout=5.0)
        except q.ServerError as e:
            unanswered.append(f"payload {k} ({payload[:24]!r}): {e}")
            continue
        assert isinstance(status, int) and isinstance(body, bytes)
    assert not unanswered, "\n".join(unanswered)
    assert server.process.poll() is None, server.stderr()
    assert _core.ShmExpert(server=server.name, timeout=5.0).server_info()["pid"] == server.pid


def test_every_public_name_is_fuzzed():
    """Each public function and class of ``quadnmpc._core`` has a site, and each of its public
    methods and properties is called or read somewhere in this file."""
    covered = " ".join(SITES) + " " + Path(__file__).read_text()
    missing = []
    for name in dir(_core):
        obj = getattr(_core, name)
        if name.startswith("__") or not callable(obj):
            continue
        if isinstance(obj, type) and issubclass(obj, BaseException):
            continue
        if not isinstance(obj, type):
            if name not in SITES:
                missing.append(name)
            continue
        if not any(s == name or s.startswith(name + ".") for s in SITES):
            missing.append(name)
        for member in dir(obj):
            if member.startswith("_") and member not in ("__call__", "__len__"):
                continue
            if member in ("__call__", "__len__") and member not in vars(obj):
                continue
            token = {"__call__": "call", "__len__": "len("}.get(member, member)
            if token not in covered:
                missing.append(f"{name}.{member}")
    assert not missing, missing


def test_outcome_helper():
    """The checker itself: a PanicException (BaseException) and an untyped error are reported."""

    class PanicException(BaseException):
        pass

    def panic():
        raise PanicException("boom")

    def untyped():
        raise ValueError("plain")

    assert _outcome(panic, ALLOWED).startswith("PANIC")
    assert _outcome(untyped, ALLOWED).startswith("untyped")
    assert _outcome(lambda: q.dynamics([1], [2]), ALLOWED) is None  # ShapeError: allowed
    assert _outcome(lambda: q.QuadParams(mass="x"), ALLOWED) is None


# The original table of calls (kept: a few of them are not covered above).
PLANT = q.Plant()
DIST = q.Disturbance.seed_step()

CALLS = {
    "dynamics.state": lambda v: q.dynamics(v, np.zeros(4)),
    "dynamics.u": lambda v: q.dynamics(np.zeros(12), v),
    "dynamics.force": lambda v: q.dynamics(np.zeros(12), np.zeros(4), force=v),
    "jacobians": lambda v: q.dynamics_jacobians(v, v),
    "step_jacobians": lambda v: q.step_jacobians(np.zeros(12), np.zeros(4), v),
    "plant.step.state": lambda v: PLANT.step(v, np.zeros(4), 0.1),
    "plant.step.u": lambda v: PLANT.step(np.zeros((2, 12)), v, 0.1),
    "plant.step.force": lambda v: PLANT.step(np.zeros((2, 12)), np.zeros((2, 4)), 0.1, v),
    "plant.step_inplace": lambda v: PLANT.step_inplace(v, np.zeros(4), 0.1),
    "plant.step_inplace.u": lambda v: PLANT.step_inplace(np.zeros((2, 12)), v, 0.1),
    "plant.new": lambda v: q.Plant(substeps=v),
    "params": lambda v: q.QuadParams(mass=v),
    "ref.position": lambda v: REF.position(v),
    "ref.state": lambda v: REF.state(v),
    "ref.hover": lambda v: q.Reference.hover(position=v),
    "ref.samples": lambda v: q.Reference.from_samples(v, v),
    "ref.by_name": lambda v: q.Reference.by_name(v),
    "dist.wrench_at": lambda v: DIST.wrench_at(v),
    "dist.constant": lambda v: q.Disturbance.constant(v),
    "dist.piecewise": lambda v: q.Disturbance.piecewise([(1.0, v)]),
    "dist.seed_step": lambda v: q.Disturbance.seed_step(axis=v),
    "pid.gain": lambda v: q.Pid(kp_xy=v),
    "pid.control": lambda v: q.Pid().control(0.0, v, REF),
    "simulate.task": lambda v: q.simulate(q.Pid(), v, duration=0.2),
    "simulate.x0": lambda v: q.simulate(q.Pid(), "hover", duration=0.2, initial_state=v),
    "simulate.duration": lambda v: q.simulate(q.Pid(), "hover", duration=v),
    "simulate.policy_output": lambda v: q.simulate(lambda t, x, r: v, "hover", duration=0.2),
    "bench": lambda v: q._core._bench_step_batch(v, 1),
}


@pytest.mark.filterwarnings("ignore::numpy.exceptions.ComplexWarning")
@pytest.mark.parametrize("name,value", list(itertools.product(CALLS, range(len(BAD)))))
def test_no_panic(name, value):
    problem = _outcome(lambda: CALLS[name](BAD[value]), ALLOWED)
    assert problem is None, problem


def test_mlp_policy_sizes_and_non_finite_observations():
    p = q.MlpPolicy([np.ones((5, 3)), np.ones((2, 5))], [np.zeros(5), np.zeros(2)])
    assert (p.obs_dim, p.action_dim) == (3, 2)
    assert np.isnan(p(np.array([np.nan, 0.0, 0.0]))).all()
    assert p(np.full((2, 3), np.inf)).shape == (2, 2)


def test_estimator_readouts_stay_finite_after_bad_input():
    """``Nmpc.input_gains``, ``Nmpc.model_params`` and ``Nmpc.transient_weights_on`` after
    non-finite states and wrenches: the rejected data change none, and the first two stay
    finite and valid."""
    nmpc = q.Nmpc("tuned")
    nmpc.solve(Z12, 0.0, "figure8")
    nmpc.solve(Z12 + 0.01, 0.1, "figure8")
    gains, mass = nmpc.input_gains.copy(), nmpc.model_params.mass
    for bad in (np.full(12, np.nan), np.full(12, np.inf)):
        assert nmpc.solve(bad, 0.2, "figure8").fallback
    with pytest.raises(q.QuadnmpcError):
        nmpc.set_disturbance_estimate([np.nan] * 5)
    np.testing.assert_array_equal(nmpc.input_gains, gains)
    assert nmpc.model_params.mass == mass
    assert np.isfinite(nmpc.input_gains).all() and mass > 0
    # Nor do they switch the transient weights on; a finite but absurd velocity jump saturates
    # the force estimate, which does (after the estimator's first updates), with a valid input.
    assert nmpc.transient_weights_on is False
    for k in range(3, 6):
        nmpc.solve(Z12 + 0.01, 0.1 * k, "figure8")
    wild = Z12.copy()
    wild[6:9] = 1e6
    sol = nmpc.solve(wild, 0.6, "figure8")
    assert nmpc.transient_weights_on is True
    assert nmpc.transient_deadline_stage is None  # a trigger is confirmed one update later
    assert np.isfinite(sol.u).all() and ((sol.u >= 0) & (sol.u <= 100)).all()
