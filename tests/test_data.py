"""``quadnmpc.learn.data``: expert rollouts on the batched envs and the Minari datasets made of
them."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

from quadnmpc import InvalidParameterError
from quadnmpc.envs import V1_KWARGS, QuadEnv
from quadnmpc.learn.data import collect, dataset_id, env_id, rollouts


def test_rollouts_replay_in_a_single_env_with_the_episode_seed():
    eps = list(rollouts("figure8", "pid", 5, n_envs=3, seed=10, env_kwargs={"action_scale": 1.0}))
    assert [e.seed for e in eps] == [10, 11, 12, 13, 14]
    for e in eps:
        env = QuadEnv(task="figure8", **{**V1_KWARGS, "action_scale": 1.0}, expert_in_info=True,
                      expert="pid")  # fmt: skip
        obs, info = env.reset(seed=e.seed)
        np.testing.assert_array_equal(obs, e.observations[0])
        np.testing.assert_array_equal(info["state"], e.infos["state"][0])
        for t, a in enumerate(e.actions):
            # Without noise the executed action is the expert's label of the same state.
            np.testing.assert_array_equal(a, e.infos["expert_action"][t])
            obs, r, term, trunc, info = env.step(a)
            np.testing.assert_array_equal(obs, e.observations[t + 1])
            np.testing.assert_array_equal(info["state"], e.infos["state"][t + 1])
            assert info["time"] == e.infos["time"][t + 1] and r == e.rewards[t]
            assert (term, trunc) == (e.terminations[t], e.truncations[t])
            if not (term or trunc):
                np.testing.assert_array_equal(
                    info["expert_action"], e.infos["expert_action"][t + 1]
                )
        assert e.terminations[-1] or e.truncations[-1]
        assert not (e.terminations[:-1] | e.truncations[:-1]).any()


def test_noise_perturbs_the_executed_action_not_the_label():
    clean = next(rollouts("hover", "pid", 1, seed=3))
    noisy = next(rollouts("hover", "pid", 1, seed=3, noise=0.2))
    np.testing.assert_array_equal(clean.observations[0], noisy.observations[0])
    np.testing.assert_array_equal(clean.infos["expert_action"][0], noisy.infos["expert_action"][0])
    d = noisy.actions - noisy.infos["expert_action"][: len(noisy.actions)]
    assert 0.1 < d[np.abs(noisy.actions) < 1].std() < 0.3
    assert np.abs(noisy.actions).max() <= 1.0


def test_bad_arguments_are_refused():
    with pytest.raises(InvalidParameterError):
        next(rollouts("loop", "pid", 1))
    with pytest.raises(InvalidParameterError):
        next(rollouts("hover", "lqr", 1))
    with pytest.raises(InvalidParameterError):
        next(rollouts("hover", "pid", 0))
    with pytest.raises(InvalidParameterError):
        next(rollouts("hover", "pid", 1, noise=float("nan")))


def test_a_minari_dataset_round_trips_and_rebuilds_its_env(tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    pytest.importorskip("h5py")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    kwargs = {"action_scale": 1.0, "domain_randomization": {"mass": (0.9, 1.1)}}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # collect silences Minari's permalink/e-mail warnings
        data = collect("hover", "pid", 6, n_envs=4, seed=5, noise=0.05, env_kwargs=kwargs,
                       progress=False)  # fmt: skip
    name = dataset_id("hover", "pid")
    assert name == "quadnmpc/hover/pid-v0" and name in minari.list_local_datasets()
    back = minari.load_dataset(name)
    assert back.total_episodes == 6 and data.total_steps == back.total_steps
    expected = list(rollouts("hover", "pid", 6, n_envs=4, seed=5, noise=0.05, env_kwargs=kwargs))
    for ep, e in zip(back.iterate_episodes(), expected, strict=True):
        np.testing.assert_array_equal(ep.observations, e.observations)
        np.testing.assert_array_equal(ep.actions, e.actions)
        np.testing.assert_array_equal(ep.rewards, e.rewards)
        np.testing.assert_array_equal(ep.infos["expert_action"], e.infos["expert_action"])
        np.testing.assert_array_equal(ep.infos["state"], e.infos["state"])
    env = back.recover_environment()
    assert env.spec.id == env_id("hover")
    cfg = env.unwrapped.config
    assert cfg["action_scale"] == 1.0 and cfg["randomization"]["mass"] == (0.9, 1.1)
    assert back.recover_environment(eval_env=True).unwrapped.config["init"]["randomize"] is False
    # The env rebuilt from the dataset replays an episode's start from its seed.
    obs, _ = env.reset(seed=5)
    first = next(back.iterate_episodes())
    np.testing.assert_array_equal(obs, first.observations[0])
    # What the dataset says of itself.
    meta = back.storage.metadata
    assert meta["algorithm_name"] == "pid expert, DART noise σ=0.05"
    assert meta["author"] == {"quadnmpc"} and meta["requirements"] == ["quadnmpc"]
    assert meta["description"] == (
        "6 episodes of the pid expert on quadnmpc/Hover-v1 (random starts, action noise "
        "σ=0.05); infos: the expert's clean action, the true state and the time per step."
    )
    # Each episode keeps its index and the seed that replays it.
    meta = list(back.storage.get_episode_metadata(range(6)))
    assert [(int(m["id"]), m["seed"]) for m in meta] == [(k, 5 + k) for k in range(6)]
    with pytest.raises(InvalidParameterError, match="exists") as refused:
        collect("hover", "pid", 1, progress=False)
    assert str(tmp_path) in str(refused.value) and "overwrite=True" in str(refused.value)
    collect("hover", "pid", 2, progress=False, overwrite=True)
    again = minari.load_dataset(name)
    assert again.total_episodes == 2
    assert again.storage.metadata["algorithm_name"] == "pid expert"
    assert "random starts)" in again.storage.metadata["description"]
    # The defaults: no noise (the executed action is the label), seeds from 0.
    clean = list(rollouts("hover", "pid", 2, n_envs=64, seed=0))
    for ep, e in zip(again.iterate_episodes(), clean, strict=True):
        np.testing.assert_array_equal(ep.actions, e.actions)
        np.testing.assert_array_equal(ep.actions, ep.infos["expert_action"][: len(ep.actions)])
    assert isinstance(gym.spec(env_id("hover")), gym.envs.registration.EnvSpec)


def test_the_cli_collects_a_dataset(tmp_path, monkeypatch, capsys):
    minari = pytest.importorskip("minari")
    pytest.importorskip("h5py")
    from quadnmpc.cli import main

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    args = ["collect", "--task", "spiral", "--expert", "pid", "--episodes", "3", "--noise", "0.1",
            "--domain-randomization", "0.1", "--no-progress"]  # fmt: skip
    assert main(args) == 0
    assert "wrote quadnmpc/spiral/pid-v0: 3 episodes" in capsys.readouterr().out
    back = minari.load_dataset("quadnmpc/spiral/pid-v0")
    assert back.recover_environment().unwrapped.config["randomization"]["inertia"] == (0.9, 1.1)


def test_relabel_labels_stored_episodes_along_their_trajectories(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    pytest.importorskip("h5py")
    from quadnmpc.learn.data import expert_nmpc, relabel

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    data = collect("hover", "tuned", 3, n_envs=3, seed=2, noise=0.1, progress=False,
                   env_kwargs={"max_episode_steps": 40})  # fmt: skip
    labels = relabel(data, "tuned")
    episodes = list(data.iterate_episodes())
    assert [len(x) for x in labels] == [len(e.infos["time"]) for e in episodes]
    config = data.recover_environment().unwrapped.config
    nmpc, core = expert_nmpc("tuned", config)
    assert core.input_bounds == (0.0, 2 * core.hover_input)  # -v1: relative, scale 1
    for e, y in zip(episodes, labels, strict=True):
        assert y.dtype == np.float32 and np.all(np.abs(y) <= 1.0)
        x, t = e.infos["state"], e.infos["time"]
        cold = nmpc.solve_batch(x, t, "hover")
        warm = nmpc.label_trajectory(x, t, "hover")
        np.testing.assert_array_equal(y, [core.input_to_action(u) for u in warm.u])
        # Where both solves converged, the labels are the cold ones (random starts far off the
        # path may not converge within 10 SQP iterations, cold or warm).
        both = np.array([a == b == "converged" for a, b in zip(cold.status, warm.status,
                                                               strict=True)])  # fmt: skip
        assert both.mean() > 0.8
        expected = np.array([core.input_to_action(u) for u in cold.u], dtype=np.float32)
        np.testing.assert_allclose(y[both], expected[both], atol=2e-3)
    with pytest.raises(InvalidParameterError, match="a list of episodes needs env_config"):
        relabel(episodes, "tuned")
    with pytest.raises(InvalidParameterError, match="needs an NMPC preset, got 'pid'"):
        relabel(data, "pid")
    # The default expert is the tuned NMPC; a list of episodes with its configuration gets the
    # dataset's labels.
    for got in (relabel(data), relabel(episodes, "tuned", env_config=config)):
        for a, b in zip(got, labels, strict=True):
            np.testing.assert_array_equal(a, b)


def test_the_relabelling_expert_is_the_envs_own_nmpc():
    from quadnmpc import Nmpc
    from quadnmpc.learn.data import expert_nmpc

    config = QuadEnv(task="hover", dt=0.05, params={"mass": 2.4, "ixx": 1.5},
                     action_mode="relative", action_scale=0.5).config  # fmt: skip
    for preset in ("paper", "tuned"):
        nmpc, core = expert_nmpc(preset, config)
        assert nmpc.dt == 0.05
        assert nmpc.params.mass == 2.4 and nmpc.params.ixx == 1.5
        lo, hi = core.input_bounds
        assert (lo, hi) == pytest.approx((0.5, 1.5) * np.array(core.hover_input))
        assert nmpc.settings["u_min"] == [lo] * 4 and nmpc.settings["u_max"] == [hi] * 4
        own = Nmpc(preset).settings
        assert nmpc.settings["q_diag"] == own["q_diag"]
        assert nmpc.settings["r_diag"] == own["r_diag"]
        assert core.num_envs == 1


def test_an_obstacle_task_dataset_has_the_clearance_and_cost_and_replays_its_scene(
    tmp_path, monkeypatch
):
    minari = pytest.importorskip("minari")
    pytest.importorskip("h5py")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    data = collect("gates", "tuned", 3, n_envs=3, seed=40, progress=False,
                   env_kwargs={"max_episode_steps": 30})  # fmt: skip
    assert data.spec.dataset_id == "quadnmpc/gates/tuned-v0"
    assert "the clearance and the cost" in data.storage.metadata["description"]
    back = minari.load_dataset("quadnmpc/gates/tuned-v0")
    env = back.recover_environment()
    assert env.spec.id == "quadnmpc/Gates-v1" and env.spec.max_episode_steps == 30
    meta = list(back.storage.get_episode_metadata(range(3)))
    for ep, m in zip(back.iterate_episodes(), meta, strict=True):
        obs, info = env.reset(seed=m["seed"])
        # The same scene and start: the env's clearance at the reset is the recorded one.
        assert info["clearance"] == ep.infos["clearance"][0] < np.inf
        np.testing.assert_array_equal(obs, ep.observations[0])
        for t, a in enumerate(ep.actions):
            obs, _, _, _, info = env.step(a)
            np.testing.assert_array_equal(obs, ep.observations[t + 1])
            assert info["clearance"] == ep.infos["clearance"][t + 1]
            assert info["cost"] == ep.infos["cost"][t + 1]
        # The expert keeps its margin through the gates: no step in collision.
        assert ep.infos["cost"].sum() == 0 and ep.infos["clearance"].min() > 0.0
    # A task without obstacles records neither.
    plain = next(rollouts("hover", "pid", 1))
    assert "clearance" not in plain.infos and "cost" not in plain.infos
