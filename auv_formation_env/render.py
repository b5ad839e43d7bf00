"""Frames of a running formation (matplotlib Agg, headless): top view, depth, funnel panel."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402

__all__ = ["Renderer"]


class Renderer:
    """Keeps a trail of one formation and draws frames ``(H, W, 3)`` uint8.

    Args:
        n_auv: number of AUVs.
        trail: number of past control steps drawn as trails.
    """

    def __init__(self, n_auv: int, trail: int = 600) -> None:
        self.n = n_auv
        self.trail = trail
        self.points: list[np.ndarray] = []
        self.leader: list[np.ndarray] = []
        self.errors: list[np.ndarray] = []
        self.times: list[float] = []
        self.fig = plt.figure(figsize=(9.6, 4.8), dpi=80)
        self.canvas = FigureCanvasAgg(self.fig)

    def clear(self) -> None:
        """Forget the trail (at reset)."""
        self.points.clear()
        self.leader.clear()
        self.errors.clear()
        self.times.clear()

    def push(self, t: float, points: np.ndarray, leader: np.ndarray, err_norm: np.ndarray) -> None:
        """Add one frame's data: ``points (N, 3)`` [m], ``leader (3,)`` [m], ``err_norm (N, 3)``
        (true error / funnel half-width on its side)."""
        self.times.append(float(t))
        self.points.append(np.array(points, dtype=float))
        self.leader.append(np.array(leader, dtype=float))
        self.errors.append(np.array(err_norm, dtype=float))
        if len(self.times) > self.trail:
            for lst in (self.times, self.points, self.leader, self.errors):
                del lst[0]

    def frame(self) -> np.ndarray:
        """The current frame ``(H, W, 3)`` uint8."""
        fig = self.fig
        fig.clf()
        ax1 = fig.add_subplot(1, 3, 1)
        ax2 = fig.add_subplot(1, 3, 2)
        ax3 = fig.add_subplot(1, 3, 3)
        if self.points:
            p = np.stack(self.points)  # (T, N, 3)
            lead = np.stack(self.leader)
            t = np.array(self.times)
            ax1.plot(lead[:, 1], lead[:, 0], "k--", lw=0.8)
            ax1.plot(lead[-1, 1], lead[-1, 0], "k*", ms=8)
            for i in range(self.n):
                col = f"C{i % 10}"
                ax1.plot(p[:, i, 1], p[:, i, 0], lw=0.8, color=col)
                ax1.plot(p[-1, i, 1], p[-1, i, 0], "o", ms=4, color=col)
                ax2.plot(t, -p[:, i, 2], lw=0.8, color=col)
            ax2.plot(t, -lead[:, 2], "k--", lw=0.8)
            e = np.abs(np.stack(self.errors)).max(axis=-1)  # (T, N)
            for i in range(self.n):
                ax3.plot(t, e[:, i], lw=0.8, color=f"C{i % 10}", label=f"AUV{i + 1}")
            ax3.axhline(1.0, color="r", ls=":")
            ax3.set_ylim(0, max(1.2, float(e.max()) * 1.1))
            ax1.set_aspect("equal", adjustable="datalim")
            fig.suptitle(f"t = {t[-1]:.1f} s", fontsize=9)
        ax1.set_title("top view (east, north) [m]", fontsize=8)
        ax2.set_title("height -z [m]", fontsize=8)
        ax3.set_title("max |e| / funnel (1 = boundary)", fontsize=8)
        for ax in (ax1, ax2, ax3):
            ax.tick_params(labelsize=7)
        fig.tight_layout()
        self.canvas.draw()
        buf = np.asarray(self.canvas.buffer_rgba())
        return buf[..., :3].copy()

    def close(self) -> None:
        """Release the figure."""
        plt.close(self.fig)
