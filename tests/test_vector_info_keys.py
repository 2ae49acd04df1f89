"""``info_keys=``: a vector env builds only the info keys asked for — the same values as the full
info, in process and over shared memory — and the full info stays the default."""

from __future__ import annotations

import numpy as np
import pytest

import quadnmpc as q
from quadnmpc._core import INFO_KEYS
from quadnmpc.vector import QuadVectorEnv


def _run(env, steps=40):
    out = [env.reset(seed=5)[1]]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        out.append(env.step(rng.uniform(-0.6, 0.6, (env.num_envs, 4)).astype(np.float32))[4])
    return out


def _same(a, b):
    assert sorted(a) == sorted(b)
    for k in a:
        if k == "final_info":
            _same(a[k], b[k])
        elif k == "final_obs":
            for x, y in zip(a[k], b[k], strict=True):
                assert (x is None and y is None) or np.array_equal(x, y)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_the_chosen_keys_equal_the_full_infos_entries(mode) -> None:
    keys = ("done_reason", "state", "cost_position")
    kw = dict(task="figure8", randomize_init=True, max_episode_steps=15, autoreset_mode=mode)
    full = _run(QuadVectorEnv(3, **kw))
    some = _run(QuadVectorEnv(3, info_keys=keys, **kw))
    wanted = set(keys) | {f"_{k}" for k in keys} | {"final_obs", "_final_obs", "final_info",
                                                    "_final_info"}  # fmt: skip
    for f, s in zip(full, some, strict=True):
        trimmed = {k: v for k, v in f.items() if k in wanted}
        if "final_info" in trimmed:
            trimmed["final_info"] = {k: v for k, v in f["final_info"].items() if k in wanted}
        _same(trimmed, s)
    assert any("final_info" in s for s in some) == (mode == "SameStep")


def test_no_keys_gives_an_empty_info_and_the_default_is_every_key() -> None:
    env = QuadVectorEnv(2, info_keys=(), expert_in_info=True)
    _, info = env.reset(seed=0)
    assert sorted(info) == ["_expert_action", "expert_action"]
    _, info = QuadVectorEnv(2).reset(seed=0)
    assert set(INFO_KEYS) | {f"_{k}" for k in INFO_KEYS} == set(info)


def test_unknown_keys_are_typed_errors() -> None:
    with pytest.raises(q.InvalidParameterError, match="unknown info key 'pose'"):
        QuadVectorEnv(2, info_keys=("state", "pose"))
    with pytest.raises(q.InvalidParameterError, match="sequence of keys"):
        QuadVectorEnv(2, info_keys="state")
    core = q._core.BatchEnv({}, 2)
    core.reset()
    with pytest.raises(q.InvalidParameterError, match="unknown info key `pose`"):
        core.infos(keys=["pose"])


def test_the_shared_memory_env_builds_the_same_chosen_keys() -> None:
    from quadnmpc.shm import Server, ShmVectorEnv

    kw = dict(task="spiral", randomize_init=True, max_episode_steps=20,
              info_keys=("time", "reward_alive", "done_reason"))  # fmt: skip
    with Server() as srv:
        shm = ShmVectorEnv(3, server=srv, **kw)
        for a, b in zip(_run(shm), _run(QuadVectorEnv(3, **kw)), strict=True):
            _same(a, b)
        shm.close()
