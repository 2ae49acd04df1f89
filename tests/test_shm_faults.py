"""Faults of the shared-memory server, in bounded loops: clients SIGKILLed mid-episode while
another steps, the server SIGKILLed and restarted, connect/disconnect cycles, clean shutdown,
``quadnmpc serve --cleanup``."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import quadnmpc as q
from quadnmpc.shm import ExpertClient, Server, ShmVectorEnv

#: Where iceoryx2 keeps its resources (shared memory and service/node files).
ROOTS = (Path("/dev/shm"), Path("/tmp/iceoryx2"))


#: iceoryx2 names nodes, ports and their shared memory by 128-bit unique ids whose bits
#: 64-95 are the creating process's pid: a file is attributed to the processes whose ids its
#: path holds. Service-level files (named by a hash of the service name) carry no pid.
_ID = re.compile(r"\d{20,}")


def file_pids(path: str) -> set[int]:
    return {(int(m) >> 64) & 0xFFFFFFFF for m in _ID.findall(path)}


def iox_files(pids: set[int] | None = None) -> set[str]:
    """iceoryx2's files on this machine; with ``pids``, only those of these processes (the
    counts of the whole machine move with every other process using iceoryx2, e.g. a second
    test run beside this one)."""
    # os.walk skips a folder removed while it is read (iceoryx2 removes the folders of closed
    # nodes at any time); Path.rglob raises FileNotFoundError there.
    out = set()
    for root in ROOTS:
        for folder, _, names in os.walk(root):
            for name in names:
                p = Path(folder, name)
                if p.is_file() and ("iox2" in name or root.name == "iceoryx2"):
                    if pids is None or file_pids(str(p)) & pids:
                        out.add(str(p))
    return out


def settled_count(pids: set[int], window: float = 2.0) -> int:
    """The fewest iceoryx2 files of ``pids`` seen over `window` seconds: lazily removed ports
    have gone."""
    least, deadline = len(iox_files(pids)), time.monotonic() + window
    while time.monotonic() < deadline:
        time.sleep(0.05)
        least = min(least, len(iox_files(pids)))
    return least


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def load(srv: Server) -> tuple[int, int]:
    info = ExpertClient(srv).server_info()
    return info["sessions"], info["envs"]


#: A process that forks clients on demand: each child opens a session of 64 envs, resets,
#: says "ready" and steps until it is killed. Forking from one process that imported quadnmpc
#: once makes a client in milliseconds instead of a Python start-up.
LAUNCHER = r"""
import os, sys
import numpy as np
from quadnmpc.shm import ShmVectorEnv
name = sys.argv[1]
for line in sys.stdin:
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        env = ShmVectorEnv(64, server=name, task="figure8", randomize_init=True)
        env.reset(seed=os.getpid())
        os.write(w, b"r")
        a = np.zeros((64, 4), np.float32)
        while True:
            env.step(a)
    os.close(w)
    ok = os.read(r, 1) == b"r"
    os.close(r)
    print(pid if ok else -1, flush=True)
    while True:
        try:
            if os.waitpid(-1, os.WNOHANG) == (0, 0):
                break
        except ChildProcessError:
            break
"""


def test_killed_clients_never_disturb_another_and_their_sessions_are_reclaimed():
    with Server() as srv:
        env = ShmVectorEnv(8, server=srv, task="figure8", timeout=5.0)
        env.reset(seed=0)
        errors: list[BaseException] = []
        steps = [0]
        stop = threading.Event()

        def step_forever() -> None:
            a = np.zeros((8, 4), np.float32)
            try:
                while not stop.is_set():
                    env.step(a)
                    steps[0] += 1
            except BaseException as e:  # noqa: BLE001 - reported below
                errors.append(e)

        launcher = subprocess.Popen(
            [sys.executable, "-c", LAUNCHER, srv.name], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        stepper = threading.Thread(target=step_forever)
        stepper.start()
        rng = np.random.default_rng(0)
        try:
            for _ in range(100):
                launcher.stdin.write("go\n")
                launcher.stdin.flush()
                pid = int(launcher.stdout.readline())
                assert pid > 0, "a child could not open its session"
                time.sleep(rng.uniform(0, 0.01))  # mid-episode
                os.kill(pid, signal.SIGKILL)
            before = steps[0]
            # The server looks for dead clients every 0.1 s, also while another client steps
            # without pause (which once kept it from its tick until that client paused).
            deadline = time.monotonic() + 0.5
            while load(srv) != (1, 8) and time.monotonic() < deadline:
                time.sleep(0.02)
            reclaimed_in = 0.5 - (deadline - time.monotonic())
            assert load(srv) == (1, 8), f"dead sessions left after 0.5 s: {load(srv)}"
        finally:
            stop.set()
            stepper.join()
            launcher.stdin.close()
            launcher.wait(10)
            launcher.stdout.close()
        assert not errors, errors
        assert steps[0] > before > 100, "the other client kept stepping"
        print(f"reclaimed within {reclaimed_in:.2f} s, {steps[0]} steps by the other client")


def test_a_killed_server_is_a_server_error_and_a_restart_serves_again():
    name = f"restart-{os.getpid()}"
    srv = Server(name).start()
    env = ShmVectorEnv(4, server=srv, timeout=3.0)
    env.reset(seed=0)
    env.step(np.zeros((4, 4), np.float32))
    os.kill(srv.pid, signal.SIGKILL)
    srv.process.wait()
    assert srv.stop() == -signal.SIGKILL
    t = time.monotonic()
    with pytest.raises(q.ServerError):
        env.step(np.zeros((4, 4), np.float32))
    assert time.monotonic() - t < 3.5, "the error must come within the timeout"
    with pytest.raises(q.ServerError):
        env.step(np.zeros((4, 4), np.float32))
    with Server(name) as again:  # cleans what the killed server left, then serves
        fresh = ShmVectorEnv(4, server=again)
        fresh.reset(seed=0)
        fresh.step(np.zeros((4, 4), np.float32))
        fresh.close()


def test_connect_disconnect_cycles_leave_files_and_memory_flat():
    """A leak of one iceoryx2 file per 100 connect/disconnect cycles fails; the lazily removed
    files of closed clients, and other processes' files coming and going, do not.

    Each sample is a settled count (the fewest files over 2 s), taken every 100 cycles; the
    floor of the last three samples is compared with the floor of the first three, so a
    transient burst (ours or another process's: the counts are of the whole machine) in any one
    sample cannot fail the test, and a steady leak (+7 over the 700 cycles between the two
    floors) does."""
    with Server(max_clients=4) as srv:
        a = np.zeros((2, 4), np.float32)

        def cycle() -> None:
            env = ShmVectorEnv(2, server=srv)
            env.reset(seed=0)
            env.step(a)
            env.close()

        for _ in range(50):
            cycle()
        ours = {os.getpid(), srv.pid}  # the clients' nodes are this process's
        rss = rss_kib(srv.pid)
        counts = []
        for k in range(1000):
            cycle()
            if k % 100 == 99:
                counts.append(settled_count(ours))
        first, last = min(counts[:3]), min(counts[-3:])
        assert last <= first + 4, counts
        growth = rss_kib(srv.pid) - rss
        assert growth < 8 * 1024, f"server memory grew by {growth} KiB over 1000 cycles"
        assert load(srv) == (0, 0)


def test_a_clean_shutdown_leaves_nothing_and_cleanup_removes_a_killed_servers_files():
    with Server() as srv:
        ours = {os.getpid(), srv.pid}
        before = iox_files(ours)
        env = ShmVectorEnv(2, server=srv)
        env.reset(seed=0)
        assert iox_files(ours) - before, "a running server has resources"
        env.close()
        del env
    assert not iox_files({srv.pid}), sorted(iox_files({srv.pid}))
    assert iox_files(ours) <= before, sorted(iox_files(ours) - before)

    srv = Server().start()
    os.kill(srv.pid, signal.SIGKILL)
    srv.process.wait()
    srv.stop()
    left = iox_files({srv.pid})
    assert left, "a killed server leaves its resources"
    out = subprocess.run(
        [sys.executable, "-m", "quadnmpc", "serve", "--cleanup"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert "removed the resources of" in out.stdout, (out.stdout, out.stderr)
    # Status 1 reports nodes iceoryx2 could not clean. Those are not this test's: with another
    # test run beside this one, its nodes caught mid-creation; and that run's servers may clean
    # the killed server first (iceoryx2 cleans dead nodes when a node is created), so the count
    # of removed nodes is not this test's either. What the killed server left is gone, whoever
    # removed it.
    failed = int(re.search(r"\((\d+) failed\)", out.stdout).group(1))
    assert out.returncode == (0 if failed == 0 else 1), (out.returncode, out.stdout)
    assert not iox_files({srv.pid}), sorted(iox_files({srv.pid}))


def test_cleanup_removes_a_server_killed_while_it_wrote_a_service_tag():
    """A server SIGKILLed while it opens a service (a client's event service, after a response)
    leaves a service tag iceoryx2 had not finished: read-write, where finished files are
    read-only, and so skipped by iceoryx2's own cleanup, which then fails on the node's directory
    on every run. ``--cleanup`` removes it and the node with it. (Found in CI: this test's
    predecessor failed when the kill landed there; here the unfinished tag is made by hand.)"""
    srv = Server().start()
    nodes = {Path(f).parent for f in iox_files({srv.pid}) if f.endswith("node.details")}
    assert nodes, sorted(iox_files({srv.pid}))
    folder = sorted(nodes)[0]
    tag = folder / f"iox2_{'0123456789abcdef' * 2}01234567.service_tag"
    tag.touch(mode=0o600)
    os.chmod(tag, 0o600)
    os.kill(srv.pid, signal.SIGKILL)
    srv.process.wait()
    srv.stop()
    assert tag in {Path(f) for f in iox_files({srv.pid})}
    out = subprocess.run(
        [sys.executable, "-m", "quadnmpc", "serve", "--cleanup"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert "removed the resources of" in out.stdout, (out.stdout, out.stderr)
    assert not iox_files({srv.pid}), sorted(iox_files({srv.pid}))
    assert not tag.exists() and not folder.exists()
