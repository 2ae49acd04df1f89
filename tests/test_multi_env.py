"""Several vehicles per world: the PettingZoo env against PettingZoo's own API and seed tests,
one vehicle equal to ``QuadEnv`` bit for bit, the parameter-shared vector form equal to the
PettingZoo worlds, collisions through the public API, typed errors."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pettingzoo")
from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

from quadnmpc._core import InvalidParameterError  # noqa: E402
from quadnmpc.envs import V1_KWARGS, QuadEnv, observation_names  # noqa: E402
from quadnmpc.envs.multi import MultiQuadEnv  # noqa: E402
from quadnmpc.vector import QuadVectorEnv  # noqa: E402


@pytest.mark.parametrize(
    "kwargs",
    [
        {"vehicles": 4, "task": "figure8"},
        {"vehicles": 8, "layout": "swap", "task": "hover", "randomize_init": True},
        {"vehicles": 8, "layout": "swap", "task": "hover", "neighbour_range": 1.0},
        {"vehicles": 3, "end": "vehicle", **V1_KWARGS},
        {"vehicles": 1, "task": "spiral"},
    ],
)
def test_pettingzoo_api_and_seed_tests_pass(kwargs):
    parallel_api_test(MultiQuadEnv(**kwargs), num_cycles=300)
    parallel_seed_test(lambda: MultiQuadEnv(**kwargs))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"task": "figure8", **V1_KWARGS},
        {"task": "hover", "randomize_init": True, "measurement_noise": 0.01},
        {"task": "figure8", "randomize_init": True, "disturbance": "gusts"},
    ],
)
def test_one_vehicle_is_quad_env_bit_for_bit(kwargs):
    multi = MultiQuadEnv(1, **kwargs)
    single = QuadEnv(**kwargs)
    rng = np.random.default_rng(0)
    for episode in range(3):
        obs_m, info_m = multi.reset(seed=10 + episode)
        obs_s, info_s = single.reset(seed=10 + episode)
        np.testing.assert_array_equal(obs_m["quad_0"], obs_s)
        np.testing.assert_array_equal(info_m["quad_0"]["state"], info_s["state"])
        for _ in range(400):
            a = rng.uniform(-1, 1, 4).astype(np.float32)
            obs_m, r_m, te_m, tr_m, info_m = multi.step({"quad_0": a})
            obs_s, r_s, te_s, tr_s, info_s = single.step(a)
            np.testing.assert_array_equal(obs_m["quad_0"], obs_s)
            assert (r_m["quad_0"], te_m["quad_0"], tr_m["quad_0"]) == (r_s, te_s, tr_s)
            np.testing.assert_array_equal(info_m["quad_0"]["state"], info_s["state"])
            assert info_m["quad_0"]["done_reason"] == info_s["done_reason"]
            if te_s or tr_s:
                assert multi.agents == []
                break


def test_the_vector_form_is_the_pettingzoo_worlds_side_by_side():
    m, worlds, seed = 4, 3, 7
    kwargs = {
        "task": "figure8",
        "randomize_init": True,
        "init_noise": {"position": 0.1, "velocity": 0.1, "attitude": 0.01, "rates": 0.01},
        "max_episode_steps": 60,
    }
    swarm = {"vehicles": m, "neighbours": 3}
    vec = QuadVectorEnv(worlds * m, swarm=swarm, autoreset_mode="SameStep", **kwargs)
    pz = [MultiQuadEnv(m, neighbours=3, **kwargs) for _ in range(worlds)]
    obs_v, _ = vec.reset(seed=seed)
    obs_p = [env.reset(seed=seed + w * m)[0] for w, env in enumerate(pz)]
    rng = np.random.default_rng(1)
    for step in range(60):
        for w in range(worlds):
            rows = np.stack([obs_p[w][f"quad_{i}"] for i in range(m)])
            np.testing.assert_array_equal(obs_v[w * m : (w + 1) * m], rows, err_msg=f"{step}")
        a = rng.uniform(-0.05, 0.05, (worlds * m, 4)).astype(np.float32)
        obs_v, r_v, te_v, tr_v, _ = vec.step(a)
        if te_v.any() or tr_v.any():
            break
        for w, env in enumerate(pz):
            acts = {f"quad_{i}": a[w * m + i] for i in range(m)}
            obs_p[w], r_p, *_ = env.step(acts)
            np.testing.assert_array_equal(r_v[w * m : (w + 1) * m], list(r_p.values()))
    assert step > 10


def test_overlapping_places_collide_and_end_the_world():
    env = MultiQuadEnv(
        3, task="hover", layout={"formation": {"offsets": [[0, 0, 0], [0.4, 0, 0], [3, 0, 0]]}}
    )
    _, infos = env.reset(seed=0)
    assert infos["quad_0"]["clearance"] == pytest.approx(0.4 - 0.6)
    _, _, term, trunc, infos = env.step({a: np.zeros(4) for a in env.agents})
    assert term == {"quad_0": True, "quad_1": True, "quad_2": False}
    assert trunc["quad_2"] and infos["quad_2"]["done_reason"] == "partner"
    assert infos["quad_0"]["done_reason"] == "collision" and infos["quad_0"]["cost"] == 1.0
    assert infos["quad_2"]["cost"] == 0.0
    assert env.agents == []


def test_with_vehicle_scope_the_others_fly_on():
    env = MultiQuadEnv(
        3,
        task="hover",
        end="vehicle",
        layout={"formation": {"offsets": [[0, 0, 0], [0.4, 0, 0], [3, 0, 0]]}},
    )
    env.reset(seed=0)
    env.step({a: np.zeros(4) for a in env.agents})
    assert env.agents == ["quad_2"]
    obs, rewards, *_ = env.step({"quad_2": np.zeros(4)})
    assert list(obs) == ["quad_2"]
    with pytest.raises(InvalidParameterError):
        env.step({"quad_0": np.zeros(4)})


def test_without_collision_termination_contacts_only_cost():
    env = MultiQuadEnv(
        2,
        task="hover",
        terminate_on_collision=False,
        layout={"formation": {"offsets": [[0, 0, 0], [0.4, 0, 0]]}},
    )
    env.reset(seed=0)
    _, _, term, _, infos = env.step({a: np.zeros(4) for a in env.agents})
    assert not any(term.values()) and infos["quad_1"]["cost"] == 1.0


def test_observation_names_cover_the_neighbour_block():
    env = MultiQuadEnv(5, neighbours=2)
    names = observation_names(5, neighbours=2)
    assert len(names) == env.observation_space("quad_0").shape[0]
    assert names[27:34] == ["nb1_dx", "nb1_dy", "nb1_dz", "nb1_dvx", "nb1_dvy", "nb1_dvz",
                            "nb1_present"]  # fmt: skip


@pytest.mark.parametrize(
    "kwargs",
    [
        {"vehicles": 0},
        {"vehicles": 65},
        {"vehicles": 2, "end": "everyone"},
        {"vehicles": 2, "layout": "circle"},
        {"vehicles": 2, "neighbours": 2},
        {"vehicles": 1, "layout": "swap"},
        {"vehicles": 2, "layout": {"formation": {"offsets": [[0, 0, 0]]}}},
        {"vehicles": 2, "task": "track"},
        {"vehicles": 2, "radius": -1.0},
        {"vehicles": 2, "neighbour_range": 0.0},
        {"vehicles": 2, "neighbour_range": float("inf")},
        {"vehicles": 2, "neighbour_range": "near"},
        {"vehicles": 2, "swarm": {"vehicles": 2}},
    ],
)
def test_bad_settings_are_typed_errors(kwargs):
    with pytest.raises(InvalidParameterError):
        MultiQuadEnv(**kwargs)


def test_a_sensing_range_hides_the_far_neighbours_and_pickles():
    import pickle

    # The default ring of 4: neighbours 1 m apart, the opposite vehicle 1.41 m away.
    kwargs = {"task": "hover", "neighbours": 3}
    near, every = MultiQuadEnv(4, neighbour_range=1.2, **kwargs), MultiQuadEnv(4, **kwargs)
    assert near.config["swarm"]["neighbour_range"] == 1.2
    names = observation_names(5, neighbours=3)
    present = [names.index(f"nb{i}_present") for i in (1, 2, 3)]
    for env in (near, every, pickle.loads(pickle.dumps(near))):
        obs, _ = env.reset(seed=0)
        flags = [obs["quad_0"][i] for i in present]
        assert flags == ([1.0, 1.0, 0.0] if env is not every else [1.0, 1.0, 1.0])
        dist = np.linalg.norm(obs["quad_0"][names.index("nb1_dx"):][:3])
        assert dist == pytest.approx(1.0, abs=1e-6)


def test_the_vector_form_needs_whole_worlds():
    with pytest.raises(InvalidParameterError):
        QuadVectorEnv(6, swarm={"vehicles": 4})
    vec = QuadVectorEnv(8, swarm={"vehicles": 4})
    vec.reset(seed=0)
    before = vec._core.states().copy()
    with pytest.raises(InvalidParameterError):
        vec.reset(options={"reset_mask": [True] + [False] * 7})
    np.testing.assert_array_equal(vec._core.states(), before)


def test_shifted_references_translate_and_pickle():
    import pickle

    from quadnmpc._core import Reference

    base = Reference.figure8()
    r = base.shifted([0.0, 0.5, 0.2])
    t = np.linspace(0, 7, 30)
    np.testing.assert_allclose(r.position(t) - base.position(t), np.tile([0, 0.5, 0.2], (30, 1)))
    np.testing.assert_array_equal(r.velocity(t), base.velocity(t))
    assert r.name == "offset" and pickle.loads(pickle.dumps(r)) == r
    assert base.shifted([0, 0, 0]) == base
    assert Reference.hover([0, 0, 1]).shifted([1, 0, 0]) == Reference.hover([1, 0, 1])
    # Each vehicle's episode reference is its place in the layout.
    env = MultiQuadEnv(2, layout={"formation": {"offsets": [[0, 0, 0], [0, 1, 0]]}})
    env.reset(seed=0)
    assert env._core.episode_reference(1) == base.shifted([0, 1, 0])


@pytest.mark.parametrize(
    "layout", [{"swap": {"radius": "big"}}, {"swap": 3}, {"formation": {"offsets": [[0, "a", 0]]}}]
)
def test_bad_layout_values_are_typed_errors(layout):
    with pytest.raises(InvalidParameterError):
        MultiQuadEnv(2, layout=layout)


def test_the_nmpc_expert_swaps_four_vehicles_without_contact():
    env = MultiQuadEnv(4, layout={"swap": {"duration": 6.0}}, task="hover")
    env.reset(seed=0)
    core = env._core
    closest = np.inf
    for _ in range(110):
        actions = core.expert_actions("tuned")
        _, _, term, trunc, infos = env.step(dict(zip(env.agents, actions, strict=True)))
        assert not any(term.values()) and all(i["cost"] == 0.0 for i in infos.values())
        x = core.states()[:, :3]
        d = np.linalg.norm(x[:, None] - x[None], axis=-1) + np.eye(4) * 1e9
        closest = min(closest, d.min())
    assert closest >= 0.6
    err = np.linalg.norm(core.states()[:, :3] - core.reference_states()[:, :3], axis=1)
    assert err.max() < 0.05
    times = core.expert_solve_times("tuned")
    assert times.shape == (4,) and np.all(np.isfinite(times)) and np.all(times > 0)
    core.expert_actions("pid")
    assert np.all(np.isnan(core.expert_solve_times("pid")))


def test_nmpc_moving_planes_hold_the_plan_on_their_side():
    import quadnmpc as q
    from quadnmpc._core import ShapeError

    nmpc = q.Nmpc("tuned", scene=q.Scene())
    n = nmpc.horizon
    points = np.tile([0.5, 0.0, 1.0], (1, n, 1))
    normals = np.tile([-1.0, 0.0, 0.0], (1, n, 1))
    x0 = np.r_[0.0, 0.0, 1.0, np.zeros(9)]
    target = q.Reference.hover([2.0, 0.0, 1.0])
    free = nmpc.solve(x0, 0.0, target)
    assert free.x_pred[-1][0] > 0.5
    nmpc.reset()
    nmpc.set_moving_planes(points, normals)
    held = nmpc.solve(x0, 0.0, target)
    assert np.max(held.x_pred[1:, 0]) < 0.5 - 0.1 + 1e-3
    with pytest.raises(ShapeError):
        nmpc.set_moving_planes(points[:, :5], normals[:, :5])
    with pytest.raises(InvalidParameterError):
        nmpc.set_moving_planes(points, np.zeros_like(normals))
    with pytest.raises(InvalidParameterError):
        q.Nmpc("tuned").set_moving_planes(points, normals)
    nmpc.set_moving_planes(np.zeros((0, 3)), np.zeros((0, 3)))
    nmpc.reset()
    assert nmpc.solve(x0, 0.0, target).x_pred[-1][0] > 0.5


def test_the_module_convention_and_the_aec_form_pass_pettingzoo_api_test():
    from pettingzoo.test import api_test

    from quadnmpc.envs import multi

    assert isinstance(multi.parallel_env(vehicles=2), MultiQuadEnv)
    api_test(multi.env(vehicles=3, task="hover"), num_cycles=200)
