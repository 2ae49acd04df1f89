"""``quadnmpc.learn.imitate``: BC lowers the action error on held-out expert data, DAgger labels
every visited state with the expert, and both save runs that reload and fine-tune."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from gymnasium.utils.seeding import np_random  # noqa: E402

from quadnmpc import InvalidParameterError  # noqa: E402
from quadnmpc.envs import V1_KWARGS, rust_seed  # noqa: E402
from quadnmpc.envs._common import make_core  # noqa: E402
from quadnmpc.learn.data import rollouts  # noqa: E402
from quadnmpc.learn.imitate import (  # noqa: E402
    _Normalizer,
    bc,
    dagger,
    fit,
    new_policy,
    rollout,
    validate,
)
from quadnmpc.learn.train import TrainedPolicy, load, train  # noqa: E402

SETTINGS = {"task": "figure8", **V1_KWARGS, "action_scale": 1.0}


def pairs(seed: int, episodes: int):
    eps = list(rollouts("figure8", "pid", episodes, seed=seed, env_kwargs={"action_scale": 1.0}))
    x = np.concatenate([e.observations for e in eps])
    y = np.concatenate([e.infos["expert_action"] for e in eps])
    return x, y


def test_fitting_lowers_the_action_error_on_held_out_expert_data():
    x, y = pairs(0, 6)
    hx, hy = pairs(100, 3)  # other episodes: held out
    model = new_policy("figure8", SETTINGS)
    rms = _Normalizer(x).rms
    policy = TrainedPolicy(model, rms, 10.0, 1e-8, SETTINGS, {})
    before = np.mean((policy.predict(hx) - hy) ** 2)
    losses = fit(model, rms, x, y, epochs=15)
    after = np.mean((policy.predict(hx) - hy) ** 2)
    assert losses[-1] < losses[0]
    assert after < 0.5 * before, (before, after)


def test_dagger_labels_every_visited_state_with_the_experts_batch_call():
    rng = np.random.default_rng(0)
    model = new_policy("figure8", SETTINGS)
    x0, _ = pairs(0, 2)
    learner = TrainedPolicy(model, _Normalizer(x0).rms, 10.0, 1e-8, SETTINGS, {})
    seeds = [7, 8, 9]
    x, y, executed = rollout(SETTINGS, "pid", seeds, learner, 0.5, rng, max_steps=40)
    # Replay the executed actions in a fresh batch: the labels are the expert's there.
    core = make_core(3, **SETTINGS)
    core.seed([rust_seed(np_random(s)[0]) for s in seeds])
    obs = np.array(core.reset())
    alive = np.ones(3, dtype=bool)
    k, learner_steps = 0, 0
    for a in executed:
        label = np.array(core.expert_actions("pid"))
        n = int(alive.sum())
        learner_steps += int((a != label)[alive].any(axis=1).sum())
        np.testing.assert_array_equal(x[k : k + n], obs[alive])
        np.testing.assert_array_equal(y[k : k + n], label[alive])
        k += n
        o, _, te, tr = core.step(a)
        obs = np.array(o)
        alive &= ~(np.asarray(te) | np.asarray(tr))
    assert k == len(x)
    # The learner flew some of the steps (β = 0.5), the expert the others.
    assert 0 < learner_steps < k


def test_perturbed_demonstrations_execute_noise_and_keep_clean_labels():
    """``rollout(noise=σ)`` (DART): the expert flies with Gaussian noise on its actions; the
    labels are its clean actions at the states the noisy flight visits."""
    seeds = [3, 4]
    x, y, executed = rollout(SETTINGS, "pid", seeds, None, 1.0, np.random.default_rng(1),
                             max_steps=20, noise=0.3)  # fmt: skip
    core = make_core(2, **SETTINGS)
    core.seed([rust_seed(np_random(s)[0]) for s in seeds])
    obs = np.array(core.reset())
    moved = []
    for k, a in enumerate(executed):
        label = np.array(core.expert_actions("pid"))
        np.testing.assert_array_equal(x[2 * k : 2 * k + 2], obs)
        np.testing.assert_array_equal(y[2 * k : 2 * k + 2], label)
        assert np.all(np.abs(a) <= 1.0)
        moved.append(np.abs(a - np.clip(label, -1, 1)).mean())
        obs = np.array(core.step(a)[0])
    assert len(executed) == 20 and np.mean(moved) > 0.15  # σ 0.3: mean |noise| ≈ 0.24
    _, y0, clean = rollout(SETTINGS, "pid", seeds, None, 1.0, np.random.default_rng(1),
                           max_steps=20)  # fmt: skip
    np.testing.assert_array_equal(clean.reshape(-1, 4), np.clip(y0, -1, 1))


def test_dagger_saves_a_run_that_reloads_and_fine_tunes(tmp_path):
    out = tmp_path / "dagger"
    policy = dagger("figure8", "pid", iterations=2, episodes=4, epochs=2, out=out, max_steps=30,
                    env_kwargs={"action_scale": 1.0})  # fmt: skip
    evals = policy.info["evaluations"]
    assert [e["iteration"] for e in evals] == [0, 1]
    best = policy.info["best_iteration"]
    assert evals[best]["steps"] == max(e["steps"] for e in evals)
    # The returned learner is the best round's: it evaluates as that round did.
    from quadnmpc.learn.train import evaluate

    assert evaluate(policy)["steps"] == evals[best]["steps"]
    assert policy.info["relabels"][0] == 4 * 30  # 3 random starts and 1 seed's start
    again = load(out)
    obs = np.random.default_rng(1).normal(0, 1, (8, again.model.observation_space.shape[0]))
    np.testing.assert_array_equal(again.predict(obs), policy.predict(obs))
    assert np.allclose(again.model.policy.log_std.detach().numpy(), -1.6)
    tuned = train("ppo", "figure8", timesteps=128, n_envs=2, init=out, progress=False,
                  hyperparameters={"n_steps": 64, "batch_size": 64, "n_epochs": 1})  # fmt: skip
    assert tuned.model.policy_kwargs["net_arch"] == policy.model.policy_kwargs["net_arch"]


def test_bc_trains_from_a_minari_dataset(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    pytest.importorskip("h5py")
    from quadnmpc.learn.data import collect

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    data = collect("hover", "pid", 4, progress=False, env_kwargs={"action_scale": 1.0})
    started = time.perf_counter()
    policy = bc(data, epochs=3, out=tmp_path / "bc")
    info = policy.info
    assert info["pairs"] == data.total_steps + data.total_episodes
    assert info["losses"][-1] < info["losses"][0] and len(info["losses"]) == 3
    assert policy.settings["action_scale"] == 1.0
    assert load(tmp_path / "bc").info["method"] == "bc"
    assert (info["task"], info["seed"], info["epochs"], info["evaluations"]) == ("hover", 0, 3, [])
    assert info["dataset"] == data.spec.dataset_id
    assert 0.0 < info["wall_s"] <= time.perf_counter() - started
    assert {"steps", "final_error_m"} <= set(info["final"])
    # The observation statistics are the dataset's.
    obs = np.concatenate([ep.observations for ep in data.iterate_episodes()])
    np.testing.assert_allclose(policy.obs_rms.mean, obs.mean(axis=0), rtol=1e-5, atol=1e-6)

    # By id, on the first episodes only; the defaults (30 epochs, seed 0); the seed decides the
    # weights (the same seed, the same policy).
    first = bc(data.spec.dataset_id, epochs=1, max_episodes=2)
    episodes = list(data.iterate_episodes())[:2]
    assert first.info["pairs"] == sum(len(ep.observations) for ep in episodes)
    default = bc(data)
    assert (default.info["epochs"], default.info["seed"]) == (30, 0)
    a, b, c = (bc(data, epochs=1, seed=s) for s in (5, 5, 6))
    probe = obs[:50]
    np.testing.assert_array_equal(a.predict(probe), b.predict(probe))
    assert not np.allclose(a.predict(probe), c.predict(probe))


def test_dagger_splits_each_round_into_seed_phase_zero_and_random_phase_starts(monkeypatch):
    import quadnmpc.learn.imitate as im

    calls = []
    real = im.rollout

    def spy(settings, expert, seeds, *args, **kwargs):
        calls.append((dict(settings), list(seeds)))
        return real(settings, expert, seeds, *args, **kwargs)

    monkeypatch.setattr(im, "rollout", spy)
    dagger("figure8", "pid", iterations=1, episodes=8, epochs=1, max_steps=2,
           seed_start=0.25, phase_zero=0.5, start_scale=1.0,
           env_kwargs={"action_scale": 1.0})  # fmt: skip
    kinds = [(c.get("randomize_init"), c.get("random_phase", True), len(s)) for c, s in calls]
    assert kinds == [(True, True, 3), (True, False, 3), (False, True, 2)], kinds
    assert sorted(sum((s for _, s in calls), [])) == list(range(8))  # each episode once
    # random_phase=False starts lie around the reference's start, at t = 0
    settings, seeds = calls[1]
    from quadnmpc.learn.data import seeded_core

    core = seeded_core(settings, seeds)
    core.reset()
    ref_core = make_core(1, task="figure8")
    ref_core.reset()
    ref = np.array(ref_core.reference_states()[0])
    offsets = np.array(core.states()) - ref
    assert np.all(np.abs(offsets[:, :3]) <= 0.5 + 1e-9), offsets[:, :3]
    with pytest.raises(InvalidParameterError):
        dagger("figure8", "pid", phase_zero=1.5)


def test_dagger_start_scale_widens_only_the_training_random_starts(monkeypatch):
    import quadnmpc.learn.imitate as im

    calls = []
    real = im.rollout

    def spy(settings, expert, seeds, *args, **kwargs):
        calls.append(dict(settings))
        return real(settings, expert, seeds, *args, **kwargs)

    monkeypatch.setattr(im, "rollout", spy)
    policy = dagger("figure8", "pid", iterations=1, episodes=8, epochs=1, max_steps=2,
                    seed_start=0.25, phase_zero=0.5, start_scale=1.5)  # fmt: skip
    wide = {"position": 0.75, "attitude": 0.3, "velocity": 0.75, "rates": 0.3}
    assert [c.get("init_noise") for c in calls] == [pytest.approx(wide)] * 2 + [None]
    assert "init_noise" not in policy.settings  # evaluation keeps the env's own starts
    # the widened starts reach beyond the default half-width of 0.5 m
    from quadnmpc.learn.data import seeded_core

    settings = {**calls[1]}
    core = seeded_core(settings, list(range(64)))
    core.reset()
    ref_core = make_core(1, task="figure8")
    ref_core.reset()
    offsets = np.abs(np.array(core.states())[:, :3] - np.array(ref_core.reference_states()[0])[:3])
    assert 0.5 < offsets.max() <= 0.75 + 1e-9
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InvalidParameterError):
            dagger("figure8", "pid", start_scale=bad)
    with pytest.raises(InvalidParameterError):
        dagger("figure8", "pid", max_steps=0)


class _MirroredPid:
    """A 'policy' that flies the PID: it steps a mirror of the validated batch (same seeds, same
    actions) and answers with the PID's action there."""

    def __init__(self, task: str, seeds: list[int]) -> None:
        from quadnmpc.learn.data import seeded_core

        self.settings = {"task": task, **V1_KWARGS, "random_phase": False}
        self.mirror = seeded_core(self.settings, seeds)
        self.mirror.reset()

    def to_mlp(self):
        return None

    def predict(self, obs):
        a = np.clip(np.array(self.mirror.expert_actions("pid")), -1.0, 1.0).astype(np.float32)
        self.mirror.step(a)
        return a


def test_validate_counts_full_flights_that_end_close_to_the_reference():
    seeds = [3, 4, 5, 6]
    assert validate(_MirroredPid("figure8", seeds), seeds) == 1.0
    assert validate(_MirroredPid("figure8", seeds), seeds, within_m=1e-6) == 0.0
    assert validate(new_policy_wrapped(), seeds) == 0.0  # an untrained learner crashes


def test_validate_flies_random_starts_even_for_a_policy_trained_with_seed_starts(monkeypatch):
    import quadnmpc.learn.data

    seen = []
    real = quadnmpc.learn.data.seeded_core

    def spy(settings, seeds):
        core = real(settings, seeds)
        seen.append(np.array(core.reset()))
        return real(settings, seeds)

    policy = new_policy_wrapped()
    policy.settings = {**policy.settings, "seed_start_probability": 1.0}
    monkeypatch.setattr(quadnmpc.learn.data, "seeded_core", spy)
    validate(policy, [3, 4, 5, 6])
    # With seed starts every observation would be the one of X(0) = 0 at phase 0.
    assert len({tuple(o) for o in seen[0]}) == 4


def test_dagger_with_validation_returns_the_round_that_flies_most_held_out_starts():
    policy = dagger("figure8", "pid", iterations=2, episodes=4, epochs=1, max_steps=20,
                    validation=3, env_kwargs={"action_scale": 1.0})  # fmt: skip
    evals = policy.info["evaluations"]
    assert all(0.0 <= e["validation_success"] <= 1.0 for e in evals)
    key = [(e["validation_success"], e["steps"], -e["max_error_last_10s_m"]) for e in evals]
    assert policy.info["best_iteration"] == int(np.argmax([k == max(key) for k in key]))
    with pytest.raises(InvalidParameterError):
        dagger("figure8", "pid", validation=-1)


def new_policy_wrapped() -> TrainedPolicy:
    model = new_policy("figure8", SETTINGS)
    x0, _ = pairs(0, 1)
    return TrainedPolicy(model, _Normalizer(x0).rms, 10.0, 1e-8, SETTINGS, {})


def test_bad_arguments_are_refused():
    with pytest.raises(InvalidParameterError):
        dagger("figure8", "lqr")
    with pytest.raises(InvalidParameterError):
        dagger("figure8", "pid", iterations=0)
    with pytest.raises(InvalidParameterError):
        dagger("figure8", "pid", beta=1.5)
    with pytest.raises(InvalidParameterError):
        dagger("figure8", "pid", seed_start=-0.1)
    for counts in ({"episodes": 0}, {"epochs": 0}, {"iterations": 0}):
        with pytest.raises(InvalidParameterError, match=r"^iterations, episodes and epochs must"):
            dagger("figure8", "pid", **counts)
    with pytest.raises(InvalidParameterError, match=r"^beta must be in \[0, 1\], got -0.5$"):
        dagger("figure8", "pid", beta=-0.5)


@pytest.mark.parametrize("beta", [0.0, 1.0])
def test_dagger_takes_the_edges_of_its_ranges(beta):
    # One episode of one step per round, beta at either end of [0, 1].
    policy = dagger("figure8", "pid", iterations=2, episodes=1, epochs=1, beta=beta,
                    max_steps=1, validation=0, seed_start=0.0, phase_zero=1.0,
                    progress=False, env_kwargs={"action_scale": 1.0})  # fmt: skip
    assert [e["p_expert"] for e in policy.info["evaluations"]] == [1.0, beta]
    assert policy.info["relabels"] == [1, 1]


def test_the_cli_runs_dagger_and_refuses_bc_without_a_dataset(tmp_path, capsys):
    from quadnmpc.cli import main

    out = tmp_path / "d"
    args = ["imitate", "dagger", "--task", "hover", "--expert", "pid", "--iterations", "1",
            "--episodes", "2", "--epochs", "1", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    assert "round 0:" in capsys.readouterr().out and (out / "model.zip").exists()
    assert main(["imitate", "bc"]) == 2


def test_the_cli_trains_with_the_estimate_in_the_observation(tmp_path):
    """``--estimator``: the run's env (and so every flight of the saved policy) observes the
    observer's estimate, 10 entries more."""
    from quadnmpc.cli import main
    from quadnmpc.learn.train import load

    out = tmp_path / "e"
    args = ["imitate", "dagger", "--task", "hover", "--expert", "pid", "--iterations", "1",
            "--episodes", "2", "--epochs", "1", "--validation", "0", "--estimator",
            "--history", "1", "--no-progress", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    policy = load(out)
    assert policy.settings["estimator"] is True and policy.settings["history"] == 1
    assert policy.model.observation_space.shape == (27 + 16 + 10,)
    assert not (out / "rounds").exists()


def test_the_cli_trains_on_a_wider_action_map(tmp_path):
    """``--action-scale`` / ``--action-gain``: the run's env maps actions onto the wider range,
    so its expert's labels and every flight of the saved policy use the same map."""
    from quadnmpc.cli import main
    from quadnmpc.envs._common import make_core
    from quadnmpc.learn.train import load

    out = tmp_path / "w"
    args = ["imitate", "dagger", "--task", "hover", "--expert", "tuned-steady", "--iterations",
            "1", "--episodes", "2", "--epochs", "1", "--validation", "0", "--max-steps", "3",
            "--action-scale", "3", "--action-gain", "0.25", "--no-progress", "--out", str(out)]
    assert main(args) == 0
    policy = load(out)
    assert policy.settings["action_scale"] == 3.0 and policy.settings["action_gain"] == 0.25
    assert policy.info["expert"] == "tuned-steady"
    core = make_core(1, **policy.settings)
    lo, hi = core.input_bounds
    v1 = make_core(1, action_mode="relative", action_scale=1.0).input_bounds[1]  # 2 U_hover
    assert lo == 0.0 and hi == pytest.approx(2.0 * v1)
    np.testing.assert_allclose(core.action_to_input([1.0, -1.0, 0.0, 0.5]),
                               [hi, lo, hi / 4, hi / 4 * (1 + 3 * (0.125 + 0.75 * 0.125))])


def test_keep_rounds_saves_every_round_as_a_run(tmp_path):
    """``--keep-rounds``: each round's learner in ``OUT/rounds/<k>``, loadable, as it was after
    that round (the returned learner is the best round's)."""
    import torch

    from quadnmpc.cli import main
    from quadnmpc.learn.train import load

    out = tmp_path / "k"
    args = ["imitate", "dagger", "--task", "hover", "--expert", "pid", "--iterations", "2",
            "--episodes", "2", "--epochs", "1", "--validation", "0", "--max-steps", "3",
            "--keep-rounds", "--no-progress", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    rounds = [load(out / "rounds" / str(k)) for k in range(2)]
    assert [r.info["best_iteration"] for r in rounds] == [0, 1]
    weights = [r.model.policy.state_dict() for r in rounds]
    assert any(not torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    best = load(out)
    chosen = weights[best.info["best_iteration"]]
    assert all(torch.equal(chosen[k], v) for k, v in best.model.policy.state_dict().items())


def test_dagger_on_an_obstacle_task_validates_by_the_safety_leaderboards_success(monkeypatch):
    """validate's 0.1 m over the last 10 s fails the expert itself round a pillar: on an
    obstacle task the held-out success is :func:`quadnmpc.learn.obstacles.evaluate`'s (no
    contact, the whole episode, a detour within 1.5 m), over the same held-out seeds."""
    from quadnmpc.learn import imitate, obstacles

    calls = []

    def spy(policy, settings, scenes, *, seed=30_000_000, expert="tuned"):
        calls.append((settings.get("obstacles"), scenes, seed))
        return {"success": 0.625}

    monkeypatch.setattr(obstacles, "evaluate", spy)
    monkeypatch.setattr(imitate, "validate", lambda *a, **k: pytest.fail("validate was used"))
    policy = dagger("gates", "pid", iterations=1, episodes=2, epochs=1, max_steps=2,
                    validation=3, progress=False)  # fmt: skip
    assert policy.info["evaluations"][0]["validation_success"] == 0.625
    assert len(calls) == 1 and calls[0][0] is not None and calls[0][1:] == (3, 0 + 1 * 2)
