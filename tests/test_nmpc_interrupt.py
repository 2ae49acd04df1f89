"""Ctrl-C stops a long NMPC solve: the SQP loop checks for signals between iterations while the
GIL is released, and the solve raises ``KeyboardInterrupt``."""

from __future__ import annotations

import sys
import textwrap

import pytest
from support import interrupt

SCRIPT = textwrap.dedent(
    """
    import json
    import signal
    import sys
    import numpy as np
    import quadnmpc as q

    # Ctrl-C as in a fresh terminal, whatever this process inherited from the test runner (an
    # ignored or blocked SIGINT survives exec; in one full-suite run both solves here ignored
    # Ctrl-C, while the file alone passed).
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGINT, signal.default_int_handler)

    # Solves that cannot converge before their caps: KKT tolerance far below the accuracy of
    # Clarabel's QPs (no exact shortcut), 1000 SQP iterations on a long horizon (about 15 s per
    # solve uninterrupted; the batch of 64 takes minutes).
    n = q.Nmpc(
        "paper",
        horizon=200,
        max_sqp_iterations=1000,
        tol_kkt=1e-12,
        tol_step=1e-14,
        qp={"unconstrained_shortcut": False, "max_iter": 1000},
    )
    far = np.zeros((200, 3))
    far[:, 0] = 50.0
    print("solving", flush=True)
    try:
        if sys.argv[1] == "solve":
            r = n.solve(np.zeros(12), 0.0, far)
        else:
            r = n.solve_batch(np.zeros((64, 12)), 0.0, np.repeat(far[None], 64, axis=0))
    except KeyboardInterrupt:
        if sys.argv[1] == "solve":
            # How the solve ended, from the controller's saved state (its last solution).
            last = json.loads(n.__reduce__()[2])["nmpc"]["last"]
            print("interrupted", last["status"], last["sqp_iterations"], flush=True)
        else:
            print("interrupted", flush=True)
        # The controller stays usable.
        n.reset()
        print("usable", n.horizon, flush=True)
        sys.exit(3)
    print("finished", flush=True)
    """
)


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.parametrize("call", ["solve", "solve_batch"])
def test_sigint_interrupts_a_long_solve(call):
    # Ctrl-C once the solve is in its SQP loop (with the GIL released); uninterrupted, the batch
    # would run for minutes.
    code, out, err, _ = interrupt([sys.executable, "-c", SCRIPT, call], ready="solving",
                                  delay=1.0)  # fmt: skip
    assert "finished" not in out, out
    assert code == 3, (code, out, err)
    assert "usable 200" in out
    if call == "solve":
        # The SQP loop itself stopped (a KeyboardInterrupt raised only after the whole solve
        # would leave a solution with status "max_iterations" after 1000 iterations).
        words = out.split()
        at = words.index("interrupted")
        status, iterations = words[at + 1 : at + 3]
        assert status == "interrupted" and int(iterations) < 1000, out


SIMULATE = textwrap.dedent(
    """
    import signal
    import sys
    import time
    import quadnmpc as q

    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGINT, signal.default_int_handler)
    # A closed loop far longer than the test: 300 000 control periods (minutes).
    ctrl = q.Nmpc(sys.argv[1])
    print("flying", flush=True)
    try:
        q.simulate(ctrl, "figure8", duration=30000.0)
    except KeyboardInterrupt:
        # The controller is usable again at once.
        r = q.simulate(ctrl, "figure8", duration=1.0)
        print("interrupted", len(r.t), flush=True)
        sys.exit(3)
    print("finished", flush=True)
    """
)


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.parametrize("controller", ["paper", "tuned"])
def test_sigint_interrupts_a_long_closed_loop(controller):
    """``simulate`` of a Rust controller (GIL released) looks for Ctrl-C between control
    periods: it raises ``KeyboardInterrupt`` long before the run would end."""
    # A hang guard: uninterrupted, the NMPC's run takes minutes.
    code, out, err, waited = interrupt([sys.executable, "-c", SIMULATE, controller],
                                       ready="flying", delay=1.0)  # fmt: skip
    assert "finished" not in out, out
    assert code == 3, (code, out, err)
    assert "interrupted 11" in out, out
    # Far below the run's own length (minutes); generous for a loaded machine.
    assert waited < 10.0, waited
