"""The shared-memory server and its clients: the same episodes as in process, zero-copy views
that stay valid, labels equal to the in-process batch solve, typed errors, rollout streams."""

from __future__ import annotations

import gc

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from support import assert_same

import quadnmpc as q
from quadnmpc import _core
from quadnmpc.shm import (
    DEFAULT_SERVER,
    ExpertClient,
    RolloutStream,
    Server,
    ShmVectorEnv,
    server_name,
)
from quadnmpc.vector import QuadVectorEnv


@pytest.fixture(scope="module")
def srv():
    with Server() as s:
        yield s


#: Env arguments with every source of randomness on: random starts, gusts, domain randomisation.
RICH = dict(
    task="figure8",
    randomize_init=True,
    max_episode_steps=60,
    disturbance=["wind", "gusts"],
    domain_randomization={"mass": [1.6, 2.4]},
)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("expert_in_info", [False, True])
def test_shm_vector_env_equals_quad_vector_env_for_1000_steps(srv, mode, expert_in_info):
    kw = dict(RICH, autoreset_mode=mode, expert_in_info=expert_in_info, expert="pid")
    shm = ShmVectorEnv(5, server=srv, **kw)
    ref = QuadVectorEnv(5, **kw)
    assert shm.metadata["autoreset_mode"] == mode
    assert shm.single_observation_space == ref.single_observation_space
    assert shm.action_space == ref.action_space
    assert_same(shm.reset(seed=11), ref.reset(seed=11))
    rng = np.random.default_rng(0)
    ends = 0
    for k in range(1000):
        a = rng.uniform(-0.3, 0.3, (5, 4)).astype(np.float32)
        if k % 2:
            shm.send(a)
            got = shm.recv()
        else:
            got = shm.step(a)
        want = ref.step(a)
        assert_same(got, want, f"step {k}")
        ends += int((want[2] | want[3]).sum())
    assert ends > 20, "the run should cross many autoresets"
    assert_same(shm.expert_actions("tuned"), ref.expert_actions("tuned"))
    shm.close()
    ref.close()


def test_reset_mask_and_states_as_in_process(srv):
    kw = dict(task="spiral", randomize_init=True, autoreset_mode=AutoresetMode.DISABLED)
    shm, ref = ShmVectorEnv(3, server=srv, **kw), QuadVectorEnv(3, **kw)
    assert_same(shm.reset(seed=[1, 2, 3]), ref.reset(seed=[1, 2, 3]))
    a = np.full((3, 4), 0.1, np.float32)
    for _ in range(5):
        assert_same(shm.step(a), ref.step(a))
    mask = np.array([True, False, True])
    assert_same(
        shm.reset(seed=7, options={"reset_mask": mask}),
        ref.reset(seed=7, options={"reset_mask": mask}),
    )
    np.testing.assert_array_equal(shm.states, ref.states)
    shm.core.set_state(1, np.arange(12) * 0.01)
    ref.core.set_state(1, np.arange(12) * 0.01)
    np.testing.assert_array_equal(shm.core.observations(), ref.core.observations())
    assert shm.core.params(0) == ref.core.params(0)
    assert shm.core.phase(2) == ref.core.phase(2)
    np.testing.assert_array_equal(shm.core.disturbance_forces(), ref.core.disturbance_forces())
    assert shm.config == ref.config


def test_step_arrays_are_read_only_views_that_outlive_later_steps(srv):
    env = ShmVectorEnv(4, server=srv, task="figure8")
    obs, _ = env.reset(seed=0)
    assert not obs.flags.owndata and not obs.flags.writeable
    assert isinstance(obs.base, _core.ShmReply)
    kept = obs.copy()
    a = np.full((4, 4), 0.2, np.float32)
    obs1, rew1, term1, trunc1, _ = env.step(a)
    for x in (obs1, rew1, term1, trunc1):
        assert not x.flags.owndata and isinstance(x.base, _core.ShmReply)
    assert obs1.base is rew1.base
    kept1 = obs1.copy()
    for _ in range(3):  # SB3 reads the previous observation after the next step
        env.step(a)
    np.testing.assert_array_equal(obs, kept)
    np.testing.assert_array_equal(obs1, kept1)
    with pytest.raises(ValueError):
        obs1[0, 0] = 1.0
    assert obs1.base.nbytes > obs1.nbytes


def test_copy_true_returns_private_arrays(srv):
    env = ShmVectorEnv(2, server=srv, copy=True)
    obs, _ = env.reset(seed=0)
    o, r, t, tr, _ = env.step(np.zeros((2, 4), np.float32))
    for x in (obs, o, r, t, tr):
        assert x.flags.owndata and x.flags.writeable


def test_holding_too_many_responses_is_a_typed_error_and_recovers(srv):
    env = ShmVectorEnv(2, server=srv)
    env.reset(seed=0)
    a = np.zeros((2, 4), np.float32)
    held = []
    with pytest.raises(q.ServerLimitError, match="copy"):
        for _ in range(3 * _core.SHM_MAX_LIVE):
            held.append(env.step(a)[0])
    assert len(held) >= _core.SHM_MAX_LIVE - 3
    held.clear()
    gc.collect()
    env.step(a)  # the responses are back: stepping works again


def test_views_caught_in_reference_cycles_do_not_exhaust_the_slots(srv):
    """Cyclic garbage holding views (SB3's callbacks keep frames alive, for one) is collected
    when the slots run out, instead of failing."""
    env = ShmVectorEnv(2, server=srv)
    env.reset(seed=0)
    a = np.zeros((2, 4), np.float32)
    gc.disable()
    try:
        for _ in range(3 * _core.SHM_MAX_LIVE):
            cycle = [env.step(a)[0]]
            cycle.append(cycle)
            del cycle
    finally:
        gc.enable()


def test_bad_actions_raise_before_anything_moves(srv):
    shm, ref = ShmVectorEnv(2, server=srv), QuadVectorEnv(2)
    assert_same(shm.reset(seed=5), ref.reset(seed=5))
    bad = np.zeros((2, 4), np.float32)
    bad[1, 2] = np.nan
    with pytest.raises(q.NonFiniteError):
        shm.step(bad)
    with pytest.raises(q.ShapeError):
        shm.step(np.zeros((3, 4), np.float32))
    with pytest.raises(q.ShapeError):
        shm.step(None)
    a = np.full((2, 4), 0.1, np.float32)
    assert_same(shm.step(a), ref.step(a))


def test_send_recv_order_is_checked(srv):
    env = ShmVectorEnv(2, server=srv)
    with pytest.raises(q.StateError):
        env.step(np.zeros((2, 4), np.float32))  # before reset
    env.reset(seed=0)
    with pytest.raises(q.StateError):
        env.recv()
    env.send(np.zeros((2, 4), np.float32))
    with pytest.raises(q.StateError):
        env.send(np.zeros((2, 4), np.float32))
    env.recv()
    env.close()
    with pytest.raises(q.StateError):
        env.core.observations()


def test_limits_are_typed_server_errors():
    with Server(max_envs_per_session=16, max_total_envs=24) as s:
        with pytest.raises(q.ServerLimitError, match="max_envs_per_session"):
            ShmVectorEnv(17, server=s)
        a = ShmVectorEnv(16, server=s)
        with pytest.raises(q.ServerLimitError, match="max_total_envs"):
            ShmVectorEnv(9, server=s)
        a.close()
        ShmVectorEnv(9, server=s)  # the closed session's envs are free again


def test_the_server_poll_is_passed_on_and_a_bad_one_refused():
    assert Server("poll-test", spin_us=7).command()[-2:] == ["--spin-us", "7"]
    assert "--spin-us" not in Server("poll-test").command()
    with pytest.raises(q.ServerError, match="spin_us"):
        Server(spin_us=10**6, startup_timeout=20.0).start()


def test_no_server_is_a_server_error_at_once():
    with pytest.raises(q.ServerError, match="no quadnmpc server"):
        ShmVectorEnv(1, server="nobody-serves-this-name")
    assert issubclass(q.ServerError, ConnectionError)
    with pytest.raises(q.InvalidParameterError):
        server_name(3)
    assert server_name(None) == DEFAULT_SERVER


@pytest.mark.parametrize("preset", ["paper", "tuned"])
def test_labels_equal_the_in_process_batch_solve(srv, preset):
    rng = np.random.default_rng(1)
    states = np.zeros((24, 12))
    states[:, :3] = rng.normal(0, 0.3, (24, 3)) + [0, 0, 1]
    states[:, 6:9] = rng.normal(0, 0.2, (24, 3))
    times = rng.uniform(0, 10, 24)
    got = ExpertClient(srv).label(states, times, task="figure8", preset=preset)
    want = q.Nmpc(preset).solve_batch(states, times, "figure8")
    np.testing.assert_array_equal(got.u, want.u)
    assert got.status == want.status
    np.testing.assert_array_equal(got.fallback, want.fallback)
    np.testing.assert_array_equal(got.cost, want.cost)
    np.testing.assert_array_equal(got.iterations, want.iterations)
    assert len(got) == 24


def test_labels_with_reference_windows_rti_and_settings(srv):
    states = np.zeros((3, 12))
    states[:, 2] = 1.0
    windows = np.zeros((3, 18, 3))
    windows[:, :, 2] = 1.0
    windows[1, :, 0] = 0.5
    ex = ExpertClient(srv)
    got = ex.label(states, 0.0, reference=windows, preset="tuned", mode="rti")
    want = q.Nmpc("tuned", mode="rti").solve_batch(states, 0.0, windows)
    np.testing.assert_array_equal(got.u, want.u)
    # The default preset is the tuned one (as for every expert the API implies).
    got = ex.label(states, 0.0, task="spiral", max_sqp_iterations=2)
    want = q.Nmpc("tuned", max_sqp_iterations=2).solve_batch(states, 0.0, "spiral")
    assert not np.array_equal(
        want.u, q.Nmpc("paper", max_sqp_iterations=2).solve_batch(states, 0.0, "spiral").u
    )
    np.testing.assert_array_equal(got.u, want.u)
    with pytest.raises(q.InvalidReferenceError):
        ex.label(states, 0.0, task="loop")
    with pytest.raises(q.ShapeError):
        ex.label(states[:, :5], 0.0)
    with pytest.raises(q.NonFiniteError):
        ex.label(np.full((2, 12), np.nan), 0.0)
    assert ex.server_info()["pid"] == srv.pid


def test_malformed_requests_get_errors_and_the_server_keeps_serving(srv):
    env = ShmVectorEnv(2, server=srv)
    env.reset(seed=0)
    hdr = np.zeros(8, np.uint64)
    head = hdr.view(np.uint8).copy()
    head[:4] = np.frombuffer(b"QNMP", np.uint8)

    def request(version=1, op=5, session=0, body=b"", body_len=None):
        h = head.copy()
        h[4:6] = np.frombuffer(np.uint16(version).tobytes(), np.uint8)
        h[6:8] = np.frombuffer(np.uint16(op).tobytes(), np.uint8)
        h[16:24] = np.frombuffer(np.uint64(session).tobytes(), np.uint8)
        n = len(body) if body_len is None else body_len
        h[56:64] = np.frombuffer(np.uint64(n).tobytes(), np.uint8)
        return _core._shm_request(srv.name, h.tobytes() + body)

    cases = {
        "short": (_core._shm_request(srv.name, b"QNMP"), "shorter than its header"),
        "version": (request(version=9), "protocol version 9"),
        "op": (request(op=99), "unknown op 99"),
        "session": (request(session=12345, body=bytes(32)), "no session 12345"),
        "body_len": (request(body=bytes(8), body_len=99), "body_len 99"),
        "magic": (_core._shm_request(srv.name, bytes(64)), "bad magic"),
    }
    for name, ((status, message), expected) in cases.items():
        assert status != 0, name
        assert expected in message.decode(), (name, message)
    rng = np.random.default_rng(2)
    for size in (0, 1, 63, 64, 65, 200, 5000):
        for _ in range(3):
            blob = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
            status, _ = _core._shm_request(srv.name, blob)
            assert status != 0
            tail = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
            status, _ = request(op=int(rng.integers(0, 13)), body=tail,
                                body_len=int(rng.integers(0, 2)) * len(tail))  # fmt: skip
    env.step(np.zeros((2, 4), np.float32))  # the server and the session are fine


def test_rollout_stream_transitions_are_consistent(srv):
    with RolloutStream(
        3, server=srv, expert="pid", chunk_steps=25, noise=0.1, seed=4, max_chunks=4,
        max_episode_steps=30, randomize_init=True,
    ) as stream:  # fmt: skip
        chunks = list(stream)
    assert [c["chunk"] for c in chunks] == [0, 1, 2, 3]
    assert stream._core.finished
    c = chunks[1]
    assert c["obs"].shape == (25, 3, c["obs"].shape[2]) and not c["obs"].flags.owndata
    assert c["action"].shape == c["expert_action"].shape == (25, 3, 4)
    noise = c["action"] - c["expert_action"]
    assert 0.03 < noise.std() < 0.3  # the DART noise is there
    assert np.all(np.abs(c["action"]) <= 1.0)
    obs = np.concatenate([x["obs"] for x in chunks])
    nxt = np.concatenate([x["next_obs"] for x in chunks])
    done = np.concatenate([x["terminated"] | x["truncated"] for x in chunks])
    ep = np.concatenate([x["episode"] for x in chunks])
    assert done.sum() >= 3 and np.array_equal(ep[1:] - ep[:-1], done[:-1].astype(np.uint32))
    cont = ~done[:-1]
    np.testing.assert_array_equal(nxt[:-1][cont], obs[1:][cont])


def test_rollout_stream_without_noise_is_the_expert_closed_loop(srv):
    """Noise 0: the applied action is the expert's, and the rows are what an in-process env
    flown by the same expert gives (seed i for env i)."""
    kw = dict(task="figure8", max_episode_steps=40)
    arr = RolloutStream(2, server=srv, expert="pid", chunk_steps=10, max_chunks=3, **kw).to_arrays()
    np.testing.assert_array_equal(arr["action"], arr["expert_action"])
    core = _core.BatchEnv(__import__("quadnmpc.envs._config", fromlist=["x"]).build_config(
        autoreset="same_step", **kw), 2)  # fmt: skip
    core.seed_env(0, 0)
    core.seed_env(1, 1)
    core.reset()
    for t in range(30):
        np.testing.assert_array_equal(arr["obs"][t], core.observations())
        np.testing.assert_array_equal(arr["state"][t], core.states())
        np.testing.assert_array_equal(arr["time"][t], core.times())
        a = core.expert_actions("pid")
        np.testing.assert_array_equal(arr["expert_action"][t], a)
        _, r, term, trunc = core.step(a)
        np.testing.assert_array_equal(arr["reward"][t], r)
        np.testing.assert_array_equal(arr["terminated"][t], term)
        np.testing.assert_array_equal(arr["truncated"][t], trunc)


def test_a_second_reader_attaches_to_a_running_stream(srv):
    import threading

    owner = RolloutStream(2, server=srv, expert="pid", chunk_steps=5, max_chunks=60)
    first = next(owner)["chunk"]
    reader = RolloutStream.attach(owner.stream, server=srv)
    owned: list[int] = []
    drain = threading.Thread(target=lambda: owned.extend(c["chunk"] for c in owner))
    drain.start()  # the owner keeps reading: the stream never waits for it
    seen = [next(reader)["chunk"] for _ in range(3)]
    reader.close()
    drain.join(30)
    assert seen[0] > first and seen == list(range(seen[0], seen[0] + 3))
    assert owned == list(range(1, 60)), "the owner got every chunk, in order, once"
    owner.close()
    with pytest.raises(q.ServerError):
        RolloutStream.attach(987654, server=srv)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_the_server_carries_multi_vehicle_worlds(srv, mode):
    # Two worlds of four vehicles with neighbour observations: the same episodes (contacts,
    # world autoresets) and the same separating expert over shared memory as in process.
    kw = dict(RICH, autoreset_mode=mode, swarm={"vehicles": 4, "neighbours": 3})
    shm, ref = ShmVectorEnv(8, server=srv, **kw), QuadVectorEnv(8, **kw)
    assert shm.single_observation_space == ref.single_observation_space
    assert_same(shm.reset(seed=5), ref.reset(seed=5))
    rng = np.random.default_rng(2)
    ends = 0
    for k in range(300):
        a = rng.uniform(-0.4, 0.4, (8, 4)).astype(np.float32)
        got, want = shm.step(a), ref.step(a)
        assert_same(got, want, f"step {k}")
        ends += int((want[2] | want[3]).sum())
    assert ends >= 8, "the run should cross world autoresets"
    assert_same(shm.expert_actions("tuned"), ref.expert_actions("tuned"))
    shm.close()
    ref.close()
