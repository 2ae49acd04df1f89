"""Shared parts of the FFI fuzz tests (``test_no_panics.py``): the garbage values, the
:class:`Site` of one call, and how a site is called with garbage and judged."""


from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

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


#: The argument-free methods ``BatchEnv`` and ``ShmBatchEnv`` share.
ACCESSORS = ("config", "observations", "states", "rewards", "reward_terms", "terminated",
             "truncated", "times", "step_counts", "costs", "inputs", "reference_states",
             "done_reasons", "disturbance_forces", "info_list", "infos")  # fmt: skip


def accessor_values(env: Any) -> list[Any]:
    """What every shared accessor of ``env`` returns (the terminal rows in same-step mode)."""
    names = ACCESSORS
    if env.config()["autoreset"] == "same_step":
        names += ("final_observations", "final_states")
    return [getattr(env, name)() for name in names]


def _env_accessors(env: _core.BatchEnv) -> list[Any]:
    """Every argument-free accessor of a ``BatchEnv``."""
    return accessor_values(env) + [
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


