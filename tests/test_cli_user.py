"""The command line as a new user meets it: every predictable mistake (a missing file, an
existing output, an unknown name, a bad value) is one line on standard error and exit status 2,
no traceback (``--debug`` shows it); Ctrl-C ends a long job with status 130 and no traceback;
``--version``; progress lines in a log; a run folder that a killed run leaves behind."""

from __future__ import annotations

import json
import os
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from support import interrupt

import quadnmpc
from quadnmpc import cli
from quadnmpc._progress import Progress


def _mistake(capsys, argv: list[str]) -> str:
    """Run ``argv``; assert status 2 and one line of error; return that line."""
    code = cli.main(argv)
    captured = capsys.readouterr()
    assert code == 2, (code, captured.out, captured.err)
    err = captured.err
    assert "Traceback" not in err, err
    assert err.count("\n") == 1, err
    return err.strip()


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["bench", "--scenarios", "loop"], "unknown scenario 'loop'"),
        (["bench", "--controllers", "mpc"], "unknown controller 'mpc'"),
        (["bench", "--duration", "-1", "--no-progress"], "duration"),
        (["bench", "--dt", "abc"], "invalid float value: 'abc'"),
        (["eval", "foo"], "no policy 'foo'"),
        (["eval", "nmpc-tuned", "--starts", "-1"], "--starts must be >= 0"),
        (["label", "--input", "nope.parquet", "--output", "o"], "no input 'nope.parquet'"),
        (["label", "--input", "nope/none-v0", "--output", "o"], "no local Minari dataset"),
        (["train", "ppo", "--init", "nowhere"], "not a run folder"),
        (["train", "tpo"], "invalid choice: 'tpo'"),
        (["collect", "--task", "loop"], "invalid choice: 'loop'"),
        (["imitate", "bc", "--dataset", "nope/none-v0"], "no local Minari dataset"),
    ],
)
def test_predictable_mistakes_are_one_line_and_status_2(capsys, tmp_path, monkeypatch, argv,
                                                        expected):  # fmt: skip
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    line = _mistake(capsys, argv)
    assert expected in line, line
    assert line.startswith(f"quadnmpc {argv[0]}: error: "), line


def test_a_label_with_a_bad_task_or_existing_output_fails_before_ray_starts(capsys, tmp_path):
    np.savez(tmp_path / "s.npz", state=np.zeros((4, 12)), time=np.zeros(4))
    args = ["label", "--input", str(tmp_path / "s.npz"), "--output", str(tmp_path / "out")]
    started = time.perf_counter()
    assert "unknown task `loop`" in _mistake(capsys, [*args, "--task", "loop"])
    assert "--concurrency must be >= 1" in _mistake(capsys, [*args, "--concurrency", "0"])
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "part-0.parquet").write_bytes(b"x")
    assert "pass --overwrite" in _mistake(capsys, args)
    # Ray would take seconds to start: none of these started it.
    assert time.perf_counter() - started < 5.0
    assert (tmp_path / "out" / "part-0.parquet").exists()  # nothing removed without --overwrite


def test_an_existing_run_folder_is_kept_unless_overwrite(capsys, tmp_path):
    (tmp_path / "run.json").write_text("{}")
    line = _mistake(capsys, ["train", "ppo", "--out", str(tmp_path), "--timesteps", "8"])
    assert "pass --overwrite" in line
    line = _mistake(capsys, ["imitate", "dagger", "--out", str(tmp_path)])
    assert "pass --overwrite" in line
    assert (tmp_path / "run.json").read_text() == "{}"


def test_collect_into_an_existing_dataset_names_it_and_its_folder(capsys, tmp_path, monkeypatch):
    pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    args = ["collect", "--task", "hover", "--expert", "pid", "--episodes", "1", "--no-progress"]
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert "wrote quadnmpc/hover/pid-v0" in out and str(tmp_path) in out, out
    line = _mistake(capsys, args)
    assert "'quadnmpc/hover/pid-v0' exists" in line and str(tmp_path) in line, line
    assert "--overwrite" in line


def test_a_second_server_of_the_same_name_is_one_line(capsys):
    from quadnmpc.shm import Server

    with Server() as srv:
        line = _mistake(capsys, ["serve", "--name", srv.name])
    assert f"named `{srv.name}` is already running" in line, line


def test_debug_shows_the_traceback(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(cli.UsageError, match="no policy 'foo'"):
        cli.main(["eval", "foo", "--debug"])
    with pytest.raises(cli.UsageError, match="no policy 'foo'"):
        cli.main(["--debug", "eval", "foo"])
    monkeypatch.setenv("QUADNMPC_DEBUG", "1")
    with pytest.raises(cli.UsageError):
        cli.main(["eval", "foo"])


def test_version(capsys):
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"quadnmpc {quadnmpc.__version__}"


# -- Ctrl-C ----------------------------------------------------------------------------------

# The console script as a user's terminal runs it: SIGINT at its default, whatever the test
# runner left (an ignored or blocked SIGINT survives exec).
LAUNCH = textwrap.dedent(
    """
    import signal, sys
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.argv[0] = "quadnmpc"
    from quadnmpc.cli import run
    run()
    """
)

#: (arguments, seconds to let it get into its long part). Each runs far longer than the test.
LONG_JOBS = {
    "bench": (["bench", "--duration", "30000", "--controllers", "nmpc-tuned", "--json", "b.json"],
              3.0),
    "eval": (["eval", "nmpc-tuned", "--duration", "30000"], 3.0),
    "collect": (["collect", "--task", "figure8", "--episodes", "100000"], 5.0),
    "imitate": (["imitate", "dagger", "--task", "figure8", "--episodes", "4096", "--out", "d"],
                6.0),
    # Ray's start-up takes seconds; 200 000 states then take minutes to label.
    "label": (["label", "--input", "states.npz", "--output", "labels"], 15.0),
}  # fmt: skip


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.parametrize("job", sorted(LONG_JOBS))
def test_sigint_ends_a_long_job_with_status_130_and_no_traceback(job, tmp_path):
    argv, delay = LONG_JOBS[job]
    if job == "label":
        pytest.importorskip("ray")
        rng = np.random.default_rng(0)
        np.savez(tmp_path / "states.npz", state=rng.normal(0.0, 0.3, (200_000, 12)),
                 time=rng.uniform(0.0, 30.0, 200_000))  # fmt: skip
    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path / "minari")}
    env.pop("RAY_ADDRESS", None)
    code, out, err, waited = interrupt([sys.executable, "-c", LAUNCH, *argv], delay=delay,
                                       timeout=60, cwd=tmp_path, env=env)  # fmt: skip
    assert code == 130, (code, out, err)
    assert "Traceback" not in err, err
    assert err.rstrip().endswith(f"quadnmpc {job}: interrupted"), err
    # The target is 1 s; the bound is loose for a loaded machine, and far below the job's length.
    assert waited < 5.0, waited


# -- progress and checkpoints ----------------------------------------------------------------


def test_progress_writes_plain_lines_with_count_elapsed_and_eta(tmp_path):
    path = tmp_path / "log"
    with open(path, "w") as f:  # a file, not a terminal
        bar = Progress(4, "job", "round", stream=f, every=0.0)
        bar.update(1, "first")
        bar.update(1)
        bar.close()
    lines = path.read_text().splitlines()
    assert lines[0].startswith("job: 1/4 rounds, elapsed ") and "ETA" in lines[0], lines
    assert lines[0].endswith("(first)"), lines
    assert lines[1].startswith("job: 2/4 rounds") and lines[-1].startswith("job: 2/4 rounds")
    quiet = tmp_path / "quiet"
    with open(quiet, "w") as f:
        bar = Progress(4, "job", stream=f, enabled=False)
        bar.update(4)
        bar.close()
    assert quiet.read_text() == ""


def test_progress_lines_are_throttled(tmp_path):
    path = tmp_path / "log"
    with open(path, "w") as f:
        bar = Progress(1000, "job", stream=f, every=3600.0)
        for _ in range(1000):
            bar.update(1)
        bar.close()
    # One line at the end only: the period never passed.
    assert path.read_text().splitlines() == [bar.line()]


def test_dagger_leaves_a_checkpoint_of_its_best_round_as_it_goes(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    from quadnmpc.learn.imitate import dagger
    from quadnmpc.learn.train import load

    out = tmp_path / "run"
    seen = []
    import quadnmpc.learn.imitate as imitate

    real = imitate._checkpoint

    def spy(*args, **kwargs):
        real(*args, **kwargs)
        seen.append(json.loads((out / "run.json").read_text()))

    imitate._checkpoint = spy
    try:
        dagger("hover", "pid", iterations=2, episodes=4, epochs=1, validation=0, max_steps=20,
               out=out, progress=False)  # fmt: skip
    finally:
        imitate._checkpoint = real
    assert seen, "no checkpoint was written during the run"
    assert all(s["complete"] is False for s in seen)
    assert seen[0]["best_iteration"] == 0 and len(seen[0]["evaluations"]) == 1
    assert json.loads((out / "run.json").read_text())["complete"] is True
    # A checkpoint is a loadable run.
    assert load(out).info["complete"] is True
    assert Path(out / "model.zip").exists() and not list(out.glob("*.tmp"))
