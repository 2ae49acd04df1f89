"""The vector envs' lazy info (``lazy_info=True``, the default): the same values as the info
built in the step, whenever and however they are read, and nothing built that is not read."""

from __future__ import annotations

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest

import quadnmpc as q
from quadnmpc.vector import LazyInfo, QuadVectorEnv

KW = dict(task="figure8", randomize_init=True, max_episode_steps=7)


def _steps(env, steps=20, seed=3):
    """Every info of a seeded run (kept, unread, until the run ends)."""
    out = [env.reset(seed=seed)[1]]
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        out.append(env.step(rng.uniform(-0.8, 0.8, (env.num_envs, 4)).astype(np.float32))[4])
    return out


def _same(a, b) -> None:
    assert list(a) == list(b)
    for k in b:
        if isinstance(b[k], dict):
            _same(a[k], b[k])
        elif k == "final_obs":
            for x, y in zip(a[k], b[k], strict=True):
                assert (x is None and y is None) or np.array_equal(x, y)
        else:
            assert type(a[k]) is type(b[k]) and a[k].dtype == b[k].dtype, k
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
@pytest.mark.parametrize("keys", [None, ("state", "done_reason", "reward_alive")])
def test_read_after_the_run_it_equals_the_info_built_in_each_step(mode, keys) -> None:
    lazy = _steps(QuadVectorEnv(4, autoreset_mode=mode, info_keys=keys, **KW))
    eager = _steps(QuadVectorEnv(4, autoreset_mode=mode, info_keys=keys, lazy_info=False, **KW))
    assert all(isinstance(i, LazyInfo) for i in lazy)
    assert all(type(i) is dict for i in eager)
    for a, b in zip(lazy, eager, strict=True):
        _same(a, b)
    if mode == "SameStep":
        finals = [i["final_info"] for i in lazy if "final_info" in i]
        assert finals and all(isinstance(f, LazyInfo) for f in finals)
        # the terminal info covers the ended rows only: the others are zero, masked out
        f = finals[0]
        ended = f["_done_reason"]
        assert ended.any() and not ended.all()
        assert all(r is None for r in f["done_reason"][~ended])
        assert all(isinstance(r, str) for r in f["done_reason"][ended])
        assert (f["state"][~ended] == 0).all() and (f["state"][ended] != 0).any(axis=1).all()


def test_a_key_is_built_on_first_read_only_and_then_kept() -> None:
    env = QuadVectorEnv(3, **KW)
    env.reset(seed=0)
    info = env.step(np.zeros((3, 4), np.float32))[4]
    raw = dict.__getitem__  # the dict's storage, past the lazy lookup
    assert not isinstance(raw(info, "state"), np.ndarray)
    assert not isinstance(raw(info, "_state"), np.ndarray)
    state = info["state"]
    assert raw(info, "state") is state and info["state"] is state
    assert not isinstance(raw(info, "reference"), np.ndarray)
    np.testing.assert_array_equal(state, env.states)


def test_every_way_of_reading_gives_the_built_values() -> None:
    env = QuadVectorEnv(3, **KW)
    eager = QuadVectorEnv(3, lazy_info=False, **KW)
    readers = {
        "items": lambda i: dict(i.items()),
        "values": lambda i: dict(zip(i.keys(), i.values(), strict=True)),
        "unpack": lambda i: {**i},
        "dict": dict,
        "update": lambda i: (lambda d: (d.update(i), d)[1])({}),
        "copy": lambda i: i.copy(),
        "copy.copy": copy.copy,
        "deepcopy": copy.deepcopy,
        "pickle": lambda i: pickle.loads(pickle.dumps(i)),
        "or": lambda i: i | {},
        "ror": lambda i: {} | i,
        "get": lambda i: {k: i.get(k) for k in i},
        "setdefault": lambda i: {k: i.setdefault(k, None) for k in list(i)},
    }
    a = np.full((3, 4), 0.2, np.float32)
    for name, read in readers.items():
        env.reset(seed=1)
        eager.reset(seed=1)
        got = read(env.step(a)[4])
        assert type(got) is dict, name
        _same(got, eager.step(a)[4])


def test_the_dict_operations_behave_as_on_a_plain_dict() -> None:
    env = QuadVectorEnv(2, **KW)
    env.reset(seed=2)
    info = env.step(np.zeros((2, 4), np.float32))[4]
    twin = info.copy()
    assert isinstance(info, dict) and len(info) == len(twin) and list(info) == list(twin)
    assert "state" in info and "pose" not in info and info.get("pose", 7) == 7
    assert repr(info) == repr(twin) and "<pending>" not in repr(info)
    np.testing.assert_array_equal(info.pop("time"), twin["time"])
    assert "time" not in info and len(info) == len(twin) - 1
    info["episode"] = 1
    assert info["episode"] == 1 and list(info)[-1] == "episode"
    del info["state"]
    assert "state" not in info
    key, value = info.popitem()
    assert key == "episode" and value == 1
    with pytest.raises(KeyError):
        info["pose"]
    assert info != {} and not (info == {})
    # == and != compare the built values (one env, one key: numpy's == gives one bool)
    kw = dict(KW, info_keys=("done_reason",))
    lazy, eager = QuadVectorEnv(1, **kw), QuadVectorEnv(1, lazy_info=False, **kw)
    a = np.zeros((1, 4), np.float32)
    lazy.reset(seed=4)
    eager.reset(seed=4)
    same = lazy.step(a)[4]
    want = eager.step(a)[4]
    assert same == want and want == same and not (same != want)
    assert lazy.step(a)[4] != {**want, "_done_reason": np.array([False])}


def test_gymnasium_vector_wrappers_take_it() -> None:
    from gymnasium.wrappers.vector import DictInfoToList, RecordEpisodeStatistics

    lazy = RecordEpisodeStatistics(QuadVectorEnv(3, **KW))
    eager = RecordEpisodeStatistics(QuadVectorEnv(3, lazy_info=False, **KW))
    for a, b in zip(_steps(lazy, 12), _steps(eager, 12), strict=True):
        assert list(a) == list(b)
        if "episode" in b:
            for k in ("r", "l"):
                np.testing.assert_array_equal(a["episode"][k], b["episode"][k])
    lists = DictInfoToList(QuadVectorEnv(2, **KW))
    _, infos = lists.reset(seed=0)
    assert len(infos) == 2 and infos[1]["state"].shape == (12,)


def test_make_vec_is_lazy_and_the_snapshot_checks_its_keys() -> None:
    env = gym.make_vec("quadnmpc/Figure8-v1", num_envs=2)
    _, info = env.reset(seed=0)
    assert isinstance(info, LazyInfo) and env.unwrapped.lazy_info
    core = q._core.BatchEnv({}, 2)
    core.reset()
    snap = core.info_snapshot(keys=["u"])
    assert snap.keys == ("u",) and snap.num_envs == 2
    with pytest.raises(q.InvalidParameterError, match="not held"):
        snap.value("state")
    with pytest.raises(q.InvalidParameterError, match="unknown info key `pose`"):
        snap.value("pose")
    np.testing.assert_array_equal(snap.mask(), [True, True])
    np.testing.assert_array_equal(snap.value("u"), core.infos()["u"])


def test_over_shared_memory_it_is_lazy_and_equal() -> None:
    from quadnmpc.shm import Server, ShmVectorEnv

    with Server() as srv:
        shm = ShmVectorEnv(3, server=srv, autoreset_mode="SameStep", **KW)
        got = _steps(shm, 12)
        shm.close()
    want = _steps(QuadVectorEnv(3, autoreset_mode="SameStep", lazy_info=False, **KW), 12)
    assert isinstance(got[-1], LazyInfo)
    for a, b in zip(got, want, strict=True):
        _same(a, b)
