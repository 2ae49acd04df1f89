import json
import subprocess
import sys

from test_sim import METRIC_NAMES

from quadnmpc import cli


def test_bench_writes_json_and_plots(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "quadnmpc.cli", "bench", "--duration", "16",
         "--json", str(tmp_path / "bench.json"), "--plots", str(tmp_path / "plots"),
         "--markdown", str(tmp_path / "table.md")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert "figure8-disturbed" in out.stdout and "0.048" in out.stdout
    data = json.loads((tmp_path / "bench.json").read_text())
    records = data["records"]
    assert {(r["controller"], r["scenario"]) for r in records} == {
        (c, s)
        for c in ("nmpc-paper", "nmpc-tuned", "pid")
        for s in ("spiral", "figure8", "figure8-disturbed")
    }
    assert all(r["bound_violations"] == 0 for r in records)
    table = (tmp_path / "table.md").read_text().splitlines()
    assert len(table) == 2 + len(records) and table[2].startswith("| nmpc-paper | spiral |")
    for r in records:
        assert METRIC_NAMES | {"controller", "scenario", "solve_time_p50_ms",
                               "solve_time_p99_ms"} <= set(r)
        assert r["solve_time_p50_ms"] <= r["solve_time_p99_ms"]
    disturbed = next(r for r in records if r["scenario"] == "figure8-disturbed")
    assert disturbed["peak_error_after_disturbance_m"] is not None
    for name in ("spiral", "figure8", "figure8-disturbed"):
        png = tmp_path / "plots" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_registries_are_extensible():
    assert {"nmpc-paper", "nmpc-tuned", "pid"} <= set(cli.CONTROLLERS)
    assert set(cli.SCENARIOS) == set(cli.SEED_TABLE) == {"spiral", "figure8",
                                                          "figure8-disturbed"}
    assert cli.SEED_TABLE["figure8-disturbed"] == (0.055, 3.2, 52.1)


def test_unknown_scenario_exits_with_message(capsys):
    try:
        cli.main(["bench", "--scenarios", "loop"])
    except SystemExit as e:
        assert "unknown scenario" in str(e)
    else:
        raise AssertionError("expected SystemExit")
