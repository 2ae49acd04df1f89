"""``quadnmpc bench``'s outputs checked against things the CLI does not compute itself.

* every JSON record's metrics against ``quadnmpc.simulate(...).metrics()`` run here, with this
  file's own idea of what each controller and scenario name means (the runs are deterministic);
* the p50 / p99 / max columns against ``numpy.percentile`` of the record's per-step times;
* every cell of the Markdown table and of the printed table against the record's value;
* each scenario's reference against the seed's formulas, and its disturbance against 5 N along
  +x from 15 s.
"""

from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pytest

import quadnmpc as q
from oracles.numpy_model import figure8, spiral
from quadnmpc import cli

DURATION = 16.0  # long enough to include the 5 N step at 15 s
DT = 0.1

#: What each controller name means, written out independently of ``cli.CONTROLLERS``.
CONTROLLERS = {
    "nmpc-paper": lambda: q.Nmpc("paper"),
    "nmpc-tuned": lambda: q.Nmpc("tuned"),
    "pid": q.Pid,
}
#: What each scenario means: (task, disturbance), independently of ``cli.SCENARIOS``.
SCENARIOS = {
    "spiral": ("spiral", None),
    "figure8": ("figure8", None),
    "figure8-disturbed": ("figure8", lambda: q.Disturbance.seed_step()),
}


def seed_reference(task: str, t: np.ndarray) -> np.ndarray:
    """The seed's reference positions, from the paper's formulas (z up)."""
    return {"spiral": spiral, "figure8": figure8}[task](t)[0]


#: Markdown columns: header -> (record key, format) or a pair "value (seed value)".
MD_COLUMNS = [
    ("controller", ("controller", None)),
    ("scenario", ("scenario", None)),
    ("max err [m] (seed)", (("max_error_after_settling_m", ".3f"), ("seed_max_error_m", ".3f"))),
    ("settle [s] (seed)", (("settling_time_s", ".1f"), ("seed_settling_time_s", ".1f"))),
    ("effort ‖U‖ (seed)", (("effort_mean_norm", ".1f"), ("seed_effort_norm", ".1f"))),
    ("rms [m]", ("rms_error_m", ".3f")),
    ("peak dist [m]", ("peak_error_after_disturbance_m", ".3f")),
    ("recov [s]", ("recovery_time_s", ".1f")),
    ("viol", ("bound_violations", "d")),
    ("p50 [ms]", ("solve_time_p50_ms", ".3f")),
    ("p99 [ms]", ("solve_time_p99_ms", ".3f")),
]


def fmt(value, spec):
    if value is None:
        return "-"
    return str(value) if spec is None else format(value, spec)


def expected_cell(rec, column):
    first, second = column
    if isinstance(first, tuple):
        return f"{fmt(rec[first[0]], first[1])} ({fmt(rec[second[0]], second[1])})"
    return fmt(rec[first], second)


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    argv = ["bench", "--duration", str(DURATION), "--dt", str(DT)]
    argv += ["--json", str(out / "bench.json"), "--markdown", str(out / "table.md")]
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert cli.main(argv) == 0
    data = json.loads((out / "bench.json").read_text())
    return data, (out / "table.md").read_text(), stdout.getvalue()


@pytest.fixture(scope="module")
def direct():
    """Every (controller, scenario) run here, without the CLI."""
    runs = {}
    for c, make in CONTROLLERS.items():
        for s, (task, dist) in SCENARIOS.items():
            runs[c, s] = q.simulate(
                make(), task, disturbance=dist() if dist else None, duration=DURATION, dt=DT
            )
    return runs


def test_one_record_per_pair_in_table_order(bench):
    data, _, _ = bench
    pairs = [(r["controller"], r["scenario"]) for r in data["records"]]
    assert pairs == [(c, s) for s in SCENARIOS for c in CONTROLLERS]
    assert data["duration_s"] == DURATION and data["dt_s"] == DT


def same(a, b):
    if a is None or b is None or (isinstance(b, float) and not math.isfinite(b)):
        return a is None and (b is None or not math.isfinite(b))
    if isinstance(b, bool) or isinstance(a, bool):
        return a is b
    if isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-15)
    return a == b


def test_records_equal_independent_runs(bench, direct):
    data, _, _ = bench
    for rec in data["records"]:
        c, s = rec["controller"], rec["scenario"]
        expected = direct[c, s].metrics()
        assert expected["steps"] == round(DURATION / DT)
        wrong = {k: (rec.get(k), v) for k, v in expected.items() if not same(rec.get(k), v)}
        assert not wrong, f"{c} on {s}: record vs direct run {wrong}"
        assert rec["task"] == SCENARIOS[s][0]


def test_percentiles_are_of_the_per_step_times(bench):
    data, _, _ = bench
    for rec in data["records"]:
        times = np.asarray(rec["solve_times_ms"])
        assert times.shape == (rec["steps"],) and np.all(times >= 0)
        assert rec["solve_time_p50_ms"] == pytest.approx(np.percentile(times, 50), rel=1e-12)
        assert rec["solve_time_p99_ms"] == pytest.approx(np.percentile(times, 99), rel=1e-12)
        assert rec["solve_time_max_ms"] == pytest.approx(times.max(), rel=1e-12)


def test_per_step_times_are_the_control_times():
    """``record`` turns ``SimResult.control_time`` [s] into ms, step by step."""
    result = cli.run_one("nmpc-paper", "figure8", 3.0, DT)
    rec = cli.record("nmpc-paper", "figure8", result)
    np.testing.assert_allclose(rec["solve_times_ms"], result.control_time * 1e3, rtol=1e-15)
    assert rec["solve_time_p99_ms"] == pytest.approx(np.percentile(result.control_time, 99) * 1e3)
    assert rec["solve_time_p50_ms"] == pytest.approx(np.percentile(result.control_time, 50) * 1e3)


def test_markdown_cells_are_the_record_values(bench):
    data, markdown, _ = bench
    lines = markdown.strip().splitlines()
    rows = [[cell.strip() for cell in line.strip().strip("|").split("|")] for line in lines]
    assert rows[0] == [head for head, _ in MD_COLUMNS]
    assert set("".join(rows[1])) <= set("-")
    body = rows[2:]
    assert len(body) == len(data["records"])
    for cells, rec in zip(body, data["records"], strict=True):
        expected = [expected_cell(rec, col) for _, col in MD_COLUMNS]
        assert cells == expected, (rec["controller"], rec["scenario"])


def test_printed_table_has_the_record_values(bench):
    data, _, stdout = bench
    rows = [line for line in stdout.splitlines() if line.count("|") == 5]
    body = [r for r in rows if not r.startswith("controller")]
    assert len(body) == len(data["records"])
    for line, rec in zip(body, data["records"], strict=True):
        names, err, settle, effort, rest, times = (g.split() for g in line.split("|"))
        assert names == [rec["controller"], rec["scenario"]]
        assert err == [fmt(rec["max_error_after_settling_m"], ".3f"),
                       fmt(rec["seed_max_error_m"], ".3f")]  # fmt: skip
        assert settle == [fmt(rec["settling_time_s"], ".1f"),
                          fmt(rec["seed_settling_time_s"], ".1f")]  # fmt: skip
        assert effort == [fmt(rec["effort_mean_norm"], ".1f"), fmt(rec["seed_effort_norm"], ".1f")]
        assert rest == [
            fmt(rec["rms_error_m"], ".3f"),
            fmt(rec["peak_error_after_disturbance_m"], ".3f"),
            fmt(rec["recovery_time_s"], ".1f"),
            str(rec["bound_violations"]),
        ]
        assert times == [fmt(rec["solve_time_p50_ms"], ".4f"), fmt(rec["solve_time_p99_ms"], ".4f")]


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_each_scenario_flies_its_own_reference(scenario):
    task, dist = SCENARIOS[scenario]
    for controller in CONTROLLERS:
        result = cli.run_one(controller, scenario, DURATION, DT)
        assert result.controller == controller
        np.testing.assert_allclose(result.reference[:, :3], seed_reference(task, result.t),
                                   atol=1e-12)  # fmt: skip
        k = np.arange(len(result.wrench))
        step = [5.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        expected = np.where((k >= 150)[:, None], step, 0.0) if dist else np.zeros((len(k), 6))
        np.testing.assert_array_equal(result.wrench, expected)


def test_spiral_and_figure8_references_differ():
    spiral = cli.run_one("pid", "spiral", DURATION, DT).reference[:, :3]
    figure8 = cli.run_one("pid", "figure8", DURATION, DT).reference[:, :3]
    assert np.abs(spiral - figure8).max() > 10.0  # z = t against z = 1 at t = 16 s


def test_bench_flies_the_nmpc_at_the_control_period():
    """``--dt`` rebuilds the NMPC rows for the period over the same prediction time: at 50 Hz
    the tuned row is ``Nmpc("tuned", dt=0.02, horizon=90)`` step for step (a controller left at
    its 0.1 s model would plan for inputs held five times longer than the plant holds them)."""
    from quadnmpc.benchmark import at_period

    fast = at_period(q.Nmpc("tuned"), 0.02)
    assert fast.settings == q.Nmpc("tuned", dt=0.02, horizon=90).settings
    pid = q.Pid()
    assert at_period(pid, 0.02) is pid
    same = q.Nmpc("paper")
    assert at_period(same, 0.1) is same
    result = cli.run_one("nmpc-tuned", "figure8", 2.0, 0.02)
    own = q.simulate(
        q.Nmpc("tuned", dt=0.02, horizon=90), "figure8", duration=2.0, dt=0.02
    )
    np.testing.assert_array_equal(result.inputs, own.inputs)
