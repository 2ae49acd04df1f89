"""An ``Nmpc`` shared between threads: a concurrent call raises a typed ``StateError`` that
says so, never pyo3's "Already borrowed" ``RuntimeError``."""

from __future__ import annotations

import copy
import threading

import numpy as np

import quadnmpc
from quadnmpc import Nmpc


def test_concurrent_calls_raise_controller_error():
    n = Nmpc("paper", horizon=60)
    errors: list[BaseException] = []
    done = threading.Event()

    def solver() -> None:
        try:
            for k in range(30):
                try:
                    n.solve(np.zeros(12), 0.1 * k, "figure8")
                except Exception as e:  # noqa: BLE001 - every error is recorded and checked
                    errors.append(e)
        finally:
            done.set()

    worker = threading.Thread(target=solver)
    worker.start()
    # Meanwhile this thread uses the same object (reads and writes) while the worker's solves run
    # with the GIL released.
    polls = 0
    while not done.is_set():
        polls += 1
        for call in (lambda: n.horizon, n.reset, lambda: n.settings):
            try:
                call()
            except Exception as e:  # noqa: BLE001
                errors.append(e)
    worker.join()
    assert polls > 0
    assert errors, "no concurrent call was detected"
    for e in errors:
        assert isinstance(e, quadnmpc.StateError), repr(e)
        assert isinstance(e, quadnmpc.QuadnmpcError) and isinstance(e, RuntimeError)
        assert "must not be shared between threads" in str(e)
    # The object still works afterwards.
    assert not n.solve(np.zeros(12), 0.0, "figure8").fallback


def test_one_copy_per_thread_is_the_way():
    base = Nmpc("paper")
    results: dict[int, np.ndarray] = {}

    def run(i: int, n: Nmpc) -> None:
        results[i] = n.solve(np.zeros(12), 0.0, "figure8").u

    threads = [threading.Thread(target=run, args=(i, copy.deepcopy(base))) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(1, 3):
        np.testing.assert_array_equal(results[0], results[i])
