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
    # each round's validation: why its failed worlds failed
    assert all(0 <= e["validation_contacts"] <= 2 and 0 <= e["validation_ended_early"] <= 2
               for e in evals)  # fmt: skip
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

    assert expert["failed_at_s"] == []
    bad = swarm.evaluate(Falling(), settings, 4)
    assert bad["success"] == 0.0
    # every world fails, falling from 1 m: after some steps, not at the first one
    assert len(bad["failed_at_s"]) == 4 and all(0.1 < t < 3.0 for t in bad["failed_at_s"])


def test_bad_arguments_are_typed_errors():
    with pytest.raises(InvalidParameterError):
        swarm.dagger(worlds=0)
    with pytest.raises(InvalidParameterError):
        swarm.dagger(beta=2.0)
    with pytest.raises(InvalidParameterError):
        swarm.dagger(expert="oracle")
    with pytest.raises(InvalidParameterError):
        swarm.dagger(start_scale=0.0)


def test_training_worlds_start_wider_and_fly_on_through_contacts(monkeypatch):
    import quadnmpc.learn.swarm as module

    seen, real = [], module.rollout
    monkeypatch.setattr(module, "rollout",
                        lambda part, *a, **k: seen.append(part) or real(part, *a, **k))  # fmt: skip
    flown = []

    def fake_evaluate(p, s, *a, **k):
        flown.append(s)
        return {"success": 0.0, "rms_m": 1.0, "worlds_with_contact": 1, "worlds_ended_early": 0}

    monkeypatch.setattr(module, "evaluate", fake_evaluate)
    policy = swarm.dagger(iterations=1, worlds=2, epochs=1, validation=1, max_steps=5,
                          start_scale=2.0, through_contacts=True, progress=False)  # fmt: skip
    assert len(seen) == 2 and policy.info["start_scale"] == 2.0
    for part in seen:
        assert part["init_noise"] == {k: 2 * v for k, v in swarm.SWARM_INIT_NOISE.items()}
        assert part["swarm"]["terminate_on_collision"] is False
    assert [p["random_phase"] for p in seen if "random_phase" in p] == [False]
    # Validation and the saved run keep the task's own starts and contact rule.
    for s in (flown[0], policy.settings):
        assert s["init_noise"] == swarm.SWARM_INIT_NOISE
        assert "terminate_on_collision" not in s["swarm"]
    # Through a contact a training world flies on: two vehicles started on top of each other
    # (offsets 0.1 m apart) are labelled for every step.
    tight = {"swarm": {"vehicles": 2, "layout": {"formation": {"offsets": [[0, 0, 0],
                                                                         [0.1, 0, 0]]}},
                       "neighbours": 1, "terminate_on_collision": False}}  # fmt: skip
    settings = swarm.swarm_settings("hover", 2, env_kwargs={**tight, "randomize_init": False})
    x, _, _ = real(settings, "pid", [0, 1], None, 1.0, np.random.default_rng(0), 7)
    assert len(x) == 2 * 7
    settings["swarm"]["terminate_on_collision"] = True
    x, _, _ = real(settings, "pid", [0, 1], None, 1.0, np.random.default_rng(0), 7)
    assert len(x) == 2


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


def test_ppo_with_parameter_sharing_trains_on_worlds_and_flies_the_leaderboard(tmp_path):
    small = {"n_steps": 8, "batch_size": 16}
    policy = swarm.ppo("hover", 2, "formation", timesteps=64, seed=1, out=tmp_path / "run",
                       hyperparameters=small, progress=False)  # fmt: skip
    info = policy.info
    # The hover recipe's 16 envs: 8 worlds of 2 vehicles, one sub-env each.
    assert (info["method"], info["vehicles"], info["worlds"], info["n_envs"]) == (
        "ppo-swarm", 2, 8, 16)  # fmt: skip
    assert policy.settings["swarm"]["vehicles"] == 2
    assert policy.settings["seed_start_probability"] == 0.0
    assert policy.settings["init_noise"] == swarm.SWARM_INIT_NOISE
    # Evaluations fly held-out worlds (the share flown cleanly), not one vehicle's start.
    assert info["evaluations"] and all("success" in e and "steps" not in e
                                       for e in info["evaluations"])  # fmt: skip
    assert info["final"]["worlds"] == 8
    loaded = load(tmp_path / "run")
    assert loaded.info["method"] == "ppo-swarm"
    obs = np.zeros((3, policy.model.observation_space.shape[0]), np.float32)
    np.testing.assert_allclose(loaded.predict(obs), policy.predict(obs), atol=1e-6)
    with pytest.raises(InvalidParameterError):
        swarm.ppo(vehicles=0)
    with pytest.raises(InvalidParameterError):
        swarm.ppo(task="loop")


def test_the_cli_trains_ppo_on_a_swarm_scenario_and_refuses_what_it_cannot(tmp_path, capsys):
    from quadnmpc.cli import main

    out = tmp_path / "ppo"
    assert main(["train", "ppo", "--swarm", "formation4", "--timesteps", "16", "--n-envs", "4",
                 "--eval-every", "4096", "--out", str(out), "--no-progress"]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "trained ppo on formation4" in text and "held-out worlds flown cleanly" in text
    assert load(out).info["worlds"] == 1
    for bad in (["--n-envs", "6"], ["--init", str(out)], ["--critic-warmup", "5"]):
        assert main(["train", "ppo", "--swarm", "formation4", *bad, "--out",
                     str(tmp_path / "x")]) == 2  # fmt: skip
    assert main(["train", "sac", "--swarm", "swap8"]) == 2
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("extra", [{}, {"history": 2, "estimator": True}, {"estimator": {}}])
def test_a_lone_vehicle_padded_is_a_swarm_vehicle_with_every_neighbour_absent(extra):
    from quadnmpc.envs import observation_names
    from quadnmpc.learn.data import seeded_core

    # Two vehicles on the same reference, no contact radius: vehicle 0 of the world flies as
    # a lone vehicle seeded alike (docs/multi.md); only its neighbour block tells them apart.
    twin = {"formation": {"offsets": [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]}}
    settings = swarm.swarm_settings("figure8", 2, twin, env_kwargs=extra)
    settings["swarm"]["radius"] = 0.0
    lone = {k: v for k, v in settings.items() if k != "swarm"}
    world, single = seeded_core(settings, [7, 8]), seeded_core(lone, [7])
    names = observation_names(
        world.config()["lookahead"],
        neighbours=1,
        history=extra.get("history", 0),
        estimate="estimator" in extra,
    )
    block = [i for i, n in enumerate(names) if n.startswith("nb1_")]
    assert list(range(len(names)))[swarm.neighbour_columns(settings, len(names))] == block
    obs, obs1 = np.array(world.reset()), np.array(single.reset())
    rng = np.random.default_rng(0)
    for _ in range(4):
        assert obs.shape[1] == len(names)
        padded = swarm.pad_neighbours(obs1, settings)
        assert padded.shape == (1, len(names))
        assert not padded[0, block].any()
        want = obs[0].copy()
        assert want[block].any()  # the neighbour is present in the world
        want[block] = 0.0
        np.testing.assert_array_equal(padded[0], want)
        a = rng.uniform(-0.3, 0.3, (2, 4)).astype(np.float32)
        obs = np.array(world.step(a)[0])
        obs1 = np.array(single.step(a[:1])[0])


def test_solo_episodes_join_every_round_with_the_single_vehicle_starts(monkeypatch):
    import quadnmpc.learn.swarm as module
    from quadnmpc.envs._common import make_core

    seen, real = [], module.rollout

    def spy(part, expert, seeds, learner, *a, **k):
        seen.append((part, learner))
        x, y, e = real(part, expert, seeds, learner, *a, **k)
        return x, y, e

    monkeypatch.setattr(module, "rollout", spy)
    fake = {"success": 0.0, "rms_m": 1.0, "worlds_with_contact": 0, "worlds_ended_early": 1}
    monkeypatch.setattr(module, "evaluate", lambda *a, **k: fake)
    policy = swarm.dagger(iterations=2, worlds=2, epochs=1, validation=1, max_steps=6, solo=3,
                          solo_scale=1.5, progress=False)  # fmt: skip
    assert policy.info["solo"] == 3 and policy.info["solo_scale"] == 1.5
    # Per round: 2 worlds × 4 vehicles and 3 lone vehicles, 6 steps each (none ends so early).
    assert [e["pairs"] for e in policy.info["evaluations"]] == [66, 132]
    lone = [(part, learner) for part, learner in seen if "swarm" not in part]
    assert len(lone) == 4  # the phase-zero share and the rest, in each round
    widths = make_core(1, **lone[0][0]).config()["init"]
    v1 = {k: widths[k] for k in ("position", "attitude", "velocity", "rates")}
    # the single-vehicle env's own widths (-v1: 0.5 m), not the swarm's narrow ones
    assert v1["position"] > swarm.SWARM_INIT_NOISE["position"]
    part0 = {k: v for k, v in lone[0][0].items() if k != "init_noise"}
    for part, _ in lone:
        assert part["init_noise"] == pytest.approx({k: 1.5 * v for k, v in
                                                    make_core(1, **part0).config()["init"].items()
                                                    if k in v1})  # fmt: skip
    # Round 1 flies the shared learner on the lone vehicles through the padding.
    assert lone[0][1] is None and lone[2][1] is not None
    obs = np.zeros((5, len(np.array(make_core(1, **part0).reset())[0])), dtype=np.float32)
    assert lone[2][1].predict(obs).shape == (5, 4)


def test_bad_solo_arguments_are_typed_errors():
    with pytest.raises(InvalidParameterError, match="solo"):
        swarm.dagger(solo=-1)
    with pytest.raises(InvalidParameterError, match="solo_scale"):
        swarm.dagger(solo=4, solo_scale=0.0)


def test_the_cli_runs_swarm_dagger_and_refuses_what_it_cannot(tmp_path, capsys):
    from quadnmpc.cli import main

    out = tmp_path / "dagger"
    assert main(["imitate", "dagger", "--swarm", "formation4", "--iterations", "1",
                 "--episodes", "1", "--epochs", "1", "--validation", "1", "--max-steps", "5",
                 "--solo", "2", "--start-scale", "1.5", "--through-contacts",
                 "--neighbour-range", "0.9", "--out", str(out), "--no-progress"]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "round 0:" in text and "quadnmpc eval --swarm formation4" in text
    run = load(out)
    info = run.info
    assert (info["vehicles"], info["worlds"], info["solo"], info["start_scale"]) == (4, 1, 2, 1.5)
    assert info["evaluations"][0]["pairs"] == 4 * 5 + 2 * 5
    assert run.settings["swarm"]["layout"] == "formation"
    assert run.settings["swarm"]["neighbour_range"] == 0.9 and info["through_contacts"] is True
    for bad in (["--robust"], ["--keep-rounds"], ["--expert", "tuned-steady"],
                ["--seed-start", "0.5"], ["--history", "2"]):  # fmt: skip
        assert main(["imitate", "dagger", "--swarm", "swap8", *bad, "--out",
                     str(tmp_path / "x")]) == 2  # fmt: skip
    for bad in (["--solo", "4"], ["--through-contacts"], ["--neighbour-range", "1"]):
        assert main(["imitate", "dagger", *bad, "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


def test_a_blind_policy_sees_no_neighbour_and_nothing_else_changes():
    settings = swarm.swarm_settings("figure8", 4)
    seen = []

    class Spy:
        def __init__(self):
            self.settings = settings

        def to_mlp(self):
            return None

        def predict(self, obs):
            seen.append(np.array(obs))
            return np.zeros((len(obs), 4), dtype=np.float32)

    obs = np.random.default_rng(0).normal(size=(3, 48)).astype(np.float32)
    swarm.Blind(Spy()).predict(obs)
    cols = swarm.neighbour_columns(settings, 48)
    assert (cols.start, cols.stop) == (27, 48)
    assert not seen[0][:, cols].any()
    np.testing.assert_array_equal(seen[0][:, :27], obs[:, :27])
    assert obs[:, cols].any()  # the caller's array is left as it was


def test_an_interrupted_run_keeps_its_best_round(tmp_path, monkeypatch):
    import quadnmpc.learn.swarm as module

    calls, real = [], module.fit

    def fit_then_fail(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(module, "fit", fit_then_fail)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        swarm.dagger(iterations=3, worlds=1, epochs=1, validation=1, max_steps=4, out=out,
                     progress=False)  # fmt: skip
    meta = json.loads((out / "run.json").read_text())
    assert meta["complete"] is False and meta["best_iteration"] == 0
    assert load(out).settings["swarm"]["vehicles"] == 4
