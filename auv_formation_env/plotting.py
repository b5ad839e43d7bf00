"""Figures of a run, the equivalents of the paper's Figures 6-12 (matplotlib).

Each figure is a private :class:`matplotlib.figure.Figure` on an Agg canvas: pyplot is not
used, so the process's matplotlib backend (and the user's own figures) are left alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .atomic import save_figure
from .runner import RunResult
from .virtual_point import point

__all__ = [
    "plot_trajectories",
    "plot_prediction_errors",
    "plot_inputs",
    "plot_formation_errors",
    "plot_all",
]

_AX = ("x", "y", "z")


def new_figure(figsize: tuple[float, float]) -> Figure:
    """A figure on its own Agg canvas (no pyplot, no global state)."""
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


_CH = ("T1 [N]", "T4 [N m]", "T5 [N m]")


def _leader_points(result: RunResult, scenario) -> np.ndarray:
    return np.array([scenario.leader(t)[0] for t in result.records.t])


def plot_trajectories(result: RunResult, scenario, path: Path, title: str = "") -> Path:
    """3-D and top views of the virtual points and the leader (Figure 6 / 11)."""
    rec = result.records
    ell = np.array([v.ell for v in scenario.vehicles])
    y = point(rec.state[0, :, :, :5], ell[None, :])  # (T, N, 3)
    lead = _leader_points(result, scenario)
    fig = new_figure((12, 5.5))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    ax3.plot(lead[:, 0], lead[:, 1], -lead[:, 2], "k--", lw=1, label="leader")
    ax2.plot(lead[:, 0], lead[:, 1], "k--", lw=1, label="leader")
    for i in range(y.shape[1]):
        ax3.plot(y[:, i, 0], y[:, i, 1], -y[:, i, 2], lw=1.2, label=f"AUV{i + 1}")
        ax2.plot(y[:, i, 0], y[:, i, 1], lw=1.2, label=f"AUV{i + 1}")
    # formation snapshots
    for r in np.linspace(0, y.shape[0] - 1, 6).astype(int):
        ax2.plot(y[r, :, 0], y[r, :, 1], "o", color="0.4", ms=3)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("height -z [m]")
    ax2.set_xlabel("x (north) [m]")
    ax2.set_ylabel("y (east) [m]")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.legend(fontsize=8)
    fig.suptitle(title or "Trajectories of the virtual points")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    return path


def plot_prediction_errors(result: RunResult, path: Path, kind: str = "position") -> Path:
    """Position (Figure 7) or velocity (Figure 8) prediction errors per link."""
    rec = result.records
    cols = slice(0, 3) if kind == "position" else slice(5, 8)
    names = ("x", "y", "z") if kind == "position" else ("u", "v", "w")
    unit = "m" if kind == "position" else "m/s"
    fig = new_figure((10, 7.5))
    axes = fig.subplots(3, 1, sharex=True)
    for c, ax in enumerate(axes):
        for lk, name in enumerate(result.links):
            ax.plot(rec.t, rec.pred_error[0, :, lk, cols][:, c], lw=1, label=f"{name}")
        ax.set_ylabel(f"{names[c]} error [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=4, title="receiver<-sender")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{kind.capitalize()} prediction error (estimate - truth)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    return path


def plot_inputs(result: RunResult, scenario, path: Path) -> Path:
    """Applied inputs with their limits (Figure 9)."""
    rec = result.records
    fig = new_figure((10, 7.5))
    axes = fig.subplots(3, 1, sharex=True)
    for c, ax in enumerate(axes):
        for i in range(rec.applied.shape[2]):
            ax.plot(rec.t, rec.applied[0, :, i, c], lw=1, label=f"AUV{i + 1}")
        lim = scenario.actuators[0].u_max[c]
        ax.axhline(lim, color="r", ls=":", lw=1)
        ax.axhline(-lim, color="r", ls=":", lw=1)
        ax.set_ylabel(_CH[c])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=4)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Applied control inputs (dotted: limits)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    return path


def plot_formation_errors(result: RunResult, path: Path, title: str = "") -> Path:
    """True formation errors inside the funnel, one panel per AUV (Figure 10 / 12)."""
    rec = result.records
    n = rec.error.shape[2]
    fig = new_figure((13, 2.4 * n + 1))
    axes = fig.subplots(n, 3, sharex=True, squeeze=False)
    for i in range(n):
        for c in range(3):
            ax = axes[i, c]
            ax.plot(rec.t, rec.error[0, :, i, c], lw=1.2, label="true error")
            ax.plot(rec.t, rec.seen[0, :, i, c], lw=0.8, ls="--", label="error seen")
            ax.plot(rec.t, rec.upper[0, :, i, c], "r:", lw=1)
            ax.plot(rec.t, -rec.lower[0, :, i, c], "r:", lw=1, label="funnel")
            ax.set_ylabel(f"AUV{i + 1} {_AX[c]}_e [m]")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    for c in range(3):
        axes[-1, c].set_xlabel("t [s]")
    fig.suptitle(title or "Formation errors (true) and the prescribed funnel")
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    return path


def plot_all(result: RunResult, scenario, out: Path, prefix: str = "") -> list[Path]:
    """All figures of one run into ``out`` with file names ``{prefix}...png``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [
        plot_trajectories(result, scenario, out / f"{prefix}trajectories.png"),
        plot_formation_errors(result, out / f"{prefix}formation_errors.png"),
        plot_inputs(result, scenario, out / f"{prefix}inputs.png"),
    ]
    if result.links:
        files.append(plot_prediction_errors(result, out / f"{prefix}prediction_position.png"))
        files.append(
            plot_prediction_errors(result, out / f"{prefix}prediction_velocity.png", "velocity")
        )
    return files
