"""Mistakes the env layer's other tests let through when planted (tried from outside): each test
here fails on one of them. The observation of ``reset(options={"state": ...})`` is that state's;
SB3's ``TimeLimit.truncated`` is False for a crash (also on the last step); the benchmark's seed
table is the paper's, row by row; every controller has its curves in the plots; every documented
disturbance name is accepted."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from oracles.numpy_model import figure8
from quadnmpc import cli
from quadnmpc.envs import QuadEnv
from quadnmpc.sb3 import QuadVecEnv

#: The seed paper: in shared/ beside the checkout (found upwards from here).
SEED = next(
    (p / "shared" / "seed" / "nmpc-quadcopter-paper.md" for p in Path(__file__).resolve().parents
     if (p / "shared" / "seed" / "nmpc-quadcopter-paper.md").exists()),
    None,
)  # fmt: skip
#: The paper's results table as printed there (read from the paper itself when it is found).
PAPER_ROWS = {
    "spiral": (0.048, 2.8, 45.2),
    "figure8": (0.042, 2.5, 38.7),
    "figure8-disturbed": (0.055, 3.2, 52.1),
}


def test_reset_with_a_state_observes_that_state():
    env = QuadEnv(task="figure8")
    state = np.zeros(12)
    state[:3] = [0.3, -0.2, 1.4]
    state[3:6] = [0.05, -0.04, 0.3]
    state[6:9] = [0.5, 0.1, -0.2]
    state[9:] = [0.01, 0.02, -0.03]
    obs, info = env.reset(seed=0, options={"state": state})
    np.testing.assert_array_equal(info["state"], state)
    # The observation table of docs/envs.md, from the NumPy reference at t = 0.
    p_r, v_r = figure8(0.0)[:2]
    np.testing.assert_allclose(obs[:3], state[:3] - p_r, atol=1e-6)
    np.testing.assert_allclose(obs[3:6], state[3:6], atol=1e-6)
    np.testing.assert_allclose(obs[6:9], state[6:9] - v_r, atol=1e-6)
    np.testing.assert_allclose(obs[9:12], state[9:], atol=1e-6)
    # And it is what the env observes of that state afterwards too (not the previous episode's).
    other, _ = env.reset(seed=0, options={"state": -state})
    assert not np.allclose(other[:12], obs[:12])


def _crash_step(max_steps: int) -> tuple[int, bool, dict]:
    """Zero thrust from hover until the first env's episode ends: (step, done, info)."""
    env = QuadVecEnv(2, task="hover", max_episode_steps=max_steps, randomize_init=False)
    env.seed(0)
    env.reset()
    falling = np.full((2, 4), -1.0, np.float32)  # normalized -1: U = 0, no thrust
    for k in range(1, 301):
        _, _, dones, infos = env.step(falling)
        if dones[0]:
            return k, bool(dones[0]), infos[0]
    raise AssertionError("no crash in 300 steps")


def test_a_crash_is_not_a_time_limit_truncation_for_sb3():
    k, done, info = _crash_step(300)
    assert done and k < 300
    assert info["done_reason"] != "time_limit", info["done_reason"]
    assert info["TimeLimit.truncated"] is False
    # A crash on the very step the time limit ends: terminated wins.
    k2, done2, info2 = _crash_step(k)
    assert (k2, done2) == (k, True)
    assert info2["TimeLimit.truncated"] is False, info2


def _paper_table() -> dict[str, tuple[float, float, float]]:
    assert SEED is not None
    rows = {}
    names = {("Descending Spiral", "Nominal"): "spiral", ("Horizontal “8”", "Nominal"): "figure8",
             ("Horizontal “8”", "With Disturbance"): "figure8-disturbed"}  # fmt: skip
    for line in SEED.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and (cells[0], cells[1]) in names:
            rows[names[(cells[0], cells[1])]] = tuple(float(c) for c in cells[2:])
    return rows


def test_the_seed_table_is_the_papers_row_by_row():
    paper = PAPER_ROWS if SEED is None else _paper_table()
    assert paper == PAPER_ROWS
    assert set(paper) == set(cli.SEED_TABLE) == set(cli.SCENARIOS)
    for scenario, row in paper.items():
        assert cli.SEED_TABLE[scenario] == row, scenario
    # And the printed table puts each row's seed values in that scenario's row.
    rec = {"controller": "pid", "max_error_after_settling_m": 0.0, "settling_time_s": 0.0,
           "effort_mean_norm": 0.0, "rms_error_m": 0.0, "peak_error_after_disturbance_m": None,
           "recovery_time_s": None, "bound_violations": 0, "solve_time_p50_ms": 0.0,
           "solve_time_p99_ms": 0.0}  # fmt: skip
    records = []
    for s, (err, settle, effort) in cli.SEED_TABLE.items():
        records.append({**rec, "scenario": s, "seed_max_error_m": err,
                        "seed_settling_time_s": settle, "seed_effort_norm": effort})  # fmt: skip
    for line in cli.table(records).splitlines()[2:5]:
        scenario = line.split()[1]
        err, settle, effort = paper[scenario]
        assert re.search(rf"\b{err:.3f}\b.*\b{settle:.1f}\b.*\b{effort:.1f}\b", line), line


def test_every_controller_has_its_curves_in_the_scenario_plot():
    import quadnmpc as q

    runs = {c: q.simulate(f(), "figure8", duration=2.0) for c, f in cli.CONTROLLERS.items()}
    fig = cli.scenario_figure("figure8", runs)
    labels = [line.get_label() for ax in fig.axes for line in ax.get_lines()]
    for c in cli.CONTROLLERS:
        # The position-error curve and the input curves of each controller are labelled by it.
        assert sum(1 for label in labels if c in label) >= 2, (c, labels)


@pytest.mark.parametrize(
    ("name", "expected"),
    [("step", {"step"}), ("seed", {"step"}), ("STEP", {"step"}), ("wind", {"wind"}),
     ("gusts", {"gusts"}), ("step+wind", {"step", "wind"}), ("step,gusts", {"step", "gusts"}),
     ("none", set()), (["wind", "gusts"], {"wind", "gusts"})],
)  # fmt: skip
def test_every_documented_disturbance_name_is_accepted(name, expected):
    env = QuadEnv(task="figure8", disturbance=name)
    active = {k for k, v in env.config["disturbance"].items() if v is not None}
    assert active == expected, (name, env.config["disturbance"])
