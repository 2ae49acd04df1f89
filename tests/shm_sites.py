"""The shared-memory sites of the FFI fuzz tests (``test_no_panics.py``): ``ShmBatchEnv``,
``ShmExpert``, ``ShmStream``, ``ShmReply``, ``serve`` and the raw requests, against one
``quadnmpc serve`` child started on first use (:func:`_shm_server`)."""


from __future__ import annotations

import atexit
import json
import os
import struct
from typing import Any

import numpy as np
from fuzzing import (
    BAD,
    ENV_CONFIG,
    GARBAGE,
    GARBAGE_CONFIG,
    N,
    Site,
    accessor_values,
)

import quadnmpc as q
from quadnmpc import _core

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


def release_held() -> None:
    """Close and forget the objects the shm sites hold (after each test)."""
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
    return accessor_values(env) + [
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

SHM_SITES: dict[str, Site] = dict(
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
        "ShmBatchEnv.info_snapshot": Site(
            lambda: held_shm("info_snapshot").info_snapshot, (False, np.array([True, False]))
        ),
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


