"""Matplotlib rendering of the robot: frame, cables shaded by tension, payload, path, wind."""

from __future__ import annotations

import numpy as np

from cable_env.sim import layout as L
from cable_env.sim.params import PlantParams

__all__ = ["Renderer"]

WIND_ARROW_SCALE = 0.6  # m of arrow per m/s of wind


class Renderer:
    """Draws robot 0 of a batch in full and the payloads of the others as dots.

    ``mode="rgb_array"`` renders off-screen with the Agg canvas and returns an
    (H, W, 3) uint8 frame; ``mode="human"`` draws into a pyplot window.
    """

    def __init__(
        self, params: PlantParams, mode: str, size: tuple[int, int] = (640, 480), fps: int = 100
    ) -> None:
        import matplotlib as mpl

        self.mode = mode
        self.params = params
        self.fps = fps
        dpi = 100
        figsize = (size[0] / dpi, size[1] / dpi)
        if mode == "human":
            import matplotlib.pyplot as plt

            plt.ion()
            self._plt = plt
            self.fig = plt.figure(figsize=figsize, dpi=dpi)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self._plt = None
            self.fig = Figure(figsize=figsize, dpi=dpi)
            FigureCanvasAgg(self.fig)
        self.cmap = mpl.colormaps["plasma"]
        self.norm = mpl.colors.Normalize(params.tension_min, params.tension_max)
        ax = self.fig.add_subplot(projection="3d")
        self.ax = ax
        a, b, h = params.frame_length, params.frame_width, params.pulley_height
        pulleys = params.pulleys
        self.pulleys = pulleys
        for x, y, _ in pulleys:
            ax.plot([x, x], [y, y], [0, h], color="0.6", lw=1)
        top = np.vstack([pulleys, pulleys[:1]])
        ax.plot(top[:, 0], top[:, 1], top[:, 2], color="0.6", lw=1)
        ax.set_xlim(0, a)
        ax.set_ylim(0, b)
        ax.set_zlim(0, h)
        ax.set_box_aspect((a, b, h))
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        self.cables = [ax.plot([0, 0], [0, 0], [0, 0], lw=2)[0] for _ in range(4)]
        (self.reference,) = ax.plot([], [], [], "--", color="0.4", lw=0.8, label="reference")
        (self.trail,) = ax.plot([], [], [], color="tab:blue", lw=1.2, label="path")
        (self.payload,) = ax.plot([], [], [], "o", color="k", ms=6)
        (self.others,) = ax.plot([], [], [], ".", color="tab:gray", ms=3)
        self.wind_origin = np.array([1.0, b - 1.0, h])
        (self.wind,) = ax.plot([], [], [], color="tab:green", lw=2.5)
        (self.wind_head,) = ax.plot([], [], [], ">", color="tab:green", ms=6)
        self.text = ax.text2D(0.02, 0.95, "", transform=ax.transAxes, fontsize=9)
        sm = mpl.cm.ScalarMappable(norm=self.norm, cmap=self.cmap)
        self.fig.colorbar(sm, ax=ax, shrink=0.6, pad=0.1, label="tension [N]")

    def draw(
        self, out: np.ndarray, trail: np.ndarray, reference: np.ndarray | None
    ) -> np.ndarray | None:
        """Update the figure from output rows ``out`` (M, O_SIZE) of the batch."""
        o = out[0]
        q = o[L.O_Q : L.O_Q + 3]
        tensions = o[L.O_T : L.O_T + 4]
        for k, line in enumerate(self.cables):
            b = self.pulleys[k]
            line.set_data_3d([b[0], q[0]], [b[1], q[1]], [b[2], q[2]])
            line.set_color(self.cmap(self.norm(tensions[k])))
        self.payload.set_data_3d([q[0]], [q[1]], [q[2]])
        if len(out) > 1:
            rest = out[1:, L.O_Q : L.O_Q + 3]
            self.others.set_data_3d(rest[:, 0], rest[:, 1], rest[:, 2])
        if len(trail):
            self.trail.set_data_3d(trail[:, 0], trail[:, 1], trail[:, 2])
        if reference is not None:
            self.reference.set_data_3d(reference[:, 0], reference[:, 1], reference[:, 2])
        w = o[L.O_WINDV : L.O_WINDV + 3]
        tip = self.wind_origin + WIND_ARROW_SCALE * w
        self.wind.set_data_3d(*np.stack([self.wind_origin, tip], axis=1))
        self.wind_head.set_data_3d([tip[0]], [tip[1]], [tip[2]])
        self.text.set_text(
            f"t = {o[L.O_TIME]:5.2f} s   error = {1000 * o[L.O_ERROR]:6.1f} mm   "
            f"wind = {np.linalg.norm(w):4.1f} m/s"
        )
        if self.mode == "human":
            self.fig.canvas.draw_idle()
            self._plt.pause(1.0 / self.fps)
            return None
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        if self._plt is not None:
            self._plt.close(self.fig)
