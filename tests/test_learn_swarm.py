"""Imitation with parameter sharing on a multi-vehicle world (``quadnmpc.learn.swarm``): DAgger
runs end to end on the formation task and saves a run that loads and flies the PettingZoo env;
the evaluation counts contacts and early ends per world."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("pettingzoo")

from quadnmpc._core import InvalidParameterError  # noqa: E402
from quadnmpc.envs.multi import MultiQuadEnv  # noqa: E402
from quadnmpc.learn import swarm  # noqa: E402
from quadnmpc.learn.train import load  # noqa: E402


def test_dagger_runs_saves_and_flies_the_pettingzoo_env(tmp_path, monkeypatch):
    policy = swarm.dagger(iterations=2, worlds=2, epochs=1, validation=2, max_steps=20,
                          out=tmp_path / "run", progress=False)  # fmt: skip
    evals = policy.info["evaluations"]
    assert [e["iteration"] for e in evals] == [0, 1]
    # Round 0 labels every vehicle of every world for its 20 steps.
    assert evals[0]["pairs"] == 2 * 4 * 20
    assert all(0.0 <= e["validation_success"] <= 1.0 for e in evals)
    loaded = load(tmp_path / "run")
    assert loaded.settings["swarm"]["vehicles"] == 4
    kwargs = {k: v for k, v in loaded.settings.items() if k != "swarm"}
    env = MultiQuadEnv(4, neighbours=3, **kwargs)
    obs, _ = env.reset(seed=3)
    batch = np.stack([obs[a] for a in env.agents])
    np.testing.assert_allclose(loaded.predict(batch), policy.predict(batch), atol=1e-6)
    env.step(dict(zip(env.agents, loaded.predict(batch), strict=True)))
    # The swarm tasks' narrow starts are in the run; the leaderboard flies every row from the
    # scenario's starts, a run saved without them too.
    assert loaded.settings["init_noise"] == swarm.SWARM_INIT_NOISE
    run = tmp_path / "run" / "run.json"
    meta = json.loads(run.read_text())
    del meta["settings"]["init_noise"]
    run.write_text(json.dumps(meta))
    seen, real = [], swarm.evaluate
    monkeypatch.setattr(
        swarm, "evaluate", lambda p, s, *a, **k: seen.append(s) or real(p, s, *a, **k)
    )
    swarm.leaderboard(["nmpc-tuned", str(tmp_path / "run")], "formation4", worlds=1)
    assert [s["init_noise"] for s in seen] == [swarm.SWARM_INIT_NOISE] * 2


def test_the_expert_flies_held_out_formations_cleanly_and_a_bad_policy_does_not():
    settings = swarm.swarm_settings("figure8", 4)
    expert = swarm.evaluate(None, settings, 4)
    assert expert["success"] == 1.0 and expert["closest_m"] > 0.6
    assert expert["rms_m"] < 0.3

    class Falling:
        def to_mlp(self):
            return None

        def predict(self, obs):
            return -np.ones((len(obs), 4), dtype=np.float32)

    bad = swarm.evaluate(Falling(), settings, 4)
    assert bad["success"] == 0.0


def test_bad_arguments_are_typed_errors():
    with pytest.raises(InvalidParameterError):
        swarm.dagger(worlds=0)
    with pytest.raises(InvalidParameterError):
        swarm.dagger(beta=2.0)
    with pytest.raises(InvalidParameterError):
        swarm.dagger(expert="oracle")


def test_the_swarm_leaderboard_shows_where_the_pid_collides(tmp_path, capsys):
    from quadnmpc.cli import main

    rows = swarm.leaderboard(["nmpc-tuned", "pid"], "swap8", worlds=2)
    nmpc, pid = rows
    assert nmpc["success"] == 1.0 and nmpc["worlds_with_contact"] == 0
    # The PID flies the references, which all cross the centre at once.
    assert pid["worlds_with_contact"] == 2 and pid["success"] == 0.0
    assert "| nmpc-tuned | swap8 | 2 | 100% |" in swarm.leaderboard_table(rows)
    with pytest.raises(InvalidParameterError):
        swarm.leaderboard(["nmpc-tuned"], "swap3")
    with pytest.raises(InvalidParameterError):
        swarm.leaderboard(["nobody"], "swap8", worlds=1)
    out = tmp_path / "eval.json"
    assert main(["eval", "--swarm", "formation4", "--starts", "1", "nmpc-paper",
                 "--json", str(out)]) == 0  # fmt: skip
    assert "nmpc-paper" in capsys.readouterr().out and out.exists()
