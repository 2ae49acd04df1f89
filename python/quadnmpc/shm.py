"""Environments and NMPC labels served by another process over iceoryx2 shared memory.

A server (``quadnmpc serve``, or :class:`Server` as a context manager) owns batched envs and
NMPC experts; the clients here step them and ask for labels from any process of the same user:

* :class:`ShmVectorEnv` — a Gymnasium ``VectorEnv``, the same as
  :class:`quadnmpc.vector.QuadVectorEnv` (constructor, spaces, autoreset modes, infos,
  ``expert_actions``) plus EnvPool-style :meth:`~ShmVectorEnv.send` / :meth:`~ShmVectorEnv.recv`;
* :class:`ShmVecEnv` — an SB3 ``VecEnv``, the same as :class:`quadnmpc.sb3.QuadVecEnv`, whose
  ``step_async`` sends the step and ``step_wait`` receives it (needs ``quadnmpc[rl]``);
* :class:`ExpertClient` — NMPC labels for batches of states, solved on the server's cores.

Every client takes ``server=``: a :class:`Server`, a server name, or ``None`` for the name a
plain ``quadnmpc serve`` uses (``"default"``).

**Zero copy.** The observations, rewards and flags that ``step`` / ``reset`` return are read-only
NumPy views of the response in shared memory (``flags.owndata`` is false; ``.base`` holds the
response). A view keeps its response alive for as long as the view exists, so reading the previous
step's observation after the next ``step`` (as SB3's rollout collection does) is safe. One env
holds at most ``SHM_MAX_LIVE`` (8) responses at once — the latest step, one in flight and the
ones your arrays still reference; beyond that ``step`` raises :class:`ServerLimitError`. Keep
copies (``np.array(obs)``) of what you store, or pass ``copy=True`` to get private arrays.

**Access.** iceoryx2 shared memory belongs to the user who runs the server: clients of other users
cannot connect. On a shared host each user runs their own server (names only need to be unique per
user).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from quadnmpc._core import (
    InvalidParameterError,
    Nmpc,
    ServerError,
    ShmBatchEnv,
    ShmExpert,
    ShmStream,
    cleanup,
)
from quadnmpc.envs._common import make_core
from quadnmpc.vector import QuadVectorEnv

__all__ = [
    "DEFAULT_SERVER",
    "ExpertClient",
    "LabelResult",
    "Server",
    "ServerError",
    "RolloutStream",
    "ShmVectorEnv",
    "cleanup",
    "server_name",
]

#: The name a plain ``quadnmpc serve`` uses.
DEFAULT_SERVER = "default"


def server_name(server: Server | str | None) -> str:
    """The name of ``server`` (a :class:`Server`, a name, or ``None`` for the default)."""
    if server is None:
        return DEFAULT_SERVER
    if isinstance(server, Server):
        return server.name
    if isinstance(server, str):
        return server
    raise InvalidParameterError(f"server must be a Server, a name or None, got {server!r}")


class Server:
    """A ``quadnmpc serve`` child process, as a context manager.

    ``with Server() as srv:`` starts the server, waits until it answers a ping and stops it
    (SIGTERM, a clean shutdown that removes its shared memory) on exit. Pass ``srv`` (or its
    ``name``) as ``server=`` to the clients.

    Args:
        name: server name; ``None``: a name unique to this process (``py-<pid>-<k>``).
        threads: label threads (0: every core).
        startup_timeout: seconds to wait for the server to answer.
        max_clients, max_envs_per_session, max_total_envs, max_payload_bytes: server limits
            (``None``: the defaults, see ``quadnmpc serve --help``).
        spin_us: how long the server polls after each request before it blocks [µs]
            (``None``: the default of ``quadnmpc serve``, 400).
    """

    _count = 0

    def __init__(
        self,
        name: str | None = None,
        *,
        threads: int = 0,
        startup_timeout: float = 30.0,
        max_clients: int | None = None,
        max_envs_per_session: int | None = None,
        max_total_envs: int | None = None,
        max_payload_bytes: int | None = None,
        spin_us: int | None = None,
    ) -> None:
        if name is None:
            Server._count += 1
            name = f"py-{os.getpid()}-{Server._count}"
        self.name = name
        self.threads = int(threads)
        self.startup_timeout = float(startup_timeout)
        self._limits = {
            "max-clients": max_clients,
            "max-envs-per-session": max_envs_per_session,
            "max-total-envs": max_total_envs,
            "max-payload-bytes": max_payload_bytes,
            "spin-us": spin_us,
        }
        self.process: subprocess.Popen[bytes] | None = None

    def command(self) -> list[str]:
        """The command line of the child process."""
        cmd = [sys.executable, "-m", "quadnmpc", "serve", "--name", self.name]
        cmd += ["--threads", str(self.threads)]
        for flag, value in self._limits.items():
            if value is not None:
                cmd += [f"--{flag}", str(int(value))]
        return cmd

    def start(self) -> Server:
        """Start the child and wait until it answers (``ServerError`` if it does not)."""
        if self.process is not None and self.process.poll() is None:
            return self
        # The child's stderr goes to a file (a pipe nobody reads could fill and block it).
        self._stderr = tempfile.TemporaryFile()
        self.process = subprocess.Popen(
            self.command(), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=self._stderr,
        )  # fmt: skip
        deadline = time.monotonic() + self.startup_timeout
        while True:
            if self.process.poll() is not None:
                raise ServerError(
                    f"quadnmpc serve --name {self.name} exited with {self.process.returncode}: "
                    f"{self.stderr().strip()}"
                )
            try:
                ShmExpert(server=self.name, timeout=1.0)
                return self
            except ServerError:
                if time.monotonic() > deadline:
                    self.stop()
                    raise ServerError(
                        f"quadnmpc serve --name {self.name} did not answer within "
                        f"{self.startup_timeout} s"
                    ) from None
                time.sleep(0.02)

    def stderr(self) -> str:
        """What the child wrote to stderr so far."""
        f = getattr(self, "_stderr", None)
        if f is None or f.closed:
            return getattr(self, "_stderr_text", "")
        f.flush()
        f.seek(0)
        return f.read().decode(errors="replace")

    @property
    def pid(self) -> int | None:
        """The child's process id (``None`` before ``start``)."""
        return None if self.process is None else self.process.pid

    def stop(self, timeout: float = 10.0) -> int | None:
        """Stop the child (SIGTERM, then SIGKILL after ``timeout`` s); returns its exit code."""
        p = self.process
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                cleanup()
        f = getattr(self, "_stderr", None)
        if f is not None and not f.closed:
            self._stderr_text = self.stderr()
            f.close()
        return p.returncode

    def __enter__(self) -> Server:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __repr__(self) -> str:
        state = "running" if self.process is not None and self.process.poll() is None else "stopped"
        return f"Server({self.name!r}, {state})"


class _ServerCore:
    """Mixed in before an in-process env class: its batch is a session on a server."""

    _factory: Any

    def _serve_from(self, server: Server | str | None, timeout: float, copy: bool) -> None:
        self._factory = partial(ShmBatchEnv, server=server_name(server), timeout=timeout, copy=copy)

    def _new_core(self, num_envs: Any, **kwargs: Any) -> ShmBatchEnv:
        return make_core(num_envs, factory=self._factory, **kwargs)


class ShmVectorEnv(_ServerCore, QuadVectorEnv):
    """:class:`~quadnmpc.vector.QuadVectorEnv` whose envs live in a server process.

    Takes every ``QuadVectorEnv`` argument, plus ``server`` (a :class:`Server`, a name or
    ``None``), ``timeout`` (seconds to wait for each response; then ``ServerError``) and
    ``copy`` (return private arrays instead of shared-memory views). Same seeds and actions give
    the same observations, rewards, flags and infos as ``QuadVectorEnv``, bit for bit.

    ``send(actions)`` starts a step and returns at once; ``recv()`` waits for it and returns
    what ``step`` would: the learner can work while the server steps.
    """

    def __init__(
        self,
        num_envs: int = 1,
        *,
        server: Server | str | None = None,
        timeout: float = 5.0,
        copy: bool = False,
        **kwargs: Any,
    ) -> None:
        self._serve_from(server, timeout, copy)
        super().__init__(num_envs, **kwargs)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        self.send(actions)
        return self.recv()

    def send(self, actions: Any) -> None:
        """Start a step with ``actions`` ``(num_envs, 4)`` (checked here: a bad action raises
        before anything is sent)."""
        self._core.send(actions, self.expert if self.expert_in_info else None)

    def recv(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Wait for the step started by :meth:`send`; returns ``(obs, rewards, terminated,
        truncated, info)``."""
        return self._step_result(*self._core.recv())

    def __repr__(self) -> str:
        return (
            f"ShmVectorEnv({self.config['task']}, num_envs={self.num_envs}, "
            f"server={self._core.server!r})"
        )


def _vec_env_class() -> type:
    from quadnmpc.sb3 import SentStepVecEnv

    class ShmVecEnv(_ServerCore, SentStepVecEnv):
        """:class:`~quadnmpc.sb3.QuadVecEnv` whose envs live in a server process.

        Takes every ``QuadVecEnv`` argument plus ``server``, ``timeout`` and ``copy`` (see
        :class:`ShmVectorEnv`). ``step_async`` sends the step, ``step_wait`` receives it, so SB3
        (or any caller) overlaps its own work with the server's stepping.
        """

        def __init__(
            self,
            num_envs: int = 1,
            *,
            server: Server | str | None = None,
            timeout: float = 5.0,
            copy: bool = False,
            **kwargs: Any,
        ) -> None:
            self._serve_from(server, timeout, copy)
            super().__init__(num_envs, **kwargs)
            if not copy:
                # SB3 turns observations into tensors with `torch.as_tensor`, which warns that a
                # read-only array (our shared-memory views) makes a read-only tensor; SB3 never
                # writes to it.
                warnings.filterwarnings(
                    "ignore", message="The given NumPy array is not writable", category=UserWarning
                )

        def __repr__(self) -> str:
            return f"ShmVecEnv(num_envs={self.num_envs}, server={self._core.server!r})"

    return ShmVecEnv


def __getattr__(name: str) -> Any:
    # ShmVecEnv needs stable-baselines3 (an optional extra): built on first access.
    if name == "ShmVecEnv":
        cls = _vec_env_class()
        globals()["ShmVecEnv"] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class LabelResult:
    """NMPC labels of ``n`` states."""

    #: Inputs ``(n, 4)`` [rad²/s²], finite and within the bounds.
    u: np.ndarray
    #: Solve status of each item (as ``NmpcBatchResult.status``).
    status: list[str]
    #: ``(n,)`` bool: the item's input is a fallback.
    fallback: np.ndarray
    #: ``(n,)`` OCP cost ``J`` (``NaN`` for a fallback).
    cost: np.ndarray
    #: ``(n,)`` SQP iterations.
    iterations: np.ndarray

    def __len__(self) -> int:
        return len(self.status)


class ExpertClient:
    """NMPC labels from a server: cold-start solves of batches of states on the server's cores.

    ``ExpertClient(server).label(states, times, task="figure8", preset="tuned")`` equals
    ``Nmpc("tuned").solve_batch(states, times, "figure8")`` bit for bit.
    """

    def __init__(self, server: Server | str | None = None, *, timeout: float = 60.0) -> None:
        self._core = ShmExpert(server=server_name(server), timeout=timeout)
        self.server = server_name(server)

    def label(
        self,
        states: Any,
        times: Any,
        *,
        task: str = "figure8",
        preset: str = "tuned",
        mode: str = "full",
        reference: Any = None,
        params: Any = None,
        **settings: Any,
    ) -> LabelResult:
        """Label ``states`` ``(n, 12)`` at ``times`` (``(n,)`` or a float).

        Args:
            task: the reference task (unless ``reference`` is given).
            preset, mode, settings: the controller, as ``Nmpc(preset, mode=mode, **settings)``.
            reference: windows ``(n, N, 12)`` or ``(n, N, 3)`` instead of a task.
            params: the model the controller assumes (``QuadParams``; default the seed's).

        Raises:
            InvalidParameterError, ShapeError, NonFiniteError: bad settings or arrays.
            ServerError: no server, timeout, or the server died.
        """
        nmpc = Nmpc(preset, params=params, mode=mode, **settings)
        states = np.asarray(states, dtype=np.float64)
        t = np.asarray(times, dtype=np.float64)
        if t.ndim == 0 and states.ndim == 2:
            t = np.full(states.shape[0], float(t))
        u, status, fallback, cost, iterations = self._core.label(
            states, t, nmpc, task if reference is None else reference
        )
        return LabelResult(u, status, fallback, cost, iterations)

    def server_info(self) -> dict[str, Any]:
        """The server's version, limits, pid and load (``sessions``, ``envs``)."""
        return self._core.server_info()


class RolloutStream:
    """Expert rollouts flown on the server, as an iterator of chunks.

    The server flies ``num_envs`` envs (built from the env arguments ``env_kwargs``, autoreset
    same-step) closed loop with ``expert`` (``"paper"``, ``"tuned"`` or ``"pid"``), adding Gaussian
    noise of std ``noise`` (action units, clipped to the action space; DART-style) to the
    expert's action, and publishes ``chunk_steps`` steps of every env at a time. Each chunk is a
    dict of ``[T, n, ...]`` arrays: ``obs`` (before the action), ``next_obs`` (after it; the
    terminal observation where an episode ended), ``action`` (applied), ``expert_action``,
    ``reward``, ``terminated``, ``truncated``, ``state`` and ``time`` (true state and episode
    time before the action), ``episode`` (per-env episode index), and ``chunk`` (its index from
    0: a gap means a chunk this reader missed). Env ``i`` is seeded with ``seed + i``.

    Arrays are read-only views of shared memory (``copy=True``: private copies); a reader may
    hold at most 4 chunks at once. The stream stops after ``max_chunks`` chunks (iteration ends)
    or when closed. Other processes can read the same stream with :meth:`attach`.
    """

    def __init__(
        self,
        num_envs: int = 1,
        *,
        server: Server | str | None = None,
        expert: str = "tuned",
        chunk_steps: int = 64,
        noise: float = 0.0,
        seed: int = 0,
        max_chunks: int | None = None,
        timeout: float = 30.0,
        copy: bool = False,
        **env_kwargs: Any,
    ) -> None:
        from quadnmpc.envs._common import check_expert
        from quadnmpc.envs._config import build_config, count

        n = count("num_envs", num_envs, minimum=1)
        self._core = ShmStream(
            build_config(**env_kwargs), n, expert=check_expert(expert),
            chunk_steps=count("chunk_steps", chunk_steps, minimum=1), noise=float(noise),
            seed=int(seed), max_chunks=max_chunks, server=server_name(server),
            timeout=timeout, copy=copy,
        )  # fmt: skip
        self.num_envs = n
        self.server = server_name(server)

    @classmethod
    def attach(
        cls,
        stream: int,
        *,
        server: Server | str | None = None,
        timeout: float = 30.0,
        copy: bool = False,
    ) -> RolloutStream:
        """Read the stream ``stream`` (its ``stream`` id) opened by another client."""
        self = cls.__new__(cls)
        self._core = ShmStream.attach(stream, server=server_name(server), timeout=timeout,
                                      copy=copy)  # fmt: skip
        self.num_envs = None
        self.server = server_name(server)
        return self

    @property
    def stream(self) -> int:
        """The stream's id on the server."""
        return self._core.stream

    def __iter__(self) -> RolloutStream:
        return self

    def __next__(self) -> dict[str, Any]:
        chunk = self._core.next()
        if chunk is None:
            raise StopIteration
        return chunk

    def to_arrays(self, chunks: int | None = None) -> dict[str, np.ndarray]:
        """Read ``chunks`` chunks (all that remain if ``None`` and the stream has
        ``max_chunks``) and concatenate them along time: ``[chunks * T, n, ...]`` copies."""
        if chunks is None and self._core.finished:
            raise InvalidParameterError("the stream has no chunks left")
        parts: list[dict[str, Any]] = []
        for chunk in self:
            parts.append({k: np.array(v) for k, v in chunk.items() if k != "chunk"})
            if chunks is not None and len(parts) >= chunks:
                break
        if not parts:
            return {}
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def close(self) -> None:
        """Stop the stream (if this client opened it); idempotent."""
        self._core.close()

    def __enter__(self) -> RolloutStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
