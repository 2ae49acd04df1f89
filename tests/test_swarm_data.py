"""Per-agent Minari data of the multi-vehicle worlds (``quadnmpc.learn.swarm.collect``): one
episode per vehicle of each world that replays in the PettingZoo env from the world's seed,
with its world's states, and behaviour cloning with parameter sharing from it."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("minari")
pytest.importorskip("h5py")
pytest.importorskip("pettingzoo")

from quadnmpc._core import InvalidParameterError  # noqa: E402
from quadnmpc.learn import swarm  # noqa: E402

#: Short flights: the replay check is per step, the length does not matter.
SHORT = {"max_episode_steps": 25}


@pytest.fixture
def datasets(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    import minari

    return minari


def test_each_vehicle_is_an_episode_that_replays_in_the_pettingzoo_env(datasets):
    m, worlds = 4, 3
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no Minari warning reaches the user
        data = swarm.collect("figure8", m, "formation", "tuned", worlds, noise=0.1,
                             worlds_at_once=2, seed=21, env_kwargs=SHORT,
                             progress=False)  # fmt: skip
    name = swarm.dataset_id("figure8", m, "formation", "tuned")
    assert name == "quadnmpc/figure8-formation4/tuned-v0"
    assert name in datasets.list_local_datasets()
    back = datasets.load_dataset(name)
    assert back.total_episodes == worlds * m and back.total_steps == data.total_steps
    episodes = list(back.iterate_episodes())
    meta = list(back.storage.get_episode_metadata(range(worlds * m)))
    # Episode w*M + i is vehicle i of world w; every vehicle of a world has the world's seed.
    assert [int(e.infos["agent"][0]) for e in episodes] == list(range(m)) * worlds
    assert [mm["seed"] for mm in meta] == [21 + (k // m) * m for k in range(worlds * m)]
    env = swarm.recover_env(back)
    assert env.num_vehicles == m and env.config["init"]["position"] == 0.2
    assert env.config["init"]["randomize"] and env.config["max_episode_steps"] == 25
    for w in range(worlds):
        mine = episodes[w * m : (w + 1) * m]
        obs, infos = env.reset(seed=meta[w * m]["seed"])
        for t in range(len(mine[0].actions)):
            for i, (agent, e) in enumerate(zip(env.possible_agents, mine, strict=True)):
                np.testing.assert_array_equal(obs[agent], e.observations[t])
                np.testing.assert_array_equal(infos[agent]["state"], e.infos["state"][t])
                # The world's states are every vehicle's own, in agent order.
                np.testing.assert_array_equal(e.infos["world_states"][t, i], e.infos["state"][t])
                np.testing.assert_array_equal(e.infos["world_states"][t],
                                              mine[0].infos["world_states"][t])  # fmt: skip
            actions = {a: e.actions[t] for a, e in zip(env.possible_agents, mine, strict=True)}
            obs, rewards, terms, truncs, infos = env.step(actions)
            for agent, e in zip(env.possible_agents, mine, strict=True):
                assert rewards[agent] == e.rewards[t]
                assert (terms[agent], truncs[agent]) == (e.terminations[t], e.truncations[t])
        assert all(e.truncations[-1] or e.terminations[-1] for e in mine)
    # DART noise: executed actions differ from the clean labels, which the expert gave.
    e = episodes[0]
    d = e.actions - e.infos["expert_action"][: len(e.actions)]
    assert 0.05 < d[np.abs(e.actions) < 1].std() < 0.2
    # The neighbour block is in each agent's observation (3 neighbours × 7 entries).
    assert episodes[0].observations.shape[1] == env.observation_space("quad_0").shape[0]
    assert back.observation_space == env.observation_space("quad_0")


def test_behaviour_cloning_with_parameter_sharing_reads_the_dataset(datasets, tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    from quadnmpc.cli import main
    from quadnmpc.learn.imitate import bc
    from quadnmpc.learn.train import SWARM_EVAL_WORLDS, load

    swarm.collect("hover", 2, "formation", "pid", 2, seed=3, env_kwargs=SHORT, progress=False)
    policy = bc("quadnmpc/hover-formation2/pid-v0", epochs=1)
    assert policy.settings["swarm"]["vehicles"] == 2
    assert policy.info["pairs"] == 2 * 2 * 26
    final = policy.info["final"]
    assert final["worlds"] == SWARM_EVAL_WORLDS and 0.0 <= final["success"] <= 1.0
    # The CLI's BC of the same data reports the worlds and writes a run the leaderboard flies.
    out = tmp_path / "bc"
    assert main(["imitate", "bc", "--dataset", "quadnmpc/hover-formation2/pid-v0", "--epochs",
                 "1", "--out", str(out), "--no-progress"]) == 0  # fmt: skip
    assert "held-out worlds flown cleanly" in capsys.readouterr().out
    assert load(out).settings["swarm"]["vehicles"] == 2


def test_bad_arguments_change_nothing(datasets):
    with pytest.raises(InvalidParameterError):
        swarm.collect(worlds=0, progress=False)
    with pytest.raises(InvalidParameterError):
        swarm.collect(expert="lqr", progress=False)
    with pytest.raises(InvalidParameterError):
        swarm.collect(noise=float("nan"), progress=False)
    with pytest.raises(InvalidParameterError):
        swarm.collect(layout="ring", worlds=1, progress=False)
    assert datasets.list_local_datasets() == {}
    swarm.collect("hover", 2, "swap", "pid", 1, env_kwargs=SHORT, progress=False)
    with pytest.raises(InvalidParameterError, match="exists"):
        swarm.collect("hover", 2, "swap", "pid", 1, env_kwargs=SHORT, progress=False)
    assert list(datasets.list_local_datasets()) == ["quadnmpc/hover-swap2/pid-v0"]


def test_a_single_vehicle_dataset_is_no_world(datasets):
    from quadnmpc.learn.data import collect

    data = collect("hover", "pid", 1, progress=False)
    with pytest.raises(InvalidParameterError, match="not of several vehicles"):
        swarm.recover_env(data)


def test_the_cli_collects_a_swarm_dataset(datasets, capsys):
    from quadnmpc.cli import main

    assert main(["collect", "--swarm", "formation4", "--expert", "pid", "--episodes", "2",
                 "--no-progress"]) == 0  # fmt: skip
    assert "wrote quadnmpc/figure8-formation4/pid-v0: 8 episodes" in capsys.readouterr().out
    back = datasets.load_dataset("quadnmpc/figure8-formation4/pid-v0")
    assert swarm.recover_env(back).num_vehicles == 4
