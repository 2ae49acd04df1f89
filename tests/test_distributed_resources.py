"""Labelling jobs sized to the cluster: on a 2-CPU Ray they finish, they do not hang.

Ray Data starts an actor pool before any other task, so labelling actors holding every CPU
leave the tasks that list and read a Parquet input pending forever (the 2-CPU default used to:
``Active & requested resources: 3/2 CPU``). ``label_dataset`` now leaves Ray Data's tasks a CPU,
lowers a pool that does not fit with a warning, raises ``LabelResourceError`` for one that
cannot start at all, and ``write_labels`` fails a job that stops making progress.

Every job runs under a deadline (a thread joined with a timeout; the suite has no
pytest-timeout), and Ray Data's no-progress guard is short for this module, so a hang is a
failure here, not a stuck run.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
import warnings

import numpy as np
import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("ray.data")
pd = pytest.importorskip("pandas")

from ray.data.context import DataContext  # noqa: E402

import quadnmpc  # noqa: E402
from quadnmpc import Nmpc  # noqa: E402
from quadnmpc.distributed import (  # noqa: E402
    LABEL_COLUMNS,
    LabelResourceError,
    label_dataset,
    pool_size,
    states_dataset,
    write_labels,
)

#: Seconds a 64-row job may take on 2 CPUs (one takes ~6 s here, most of it starting the actor;
#: with two other CPU-bound jobs on the machine, starting the actor has taken over 40 s).
DEADLINE = 180.0
N = 64


@pytest.fixture(scope="module")
def two_cpus():
    """A local Ray of 2 logical CPUs (the machine has 2 cores), its no-progress guard shorter
    than DEADLINE so that a hung job ends itself and frees the CPUs for the next test."""
    context = DataContext.get_current()
    before = context.execution_no_progress_timeout_s
    context.execution_no_progress_timeout_s = 150
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()
    context.execution_no_progress_timeout_s = before


def random_states(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    scale = [0.4] * 3 + [0.15] * 3 + [0.5] * 3 + [0.3] * 3
    return rng.normal(scale=scale, size=(n, 12)), rng.uniform(0.0, 30.0, n)


@pytest.fixture(scope="module")
def states():
    return random_states(N)


def write_states(path, states, times, files: int = 1) -> None:
    """``files`` Parquet files at ``path`` (a file if 1, else a directory): columns ``id``,
    ``state`` (a list of 12 floats) and ``time``."""
    frame = pd.DataFrame({"id": np.arange(len(states)), "state": list(states), "time": times})
    if files == 1:
        frame.to_parquet(path)
        return
    path.mkdir()
    for k, part in enumerate(np.array_split(np.arange(len(states)), files)):
        frame.iloc[part].to_parquet(path / f"part-{k}.parquet")


def within(seconds: float, job):
    """``job()`` in a thread: its result and wall time, its exception re-raised here, a test
    failure if it has not finished after ``seconds``."""
    out: dict = {}

    def run():
        try:
            out["value"] = job()
        except BaseException as e:  # noqa: BLE001 - handed to the test thread
            out["error"] = e

    start = time.monotonic()
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    elapsed = time.monotonic() - start
    if thread.is_alive():
        pytest.fail(f"the labelling job did not finish within {seconds:g} s: it hangs")
    if "error" in out:
        raise out["error"]
    return out.get("value"), elapsed


def assert_labels(frame, states, times) -> None:
    """Every row once, with bit for bit the label of Nmpc("tuned").solve_batch."""
    assert set(LABEL_COLUMNS) <= set(frame.columns)
    frame = frame.sort_values("id").reset_index(drop=True)
    np.testing.assert_array_equal(frame["id"].to_numpy(), np.arange(len(states)))
    ref = Nmpc("tuned").solve_batch(states, times, "figure8")
    np.testing.assert_array_equal(np.stack(frame["u"].to_numpy()), ref.u)
    assert list(frame["status"]) == list(ref.status)
    np.testing.assert_array_equal(frame["fallback"].to_numpy(), ref.fallback)
    np.testing.assert_array_equal(frame["cost"].to_numpy(), ref.cost)
    np.testing.assert_array_equal(frame["iterations"].to_numpy(), ref.iterations)
    np.testing.assert_array_equal(np.stack(frame["state"].to_numpy()), states)


def test_pool_size_leaves_a_cpu_free_however_the_actors_are_placed():
    assert pool_size([2], 1) == 1  # the report's machine: 2 actors would take both CPUs
    assert pool_size([2], 0.5) == 2  # 2 x 0.5 leaves 1 CPU
    assert pool_size([2], 2) == 0 and pool_size([1], 1) == 0 and pool_size([1], 0.25) == 0
    assert pool_size([2, 2], 1) == 3  # 2 + 1: the second node keeps a CPU
    assert pool_size([2, 2], 1.5) == 1  # one per node would leave 0.5 on each
    assert pool_size([3.5], 1.2) == 2  # two fit and leave 1.1: never full
    assert pool_size([8], 0.1) == 70
    assert pool_size([2], 4, reserve=0) == 0 and pool_size([2, 2], 1, reserve=0) == 4
    assert pool_size([], 1) == 0


def test_defaults_label_a_parquet_file_on_two_cpus(two_cpus, states, tmp_path):
    write_states(tmp_path / "states.parquet", *states)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        labelled = label_dataset(states_dataset(tmp_path / "states.parquet"), task="figure8")
    assert not [w for w in caught if "labelling actors" in str(w.message)]  # the defaults fit
    frame, elapsed = within(DEADLINE, labelled.to_pandas)
    print(f"defaults, 2 CPUs: {N} rows in {elapsed:.1f} s")
    assert len(frame) == N
    assert_labels(frame, *states)


def test_a_pool_too_large_is_lowered_with_a_warning(two_cpus, states, tmp_path):
    write_states(tmp_path / "states", *states, files=4)  # several read tasks
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        labelled = label_dataset(states_dataset(tmp_path / "states"), task="figure8",
                                 concurrency=8, batch_size=16)  # fmt: skip
    frame, elapsed = within(DEADLINE, labelled.to_pandas)
    print(f"concurrency=8, 2 CPUs: {N} rows in {elapsed:.1f} s")
    assert_labels(frame, *states)
    (warning,) = [w for w in caught if "labelling actors" in str(w.message)]
    assert warning.category is UserWarning and warning.filename == __file__
    assert "concurrency=8 labelling actors of num_cpus=1 do not fit" in str(warning.message)
    assert "using 1 actor(s)" in str(warning.message) and "--concurrency" in str(warning.message)


def test_the_cli_defaults_label_parquet_on_two_cpus(two_cpus, states, tmp_path):
    """The user's command, as is: concurrency 2 x num_cpus 1 on a 2-CPU cluster."""
    write_states(tmp_path / "states.parquet", *states)
    out = tmp_path / "labels.parquet"
    address = ray.get_runtime_context().gcs_address
    start = time.monotonic()
    try:
        run = subprocess.run(
            [sys.executable, "-m", "quadnmpc", "label", "--input", str(tmp_path / "states.parquet"),
             "--output", str(out), "--task", "figure8", "--address", address],
            capture_output=True, text=True, timeout=DEADLINE + 60,  # + starting Python and Ray
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        pytest.fail("quadnmpc label with the default options hangs on 2 CPUs")
    print(f"CLI defaults, 2 CPUs: {time.monotonic() - start:.1f} s with the interpreter")
    assert run.returncode == 0, run.stderr[-3000:]
    assert f"wrote {N} labelled rows" in run.stdout
    assert_labels(pd.read_parquet(out), *states)


def test_write_labels_writes_what_label_dataset_gives(two_cpus, states, tmp_path):
    write_states(tmp_path / "states.parquet", *states)
    labelled = label_dataset(states_dataset(tmp_path / "states.parquet"), task="figure8",
                             batch_size=16)  # fmt: skip
    within(DEADLINE, lambda: write_labels(labelled, tmp_path / "labels", stall_timeout=120))
    assert_labels(pd.read_parquet(tmp_path / "labels"), *states)
    assert DataContext.get_current().execution_no_progress_timeout_s == 150  # restored


def test_an_impossible_pool_is_a_typed_error_at_once(two_cpus, states, tmp_path):
    write_states(tmp_path / "states.parquet", *states)
    ds = states_dataset(tmp_path / "states.parquet")
    start = time.monotonic()
    with pytest.raises(LabelResourceError, match=r"num_cpus=4 can start.* 2 CPUs.*--num-cpus"):
        label_dataset(ds, task="figure8", num_cpus=4)
    # One actor of 2 CPUs could start, but the Parquet read would then never get a CPU.
    with pytest.raises(LabelResourceError, match=r"no node 1 CPU .*materialize"):
        label_dataset(ds, task="figure8", num_cpus=2, concurrency=1)
    assert time.monotonic() - start < 5.0  # raised in the caller: no actor, no job
    for bad in (0, -1.5, "1", True):
        with pytest.raises(quadnmpc.InvalidParameterError, match="stall_timeout"):
            write_labels(ds, tmp_path / "never", stall_timeout=bad)


def test_a_materialized_input_may_take_the_whole_cluster(two_cpus, states):
    s, t = states
    ds = states_dataset({"id": np.arange(N), "state": s, "time": t}, block_rows=16)
    labelled = label_dataset(ds, task="figure8", num_cpus=2)  # nothing left to read: fits
    frame, _ = within(DEADLINE, labelled.to_pandas)
    assert_labels(frame, s, t)


def test_a_job_that_stalls_is_a_typed_error_within_the_stall_timeout(two_cpus, states, tmp_path):
    """Another job holds both CPUs: the labelling job cannot start, and says so."""

    @ray.remote(num_cpus=2)
    class Hog:
        def ping(self) -> bool:
            return True

    write_states(tmp_path / "states.parquet", *states)
    hog = Hog.remote()
    try:
        assert ray.get(hog.ping.remote(), timeout=30)
        labelled = label_dataset(states_dataset(tmp_path / "states.parquet"), task="figure8")
        start = time.monotonic()
        with pytest.raises(LabelResourceError, match=r"no progress for 5 s.*--concurrency"):
            within(DEADLINE, lambda: write_labels(labelled, tmp_path / "labels", stall_timeout=5))
        assert time.monotonic() - start < 30.0
    finally:
        ray.kill(hog)
