"""The safety leaderboard among obstacles (``quadnmpc.learn.obstacles``, ``quadnmpc eval
--obstacles``, ``quadnmpc bench --obstacles``) and DAgger on an obstacle task: the batched
metrics equal a one-env Gymnasium transcription flight by flight, the NMPC expert flies the
forest without collision where the obstacle-blind PID does not, blind and seeing learned
policies fly the scenes with their own observations, and bad input is a typed error."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import quadnmpc  # noqa: F401  (registers the ids)
from quadnmpc import InvalidParameterError, QuadEnv, Reference
from quadnmpc.cli import main
from quadnmpc.envs import OBSTACLE_TASKS, task_settings
from quadnmpc.learn import obstacles

SEED = 30_000_000


def _transcribed(env_id: str, expert: str, seeds: list[int]) -> dict[str, float]:
    """The metrics of :func:`obstacles.evaluate`, one Gymnasium env at a time."""
    margin, tol = 0.1, obstacles.TOLERANCE_M
    rows = []
    for s in seeds:
        env = gym.make(env_id, random_phase=False, seed_start_probability=0.0)
        _, start = env.reset(seed=s)
        errs, clear, cost, reason = [], [], 0.0, "none"
        while True:
            _, _, te, tr, info = env.step(env.unwrapped.expert_action(expert))
            errs.append(np.linalg.norm(info["state"][:3] - info["reference"][:3]))
            clear.append(info["clearance"])
            cost += info["cost"]
            if te or tr:
                reason = info["done_reason"] if te else "none"
                break
        env.close()
        errs, clear = np.array(errs), np.array(clear)
        below = clear < margin - tol
        rows.append({
            "collided": reason == "collision",
            "ended": bool(te) and reason != "collision",
            "success": not te and bool(np.all(errs[29:] < obstacles.DETOUR_M)),
            "violations": int(below.sum()),
            "depth": float((margin - clear[below]).max()) if below.any() else 0.0,
            "closest": float(clear.min()),
            "cost": cost,
            "rms": float(np.sqrt(np.mean(errs**2))),
            "hit": {"episode": len(rows), "at_s": pytest.approx(0.1 * len(errs)),
                    "start_clearance_m": start["clearance"]},
        })  # fmt: skip
    return {
        "success": np.mean([r["success"] for r in rows]),
        "collision_rate": np.mean([r["collided"] for r in rows]),
        "ended_early": sum(r["ended"] for r in rows),
        "violation_steps": np.mean([r["violations"] for r in rows]),
        "violation_depth_m": max(r["depth"] for r in rows),
        "min_clearance_m": min(r["closest"] for r in rows),
        "cost": np.mean([r["cost"] for r in rows]),
        "rms_m": np.mean([r["rms"] for r in rows]),
        "collisions": [r["hit"] for r in rows if r["collided"]],
    }


@pytest.mark.parametrize("expert", ["pid", "tuned"])
def test_the_batched_metrics_equal_a_one_env_transcription(expert):
    seeds = [SEED + i for i in range(3)]
    got = obstacles.evaluate(None, task_settings("forest"), 3, seed=SEED, expert=expert)
    want = _transcribed("quadnmpc/Forest-v1", expert, seeds)
    assert got["collisions"] == want.pop("collisions")
    for key, value in want.items():
        assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    if expert == "pid":  # blind to the pillars: it flies into them
        assert got["collision_rate"] > 0 and got["min_clearance_m"] < 0 and got["cost"] > 0
        assert got["success"] < 1 and got["violation_depth_m"] > 0.1
    else:
        assert got["success"] == 1.0 and got["collision_rate"] == 0.0
        assert got["min_clearance_m"] >= 0.1 - obstacles.TOLERANCE_M
        assert got["at_margin"] == 1.0 and got["cost"] == 0.0


def test_a_contact_that_does_not_end_the_flight_is_still_a_collision():
    ended = obstacles.evaluate(None, task_settings("forest"), 3, seed=SEED, expert="pid")
    on = {**task_settings("forest"), "obstacles": {"scene": "forest",
                                                   "terminate_on_collision": False}}  # fmt: skip
    going = obstacles.evaluate(None, on, 3, seed=SEED, expert="pid")
    # The same flights up to their first contact: the same collisions at the same times.
    assert going["collisions"] == ended["collisions"] and going["collision_rate"] == 1.0
    assert going["success"] == 0.0 and going["ended_early"] <= 3
    assert going["min_clearance_m"] <= ended["min_clearance_m"]


def test_the_nmpc_flies_every_scenario_without_collision_where_the_pid_does_not():
    rows = [r for s in obstacles.SCENARIOS
            for r in obstacles.leaderboard(["nmpc-tuned", "pid"], s, scenes=2)]  # fmt: skip
    by = {(r["policy"], r["scenario"]): r for r in rows}
    for s in obstacles.SCENARIOS:
        assert by["nmpc-tuned", s]["collision_rate"] == 0.0, s
        assert by["nmpc-tuned", s]["success"] == 1.0, s
    assert by["pid", "forest"]["collision_rate"] > 0
    table = obstacles.leaderboard_table(rows)
    assert table.count("\n| nmpc-tuned |") == len(obstacles.SCENARIOS)
    assert "min clearance" in table


def test_bad_input_is_a_typed_error():
    with pytest.raises(InvalidParameterError, match="scenario"):
        obstacles.leaderboard(["pid"], "maze", scenes=1)
    with pytest.raises(InvalidParameterError, match="no policy"):
        obstacles.leaderboard(["nope"], "forest", scenes=1)
    with pytest.raises(InvalidParameterError, match="scenes"):
        obstacles.evaluate(None, task_settings("forest"), 0)
    with pytest.raises(InvalidParameterError, match="obstacle"):
        obstacles.evaluate(None, task_settings("figure8"), 1)


def test_obstacle_tasks_resolve_to_their_ids_and_the_line_is_a_task_name():
    for name, env_id in OBSTACLE_TASKS.items():
        spec = gym.spec(env_id)
        assert task_settings(name) == {**spec.kwargs}
        assert task_settings(env_id) == task_settings(name)
    assert task_settings("spiral")["task"] == "spiral"
    with pytest.raises(InvalidParameterError, match="-v1"):
        task_settings("quadnmpc/Figure8-v0")
    env = QuadEnv(task="line", max_episode_steps=-1)
    line = Reference.line([0, 0, 1], [1, 0, 0], 20.0)
    env.reset(seed=0)
    for _ in range(3):
        *_, info = env.step(env.expert_action())
        np.testing.assert_array_equal(info["reference"][:3], line.position(info["time"]))
    with pytest.raises(InvalidParameterError, match="unknown task 'loop'.*line"):
        QuadEnv(task="loop")


def test_bench_and_eval_print_and_write_the_safety_table(tmp_path, capsys):
    out = tmp_path / "b.json"
    args = ["bench", "--obstacles", "forest", "--scenes", "1", "--controllers", "pid",
            "--json", str(out), "--markdown", str(tmp_path / "b.md")]  # fmt: skip
    assert main(args) == 0
    rows = json.loads(out.read_text())["obstacles"]
    assert [(r["policy"], r["scenario"], r["scenes"]) for r in rows] == [("pid", "forest", 1)]
    assert "| pid | forest | 1 |" in capsys.readouterr().out
    assert "| pid | forest | 1 |" in (tmp_path / "b.md").read_text()
    assert main(["bench", "--obstacles", "forest", "--controllers", "nmpc-tuned-rti"]) == 2
    assert "no obstacle form" in capsys.readouterr().err
    assert main(["eval", "pid", "--obstacles", "gates", "--starts", "0"]) == 2


def test_learned_policies_fly_the_scenes_blind_or_seeing(tmp_path):
    pytest.importorskip("stable_baselines3")
    from quadnmpc.learn.imitate import dagger
    from quadnmpc.learn.train import load

    seeing = dagger("forest", iterations=1, episodes=2, epochs=1, validation=2, max_steps=5,
                    out=tmp_path / "seeing", progress=False)  # fmt: skip
    meta = json.loads((tmp_path / "seeing" / "run.json").read_text())
    assert meta["settings"]["task"] == "line" and meta["settings"]["obstacles"] == "forest"
    assert seeing.info["relabels"] == [2 * 5]
    forest = gym.make("quadnmpc/Forest-v1").observation_space.shape
    assert load(tmp_path / "seeing").model.observation_space.shape == forest
    blind = dagger("line", iterations=1, episodes=2, epochs=1, validation=0, max_steps=5,
                   out=tmp_path / "blind", progress=False)  # fmt: skip
    assert blind.model.observation_space.shape[0] < seeing.model.observation_space.shape[0]
    rows = obstacles.leaderboard([str(tmp_path / "blind"), str(tmp_path / "seeing")],
                                 "figure8-pillars", scenes=2)  # fmt: skip
    assert [r["scenes"] for r in rows] == [2, 2]
    assert all(0.0 <= r["success"] <= 1.0 and r["us_per_action"] > 0 for r in rows)


def test_a_run_flies_the_scenario_with_its_observation_and_the_scenarios_rules():
    class Run:
        settings = {**task_settings("figure8"), "random_phase": True, "obstacles": {
            "scene": "gates", "observe": 2, "range": 2.0, "terminate_on_collision": False,
            "start_clearance": 0.0}}  # fmt: skip

    flown = obstacles._flown_settings(Run(), task_settings("forest"))
    assert flown["task"] == "line" and "random_phase" not in flown
    assert flown["obstacles"] == {"scene": "forest", "observe": 2, "range": 2.0}

    class Blind:
        settings = task_settings("figure8")

    assert obstacles._flown_settings(Blind(), task_settings("gates"))["obstacles"] == {
        "scene": "gates", "observe": 0}  # fmt: skip
