"""quadnmpc.distributed on a real two-node Ray cluster on this machine.

Labels through Ray Data equal the in-process batch solve bit for bit, whatever the input (arrays,
Parquet through the CLI, a Minari dataset); a labelling actor killed mid-job loses and doubles no
row; envs sharded over actors on both nodes fly the same episodes as in process; a dead env
actor is a typed error.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("ray.data")
psutil = pytest.importorskip("psutil")

from ray.cluster_utils import Cluster  # noqa: E402
from support import assert_same  # noqa: E402

import quadnmpc  # noqa: E402
from quadnmpc import Nmpc  # noqa: E402
from quadnmpc.distributed import (  # noqa: E402
    LABEL_COLUMNS,
    EnvActorError,
    RayBatchEnv,
    RayVectorEnv,
    label_dataset,
    minari_states,
    shard_sizes,
    state_matrix,
    states_dataset,
)
from quadnmpc.vector import QuadVectorEnv  # noqa: E402

#: Env arguments with every source of randomness on (as tests/test_shm.py).
RICH = dict(
    task="figure8",
    randomize_init=True,
    max_episode_steps=40,
    disturbance=["wind", "gusts"],
    domain_randomization={"mass": [1.6, 2.4]},
)


@pytest.fixture(scope="module")
def cluster():
    """A head node and a second node, 2 CPUs each (logical: the machine has 2 cores)."""
    c = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 2, "include_dashboard": False},
    )
    c.add_node(num_cpus=2)
    ray.init(address=c.address, log_to_driver=False)
    c.wait_for_nodes()
    yield c
    ray.shutdown()
    c.shutdown()


def random_states(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    scale = [0.4] * 3 + [0.15] * 3 + [0.5] * 3 + [0.3] * 3
    return rng.normal(scale=scale, size=(n, 12)), rng.uniform(0.0, 30.0, n)


def assert_labels(frame, states, times, preset="tuned", task="figure8", **settings):
    """The labelled rows (any order) equal Nmpc.solve_batch on the same states, bit for bit."""
    frame = frame.sort_values("id").reset_index(drop=True)
    np.testing.assert_array_equal(frame["id"].to_numpy(), np.arange(len(states)))
    ref = Nmpc(preset, **settings).solve_batch(states, times, task)
    u = np.stack(frame["u"].to_numpy())
    np.testing.assert_array_equal(u, ref.u)
    assert list(frame["status"]) == list(ref.status)
    np.testing.assert_array_equal(frame["fallback"].to_numpy(), ref.fallback)
    np.testing.assert_array_equal(frame["cost"].to_numpy(), ref.cost)
    np.testing.assert_array_equal(frame["iterations"].to_numpy(), ref.iterations)
    np.testing.assert_array_equal(np.stack(frame["state"].to_numpy()), states)


def test_reference_pickles_bit_for_bit():
    import pickle

    t = np.linspace(-1.0, 9.0, 101)
    refs = [
        quadnmpc.Reference.figure8(),
        quadnmpc.Reference.spiral(),
        quadnmpc.Reference.hover([1.0, -2.0, 3.0], 0.3),
        quadnmpc.Reference.from_samples([0.0, 1.0, 2.5], [[0, 0, 0], [1, 0, 0.3], [2, 1, 0]],
                                        [0.0, 0.1, 0.4]),
    ]  # fmt: skip
    for r in refs:
        back = pickle.loads(pickle.dumps(r))
        assert back.name == r.name and repr(back) == repr(r)
        for what in ("state", "velocity", "acceleration", "yaw"):
            np.testing.assert_array_equal(getattr(back, what)(t), getattr(r, what)(t))


def test_shards_are_contiguous_and_even():
    assert shard_sizes(7, 3) == [3, 2, 2]
    assert shard_sizes(4, 4) == [1, 1, 1, 1]
    assert sum(shard_sizes(1001, 8)) == 1001


def test_state_matrix_accepts_tensor_and_list_columns():
    x = np.arange(24.0).reshape(2, 12)
    np.testing.assert_array_equal(state_matrix(x), x)
    rows = np.empty(2, dtype=object)
    rows[0], rows[1] = x[0], list(x[1])
    np.testing.assert_array_equal(state_matrix(rows), x)
    with pytest.raises(quadnmpc.ShapeError, match="12 numbers"):
        state_matrix(np.array([np.zeros(12), np.zeros(11)], dtype=object))
    with pytest.raises(quadnmpc.ShapeError):
        state_matrix(np.zeros((3, 4)))


# -- labelling ------------------------------------------------------------------------------


def test_labels_equal_the_in_process_batch_solve(cluster):
    states, times = random_states(3000)
    states[17] = np.nan  # a fallback row is labelled (and flagged), not dropped
    ids = np.arange(len(states))
    tags = np.array([f"row-{i}" for i in ids])
    ds = states_dataset({"id": ids, "state": states, "time": times, "tag": tags}, block_rows=250)
    out = label_dataset(ds, task="figure8", preset="tuned", concurrency=2, batch_size=125)
    frame = out.to_pandas()
    assert len(frame) == len(states)
    assert set(LABEL_COLUMNS) <= set(frame.columns)
    assert_labels(frame, states, times)
    frame = frame.sort_values("id")
    assert list(frame["tag"]) == list(tags)  # other columns pass through untouched
    assert frame["status"].iloc[17] == "non_finite_data" and frame["fallback"].iloc[17]
    u = np.stack(frame["u"].to_numpy())
    assert np.isfinite(u).all() and (u >= 0).all() and (u <= 100).all()


def test_labels_with_other_settings_and_reference(cluster):
    states, times = random_states(400, seed=1)
    ds = states_dataset({"id": np.arange(400), "state": states, "time": times}, block_rows=100)
    ref = quadnmpc.Reference.hover([0.5, 0.0, 1.5], 0.2)
    out = label_dataset(ds, task=ref, preset="paper", mode="rti", concurrency=1, batch_size=64,
                        settings={"horizon": 12})  # fmt: skip
    assert_labels(out.to_pandas(), states, times, preset="paper", task=ref, mode="rti",
                  horizon=12)  # fmt: skip


def test_bad_arguments_raise_before_any_actor_starts(cluster):
    ds = states_dataset({"state": np.zeros((4, 12)), "time": np.zeros(4)})
    with pytest.raises(quadnmpc.InvalidParameterError):
        label_dataset(ds, task="figure8", preset="fast")
    with pytest.raises(quadnmpc.InvalidParameterError):
        label_dataset(ds, task="figure8", settings={"horizon": -1})
    with pytest.raises(quadnmpc.InvalidReferenceError):
        label_dataset(ds, task="circle")
    for bad in ({"concurrency": 0}, {"batch_size": 1.5}, {"num_cpus": 0}):
        with pytest.raises(quadnmpc.InvalidParameterError):
            label_dataset(ds, task="figure8", **bad)
    with pytest.raises(quadnmpc.InvalidParameterError, match="unequal lengths"):
        states_dataset({"state": np.zeros((4, 12)), "time": np.zeros(3)})
    with pytest.raises(quadnmpc.InvalidParameterError, match="cannot read states"):
        states_dataset(42)


def test_bad_rows_fail_the_job_with_the_reason(cluster):
    ds = states_dataset({"state": np.zeros((4, 11)), "time": np.zeros(4)})
    with pytest.raises(Exception, match=r"must be \(n, 12\)"):
        label_dataset(ds, task="figure8", concurrency=1).materialize()
    ds = states_dataset({"state": np.zeros((4, 12)), "time": np.zeros(4), "u": np.zeros(4)})
    with pytest.raises(Exception, match="would overwrite"):
        label_dataset(ds, task="figure8", concurrency=1).materialize()


def _labeller_pids() -> list[int]:
    pids = []
    for p in psutil.process_iter(["cmdline"]):
        cmd = " ".join(p.info["cmdline"] or [])
        if "NmpcLabeller" in cmd:
            pids.append(p.pid)
    return pids


def test_a_killed_labelling_actor_loses_and_doubles_no_row(cluster):
    n = 2400
    states, times = random_states(n, seed=2)
    ds = states_dataset({"id": np.arange(n), "state": states, "time": times}, block_rows=60)
    out = label_dataset(ds, task="figure8", concurrency=2, batch_size=60)
    batches = iter(out.iter_batches(batch_size=None, batch_format="pandas"))
    first = next(batches)
    deadline = time.monotonic() + 30
    while not (pids := _labeller_pids()) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert pids, "no labelling actor process found"
    os.kill(pids[0], signal.SIGKILL)
    import pandas as pd

    frame = pd.concat([first, *batches], ignore_index=True)
    assert len(frame) == n and frame["id"].is_unique
    assert_labels(frame, states, times)


def test_the_cli_labels_parquet_on_the_cluster(cluster, tmp_path):
    import pandas as pd

    states, times = random_states(500, seed=3)
    pd.DataFrame({"id": np.arange(500), "state": list(states), "time": times}).to_parquet(
        tmp_path / "states.parquet"
    )
    out = tmp_path / "labels.parquet"
    run = subprocess.run(
        [sys.executable, "-m", "quadnmpc", "label", "--input", str(tmp_path / "states.parquet"),
         "--output", str(out), "--address", cluster.address, "--concurrency", "2",
         "--batch-size", "100"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    assert "wrote 500 labelled rows" in run.stdout
    assert_labels(pd.read_parquet(out), states, times)


def test_a_minari_dataset_is_labelled_per_recorded_state(cluster, tmp_path, monkeypatch):
    pytest.importorskip("minari")
    from quadnmpc.learn.data import collect

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    data = collect("hover", "pid", 3, n_envs=3, seed=4, progress=False,
                   env_kwargs={"max_episode_steps": 20})  # fmt: skip
    cols = minari_states(data)
    assert len(cols["time"]) == data.total_steps + data.total_episodes  # reset + every step
    assert np.array_equal(np.unique(cols["episode_id"]), np.arange(3))
    frame = label_dataset(states_dataset(data), task="hover", concurrency=1).to_pandas()
    frame = frame.sort_values(["episode_id", "step"]).reset_index(drop=True)
    ref = Nmpc("tuned").solve_batch(cols["state"], cols["time"], "hover")
    np.testing.assert_array_equal(np.stack(frame["u"].to_numpy()), ref.u)
    np.testing.assert_array_equal(frame["step"].to_numpy(), cols["step"])


# -- envs in actors -------------------------------------------------------------------------


SPREAD = {"scheduling_strategy": "SPREAD"}


def test_shards_run_on_both_nodes(cluster):
    from quadnmpc.envs._config import build_config

    env = RayBatchEnv(build_config(), 4, num_actors=2, num_cpus=0.5,
                      actor_options=SPREAD)  # fmt: skip
    try:
        assert len(set(env.node_ids())) == 2
    finally:
        env.close()


def test_ray_vec_env_flies_the_episodes_of_quad_vec_env(cluster):
    pytest.importorskip("stable_baselines3")
    from quadnmpc.distributed import RayVecEnv
    from quadnmpc.sb3 import QuadVecEnv

    a = QuadVecEnv(7, **RICH)
    b = RayVecEnv(7, num_actors=3, num_cpus=0.5, actor_options=SPREAD, **RICH)
    try:
        a.seed(11)
        b.seed(11)
        assert_same(a.reset(), b.reset())
        assert_same(a.reset_infos, b.reset_infos)
        rng = np.random.default_rng(0)
        for _ in range(200):
            act = rng.uniform(-1, 1, (7, 4)).astype(np.float32)
            a.step_async(act)
            b.step_async(act)
            assert_same(a.step_wait(), b.step_wait())
            assert_same(a.reset_infos, b.reset_infos)
        assert_same(a.get_attr("state"), b.get_attr("state"))
        assert_same(a.get_attr("time", [6]), b.get_attr("time", [6]))
        assert_same(a.env_method("expert_action", "pid"), b.env_method("expert_action", "pid"))
        assert_same(a.expert_actions("tuned"), b.expert_actions("tuned"))
        a.set_options({"state": np.full(12, 0.1)})
        b.set_options({"state": np.full(12, 0.1)})
        assert_same(a.reset(), b.reset())
        assert_same(a.reset_infos, b.reset_infos)
    finally:
        b.close()


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_ray_vector_env_flies_the_episodes_of_quad_vector_env(cluster, mode):
    kw = dict(RICH, autoreset_mode=mode, expert_in_info=True, expert="pid")
    a = QuadVectorEnv(5, **kw)
    b = RayVectorEnv(5, num_actors=2, num_cpus=0.5, actor_options=SPREAD, **kw)
    try:
        assert_same(a.reset(seed=7), b.reset(seed=7))
        rng = np.random.default_rng(1)
        for _ in range(150):
            act = rng.uniform(-1, 1, (5, 4)).astype(np.float32)
            assert_same(a.step(act), b.step(act))
        mask = np.array([True, False, False, True, False])
        assert_same(a.reset(seed=[None, 3, 4, None, 5], options={"reset_mask": mask}),
                    b.reset(seed=[None, 3, 4, None, 5], options={"reset_mask": mask}))  # fmt: skip
    finally:
        b.close()


def test_ray_vector_env_carries_the_obstacles(cluster):
    """A forest per episode, its observation, cost and clearance, and the scene-aware expert."""
    line = quadnmpc.Reference.line([0, 0, 1], [1, 0, 0], 20.0)
    kw = dict(task=line, obstacles="forest", randomize_init=True, max_episode_steps=40,
              expert_in_info=True)  # fmt: skip
    a = QuadVectorEnv(4, **kw)
    b = RayVectorEnv(4, num_actors=2, num_cpus=0.5, actor_options=SPREAD, **kw)
    try:
        assert_same(a.reset(seed=3), b.reset(seed=3))
        rng = np.random.default_rng(2)
        for _ in range(60):
            act = rng.uniform(-0.5, 0.5, (4, 4)).astype(np.float32)
            got = b.step(act)
            assert_same(a.step(act), got)
        assert np.isfinite(got[4]["clearance"]).all()
    finally:
        b.close()


def test_ray_vector_env_carries_multi_vehicle_worlds(cluster):
    """Worlds of three vehicles (neighbours, contacts, world autoresets and the separating
    expert in the info) sharded by whole worlds over two actors on two nodes."""
    kw = dict(task="figure8", randomize_init=True, max_episode_steps=40, expert_in_info=True,
              swarm={"vehicles": 3, "neighbours": 2})  # fmt: skip
    a = QuadVectorEnv(6, **kw)
    b = RayVectorEnv(6, num_actors=2, num_cpus=0.5, actor_options=SPREAD, **kw)
    try:
        assert b._core.sizes == [3, 3]
        assert_same(a.reset(seed=4), b.reset(seed=4))
        rng = np.random.default_rng(3)
        for _ in range(60):
            act = rng.uniform(-0.5, 0.5, (6, 4)).astype(np.float32)
            assert_same(a.step(act), b.step(act))
    finally:
        b.close()
    with pytest.raises(quadnmpc.InvalidParameterError):
        RayVectorEnv(6, num_actors=3, **kw)
    with pytest.raises(quadnmpc.InvalidParameterError):
        RayVectorEnv(5, num_actors=1, **kw)


def test_ray_vector_env_flies_a_new_reference_per_episode(cluster):
    """``task="track"``: each sub-env's references, drawn on the actors, are the in-process
    ones (observation, reward, reference, the expert's action), across autoresets."""
    kw = dict(task="track", randomize_init=True, max_episode_steps=30, expert_in_info=True)
    a = QuadVectorEnv(4, **kw)
    b = RayVectorEnv(4, num_actors=2, num_cpus=0.5, actor_options=SPREAD, **kw)
    try:
        assert_same(a.reset(seed=8), b.reset(seed=8))
        rng = np.random.default_rng(3)
        for _ in range(70):
            act = rng.uniform(-0.3, 0.3, (4, 4)).astype(np.float32)
            assert_same(a.step(act), b.step(act))
    finally:
        b.close()


def test_ppo_fills_the_same_rollout_buffer(cluster):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from quadnmpc.distributed import RayVecEnv
    from quadnmpc.sb3 import QuadVecEnv

    def buffer(env):
        model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=3, device="cpu")
        model.learn(total_timesteps=64 * 4 * 2)
        env.close()
        return model.rollout_buffer

    a = buffer(VecNormalize(RayVecEnv(4, num_actors=2, num_cpus=0.5, **RICH)))
    b = buffer(VecNormalize(QuadVecEnv(4, **RICH)))
    for name in ("observations", "actions", "rewards", "episode_starts", "values", "returns"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_a_bad_action_changes_no_shard(cluster):
    env = RayVectorEnv(4, num_actors=2, num_cpus=0.5, **RICH)
    try:
        env.reset(seed=0)
        before = env.states
        bad = np.zeros((4, 4), np.float32)
        bad[3, 2] = np.nan  # only the second shard's rows are bad
        with pytest.raises(quadnmpc.NonFiniteError, match="env 3"):
            env.step(bad)
        for b in (np.zeros((4, 4), np.complex64), np.zeros((3, 4)), None, [[0.0] * 4] * 5):
            with pytest.raises(quadnmpc.ShapeError):
                env.step(b)
        np.testing.assert_array_equal(env.states, before)
        np.testing.assert_array_equal(env.core.times(), np.zeros(4))
        with pytest.raises(quadnmpc.IndexOutOfRangeError):
            env.core.params(4)
    finally:
        env.close()
    with pytest.raises(quadnmpc.StateError, match="closed"):
        env.core.states()
    with pytest.raises(quadnmpc.InvalidParameterError, match="must not exceed"):
        RayVectorEnv(2, num_actors=3)


def test_a_dead_env_actor_is_a_typed_error(cluster):
    env = RayVectorEnv(4, num_actors=2, num_cpus=0.5, **RICH)
    env.reset(seed=0)
    ray.kill(env.core.actors[1])
    with pytest.raises(EnvActorError, match="died"):
        for _ in range(50):  # the kill lands asynchronously
            env.step(np.zeros((4, 4), np.float32))
            time.sleep(0.05)
    with pytest.raises(quadnmpc.StateError):
        env.step(np.zeros((4, 4), np.float32))


def test_too_few_cpus_is_a_clear_error_not_a_hang(cluster):
    cpus = ray.cluster_resources()["CPU"]
    started = time.monotonic()
    with pytest.raises(EnvActorError, match="would never start.*num_actors <= "):
        RayVectorEnv(8, num_actors=8, num_cpus=1)
    assert time.monotonic() - started < 5.0  # at once: no start_timeout waited
    assert cpus < 8
    # Waiting for an autoscaler instead: the timeout's error.
    with pytest.raises(EnvActorError, match="did not start"):
        RayVectorEnv(8, num_actors=8, num_cpus=1, start_timeout=3.0, wait_for_cpus=True)


# -- RLlib ----------------------------------------------------------------------------------


@pytest.mark.parametrize(("vectorize", "env_class"),
                         [("native", "QuadVectorEnv"), ("sync", "SyncVectorEnv")])  # fmt: skip
def test_rllib_ppo_trains_on_the_env_by_id(cluster, vectorize, env_class):
    pytest.importorskip("ray.rllib")
    from quadnmpc.distributed.rllib import ppo_config

    config = ppo_config(
        "hover",
        vectorize=vectorize,
        num_env_runners=1,
        num_envs_per_env_runner=4,
        env_config={"max_episode_steps": 50},
    )
    config = config.training(train_batch_size_per_learner=400, minibatch_size=100, num_epochs=1)
    algo = config.build_algo()
    try:
        result = algo.train()
        classes = algo.env_runner_group.foreach_env_runner(
            lambda r: (type(r.env.unwrapped).__name__, r.env.unwrapped.num_envs),
            local_env_runner=False,
        )
        assert classes == [(env_class, 4)]
        runners = result["env_runners"]
        assert runners["num_env_steps_sampled_lifetime"] >= 400
        assert 0 < runners["episode_len_mean"] <= 50
        assert np.isfinite(result["learners"]["default_policy"]["total_loss"])
    finally:
        algo.stop()


def test_rllib_config_rejects_bad_arguments():
    pytest.importorskip("ray.rllib")
    from quadnmpc.distributed.rllib import env_id, ppo_config

    assert env_id("figure8") == "quadnmpc:quadnmpc/Figure8-v1"
    with pytest.raises(quadnmpc.InvalidParameterError):
        ppo_config("circle")
    with pytest.raises(quadnmpc.InvalidParameterError):
        ppo_config("hover", vectorize="threads")
    with pytest.raises(quadnmpc.InvalidParameterError):
        ppo_config("hover", version="v2")
