"""The env contract through every entry: episode length and its reason, reward terms that add
up, info keys equal to SyncVectorEnv's, input layouts, bad input, threads, copies."""

import copy
import pickle
import subprocess
import sys
import threading
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import quadnmpc
from quadnmpc import InvalidParameterError, ShapeError, StateError
from quadnmpc._core import BatchEnv
from quadnmpc.envs import QuadEnv
from quadnmpc.vector import QuadVectorEnv

ID = "quadnmpc/Hover-v0"
REWARD_KEYS = ("reward_position", "reward_attitude", "reward_input", "reward_termination")
INFO_KEYS = {"time", "step", "state", "reference", "u", "cost_position", "cost_attitude",
             "cost_input", *REWARD_KEYS, "done_reason"}  # fmt: skip


@pytest.fixture(autouse=True)
def _quiet():
    # (The unbounded observation Box's warnings are filtered in pyproject.toml.)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*env.reset.*")
        yield


def _policy(k: int, n: int = 1) -> np.ndarray:
    """A deterministic, gently varying action batch."""
    j = np.arange(n * 4).reshape(n, 4)
    return (0.02 * np.sin(0.3 * k + j)).astype(np.float32)


class _Pilot:
    """The PID baseline flying hover from the info dict (``action_mode="raw"``: its input is the
    action), so episodes last until the time limit and every entry sees the same actions."""

    def __init__(self) -> None:
        self.pid = quadnmpc.Pid()
        self.ref = quadnmpc.Reference.hover([0.0, 0.0, 1.0])

    def __call__(self, time: float, step: int, state: np.ndarray) -> np.ndarray:
        if step == 0:
            self.pid.reset()
        return self.pid.control(float(time), state, self.ref).astype(np.float32)


KW = {"disturbance": "gusts", "gusts": {"max_force": 1.0}, "randomize_init": True,
      "action_mode": "raw"}  # fmt: skip


def _run_single(env, steps: int, seed: int):
    """Flat trace of an env without autoreset (resetting by hand as NEXT_STEP would)."""
    pilot = _Pilot()
    obs, info = env.reset(seed=seed)
    trace, ends, pending = [obs], [], False
    for k in range(steps):
        if pending:
            obs, info = env.reset()
            pending = False
            trace.append(obs)
            continue
        obs, r, term, trunc, info = env.step(pilot(info["time"], info["step"], info["state"]))
        trace.append(obs)
        if term or trunc:
            ends.append((k, bool(term), bool(trunc), info["done_reason"]))
            pending = True
    return np.array(trace), ends


def _run_vector(env, steps: int, seed: int):
    pilot = _Pilot()
    obs, info = env.reset(seed=seed)
    trace, ends = [obs[0]], []
    for k in range(steps):
        a = pilot(info["time"][0], info["step"][0], info["state"][0])
        obs, r, term, trunc, info = env.step(a[None])
        trace.append(obs[0])
        if term[0] or trunc[0]:
            ends.append((k, bool(term[0]), bool(trunc[0]), info["done_reason"][0]))
    return np.array(trace), ends


@pytest.mark.parametrize("limit", [50, 300, 1000, -1])
def test_episode_length_is_the_same_through_every_entry(limit):
    """gym.make (TimeLimit owns it), make_vec native and sync, QuadEnv, QuadVectorEnv and SB3's
    make_vec_env give the same episodes, truncated at the same step with "time_limit"."""
    steps = 1100 if limit in (1000, -1) else 650
    kw = KW
    ref, ref_ends = _run_single(gym.make(ID, max_episode_steps=limit, **kw), steps, 5)
    # The PID holds hover: every episode runs into the limit, and NEXT_STEP spends one step
    # on each reset.
    expected = [] if limit == -1 else list(range(limit - 1, steps, limit + 1))
    assert ref_ends == [(k, False, True, "time_limit") for k in expected]
    entries = {
        "QuadEnv": lambda: _run_single(
            QuadEnv(task="hover", max_episode_steps=limit, **kw), steps, 5),
        "make_vec": lambda: _run_vector(
            gym.make_vec(ID, num_envs=1, max_episode_steps=limit, **kw), steps, 5),
        "make_vec sync": lambda: _run_vector(
            gym.make_vec(ID, num_envs=1, vectorization_mode="sync", max_episode_steps=limit, **kw),
            steps, 5),
        "QuadVectorEnv": lambda: _run_vector(
            QuadVectorEnv(1, task="hover", max_episode_steps=limit, **kw), steps, 5),
    }  # fmt: skip
    for name, run in entries.items():
        trace, ends = run()
        assert ends == ref_ends, name
        np.testing.assert_array_equal(trace, ref, err_msg=name)


@pytest.mark.parametrize("limit", [50, -1])
def test_sb3_entries_follow_the_same_episode_length(limit):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env

    from quadnmpc.sb3 import QuadVecEnv

    steps = 120
    envs = [
        make_vec_env(ID, n_envs=2, seed=3, env_kwargs={"max_episode_steps": limit, **KW}),
        QuadVecEnv(2, task="hover", max_episode_steps=limit, **KW),
    ]
    envs[1].seed(3)
    traces = []
    for env in envs:
        env.reset()
        pilots, out = [_Pilot(), _Pilot()], []
        last = list(env.reset_infos)
        for _ in range(steps):
            pairs = zip(pilots, last, strict=True)
            a = np.stack([p(i["time"], i["step"], i["state"]) for p, i in pairs])
            obs, r, done, infos = env.step(a)
            last = [env.reset_infos[i] if done[i] else infos[i] for i in range(2)]
            out.append(
                (
                    obs.copy(),
                    r.copy(),
                    done.copy(),
                    [(i.get("TimeLimit.truncated"), i.get("done_reason")) for i in infos],
                )
            )
        traces.append(out)
    for (o1, r1, d1, i1), (o2, r2, d2, i2) in zip(*traces, strict=True):
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        assert i1 == i2
    ends = [k for k, step in enumerate(traces[1]) if step[2][0]]
    if limit == 50:
        assert ends[:2] == [49, 99]
        assert traces[1][49][3][0] == (True, "time_limit")
    else:
        assert ends == []


@pytest.mark.parametrize("limit,left", [(300, 299), (50, 49), (1000, 999), (-1, 1)])
def test_termination_penalty_counts_the_steps_left_of_the_actual_limit(limit, left):
    for env in (
        gym.make(ID, max_episode_steps=limit),
        QuadEnv(task="hover", max_episode_steps=limit),
    ):
        env.reset(seed=0, options={"state": [0, 0, 1, 1.5, 0, 0, 0, 0, 0, 0, 0, 0]})
        _, reward, term, _, info = env.step(np.zeros(4, np.float32))
        assert term and info["done_reason"] == "tilt"
        assert info["reward_termination"] == -left


def test_reward_terms_sum_to_the_reward_exactly_in_every_entry():
    env = QuadEnv(task="spiral", randomize_init=True, disturbance="wind")
    vec = QuadVectorEnv(4, task="spiral", randomize_init=True, disturbance="wind")
    _, info = env.reset(seed=1)
    vec.reset(seed=1)
    assert INFO_KEYS <= set(info)
    assert all(info[k] == 0.0 for k in REWARD_KEYS)
    seen_term = False
    for k in range(300):
        _, r, term, trunc, info = env.step(_policy(k)[0] * 20)
        terms = [info[key] for key in REWARD_KEYS]
        assert ((terms[0] + terms[1]) + terms[2]) + terms[3] == r
        assert terms[0] == -0.01 * info["cost_position"]
        assert terms[2] == -0.01 * info["cost_input"]
        seen_term |= term
        if term or trunc:
            env.reset()
        _, rv, _, _, iv = vec.step(_policy(k, 4) * 20)
        s = (iv["reward_position"] + iv["reward_attitude"]) + iv["reward_input"]
        np.testing.assert_array_equal(s + iv["reward_termination"], rv)
    assert seen_term


def _assert_infos_equal(a: dict, b: dict, path: str = "info") -> None:
    assert set(a) == set(b), f"{path}: {sorted(set(a) ^ set(b))}"
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, dict):
            _assert_infos_equal(x, y, f"{path}[{key!r}]")
            continue
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype, f"{path}[{key!r}]: {x.dtype} != {y.dtype}"
        assert x.shape == y.shape, f"{path}[{key!r}]"
        if x.dtype == object:
            assert all(
                (u is None and v is None) or np.array_equal(u, v) for u, v in zip(x, y, strict=True)
            ), f"{path}[{key!r}]"
        else:
            np.testing.assert_array_equal(x, y, err_msg=f"{path}[{key!r}]")


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_info_equals_sync_vector_env_over_single_envs(mode):
    """Every key, dtype and value, reset infos of autoreset sub-envs and final_info included."""
    kw = {"task": "figure8", "randomize_init": True, "max_episode_steps": 40,
          "disturbance": ["gusts", "step"],
          "step_disturbance": (1.0, (3.0, -2.0, 0.5))}  # fmt: skip
    n = 3
    native = QuadVectorEnv(n, autoreset_mode=mode, **kw)
    sync = SyncVectorEnv([lambda: QuadEnv(**kw) for _ in range(n)], autoreset_mode=mode)
    o1, i1 = native.reset(seed=9)
    o2, i2 = sync.reset(seed=9)
    np.testing.assert_array_equal(o1, o2)
    _assert_infos_equal(i1, i2)
    ends = 0
    for k in range(130):
        a = _policy(k, n) * (1 + k % 7)
        s1, s2 = native.step(a), sync.step(a)
        for x, y in zip(s1[:4], s2[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        _assert_infos_equal(s1[4], s2[4], f"step {k}")
        ends += int(np.sum(s1[2] | s1[3]))
    assert ends >= n * 3


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_every_action_layout_is_read_by_index(dtype):
    rows = np.array([[1, -1, 0.5, 0], [0, 0.25, -0.75, 0.125], [0.3, 0.2, 0.1, 0.0]], dtype)
    wide = np.zeros((3, 8), dtype)
    wide[:, ::2] = rows
    tall = np.zeros((6, 4), dtype)
    tall[::2] = rows
    layouts = {
        "C": rows.copy(),
        "Fortran": np.asfortranarray(rows),
        "column-strided": wide[:, ::2],
        "row-strided": tall[::2],
        "negative-stride": rows[::-1].copy()[::-1],
        "negative-columns": rows[:, ::-1].copy()[:, ::-1],
        "big-endian": rows.astype(rows.dtype.newbyteorder(">")),
        "big-endian Fortran": np.asfortranarray(rows.astype(rows.dtype.newbyteorder(">"))),
        "list": rows.tolist(),
    }
    ro = rows.copy()
    ro.flags.writeable = False
    layouts["read-only"] = ro

    def run(make, step, actions):
        env = make()
        env.reset(seed=0)
        return step(env, actions)

    def core_step(actions):
        core = BatchEnv({"task": "hover"}, 3)
        core.reset()
        core.step(actions)
        return core.inputs(), core.observations()

    expected = core_step(rows.copy())
    for name, a in layouts.items():
        for x, y in zip(core_step(a), expected, strict=True):
            np.testing.assert_array_equal(x, y, err_msg=f"BatchEnv.step {name}")
        got = run(lambda: QuadVectorEnv(3, task="hover"), lambda e, a: e.step(a)[4]["u"], a)
        np.testing.assert_array_equal(got, expected[0], err_msg=f"QuadVectorEnv {name}")
        for i in range(3):
            row = np.asarray(a, dtype=dtype)[i] if name == "list" else a[i]
            got = run(lambda: QuadEnv(task="hover"), lambda e, r: e.step(r)[4]["u"], row)
            np.testing.assert_array_equal(got, expected[0][i], err_msg=f"QuadEnv {name} row {i}")
    pytest.importorskip("stable_baselines3")
    from quadnmpc.sb3 import QuadVecEnv

    for name, a in layouts.items():
        env = QuadVecEnv(3, task="hover")
        env.reset()
        infos = env.step(a)[3]
        np.testing.assert_array_equal([i["u"] for i in infos], expected[0], err_msg=f"sb3 {name}")


def test_state_layouts_are_read_by_index():
    x = np.array([[0.1, -0.2, 1.3, 0.01, -0.02, 0.03, 0.4, -0.5, 0.6, 0.07, -0.08, 0.09]])
    for state in (x[0], np.asfortranarray(x).T[:, 0], x[0].astype(">f8"), x[0][::-1][::-1],
                  np.repeat(x, 2, axis=0)[:, 0] if False else x[0].tolist()):  # fmt: skip
        env = QuadEnv(task="hover")
        env.reset(seed=0, options={"state": state})
        np.testing.assert_array_equal(env.state, x[0])


def test_ragged_lists_and_bad_counts_are_typed_errors():
    env = QuadVectorEnv(2, task="hover")
    env.reset(seed=0)
    with pytest.raises(ShapeError):
        env.step([[0, 0, 0, 0], [0, 0, 0]])
    with pytest.raises(ShapeError):
        env.step([[0, 0, 0, 0], ["a", 0, 0, 0]])
    for bad in (float("inf"), 2**64, 2.5, "4", True, 0, -3):
        with pytest.raises(InvalidParameterError, match="num_envs"):
            QuadVectorEnv(bad)
    for bad in (2**64, 0, -2, 1.5, float("nan")):
        with pytest.raises(InvalidParameterError, match="max_episode_steps"):
            QuadEnv(max_episode_steps=bad)
    pytest.importorskip("stable_baselines3")
    from quadnmpc.sb3 import QuadVecEnv

    vec = QuadVecEnv(2)
    vec.reset()
    with pytest.raises(ShapeError):
        vec.step(None)
    with pytest.raises(StateError, match="step_async"):
        vec.step_wait()
    with pytest.raises(InvalidParameterError, match="num_envs"):
        QuadVecEnv(float("inf"))


def test_float32_overflow_terminates_with_a_named_reason_and_finite_outputs():
    env = QuadEnv(task="hover", dt=7.9, max_position_error=float("inf"), max_tilt=3.14)
    env.reset(seed=0)
    for _ in range(20):
        obs, reward, term, _, info = env.step(np.array([1, -1, 0, 0], np.float32))
        assert np.isfinite(obs).all() and np.isfinite(reward)
        if term:
            break
    assert term and info["done_reason"] == "overflow"
    with pytest.raises(InvalidParameterError, match="float32"):
        env.reset(options={"state": [1e300] + [0.0] * 11})


def test_two_threads_on_one_env_get_an_explained_state_error():
    env = QuadVectorEnv(4096, task="hover")
    env.reset(seed=0)
    a = np.zeros((4096, 4), np.float32)
    errors: list[BaseException] = []
    start = threading.Barrier(2)

    def worker():
        start.wait()
        for _ in range(200):
            try:
                env.step(a)
            except BaseException as e:  # noqa: BLE001 - collected and checked below
                errors.append(e)

    threads = [threading.Thread(target=worker) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors, "two threads stepping one 4096-env batch should collide"
    assert all(isinstance(e, StateError) and "thread" in str(e) for e in errors)
    env.step(a)  # the env still works


def test_an_allocation_the_machine_cannot_satisfy_is_a_memory_error():
    code = (
        "import resource, numpy as np\n"
        "resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))\n"
        "import quadnmpc\n"
        "from quadnmpc.vector import QuadVectorEnv\n"
        "try:\n"
        "    QuadVectorEnv(2**24)\n"
        "except MemoryError as e:\n"
        "    assert isinstance(e, quadnmpc.OutOfMemoryError), type(e)\n"
        "    print('memory error')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "memory error" in out.stdout


def _continue(env, copy_, steps: int, vector: bool) -> None:
    for k in range(steps):
        a = _policy(k, env.num_envs if vector else 1)
        a = a if vector else a[0]
        s1, s2 = env.step(a), copy_.step(a)
        for x, y in zip(s1[:4], s2[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        if not vector and (s1[2] or s1[3]):
            np.testing.assert_array_equal(env.reset()[0], copy_.reset()[0])


@pytest.mark.parametrize("clone", [pickle.loads, copy.deepcopy], ids=["pickle", "deepcopy"])
def test_copies_continue_exactly_as_the_original(clone):
    kw = {"task": "spiral", "randomize_init": True, "disturbance": ["gusts", "wind"],
          "domain_randomization": {"mass": (0.8, 1.2)}, "max_episode_steps": 60}  # fmt: skip
    for make, vector in (
        (lambda: QuadEnv(**kw), False),
        (lambda: gym.make("quadnmpc/Spiral-v0", **{k: v for k, v in kw.items() if k != "task"}),
         False),
        (lambda: QuadVectorEnv(3, **kw), True),
        (lambda: QuadVectorEnv(3, autoreset_mode=AutoresetMode.SAME_STEP, **kw), True),
    ):  # fmt: skip
        env = make()
        env.reset(seed=4)
        for k in range(37):
            a = _policy(k, 3) if vector else _policy(k)[0]
            out = env.step(a)
            if not vector and (out[2] or out[3]):
                env.reset()
        data = pickle.dumps(env) if clone is pickle.loads else env
        twin = clone(data)
        _continue(env, twin, 150, vector)
        # Unseeded resets continue the same generators.
        np.testing.assert_array_equal(env.reset()[0], twin.reset()[0])


def test_sb3_vec_env_copies_continue_exactly():
    pytest.importorskip("stable_baselines3")
    from quadnmpc.sb3 import QuadVecEnv

    env = QuadVecEnv(2, task="figure8", randomize_init=True, disturbance="gusts")
    env.seed(2)
    env.reset()
    for k in range(20):
        env.step(_policy(k, 2))
    twin = pickle.loads(pickle.dumps(env))
    assert twin.get_attr("index") == [0, 1] and twin.get_attr("time") == env.get_attr("time")
    for k in range(400):
        o1, r1, d1, _ = env.step(_policy(k, 2))
        o2, r2, d2, _ = twin.step(_policy(k, 2))
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)


def test_batch_snapshots_reject_foreign_bytes():
    with pytest.raises(InvalidParameterError, match="snapshot"):
        BatchEnv.from_bytes(b"not a snapshot")
    core = BatchEnv({"task": "hover"}, 2)
    data = core.to_bytes()
    with pytest.raises(InvalidParameterError):
        BatchEnv.from_bytes(data[: len(data) // 2])


def test_defaults_are_read_from_rust():
    from quadnmpc._core import DEFAULT_WIND_RANGE, ENV_DEFAULTS, SEED_STEP

    assert ENV_DEFAULTS["max_episode_steps"] == 300
    assert ENV_DEFAULTS["substeps"] == 4
    assert tuple(SEED_STEP[1]) == (5.0, 0.0, 0.0) and SEED_STEP[0] == 15.0
    env = QuadEnv(disturbance=["step", "wind"])
    assert env.config["disturbance"]["step"] == SEED_STEP
    assert tuple(env.config["disturbance"]["wind"]) == tuple(DEFAULT_WIND_RANGE)
    assert quadnmpc.envs.SEED_STEP == SEED_STEP
    assert QuadEnv().config == ENV_DEFAULTS | {"autoreset": "disabled"}


def test_none_means_the_default_episode_length_in_every_constructor():
    assert QuadEnv(max_episode_steps=None).config["max_episode_steps"] == 300
    assert QuadVectorEnv(2, max_episode_steps=None).config["max_episode_steps"] == 300
    assert QuadVectorEnv(2, max_episode_steps=-1).config["max_episode_steps"] is None
    assert QuadEnv(max_episode_steps=-1).config["max_episode_steps"] is None
    pytest.importorskip("stable_baselines3")
    from quadnmpc.sb3 import QuadVecEnv

    assert QuadVecEnv(2, max_episode_steps=None).config["max_episode_steps"] == 300
    assert QuadVecEnv(2, max_episode_steps=-1).config["max_episode_steps"] is None
