"""Frames of a running formation: top view, height, funnel panel.

``rgb_array`` frames come from an explicit :class:`matplotlib.figure.Figure` on its own
:class:`~matplotlib.backends.backend_agg.FigureCanvasAgg`: no pyplot, no global state, and the
process's matplotlib backend is never read or changed. ``human`` mode draws the same scene in a
pyplot window on the backend matplotlib already uses (or resolves, as any ``plt.figure()``
would); without an interactive backend and a display it warns once and draws nothing.

Both modes build their artists once and blit: axes, ticks, labels and the legend are drawn
only when a panel's limits must change (limits move in steps, with a margin: about 30 times
in a 3000-step episode of 4 AUVs); every other frame restores that background and draws the
trails (at most :data:`MAX_POINTS` samples a line), markers, links and the clock on top. The
clock line of ``rgb_array`` frames is painted with PIL (a matplotlib dependency): a matplotlib
text costs ~10 ms a frame, more than everything else together.
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

__all__ = ["Renderer", "RenderWarning", "auv_colors"]

#: frame size of ``rgb_array`` frames: 768 x 384 pixels (both multiples of 16, for video codecs)
FIGSIZE = (9.6, 4.8)
DPI = 80

MAX_POINTS = 300  # samples drawn per line (the newest always)
_warned_no_window = False


class RenderWarning(UserWarning):
    """``render_mode="human"`` cannot show a window (emitted once per process)."""


def auv_colors(n: int) -> np.ndarray:
    """One distinct RGBA colour per AUV, ``(n, 4)``: ``tab10`` up to 10 AUVs (matplotlib's
    ``C0..C9``), ``tab20`` (its 10 dark shades, then the 10 light ones) up to 20, ``turbo``
    beyond."""
    if n <= 10:
        return np.array(colormaps["tab10"].colors[:n])
    if n <= 20:
        tab20 = np.array(colormaps["tab20"].colors)
        return np.concatenate([tab20[0::2], tab20[1::2]])[:n]
    return colormaps["turbo"](np.linspace(0.05, 0.95, n))[:, :3]


def _finite_range(*arrays: np.ndarray) -> tuple[float, float] | None:
    """``(min, max)`` of the finite entries of the arrays, or ``None`` if there are none."""
    lo, hi = np.inf, -np.inf
    for a in arrays:
        a = a[np.isfinite(a)]
        if a.size:
            lo, hi = min(lo, float(a.min())), max(hi, float(a.max()))
    return None if lo > hi else (lo, hi)


def _grow(cur: tuple[float, float], lo: float, hi: float, min_span: float):
    """New limits for the data ``[lo, hi]`` (span >= ``min_span``): a margin of 0.5 span on
    the side the data left ``cur`` by (it is likely to go on that way) and 0.1 span on the
    other; 0.35 span on both sides otherwise."""
    span = max(hi - lo, min_span)
    mid = 0.5 * (lo + hi)
    lo, hi = mid - 0.5 * span, mid + 0.5 * span
    if hi > cur[1] and lo >= cur[0]:
        return (lo - 0.1 * span, hi + 0.5 * span)
    if lo < cur[0] and hi <= cur[1]:
        return (lo - 0.5 * span, hi + 0.1 * span)
    return (lo - 0.35 * span, hi + 0.35 * span)


def _sticky(cur: tuple[float, float], lo: float, hi: float, min_span: float):
    """``cur`` while the data ``[lo, hi]`` fits inside it and fills at least 40 % of it, else
    :func:`_grow`."""
    if cur[0] <= lo and hi <= cur[1] and max(hi - lo, min_span) >= 0.4 * (cur[1] - cur[0]):
        return cur
    return _grow(cur, lo, hi, min_span)


class _Trail:
    """The last ``cap`` samples in a buffer of ``2 cap`` rows, so the window is always one
    contiguous view (no copy per frame; one block copy every ``cap`` pushes)."""

    def __init__(self, n: int, cap: int) -> None:
        self.cap = cap
        self.t = np.empty(2 * cap)
        self.p = np.empty((2 * cap, n, 3))
        self.lead = np.empty((2 * cap, 3))
        self.e = np.empty((2 * cap, n))
        self.lo = self.hi = 0
        self.count = 0  # samples pushed so far

    def push(self, t: float, p: np.ndarray, lead: np.ndarray, e: np.ndarray) -> None:
        if self.hi == 2 * self.cap:
            k = self.cap - 1
            for a in (self.t, self.p, self.lead, self.e):
                a[:k] = a[self.hi - k : self.hi]
            self.lo, self.hi = 0, k
        i = self.hi
        self.t[i], self.p[i], self.lead[i], self.e[i] = t, p, lead, e
        self.hi += 1
        self.count += 1
        self.lo = max(self.lo, self.hi - self.cap)

    def __len__(self) -> int:
        return self.hi - self.lo

    def view(self, max_points: int | None = None):
        """``(t (T,), points (T, N, 3), leader (T, 3), ratio (T, N))``, oldest first. With
        ``max_points``: every k-th sample (k fixed by the sample's number, so a sample kept in
        one frame is kept in the next) and always the newest, T <= max_points + 1."""
        s = slice(self.lo, self.hi)
        t, p, lead, e = self.t[s], self.p[s], self.lead[s], self.e[s]
        n = len(t)
        if max_points is None or n <= max_points:
            return t, p, lead, e
        k = -(-n // max_points)
        first = (-(self.count - n)) % k  # view index of the first sample numbered 0 mod k
        idx = np.arange(first, n, k)
        if idx[-1] != n - 1:
            idx = np.append(idx, n - 1)
        return t[idx], p[idx], lead[idx], e[idx]


class Renderer:
    """Keeps a trail of one formation and draws it: frames ``(H, W, 3)`` uint8 (``rgb_array``,
    768 x 384 by default) or a live window (``human``).

    Panels: top view of the virtual points (east, north) [m] with trails, current positions,
    the leader's path (black, dashed; star: now) and the communication links (grey); height
    ``-z`` [m] against time [s]; ``max_k |e_k| / rho_k`` per AUV (true error over the funnel
    half-width on its side; 1 = the funnel's boundary, the red band is outside). The clock
    line shows the time and the AUV nearest to its funnel's boundary.

    Args:
        n_auv: number of AUVs ``N`` >= 1.
        trail: number of past samples (control steps) drawn, >= 2.
        edges: communication graph edges ``(receiver i in 1..N, sender j in 0..N)``, 0 = leader.
        mode: ``"rgb_array"`` (offscreen Agg canvas) or ``"human"`` (pyplot window).
        figsize: figure size [inch]; with ``dpi``, the frame size in pixels.
        dpi: dots per inch.
    """

    def __init__(
        self,
        n_auv: int,
        trail: int = 600,
        *,
        edges: Sequence[tuple[int, int]] = (),
        mode: str = "rgb_array",
        figsize: tuple[float, float] = FIGSIZE,
        dpi: float = DPI,
    ) -> None:
        if mode not in ("rgb_array", "human"):
            raise ValueError(f"Renderer mode must be 'rgb_array' or 'human', got {mode!r}")
        if not isinstance(trail, (int, np.integer)) or isinstance(trail, bool) or trail < 2:
            raise ValueError(f"trail must be an integer >= 2 (samples), got {trail!r}")
        self.mode = mode
        self.trail = int(trail)
        self.figsize, self.dpi = figsize, dpi
        self.window = False  # human mode: a window is open
        self._bg = None
        self.fig = None
        if mode == "rgb_array":
            self.fig = Figure(figsize=figsize, dpi=dpi)
            self.canvas = FigureCanvasAgg(self.fig)
        else:
            self._open_window()
        if self.fig is not None:
            self.canvas.mpl_connect("draw_event", self._on_draw)
        self._build(n_auv, edges)

    # -- data ------------------------------------------------------------------------------

    def clear(self, n_auv: int | None = None, edges: Sequence[tuple[int, int]] | None = None):
        """Forget the trail (at reset); a new ``n_auv`` or ``edges`` (a resampled formation)
        rebuilds the panels."""
        n = self.n if n_auv is None else n_auv
        edges = self.edges if edges is None else edges
        if n != self.n or tuple(map(tuple, edges)) != self.edges:
            self._build(n, edges)
        else:
            self._data = _Trail(self.n, self.trail)

    def push(self, t: float, points: np.ndarray, leader: np.ndarray, err_norm: np.ndarray) -> None:
        """Add one sample: time ``t`` [s], virtual points ``points (N, 3)`` [m] (NED), the
        leader's point ``leader (3,)`` [m], ``err_norm (N, 3)`` true error / funnel half-width
        on its side (1 = the funnel's boundary)."""
        n = self.n
        points = np.asarray(points, dtype=float)
        leader = np.asarray(leader, dtype=float)
        err_norm = np.asarray(err_norm, dtype=float)
        for name, a, shape in (
            ("points", points, (n, 3)),
            ("leader", leader, (3,)),
            ("err_norm", err_norm, (n, 3)),
        ):
            if a.shape != shape:
                raise ValueError(f"Renderer.push: {name} must have shape {shape}, got {a.shape}")
        self._data.push(float(t), points, leader, np.abs(err_norm).max(axis=1))

    # -- output ----------------------------------------------------------------------------

    def frame(self) -> np.ndarray:
        """The current frame ``(H, W, 3)`` uint8 (``rgb_array`` mode), a new array each call."""
        if self.mode != "rgb_array":
            raise RuntimeError("Renderer.frame() needs mode='rgb_array'; human mode uses show()")
        self._draw()
        buf = np.asarray(self.canvas.buffer_rgba())
        self._clock.paint(buf, self._clock_text)
        return _rgb(buf)

    def show(self) -> None:
        """Draw the current state in the window (``human`` mode); nothing without a window
        (no display, a non-interactive backend, or the window was closed)."""
        if self.mode != "human":
            raise RuntimeError("Renderer.show() needs mode='human'; rgb_array mode uses frame()")
        if not self.window:
            return
        if self._blit:
            self._draw()
            self.canvas.blit(self.fig.bbox)
        else:
            self._update()
            self._set_limits()
            self.canvas.draw()
        self.canvas.flush_events()

    def close(self) -> None:
        """Release the figure (and close the window)."""
        if self.fig is not None and self.mode == "human" and self.window:
            import matplotlib.pyplot as plt

            plt.close(self.fig)
        self.window = False
        self._bg = None

    # -- internals -------------------------------------------------------------------------

    def _open_window(self) -> None:
        """Human mode: a pyplot figure on the current backend if it is interactive."""
        reason = None
        try:
            import matplotlib
            import matplotlib.pyplot as plt

            keep = plt.gcf() if plt.get_fignums() else None
            fig = plt.figure(figsize=self.figsize)
            if type(fig.canvas).required_interactive_framework is None:
                plt.close(fig)
                reason = f"matplotlib's backend {matplotlib.get_backend()!r} is not interactive"
            else:
                if fig.canvas.manager is not None:
                    fig.canvas.manager.set_window_title("auv-formation-env")
                fig.show()
                self.fig, self.canvas, self.window = fig, fig.canvas, True
                self.canvas.mpl_connect("close_event", self._on_close)
                self.canvas.mpl_connect("resize_event", self._on_resize)
            if keep is not None:
                plt.figure(keep.number)
        except Exception as exc:  # noqa: BLE001 - any GUI failure: explain, then run headless
            reason = f"opening a window failed ({type(exc).__name__}: {exc})"
        if reason is not None:
            _warn_no_window(reason)

    def _on_close(self, event) -> None:
        self.window = False

    def _on_resize(self, event) -> None:
        """A resized window: same margins in points, same top-view centre and equal scale."""
        if getattr(self, "axes", None) is None:
            return
        ax1 = self.axes[0]
        (x0, x1), (y0, y1) = ax1.get_xlim(), ax1.get_ylim()
        w, h = max(ax1.bbox.width, 1.0), max(ax1.bbox.height, 1.0)
        scale = max((x1 - x0) / w, (y1 - y0) / h)
        self._layout()
        _equal_limits(ax1, 0.5 * (x0 + x1), 0.5 * (y0 + y1), scale)

    def _layout(self) -> None:
        """Margins: a header band for the clock and the legend (9 entries a row), then the
        panels' titles; in points, so the same at any dpi or window height."""
        fig = self.fig
        rows = -(-(min(self.n, 20) + 1) // 9)
        header = (30 + 11 * rows) * 0.9  # [pt]
        top = 1.0 - header / (fig.get_figheight() * 72.0)
        fig.subplots_adjust(left=0.05, right=0.99, bottom=0.07, top=max(top, 0.5), wspace=0.28)

    def _build(self, n: int, edges: Sequence[tuple[int, int]]) -> None:
        """Create the panels and their (animated) artists for ``n`` AUVs."""
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
            raise ValueError(f"Renderer: n_auv must be an integer >= 1, got {n!r}")
        e = np.asarray(edges, dtype=int).reshape(-1, 2)
        if e.size and (e[:, 0].min() < 1 or e[:, 0].max() > n or e[:, 1].min() < 0):
            raise ValueError(f"Renderer: edges must be (i in 1..{n}, j in 0..{n}), got {edges!r}")
        if e.size and e[:, 1].max() > n:
            raise ValueError(f"Renderer: edges must be (i in 1..{n}, j in 0..{n}), got {edges!r}")
        self.n, self.edges, self._edge_idx = int(n), tuple(map(tuple, e.tolist())), e
        self._data = _Trail(self.n, self.trail)
        self._bg = None
        if self.fig is None:  # human mode without a window: keep the data only
            return
        fig = self.fig
        fig.clear()
        ax1, ax2, ax3 = fig.subplots(1, 3)
        self.axes = (ax1, ax2, ax3)
        self._layout()
        colors = auv_colors(self.n)
        kw = dict(animated=True)
        self.a_links = LineCollection([], colors="0.65", linewidths=0.7, **kw)
        self.a_top = LineCollection([], colors=colors, linewidths=0.9, **kw)
        (self.a_lead,) = ax1.plot([], [], "k--", lw=0.8, **kw)
        self.a_now = ax1.scatter(
            np.zeros(self.n), np.zeros(self.n), s=18, c=colors, zorder=3, edgecolors="none", **kw
        )
        (self.a_lead_now,) = ax1.plot([], [], "k*", ms=8, zorder=4, **kw)
        ax1.add_collection(self.a_links, autolim=False)
        ax1.add_collection(self.a_top, autolim=False)
        self.a_height = LineCollection([], colors=colors, linewidths=0.9, **kw)
        ax2.add_collection(self.a_height, autolim=False)
        (self.a_height_lead,) = ax2.plot([], [], "k--", lw=0.8, **kw)
        self.a_ratio = LineCollection([], colors=colors, linewidths=0.9, **kw)
        ax3.add_collection(self.a_ratio, autolim=False)
        ax3.axhline(1.0, color="r", ls=":", lw=1.0)
        ax3.axhspan(1.0, 1e12, color="r", alpha=0.07, lw=0)
        self._clock_text = ""
        self._animated = (
            self.a_links,
            self.a_top,
            self.a_lead,
            self.a_now,
            self.a_lead_now,
            self.a_height,
            self.a_height_lead,
            self.a_ratio,
        )
        if self.mode == "human":  # a matplotlib Text (any canvas)
            self.a_clock = fig.text(0.005, 0.985, "", fontsize=9, va="top", **kw)
            self._animated += (self.a_clock,)
        else:  # painted into the Agg buffer: 0.5 ms instead of 10 ms per frame
            self._clock = _Clock(round(9 * self.dpi / 72), int(0.005 * fig.bbox.width), 3)
        ax1.set_title("top view: east, north [m]; grey = links", fontsize=8)
        ax2.set_title("height -z [m] over t [s]", fontsize=8)
        ax3.set_title("max |e| / funnel over t [s] (1 = boundary)", fontsize=8)
        ax1.set_aspect("equal", adjustable="datalim")
        for ax in self.axes:
            ax.tick_params(labelsize=7)
            ax.set_autoscale_on(False)
            ax.set_xlim(0.0, 1.0)
            ax.set_ylim(0.0, 1.0)
        ax3.set_ylim(0.0, 1.2)
        _equal_limits(ax1, 0.0, 0.0, 2.0 / max(min(ax1.bbox.width, ax1.bbox.height), 1.0))
        handles = [Line2D([], [], color="k", ls="--", marker="*", ms=6, lw=0.8)]
        labels = ["leader"]
        shown = range(self.n) if self.n <= 20 else (0, self.n - 1)
        handles += [Line2D([], [], color=colors[i], lw=1.5) for i in shown]
        labels += [f"AUV{i + 1}" for i in shown]
        fig.legend(
            handles,
            labels,
            loc="upper right",
            bbox_to_anchor=(0.995, 1.0),
            ncol=min(len(labels), 9),
            fontsize=6.5,
            frameon=False,
            handlelength=1.4,
            columnspacing=0.9,
            borderaxespad=0.2,
        )
        self._blit = bool(getattr(self.canvas, "supports_blit", False))
        if not self._blit:
            for a in self._animated:
                a.set_animated(False)

    def _update(self) -> None:
        """Hand the trail to the artists (at most ~300 samples a line: a 600-sample trail is
        below a pixel per sample at 768 x 384)."""
        t, p, lead, e = self._data.view(MAX_POINTS)
        if not len(t):
            return
        n = self.n
        now = p[-1]
        self.a_top.set_segments(p[:, :, 1::-1].transpose(1, 0, 2))
        self.a_lead.set_data(lead[:, 1], lead[:, 0])
        self.a_now.set_offsets(now[:, 1::-1])
        self.a_lead_now.set_data(lead[-1:, 1], lead[-1:, 0])
        if len(self._edge_idx):
            nodes = np.concatenate([lead[-1:, 1::-1], now[:, 1::-1]])
            self.a_links.set_segments(nodes[self._edge_idx])
        seg = np.empty((n, len(t), 2))
        seg[:, :, 0] = t
        seg[:, :, 1] = -p[:, :, 2].T
        self.a_height.set_segments(seg)
        self.a_height_lead.set_data(t, -lead[:, 2])
        seg = seg.copy()
        seg[:, :, 1] = e.T
        self.a_ratio.set_segments(seg)
        worst = int(np.argmax(np.where(np.isfinite(e[-1]), e[-1], np.inf)))
        self._clock_text = (
            f"t = {t[-1]:.1f} s    max |e|/funnel = {e[-1, worst]:.2f} (AUV{worst + 1})"
        )
        if self.mode == "human":
            self.a_clock.set_text(self._clock_text)

    def _set_limits(self) -> bool:
        """Move the panels' limits if the trail left them (or shrank well inside them);
        ``True`` if any changed (the background must be redrawn)."""
        t, p, lead, e = self._data.view()
        if not len(t):
            return False
        ax1, ax2, ax3 = self.axes
        changed = False
        # top view: equal scale; kept while the data fits and needs >= 40 % of the scale
        xr = _finite_range(p[:, :, 1], lead[:, 1])
        yr = _finite_range(p[:, :, 0], lead[:, 0])
        if xr is not None and yr is not None:
            cx, cy = ax1.get_xlim(), ax1.get_ylim()
            w, h = max(ax1.bbox.width, 1.0), max(ax1.bbox.height, 1.0)  # [pixel]
            need = max(max(xr[1] - xr[0], 2.0) / w, max(yr[1] - yr[0], 2.0) / h)  # [m / pixel]
            inside = cx[0] <= xr[0] and xr[1] <= cx[1] and cy[0] <= yr[0] and yr[1] <= cy[1]
            if not (inside and need >= 0.4 * max((cx[1] - cx[0]) / w, (cy[1] - cy[0]) / h)):
                bx, by = _grow(cx, *xr, min_span=2.0), _grow(cy, *yr, min_span=2.0)
                s = max((bx[1] - bx[0]) / w, (by[1] - by[0]) / h)
                _equal_limits(ax1, 0.5 * (bx[0] + bx[1]), 0.5 * (by[0] + by[1]), s)
                changed = True
        # time axes: [first, first + max(1.5 span, 10 s)] until the newest sample passes the
        # right end (a full trail then moves by half its length per redraw)
        cur = ax2.get_xlim()
        if not (cur[0] <= t[0] and t[-1] <= cur[1]):
            hi = t[0] + max(1.5 * (t[-1] - t[0]), 10.0)
            for ax in (ax2, ax3):
                ax.set_xlim(t[0], hi)
            changed = True
        zr = _finite_range(-p[:, :, 2], -lead[:, 2])
        if zr is not None:
            cur = ax2.get_ylim()
            new = _sticky(cur, zr[0], zr[1], min_span=2.0)
            if new != cur:
                ax2.set_ylim(*new)
                changed = True
        er = _finite_range(e)
        if er is not None:
            top = ax3.get_ylim()[1]
            # [0, 1.2] while inside the funnels; else room for the ratio to grow by 45 %
            want = max(1.2, 1.1 * er[1])
            if want > top or (top > 1.2 and want < 0.45 * top):
                ax3.set_ylim(0.0, max(1.2, 1.6 * er[1]))
                changed = True
        return changed

    def _draw(self) -> None:
        """Blit the current state into the canvas's buffer (full redraw if limits moved)."""
        self._update()
        if self._set_limits() or self._bg is None:
            self.canvas.draw()  # the draw_event handler stores the background, draws artists
        else:
            self.canvas.restore_region(self._bg)
            self._draw_animated()

    def _on_draw(self, event) -> None:
        """After every full draw (ours, or a window resize): keep the background, add the
        animated artists."""
        if not self._blit or self.fig is None:
            return
        self._bg = self.canvas.copy_from_bbox(self.fig.bbox)
        self._draw_animated()

    def _draw_animated(self) -> None:
        fig = self.fig
        for a in self._animated:
            fig.draw_artist(a)


def _equal_limits(ax, cx: float, cy: float, scale: float) -> None:
    """Centre ``(cx, cy)`` [m] at ``scale`` [m / pixel] on both axes (equal aspect as drawn)."""
    w, h = max(ax.bbox.width, 1.0), max(ax.bbox.height, 1.0)
    ax.set_xlim(cx - 0.5 * scale * w, cx + 0.5 * scale * w)
    ax.set_ylim(cy - 0.5 * scale * h, cy + 0.5 * scale * h)


def _rgb(buf: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` copy of an ``(H, W, 4)`` RGBA buffer (three 1-D strided copies: 4x faster
    than ``buf[..., :3].copy()``)."""
    out = np.empty(buf.shape[:2] + (3,), dtype=np.uint8)
    src, dst = buf.reshape(-1), out.reshape(-1)
    for c in range(3):
        dst[c::3] = src[c::4]
    return out


class _Clock:
    """One line of black text painted straight into an RGBA buffer with PIL (a matplotlib
    dependency) in matplotlib's own DejaVu Sans; ``size`` [pixel], top-left at ``(x, y)``."""

    def __init__(self, size: int, x: int, y: int) -> None:
        from PIL import ImageFont

        ttf = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
        self.font = ImageFont.truetype(str(ttf), size=max(int(size), 1))
        self.x, self.y = x, y

    def paint(self, buf: np.ndarray, text: str) -> None:
        """Darken ``buf (H, W, 4)`` uint8 by the text's coverage."""
        if not text:
            return
        from PIL import Image, ImageDraw

        _, _, right, bottom = self.font.getbbox(text)
        h, w = buf.shape[0] - self.y, buf.shape[1] - self.x
        right, bottom = min(right, w), min(bottom, h)
        if right <= 0 or bottom <= 0:
            return
        img = Image.new("L", (right, bottom), 0)
        ImageDraw.Draw(img).text((0, 0), text, fill=255, font=self.font)
        keep = 255 - np.asarray(img, dtype=np.uint16)[..., None]
        region = buf[self.y : self.y + bottom, self.x : self.x + right, :3]
        region[...] = (region * keep + 127) // 255


def _warn_no_window(reason: str) -> None:
    """Say once per process why human mode shows nothing and what to do instead."""
    global _warned_no_window
    if _warned_no_window:
        return
    _warned_no_window = True
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        reason += " and there is no display (DISPLAY and WAYLAND_DISPLAY are unset)"
    warnings.warn(
        f"render_mode='human' cannot show a window: {reason}. Human rendering is off: render() "
        "draws nothing and returns None. For frames use render_mode='rgb_array' (e.g. with "
        "gymnasium.wrappers.RecordVideo or examples/render_episode.py); for a window run with a "
        "display (or `xvfb-run`) and an interactive backend (e.g. MPLBACKEND=TkAgg).",
        RenderWarning,
        stacklevel=4,
    )
