import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from test_sim import METRIC_NAMES

from oracles.numpy_model import figure8, spiral
from quadnmpc import cli


def test_bench_writes_json_and_plots(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "quadnmpc.cli",
            "bench",
            "--duration",
            "16",
            "--json",
            str(tmp_path / "bench.json"),
            "--plots",
            str(tmp_path / "plots"),
            "--markdown",
            str(tmp_path / "table.md"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert "figure8-disturbed" in out.stdout and "0.048" in out.stdout
    data = json.loads((tmp_path / "bench.json").read_text())
    records = data["records"]
    assert "climbing" in data["scenarios"]["spiral"]
    assert "5 N step along +x at 15 s" in data["scenarios"]["figure8-disturbed"]
    assert {(r["controller"], r["scenario"]) for r in records} == {
        (c, s)
        for c in ("nmpc-paper", "nmpc-tuned", "pid")
        for s in ("spiral", "figure8", "figure8-disturbed")
    }
    assert all(r["bound_violations"] == 0 for r in records)
    table = (tmp_path / "table.md").read_text().splitlines()
    assert len(table) == 2 + len(records) and table[2].startswith("| nmpc-paper | spiral |")
    for r in records:
        assert METRIC_NAMES | {
            "controller",
            "scenario",
            "solve_time_p50_ms",
            "solve_time_p99_ms",
        } <= set(r)
        assert r["solve_time_p50_ms"] <= r["solve_time_p99_ms"]
    disturbed = next(r for r in records if r["scenario"] == "figure8-disturbed")
    assert disturbed["peak_error_after_disturbance_m"] is not None
    for name in ("spiral", "figure8", "figure8-disturbed"):
        png = tmp_path / "plots" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_registries_are_extensible():
    assert {"nmpc-paper", "nmpc-tuned", "pid"} <= set(cli.CONTROLLERS)
    assert set(cli.SCENARIOS) == set(cli.SEED_TABLE) == {"spiral", "figure8", "figure8-disturbed"}
    assert cli.SEED_TABLE["figure8-disturbed"] == (0.055, 3.2, 52.1)


def test_unknown_scenario_exits_with_message(capsys):
    assert cli.main(["bench", "--scenarios", "loop"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("quadnmpc bench: error: unknown scenario 'loop'"), err
    assert err.count("\n") == 1, err


# -- the figures say what they show ----------------------------------------------------------

SEED_FORMULAS = {
    "spiral": lambda t: spiral(t)[0],
    "figure8": lambda t: figure8(t)[0],
}


@pytest.fixture(scope="module")
def runs():
    """Every controller on every scenario, 16 s (past the 5 N step at 15 s)."""
    return {s: {c: cli.run_one(c, s, 16.0, 0.1) for c in cli.CONTROLLERS} for s in cli.SCENARIOS}


def panels(fig):
    """The four panels by role: 3-D path, error, inputs, control time."""
    by_ylabel = {ax.get_ylabel(): ax for ax in fig.axes}
    path = next(ax for ax in fig.axes if hasattr(ax, "get_zlim"))
    inputs = next(ax for label, ax in by_ylabel.items() if label.startswith("U"))
    return path, inputs


def horizontal_lines(ax):
    """y of every line spanning the axes horizontally (``axhline``: x in axes coordinates)."""
    out = []
    for line in ax.get_lines():
        x, y = (np.asarray(v, dtype=float) for v in line.get_data())
        if len(y) == 2 and y[0] == y[1] and list(x) == [0.0, 1.0]:
            out.append(float(y[0]))
    return sorted(out)


def test_titles_match_the_references_flown(runs):
    for scenario, results in runs.items():
        fig = cli.scenario_figure(scenario, results)
        title = fig._suptitle.get_text()
        ax_path, _ = panels(fig)
        [ref_line] = [ln for ln in ax_path.get_lines() if ln.get_label() == "reference"]
        x, y, z = ref_line.get_data_3d()
        first = next(iter(results.values()))
        task = cli.SCENARIOS[scenario].task
        # The plotted reference is the seed's formula for the task ...
        np.testing.assert_allclose(np.stack([x, y, z], 1), SEED_FORMULAS[task](first.t), atol=1e-12)
        # ... and the title says what that reference does (z up).
        if z[-1] - z[0] > 1.0:
            assert "climbing" in title and "descending" not in title, title
            assert "(sin t, cos t, t)" in title, title
        else:
            np.testing.assert_allclose(z, 1.0)
            assert "horizontal" in title and "climbing" not in title, title
            assert "(sin t, sin t cos t, 1)" in title, title
        # The disturbance named in the title is the one in the data.
        wrench = first.wrench
        if np.any(wrench != 0):
            k0 = int(np.flatnonzero(np.any(wrench != 0, axis=1))[0])
            force = wrench[k0, :3]
            assert np.count_nonzero(force) == 1 and force[0] > 0  # along +x only
            assert f"{force[0]:g} N step along +x at {first.t[k0]:g} s" in title, title
        else:
            assert "step" not in title and "nominal" in title, title


def test_input_axis_fitted_to_the_data(runs):
    for scenario, results in runs.items():
        fig = cli.scenario_figure(scenario, results)
        _, ax_u = panels(fig)
        lo, hi = ax_u.get_ylim()
        data = np.concatenate([r.inputs.ravel() for r in results.values()])
        assert lo <= data.min() and hi >= data.max()
        span = data.max() - data.min()
        assert hi - lo <= 1.2 * span + 0.6, (lo, hi, data.min(), data.max())
        inside = [b for b in cli.U_BOUNDS if lo <= b <= hi]
        assert horizontal_lines(ax_u) == inside, (scenario, lo, hi)


def fake_result(inputs):
    """The fields ``scenario_figure`` reads, with chosen inputs."""
    k = len(inputs)
    t = np.arange(k + 1) * 0.1
    ref = np.zeros((k + 1, 12))
    ref[:, :3] = SEED_FORMULAS["figure8"](t)
    return SimpleNamespace(
        t=t,
        states=ref.copy(),
        reference=ref,
        inputs=np.asarray(inputs, dtype=float),
        position_errors=np.full(k + 1, 0.01),
        control_time=np.full(k, 1e-4),
        wrench=np.zeros((k, 6)),
    )


@pytest.mark.parametrize(
    "u_lo,u_hi,drawn",
    [(3.0, 7.0, []), (0.0, 20.0, [0.0]), (60.0, 100.0, [100.0]), (0.0, 100.0, [0.0, 100.0])],
)
def test_bounds_drawn_only_inside_the_axis(u_lo, u_hi, drawn):
    u = np.linspace(u_lo, u_hi, 40)[:, None] * np.ones(4)
    fig = cli.scenario_figure("figure8", {"fake": fake_result(u)})
    _, ax_u = panels(fig)
    lo, hi = ax_u.get_ylim()
    assert lo <= u_lo and hi >= u_hi and hi - lo <= 1.2 * (u_hi - u_lo) + 0.6
    assert horizontal_lines(ax_u) == drawn
    title = ax_u.get_title()
    hidden = [b for b in cli.U_BOUNDS if b not in drawn]
    assert ("off the axis" in title) == bool(hidden), title
    for b in hidden:
        assert f"{b:g} off the axis" in title or f", {b:g} off the axis" in title, title


def test_plot_scenario_writes_the_figure(tmp_path, runs):
    cli.plot_scenario("spiral", runs["spiral"], tmp_path / "sub" / "spiral.png")
    assert (tmp_path / "sub" / "spiral.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
