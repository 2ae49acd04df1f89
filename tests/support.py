"""Helpers shared by the test files (imported as ``support``: pytest puts ``tests/`` on
``sys.path``)."""

from __future__ import annotations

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
