"""Matplotlib drawing of the quadcopter, its path and the reference (``render_mode`` support)."""

from __future__ import annotations

from typing import Any

import numpy as np


def _rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """Z-Y-X rotation body -> inertial (the seed's convention)."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.array(
        [
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


#: matplotlib backends that show no window (``render_mode="human"`` warns with them).
NON_INTERACTIVE_BACKENDS = frozenset({"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"})


class Renderer:
    """A 3-D view; ``draw`` returns an RGB array (``human=False``) or updates a window."""

    def __init__(self, human: bool = False, size: tuple[int, int] = (480, 480)) -> None:
        self.human = human
        dpi = 80
        figsize = (size[0] / dpi, size[1] / dpi)
        if human:
            import matplotlib
            import matplotlib.pyplot as plt

            backend = matplotlib.get_backend().lower()
            if backend in NON_INTERACTIVE_BACKENDS or backend.startswith("module://"):
                import gymnasium as gym

                gym.logger.warn(
                    f"render_mode='human' draws nowhere: matplotlib's backend is {backend!r} "
                    "(no display). Use render_mode='rgb_array' (e.g. gymnasium's RecordVideo "
                    "with pip install 'quadnmpc[video]') or set MPLBACKEND to a GUI backend."
                )
            plt.ion()
            self.fig = plt.figure(figsize=figsize, dpi=dpi)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=figsize, dpi=dpi)
            FigureCanvasAgg(self.fig)
        self.ax: Any = self.fig.add_subplot(projection="3d")

    def draw(
        self,
        *,
        state: np.ndarray,
        path: np.ndarray,
        reference: np.ndarray,
        ref_now: np.ndarray,
        time: float,
        title: str,
        arm: float = 0.25,
        obstacles: list[dict[str, Any]] | None = None,
    ) -> np.ndarray:
        ax = self.ax
        ax.cla()
        ax.plot(reference[:, 0], reference[:, 1], reference[:, 2], "--", color="0.6", lw=1,
                label="reference")  # fmt: skip
        p = state[:3]
        # The view: the reference, the last 100 path points and the vehicle, at least 2 m wide.
        pts = np.vstack([reference, path[-100:], p[None]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, 1.0) + 0.2
        # mplot3d does not clip lines to the axes box: older path points outside the view would
        # be drawn over the tick labels, so they are left out (the line breaks there).
        inside = np.all(np.abs(path - centre) <= half, axis=1)
        shown = np.where(inside[:, None], path, np.nan)
        ax.plot(shown[:, 0], shown[:, 1], shown[:, 2], color="tab:blue", lw=1.5, label="path")
        ax.scatter(*ref_now, color="tab:red", s=15)
        for o in obstacles or []:
            _draw_obstacle(ax, o, centre, half)
        rot = _rotation(*state[3:6])
        scale = 2.0 * arm  # drawn larger than life so the attitude is visible
        for axis, colour in ((np.array([1.0, 0, 0]), "k"), (np.array([0, 1.0, 0]), "0.3")):
            a = rot @ axis * scale
            ax.plot(*np.stack([p - a, p + a]).T, color=colour, lw=2.5)
        up = rot @ np.array([0.0, 0.0, 1.0]) * scale * 0.6
        ax.plot(*np.stack([p, p + up]).T, color="tab:orange", lw=1.5)
        ax.set_xlim(centre[0] - half[0], centre[0] + half[0])
        ax.set_ylim(centre[1] - half[1], centre[1] + half[1])
        ax.set_zlim(centre[2] - half[2], centre[2] + half[2])
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.set_title(f"{title}  t = {time:5.1f} s")
        ax.legend(loc="upper left", fontsize=8)
        canvas: Any = self.fig.canvas
        canvas.draw()
        if self.human:
            import matplotlib.pyplot as plt

            plt.pause(0.001)
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        if self.human:
            import matplotlib.pyplot as plt

            plt.close(self.fig)


def _draw_obstacle(ax: Any, o: dict[str, Any], centre: np.ndarray, half: np.ndarray) -> None:
    """A wireframe of obstacle ``o`` (a ``Scene.obstacles`` mapping) clipped to the view box
    ``centre ± half``; nothing if it lies outside."""
    lo, hi = centre - half, centre + half
    kw = {"color": "tab:brown", "lw": 0.7, "alpha": 0.8}
    u = np.linspace(0.0, 2.0 * np.pi, 25)
    if o["kind"] == "sphere":
        c, r = np.asarray(o["center"], float), float(o["radius"])
        if np.any(c + r < lo) or np.any(c - r > hi):
            return
        v = np.linspace(0.0, np.pi, 13)
        x = c[0] + r * np.outer(np.cos(u), np.sin(v))
        y = c[1] + r * np.outer(np.sin(u), np.sin(v))
        z = c[2] + r * np.outer(np.ones_like(u), np.cos(v))
        ax.plot_wireframe(x, y, z, rstride=4, cstride=3, **kw)
    elif o["kind"] == "cylinder":
        (cx, cy), r = o["center"], float(o["radius"])
        if cx + r < lo[0] or cx - r > hi[0] or cy + r < lo[1] or cy - r > hi[1]:
            return
        z0, z1 = o["height"] if o.get("height") is not None else (lo[2], hi[2])
        z0, z1 = max(z0, lo[2]), min(z1, hi[2])
        if z0 >= z1:
            return
        for z in (z0, z1):
            ax.plot(cx + r * np.cos(u), cy + r * np.sin(u), np.full_like(u, z), **kw)
        for a in u[:-1:3]:
            ax.plot([cx + r * np.cos(a)] * 2, [cy + r * np.sin(a)] * 2, [z0, z1], **kw)
    elif o["kind"] == "box":
        bmin = np.maximum(np.asarray(o["min"], float), lo)
        bmax = np.minimum(np.asarray(o["max"], float), hi)
        if np.any(bmin > bmax):
            return
        corners = np.array([[bmin[0] if i & 1 == 0 else bmax[0],
                             bmin[1] if i & 2 == 0 else bmax[1],
                             bmin[2] if i & 4 == 0 else bmax[2]] for i in range(8)])  # fmt: skip
        for i in range(8):
            for bit in (1, 2, 4):
                if not i & bit:
                    ax.plot(*corners[[i, i | bit]].T, **kw)
