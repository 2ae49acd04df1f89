"""Helpers shared by the test files (imported as ``support``: pytest puts ``tests/`` on
``sys.path``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def assert_same(a: Any, b: Any, path: str = "") -> None:
    """Equal values of the same types, recursively (dicts by key, lists and tuples and object
    arrays by index), NaN == NaN, arrays bit for bit with equal dtype and shape."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), (path, a.keys(), b.keys())
        for k in a:
            assert_same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list | tuple):
        assert type(a) is type(b) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, path
        if a.dtype == object:
            for i, (x, y) in enumerate(zip(a.ravel(), b.ravel(), strict=True)):
                assert_same(x, y, f"{path}[{i}]")
        else:
            np.testing.assert_array_equal(a, b, err_msg=path, strict=True)
    elif isinstance(a, float) and np.isnan(a):
        assert isinstance(b, float) and np.isnan(b), (path, a, b)
    else:
        assert type(a) is type(b) and a == b, (path, a, b)


def interrupt(
    argv: list[str],
    *,
    delay: float,
    ready: str | None = None,
    timeout: float = 120.0,
    **popen: Any,
) -> tuple[int, str, str, float]:
    """Start ``argv``, wait for its first stdout line to be ``ready`` (if given), then ``delay``
    seconds, send SIGINT and wait at most ``timeout`` s (a hang guard). Returns the exit status,
    stdout, stderr and the seconds from the signal to the exit; the process is killed if it is
    still running when this returns or raises."""
    import os
    import signal
    import subprocess
    import time

    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            **popen)  # fmt: skip
    try:
        if ready is not None:
            assert proc.stdout is not None
            line = proc.stdout.readline()
            assert line.strip() == ready, line + (proc.stderr.read() if proc.stderr else "")
        time.sleep(delay)
        assert proc.poll() is None, proc.communicate()
        os.kill(proc.pid, signal.SIGINT)
        sent = time.monotonic()
        out, err = proc.communicate(timeout=timeout)
        return proc.returncode, out, err, time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


M64 = (1 << 64) - 1


def xoshiro256pp(seed: int) -> Callable[[], int]:
    """xoshiro256++ seeded as rand_xoshiro's ``seed_from_u64`` (SplitMix64), in plain Python."""
    sm = seed & M64
    state = []
    for _ in range(4):
        sm = (sm + 0x9E3779B97F4A7C15) & M64
        z = sm
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
        state.append(z ^ (z >> 31))
    rotl = lambda x, k: ((x << k) | (x >> (64 - k))) & M64  # noqa: E731

    def next_u64() -> int:
        s0, s1, s2, s3 = state
        out = (rotl((s0 + s3) & M64, 23) + s0) & M64
        t = (s1 << 17) & M64
        s2 ^= s0
        s3 ^= s1
        s1 ^= s2
        s0 ^= s3
        s2 ^= t
        s3 = rotl(s3, 45)
        state[:] = [s0, s1, s2, s3]
        return out

    return next_u64
