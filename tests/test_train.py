"""``quadnmpc.learn.train``: recipes, saving, reloading exactly, starting from a saved run, the
CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from quadnmpc import InvalidParameterError  # noqa: E402
from quadnmpc.cli import main  # noqa: E402
from quadnmpc.envs import V1_KWARGS  # noqa: E402
from quadnmpc.learn.train import RECIPES, evaluate, load, recipe, train  # noqa: E402

SMALL = {"n_steps": 64, "batch_size": 64, "n_epochs": 2}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    policy = train(
        "ppo", "hover", timesteps=512, seed=3, out=out, n_envs=4, eval_every=256,
        hyperparameters=SMALL, progress=False,
    )  # fmt: skip
    return policy, out


def test_a_saved_run_holds_model_statistics_and_the_env_settings(run):
    policy, out = run
    assert {p.name for p in out.iterdir()} == {"model.zip", "vecnormalize.pkl", "run.json"}
    meta = json.loads((out / "run.json").read_text())
    assert meta["algo"] == "ppo" and meta["task"] == "hover" and meta["seed"] == 3
    assert meta["settings"] == {"task": "hover", **V1_KWARGS}
    assert meta["hyperparameters"] == SMALL
    assert [e["timesteps"] for e in meta["evaluations"]] == [256, 512]
    for e in meta["evaluations"]:
        assert 1 <= e["steps"] <= 300 and e["rms_error_m"] >= 0


def test_a_reloaded_policy_acts_and_evaluates_exactly_as_the_trained_one(run):
    policy, out = run
    again = load(out)
    obs = np.random.default_rng(0).normal(0, 1, (32, policy.model.observation_space.shape[0]))
    np.testing.assert_array_equal(again.predict(obs), policy.predict(obs))
    np.testing.assert_array_equal(again.obs_rms.mean, policy.obs_rms.mean)
    assert evaluate(again) == evaluate(policy)
    env = again.make_env(randomize_init=False)
    assert env.config["action_mode"] == "relative" and env.config["reward"]["kind"] == "tracking"


def test_predict_normalises_with_the_frozen_training_statistics(run):
    policy, _ = run
    obs = np.ones(policy.model.observation_space.shape, np.float32)
    z = np.clip((obs - policy.obs_rms.mean) / np.sqrt(policy.obs_rms.var + policy.epsilon),
                -policy.clip_obs, policy.clip_obs)  # fmt: skip
    np.testing.assert_allclose(policy.normalize(obs), z, rtol=1e-6)
    action, _ = policy.model.predict(z.astype(np.float32), deterministic=True)
    np.testing.assert_array_equal(policy.predict(obs), action)


def test_init_starts_from_the_saved_weights_and_statistics(run, tmp_path):
    start, out = run
    # With a zero learning rate the weights stay those of the saved run.
    cont = train("ppo", "hover", timesteps=256, seed=4, n_envs=4, init=out, progress=False,
                 hyperparameters={**SMALL, "learning_rate": 0.0})  # fmt: skip
    for name, w in start.model.policy.state_dict().items():
        np.testing.assert_array_equal(cont.model.policy.state_dict()[name].numpy(), w.numpy())
    assert cont.info["init"] == str(out)
    assert cont.info["critic_warmup"] == 2 * 64 * 4  # two rollouts by default with `init`


def _split(policy):
    sd = {k: v.numpy() for k, v in policy.model.policy.state_dict().items()}
    actor = {k: v for k, v in sd.items()
             if k.startswith(("mlp_extractor.policy_net", "action_net", "log_std"))}  # fmt: skip
    critic = {k: v for k, v in sd.items() if k.startswith(("mlp_extractor.value_net", "value_net"))}
    assert actor and critic
    return actor, critic


def test_critic_warmup_trains_the_value_function_alone_then_both(run):
    start, out = run
    actor0, critic0 = _split(start)
    kw = {"seed": 4, "n_envs": 4, "init": out, "progress": False, "hyperparameters": SMALL}
    warm = train("ppo", "hover", timesteps=256, critic_warmup=256, **kw)  # one rollout, frozen
    actor, critic = _split(warm)
    for k, w in actor0.items():
        np.testing.assert_array_equal(actor[k], w)
    assert any(not np.array_equal(critic[k], w) for k, w in critic0.items())
    assert all(p.requires_grad for p in warm.model.policy.parameters())  # unfrozen at the end
    both = train("ppo", "hover", timesteps=512, critic_warmup=256, **kw)  # the second rollout
    actor, _ = _split(both)
    assert any(not np.array_equal(actor[k], w) for k, w in actor0.items())
    cold = train("ppo", "hover", timesteps=256, critic_warmup=0, **kw)
    actor, _ = _split(cold)
    assert any(not np.array_equal(actor[k], w) for k, w in actor0.items())
    with pytest.raises(InvalidParameterError, match="critic_warmup"):
        train("ppo", "hover", timesteps=64, critic_warmup=-1, progress=False)
    with pytest.raises(InvalidParameterError, match="critic_warmup"):
        train("sac", "hover", timesteps=64, critic_warmup=64, progress=False)


def test_unknown_algorithms_tasks_and_budgets_are_refused():
    assert set(RECIPES) == {"ppo", "sac"}
    assert recipe("ppo", "hover").hyperparameters == {}  # SB3's defaults
    assert recipe("ppo", "figure8").hyperparameters == {"batch_size": 256, "gamma": 0.95}
    with pytest.raises(InvalidParameterError, match="algorithm"):
        recipe("dqn", "hover")
    with pytest.raises(InvalidParameterError, match="task"):
        recipe("ppo", "loop")
    with pytest.raises(InvalidParameterError, match="timesteps"):
        train("ppo", "hover", timesteps=0)


def test_the_cli_trains_and_writes_the_run(tmp_path, capsys):
    out = tmp_path / "cli-run"
    code = main(["train", "sac", "--task", "figure8", "--timesteps", "64", "--n-envs", "2",
                 "--out", str(out), "--no-progress", "--eval-every", "64"])  # fmt: skip
    assert code == 0
    text = capsys.readouterr().out
    assert "trained sac on figure8" in text and str(out) in text
    assert load(out).info["algo"] == "sac"
    assert "action_gain" not in load(out).settings  # -v1's map


def test_the_cli_trains_on_the_v2_action_map(tmp_path):
    from quadnmpc.envs import V2_KWARGS

    out = tmp_path / "cli-v2"
    code = main(["train", "ppo", "--task", "hover", "--timesteps", "32", "--n-envs", "2",
                 "--out", str(out), "--no-progress", "--action-map", "v2"])  # fmt: skip
    assert code == 0
    assert load(out).settings["action_gain"] == V2_KWARGS["action_gain"]
