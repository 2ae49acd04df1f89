"""What the ``rgb_array`` renderer draws: the vehicle where and how it is, and the path it flew.

The renderer colours the path ``tab:blue`` (31, 119, 180) and nothing else in that colour but the
legend's sample line; "blue pixels" below are pixels near that colour (anti-aliasing included).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import quadnmpc  # noqa: F401  (registers the ids)
from quadnmpc.envs._render import Renderer

TAB_BLUE = np.array([31, 119, 180])


def blue_mask(image: np.ndarray) -> np.ndarray:
    """Pixels whose colour is the path's (blended with the white/grey background)."""
    px = image.astype(int)
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    return (b - r > 60) & (b - g > 25)


def make_env(**kwargs):
    return gym.make("quadnmpc/Figure8-v0", render_mode="rgb_array", **kwargs)


def render_from(state) -> np.ndarray:
    env = make_env()
    env.reset(seed=0, options={"state": state})
    image = env.render()
    env.close()
    return image


def test_image_is_rgb_uint8():
    env = make_env()
    env.reset(seed=0)
    image = env.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert image.shape[0] >= 100 and image.shape[1] >= 100
    # Not a blank canvas: dark pixels (axes, the vehicle's arms) and light ones (background).
    assert (image.sum(-1) < 150).sum() > 100 and (image.sum(-1) > 600).sum() > 10_000


@pytest.mark.parametrize(
    "other",
    [
        # Same position, the vehicle rolled and pitched: only the drawn attitude can differ.
        [0.0, 0.0, 1.0, 0.4, -0.3, 0.0] + [0.0] * 6,
        # Same attitude, another position inside the reference's box (same axis limits).
        [0.5, 0.2, 0.8] + [0.0] * 9,
    ],
    ids=["attitude", "position"],
)
def test_different_states_give_different_images(other):
    base = render_from([0.0, 0.0, 1.0] + [0.0] * 9)
    again = render_from([0.0, 0.0, 1.0] + [0.0] * 9)
    moved = render_from(other)
    np.testing.assert_array_equal(base, again)  # the image is a function of the state
    changed = np.any(base != moved, axis=-1)
    assert changed.sum() > 200, changed.sum()


def test_env_draws_the_flown_path():
    env = make_env()
    env.reset(seed=0)
    at_start = blue_mask(env.render()).sum()  # only the legend's sample line
    for _ in range(60):  # 6 s along the figure-8 under the expert (about 4 m of path)
        env.step(env.unwrapped.expert_action())
    after = blue_mask(env.render()).sum()
    env.close()
    assert after > at_start + 250, (at_start, after)  # measured: 40 -> 570


def test_renderer_draws_the_path_it_is_given():
    """Same scene with and without the path: the images differ in path-coloured pixels, along the
    path's projection."""
    t = np.linspace(0.0, 4.0, 41)
    path = np.stack([np.sin(t), np.sin(t) * np.cos(t), np.full_like(t, 1.0)], axis=1)
    ref_t = np.linspace(0.0, 9.0, 201)
    reference = np.stack([np.sin(ref_t), np.sin(ref_t) * np.cos(ref_t), np.ones_like(ref_t)], 1)
    state = np.r_[path[-1], np.zeros(9)]
    common = dict(state=state, reference=reference, ref_now=path[-1], time=4.0, title="figure8")
    with_path = Renderer().draw(path=path, **common)
    without = Renderer().draw(path=path[-1:], **common)
    new_blue = blue_mask(with_path) & ~blue_mask(without)
    assert new_blue.sum() > 250, new_blue.sum()  # measured: 510
    assert (blue_mask(without) & ~blue_mask(with_path)).sum() < 20
    # The new blue pixels spread over the path's extent (x in [-1, 1] projects across the view),
    # not a blob: they span a good part of the image width (measured: 123 of 480 columns).
    cols = np.flatnonzero(new_blue.any(axis=0))
    assert cols.max() - cols.min() > with_path.shape[1] // 8


def test_path_outside_the_view_is_not_drawn_over_the_labels():
    """mplot3d does not clip: a spiral flown from z = 0 to 25 m, viewed around its last 10 s,
    must leave no path pixels outside the projected axes box (the tick labels live there)."""
    from mpl_toolkits.mplot3d import proj3d

    t = np.linspace(0.0, 25.0, 251)
    path = np.stack([np.sin(t), np.cos(t), t], axis=1)
    ref_t = np.linspace(20.0, 30.0, 201)
    reference = np.stack([np.sin(ref_t), np.cos(ref_t), ref_t], axis=1)
    renderer = Renderer()
    image = renderer.draw(state=np.r_[path[-1], np.zeros(9)], path=path, reference=reference,
                          ref_now=path[-1], time=25.0, title="spiral")  # fmt: skip
    ax = renderer.ax
    corners = np.array(list(np.broadcast(*np.ix_(ax.get_xlim(), ax.get_ylim(), ax.get_zlim()))))
    x2, y2, _ = proj3d.proj_transform(*corners.T, ax.get_proj())
    px = ax.transData.transform(np.column_stack([x2, y2]))
    height = image.shape[0]
    left, right = px[:, 0].min() - 3, px[:, 0].max() + 3
    top, bottom = height - px[:, 1].max() - 3, height - px[:, 1].min() + 3
    legend = ax.get_legend().get_window_extent()
    rows, cols = np.nonzero(blue_mask(image))
    in_legend = (
        (cols >= legend.x0)
        & (cols <= legend.x1)
        & (height - rows >= legend.y0)
        & (height - rows <= legend.y1)
    )
    outside = ~in_legend & ((cols < left) | (cols > right) | (rows < top) | (rows > bottom))
    assert rows.size > 300  # the visible part of the path is drawn
    assert outside.sum() == 0, (outside.sum(), (left, right, top, bottom))


def test_record_video_writes_an_mp4_of_the_episode(tmp_path):
    """The `video` extra (moviepy) makes gymnasium's RecordVideo work on the rgb_array env."""
    pytest.importorskip("moviepy")
    env = gym.wrappers.RecordVideo(
        make_env(max_episode_steps=12), str(tmp_path), episode_trigger=lambda k: k == 0,
        disable_logger=True,
    )  # fmt: skip
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(env.unwrapped.expert_action())
        done = terminated or truncated
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1, list(tmp_path.iterdir())
    assert videos[0].stat().st_size > 1000


def test_human_mode_without_a_display_warns_instead_of_drawing_nowhere(monkeypatch):
    import matplotlib

    monkeypatch.setattr(matplotlib, "get_backend", lambda: "agg")
    env = gym.make("quadnmpc/Figure8-v0", render_mode="human")
    with pytest.warns(UserWarning, match="draws nowhere"):
        env.reset(seed=0)
    env.close()


def _brown(image: np.ndarray) -> np.ndarray:
    """Pixels near the obstacles' colour, ``tab:brown`` (140, 86, 75), blended with white."""
    px = image.astype(int)
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    return (r - g > 25) & (r - b > 30) & (r < 235)


@pytest.mark.parametrize(
    "obstacle",
    [
        {"kind": "sphere", "center": (0.9, 0.0, 1.0), "radius": 0.3},
        {"kind": "cylinder", "center": (0.9, 0.0), "radius": 0.2, "height": None},
        {"kind": "box", "min": (0.7, -0.2, 0.5), "max": (1.1, 0.2, 1.5)},
    ],
)
def test_the_episodes_obstacles_in_view_are_drawn(obstacle):
    def image(obstacles):
        env = gym.make("quadnmpc/Hover-v0", obstacles=quadnmpc.Scene(obstacles),
                       render_mode="rgb_array")  # fmt: skip
        env.reset(seed=0)
        out = env.render()
        env.close()
        return out

    empty = _brown(image([]))  # the same start and view, no obstacle
    drawn = _brown(image([obstacle])) & ~empty
    assert drawn.sum() > 150, drawn.sum()  # measured: sphere 499, cylinder 910, box 314
    # Out of view (50 m away), nothing is drawn.
    far = {**obstacle}
    if "max" in far:
        far["min"], far["max"] = (50.0, 50.0, 50.0), (51.0, 51.0, 51.0)
    else:
        far["center"] = (50.0, 50.0, 50.0)[: len(far["center"])]
    assert not (_brown(image([far])) & ~empty).any()
