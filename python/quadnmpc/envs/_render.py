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
