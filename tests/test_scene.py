"""``Scene``: clearances against an independent NumPy transcription (nearest points by clipping),
gradients against finite differences, the generators against a plain-Python transcription of
their samplers, and pickling, printing and typed errors."""

from __future__ import annotations

import copy
import math
import pickle

import numpy as np
import pytest
from support import xoshiro256pp

import quadnmpc as q

OBSTACLES = [
    {"kind": "sphere", "center": (1.0, -0.5, 1.2), "radius": 0.4},
    {"kind": "cylinder", "center": (-1.0, 0.5), "radius": 0.3},
    {"kind": "cylinder", "center": (0.5, 1.5), "radius": 0.25, "height": (0.0, 2.0)},
    {"kind": "box", "min": (2.0, 1.0, 0.0), "max": (3.0, 1.5, 2.5)},
    {"kind": "box", "min": (-3.0, -2.0, 0.5), "max": (-2.0, -1.0, 1.5), "rounding": 0.2},
]


def _distance(o: dict, p: np.ndarray) -> float:
    """Signed distance from ``p`` to obstacle ``o``: outside, the distance to the nearest point of
    the solid (found by clipping); inside, minus the distance to the nearest face."""
    kind = o["kind"]
    if kind == "sphere":
        return float(np.linalg.norm(p - np.asarray(o["center"])) - o["radius"])
    if kind == "cylinder":
        c = np.asarray(o["center"])
        lo, hi = o.get("height") or (-np.inf, np.inf)
        v = p[:2] - c
        rho = np.linalg.norm(v)
        near_xy = c + v * min(1.0, o["radius"] / rho) if rho > 0 else c
        near = np.array([*near_xy, min(max(p[2], lo), hi)])
        if rho <= o["radius"] and lo <= p[2] <= hi:
            return -min(o["radius"] - rho, p[2] - lo, hi - p[2])
        return float(np.linalg.norm(p - near))
    rho = o.get("rounding", 0.0)
    lo, hi = np.asarray(o["min"]) + rho, np.asarray(o["max"]) - rho
    near = np.clip(p, lo, hi)
    if np.all(p == near):  # inside the shrunk box
        return -min(np.min(p - lo), np.min(hi - p)) - rho
    return float(np.linalg.norm(p - near)) - rho


def _clearance(scene_obstacles, ground, radius, p) -> float:
    d = [_distance(o, p) for o in scene_obstacles]
    if ground is not None:
        d.append(p[2] - ground)
    return min(d) - radius


def test_clearance_matches_the_numpy_transcription() -> None:
    scene = q.Scene(OBSTACLES, ground=-0.5, vehicle_radius=0.3)
    rng = np.random.default_rng(0)
    pts = rng.uniform([-4, -3, -1], [4, 3, 3.5], size=(2000, 3))
    got = scene.clearance(pts)
    want = [_clearance(OBSTACLES, -0.5, 0.3, p) for p in pts]
    np.testing.assert_allclose(got, want, atol=1e-12)
    # Some points are in collision, some free: the check covers both signs.
    assert (got < 0).sum() > 20 and (got > 0).sum() > 1000
    assert scene.clearance(pts[0]) == pytest.approx(want[0], abs=1e-12)


def test_gradient_is_the_finite_difference_of_the_clearance() -> None:
    scene = q.Scene(OBSTACLES, ground=-0.5)
    rng = np.random.default_rng(1)
    pts = rng.uniform([-4, -3, -1], [4, 3, 3.5], size=(300, 3))
    pts = pts[scene.clearance(pts) > 0.05]
    g = scene.gradient(pts)
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-12)
    h = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        fd = (scene.clearance(pts + e) - scene.clearance(pts - e)) / (2 * h)
        # Where two surfaces tie the minimum is not differentiable: allow those few points.
        bad = np.abs(fd - g[:, i]) > 1e-5
        assert bad.mean() < 0.01, i


def test_nearest_culls_by_reach_and_orders_by_clearance() -> None:
    scene = q.Scene(OBSTACLES, ground=0.0)
    p = np.array([0.0, 0.0, 1.0])
    index, clearance, gradient = scene.nearest(p, k=3, reach=1.5)
    every = [_clearance([o], None, 0.3, p) for o in OBSTACLES] + [1.0 - 0.3]
    order = [i for i in np.argsort(every, kind="stable") if every[i] < 1.5][:3]
    assert index.tolist() == order
    np.testing.assert_allclose(clearance, np.array(every)[order], atol=1e-12)
    assert gradient.shape == (len(order), 3)
    assert len(scene) == len(OBSTACLES)
    none = scene.nearest(p, k=3, reach=-10.0)
    assert none[0].shape == (0,) and none[2].shape == (0, 3)


def test_scenes_pickle_compare_and_print() -> None:
    scene = q.Scene(OBSTACLES, ground=0.0, vehicle_radius=0.25)
    for back in (pickle.loads(pickle.dumps(scene)), copy.deepcopy(scene)):
        assert back == scene
        pts = np.random.default_rng(2).uniform(-3, 3, size=(50, 3))
        np.testing.assert_array_equal(back.clearance(pts), scene.clearance(pts))
    assert q.Scene.from_dict(scene.to_dict()) == scene
    assert scene != q.Scene(OBSTACLES, ground=0.0)
    assert repr(scene) == (
        "Scene(1 spheres, 2 cylinders, 2 boxes, ground z = 0 m, vehicle radius 0.25 m)"
    )
    assert scene.obstacles[2]["height"] == [0.0, 2.0]
    assert scene.obstacles[4]["rounding"] == 0.2
    both = q.Scene(OBSTACLES[:2]).merged(q.Scene(OBSTACLES[2:], ground=1.0))
    assert len(both) == 5 and both.ground == 1.0
    assert q.Scene().clearance([0, 0, 0]) == math.inf


@pytest.mark.parametrize(
    ("obstacle", "error", "field"),
    [
        ({"kind": "sphere", "center": (0, 0, 0), "radius": -1.0}, q.InvalidParameterError,
         "obstacles[1].radius"),
        ({"kind": "sphere", "center": (0, float("nan"), 0), "radius": 1.0}, q.NonFiniteError,
         "obstacles[1].center"),
        ({"kind": "cylinder", "center": (0, 0), "radius": 0.2, "height": (2.0, 1.0)},
         q.InvalidParameterError, "obstacles[1].height"),
        ({"kind": "box", "min": (0, 0, 0), "max": (1, 1, 1), "rounding": 0.7},
         q.InvalidParameterError, "obstacles[1].rounding"),
        ({"kind": "cone", "center": (0, 0, 0)}, q.InvalidParameterError, "obstacle"),
        ({"kind": "sphere", "center": (0, 0, 0), "radius": 1.0, "colour": 3},
         q.InvalidParameterError, "colour"),
    ],
)  # fmt: skip
def test_bad_obstacles_are_typed_errors_naming_the_field(obstacle, error, field) -> None:
    with pytest.raises(error, match=field.replace("[", r"\[").replace("]", r"\]")):
        q.Scene([OBSTACLES[0], obstacle])


def test_start_inside_an_obstacle_is_refused() -> None:
    scene = q.Scene(OBSTACLES)
    scene.check_free([0.0, 0.0, 1.0])
    with pytest.raises(q.InvalidParameterError, match="inside an obstacle"):
        scene.check_free([1.0, -0.5, 1.2])


def _forest(reference: q.Reference, seed: int, count=20, span=(2.0, 20.0), band=1.5,
            radius=(0.15, 0.35), gap=1.0, keep_out=1.0):  # fmt: skip
    """The forest sampler, transcribed: time, lateral offset, radius per draw; accept if clear."""
    nxt = xoshiro256pp(seed)
    unit = lambda: (nxt() >> 11) * (1.0 / (1 << 53))  # noqa: E731

    def frame(t):
        p, v = reference.position(t)[:2], reference.velocity(t)[:2]
        tangent = v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-9 else np.array([1.0, 0.0])
        return p, np.array([-tangent[1], tangent[0]])

    ends = [frame(0.0)[0], frame(span[1])[0]]
    pillars = []
    for _ in range(count * 200):
        if len(pillars) == count:
            break
        t = span[0] + (span[1] - span[0]) * unit()
        offset = band * (2.0 * unit() - 1.0)
        r = radius[0] + (radius[1] - radius[0]) * unit()
        p, n = frame(t)
        c = p + n * offset
        if all(np.linalg.norm(c - e) - r >= keep_out for e in ends) and all(
            np.linalg.norm(c - cj) - r - rj >= gap for cj, rj in pillars
        ):
            pillars.append((c, r))
    return pillars


@pytest.mark.parametrize(
    "reference",
    [q.Reference.line([0, 0, 1], [1, 0.2, 0], 20.0), q.Reference.figure8(), q.Reference.spiral()],
    ids=["line", "figure8", "spiral"],
)
def test_forest_is_its_transcribed_sampler(reference) -> None:
    for seed in (0, 5, 20261223):
        spec = {"count": 12, "span": (1.0, 12.0)} if reference.name != "samples" else {}
        want = _forest(reference, seed, **spec)
        scene = q.Scene.forest(reference, seed, **spec)
        got = scene.obstacles
        assert len(got) == len(want) > 0
        for o, (c, r) in zip(got, want, strict=True):
            assert o["kind"] == "cylinder" and o["height"] is None
            np.testing.assert_allclose(o["center"], c, atol=1e-9)
            assert o["radius"] == pytest.approx(r, abs=1e-12)
        assert scene.ground == 0.0
        q.Scene(scene.obstacles).check_free(reference.position(0.0))  # (the spiral starts at z = 0)


def test_pillars_on_the_figure8_block_the_reference() -> None:
    fig8 = q.Reference.figure8()
    scene = q.Scene.random_pillars_on(fig8, seed=4, count=2)
    assert len(scene) == 2
    t = np.linspace(0, 2 * np.pi, 4001)
    clearance = scene.clearance(fig8.position(t))
    assert clearance.min() < -0.3  # the path runs through the pillars' axes
    assert clearance[0] > 0  # and the start is free
    assert scene == q.Scene.random_pillars_on(fig8, seed=4, count=2)
    assert scene != q.Scene.random_pillars_on(fig8, seed=5, count=2)


def test_gates_leave_the_opening_free() -> None:
    line = q.Reference.line([0, 0, 1], [1, 0, 0], 10.0)
    scene = q.Scene.gates(line, [3.0, 7.0], width=1.2, height=1.6)
    assert len(scene) == 8
    assert scene.clearance([3.0, 0.0, 1.0]) == pytest.approx(0.6 - 0.3, abs=1e-12)
    assert scene.clearance([3.0, 0.65, 1.0]) < 0  # the post
    with pytest.raises(q.NonFiniteError, match="width"):
        q.Scene.gates(line, [3.0], width=float("nan"))
    with pytest.raises(q.InvalidParameterError, match="depth"):
        q.Scene.gates(line, [3.0], depth=-1.0)


def test_reference_line() -> None:
    line = q.Reference.line([0, 0, 1], [1, -0.5, 0.1], 8.0)
    np.testing.assert_allclose(line.position(3.0), [3.0, -1.5, 1.3], atol=1e-12)
    np.testing.assert_allclose(line.velocity(5.5), [1.0, -0.5, 0.1], atol=1e-9)
    np.testing.assert_allclose(line.position(100.0), [8.0, -4.0, 1.8], atol=1e-12)
    with pytest.raises(q.InvalidParameterError, match="duration"):
        q.Reference.line([0, 0, 1], [1, 0, 0], 0.0)
    with pytest.raises(q.ShapeError):
        q.Reference.line([0, 0], [1, 0, 0], 1.0)


def test_advertised_defaults_are_the_real_ones() -> None:
    """The signatures (hand-written for pyo3) name the defaults the Rust code uses."""
    import inspect

    fig8 = q.Reference.figure8()
    sig = inspect.signature(q.Scene)
    assert q.Scene().vehicle_radius == sig.parameters["vehicle_radius"].default
    pillars = q.Scene.pillars_on(fig8, [1.0])
    sig = inspect.signature(q.Scene.pillars_on)
    assert pillars.vehicle_radius == sig.parameters["vehicle_radius"].default
    assert pillars.ground == sig.parameters["ground"].default
    assert pillars.obstacles[0]["radius"] == sig.parameters["radius"].default
    sig = inspect.signature(q.Scene.random_pillars_on)
    rnd = q.Scene.random_pillars_on(fig8, 1)
    assert rnd.ground == sig.parameters["ground"].default
    assert rnd.vehicle_radius == sig.parameters["vehicle_radius"].default


def test_safety_metrics_count_collisions_and_margin_violations() -> None:
    wall = q.Scene([{"kind": "box", "min": (1.05, -5, 0), "max": (2, 5, 5)}])
    path = np.c_[np.linspace(0.0, 0.8, 9), np.zeros(9), np.ones(9)]
    m = wall.safety(path, margin=0.1)
    c = wall.clearance(path)
    assert m["samples"] == 9
    assert m["collision_samples"] == int((c < 0).sum()) == 1 and m["collided"]
    assert m["violation_samples"] == int((c < 0.1).sum()) == 2
    assert m["max_violation_depth_m"] == pytest.approx(0.1 - c.min(), abs=1e-12)
    assert m["min_clearance_m"] == pytest.approx(c.min(), abs=1e-12)
    free = wall.safety(path[:6], margin=0.1)
    assert not free["collided"] and free["violation_samples"] == 0
    assert free["max_violation_depth_m"] == 0.0
    with pytest.raises(q.InvalidParameterError, match="margin"):
        wall.safety(path, margin=-1.0)
