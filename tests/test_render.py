"""Rendering: rgb_array frames (content, blitting, limits), the backend left alone, human mode
without a display. A few frames each; frames/s are measured by
``examples/render_episode.py --benchmark``, not here."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import warnings

import matplotlib
import numpy as np
import pytest

import auv_formation_env as afe
from auv_formation_env import render
from auv_formation_env.render import Renderer, RenderWarning, auv_colors

EDGES4 = [(1, 0), (2, 1), (3, 1), (4, 2)]


def push_formation(r: Renderer, steps: int, shift=(0.0, 0.0), t0: float = 0.0) -> None:
    """A square of 4 AUVs following a leader north-east at 1 m/s, moved by ``shift`` [m]."""
    offsets = np.array([[-5.0, 5.0, 0.0], [-10.0, 0.0, 1.0], [0.0, -10.0, 1.0], [-10.0, -10.0, 2]])
    for k in range(steps):
        t = t0 + 0.1 * k
        lead = np.array([t + shift[0], 0.5 * t + shift[1], -5.0 - 0.02 * t])
        err = np.full((4, 3), 0.3) + 0.1 * np.sin(t + np.arange(4))[:, None]
        r.push(t, lead + offsets, lead, err)


def panel(frame: np.ndarray, ax) -> np.ndarray:
    """The pixels inside an axes (the frame's rows run top-down)."""
    b = ax.bbox
    h = frame.shape[0]
    return frame[int(h - b.y1) + 2 : int(h - b.y0) - 2, int(b.x0) + 2 : int(b.x1) - 2]


def has_colour(pixels: np.ndarray, rgb) -> bool:
    want = np.round(np.asarray(rgb[:3]) * 255).astype(int)
    return bool(np.any(np.all(np.abs(pixels.astype(int) - want) <= 2, axis=-1)))


def test_frames_are_uint8_and_follow_the_formation():
    r = Renderer(4, trail=25, edges=EDGES4)
    push_formation(r, 30)
    f1 = r.frame()
    assert f1.dtype == np.uint8 and f1.shape == (384, 768, 3)
    colours = auv_colors(4)
    top = panel(f1, r.axes[0])
    assert all(has_colour(top, c) for c in colours)  # every AUV's marker is in the top view
    push_formation(r, 30, shift=(3.0, -2.0), t0=3.0)  # the formation moves
    f2 = r.frame()
    assert np.any(panel(f2, r.axes[0]) != panel(f1, r.axes[0]))
    # far away (1 km; the trail forgets the old place): the limits follow, all AUVs in view
    push_formation(r, 30, shift=(1000.0, 1000.0), t0=6.0)
    f3 = r.frame()
    assert all(has_colour(panel(f3, r.axes[0]), c) for c in colours)
    x0, x1 = r.axes[0].get_xlim()
    assert x0 < 1000.0 + 0.5 * 9.0 < x1  # east of the leader at t ~ 9 s, shifted by 1 km


@pytest.mark.long
def test_blitted_frame_equals_a_full_redraw():
    r = Renderer(4, edges=EDGES4)
    push_formation(r, 50)
    r.frame()
    push_formation(r, 3, t0=5.0)  # small moves: the limits stay, the frame is blitted
    draws = []
    r.canvas.mpl_connect("draw_event", lambda ev: draws.append(1))
    fast = r.frame()
    assert not draws  # really blitted
    r._bg = None
    full = r.frame()
    assert draws
    assert np.array_equal(fast, full)
    other = Renderer(4, edges=EDGES4)  # same data and calls (limits keep history): same frame
    push_formation(other, 50)
    other.frame()
    push_formation(other, 3, t0=5.0)
    assert np.array_equal(other.frame(), full)


def test_exit_from_the_funnel_raises_the_ratio_axis():
    r = Renderer(4)
    push_formation(r, 10)
    r.frame()
    assert r.axes[2].get_ylim() == (0.0, 1.2)
    r.push(1.0, np.zeros((4, 3)), np.zeros(3), np.full((4, 3), 5.0))
    r.frame()
    assert r.axes[2].get_ylim()[1] > 5.0


def test_trail_keeps_the_last_samples_in_order():
    tr = render._Trail(2, 3)
    for k in range(10):
        tr.push(float(k), np.full((2, 3), k), np.full(3, k), np.full(2, k))
        t, p, lead, e = tr.view()
        assert list(t) == [float(i) for i in range(max(0, k - 2), k + 1)]
        assert np.all(p[:, 0, 0] == t) and np.all(lead[:, 0] == t) and np.all(e[:, 1] == t)


def test_push_checks_shapes_and_clear_resizes():
    r = Renderer(4)
    with pytest.raises(ValueError, match=r"points must have shape \(4, 3\)"):
        r.push(0.0, np.zeros((3, 3)), np.zeros(3), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="mode must be 'rgb_array' or 'human'"):
        Renderer(4, mode="window")
    with pytest.raises(ValueError, match="edges must be"):
        Renderer(2, edges=[(3, 0)])
    r.clear(2, [(1, 0), (2, 1)])  # a resampled formation of 2
    r.push(0.0, np.zeros((2, 3)), np.zeros(3), np.zeros((2, 3)))
    assert r.frame().shape == (384, 768, 3)


@pytest.mark.long
def test_env_frames_change_when_the_formation_moves():
    env = afe.parallel_env(render_mode="rgb_array", horizon=5.0)
    env.reset(seed=0)
    f0 = env.render()
    for _ in range(20):
        env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
    f1 = env.render()
    assert f0.dtype == f1.dtype == np.uint8 and f0.shape == f1.shape == (384, 768, 3)
    top = env._rendering.renderer.axes[0]
    assert np.any(panel(f0, top) != panel(f1, top))
    copy = pickle.loads(pickle.dumps(env))  # the renderer is dropped, the copy renders anew
    assert copy.render().shape == f1.shape
    env.close()


def test_rgb_array_leaves_the_backend_alone():
    old = matplotlib.get_backend()
    matplotlib.use("svg")
    try:
        env = afe.parallel_env(render_mode="rgb_array", horizon=2.0)
        env.reset(seed=0)
        env.render()
        env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
        env.render()
        env.close()
        assert matplotlib.get_backend() == "svg"
    finally:
        matplotlib.use(old)


def _python(code: str, **env_changes) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.pop("MPLBACKEND", None)
    env.update(env_changes)
    return subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )


@pytest.mark.long
def test_rgb_array_in_a_fresh_process_keeps_the_backend_and_skips_pyplot():
    # a fresh process: importing the renderer must not switch the backend either
    code = (
        "import sys, matplotlib\n"
        "matplotlib.use('pdf')\n"
        "import numpy as np\n"
        "from auv_formation_env.render import Renderer\n"
        "r = Renderer(2)\n"
        "for k in range(3):\n"
        "    r.push(0.1 * k, np.full((2, 3), k), np.zeros(3), np.zeros((2, 3)))\n"
        "    assert r.frame().shape == (384, 768, 3)\n"
        "print(matplotlib.get_backend(), 'matplotlib.pyplot' in sys.modules)\n"
    )
    out = _python(code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["pdf", "False"]


@pytest.mark.long
def test_human_without_a_display_warns_once_in_a_fresh_process():
    code = (
        "import warnings, numpy as np\n"
        "warnings.simplefilter('always')\n"
        "from auv_formation_env.render import Renderer, RenderWarning\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    for _ in range(2):\n"
        "        r = Renderer(2, mode='human')\n"
        "        r.push(0.0, np.zeros((2, 3)), np.zeros(3), np.zeros((2, 3)))\n"
        "        r.show(); r.show(); r.close()\n"
        "import matplotlib\n"
        "msgs = [str(x.message) for x in w if issubclass(x.category, RenderWarning)]\n"
        "print(len(msgs), r.window, matplotlib.get_backend())\n"
        "print(msgs[0])\n"
    )
    out = _python(code)
    assert out.returncode == 0, out.stderr
    first, msg = out.stdout.splitlines()[:2]
    assert first.split() == ["1", "False", "agg"]
    assert "no display" in msg and "rgb_array" in msg


def test_human_env_with_a_non_interactive_backend_warns_once(monkeypatch):
    monkeypatch.setattr(render, "_warned_no_window", False)
    old = matplotlib.get_backend()
    matplotlib.use("agg")
    try:
        env = afe.parallel_env(render_mode="human", horizon=2.0)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            env.reset(seed=0)
            assert env.render() is None
            while env.agents:  # the PettingZoo env renders every step in human mode
                env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
            assert env.render() is None
            env.close()
            env.reset(seed=1)
            env.render()  # a new renderer after close: still one warning per process
        ours = [w for w in caught if issubclass(w.category, RenderWarning)]
        assert len(ours) == 1
        assert "'agg' is not interactive" in str(ours[0].message)
        assert matplotlib.get_backend() == "agg"
    finally:
        matplotlib.use(old)


@pytest.mark.long
def test_resampled_formation_size_redraws_the_panels():
    from auv_formation_env.env_core import RandomizeSpec

    env = afe.parallel_env(
        render_mode="rgb_array", randomize=RandomizeSpec(n_auv=(2, 4)), horizon=20.0
    )
    sizes = set()
    for seed in range(12):
        env.reset(seed=seed)
        env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
        frame = env.render()
        assert frame.shape == (384, 768, 3)
        r = env._rendering.renderer
        assert r.n == len(env.agents)
        assert all(has_colour(panel(frame, r.axes[0]), c) for c in auv_colors(r.n))
        sizes.add(r.n)
        if sizes == {2, 4}:
            break
    assert sizes == {2, 4}
    env.close()


def test_render_episode_benchmark_prints_frames_per_second(capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parent.parent / "examples" / "render_episode.py"
    spec = importlib.util.spec_from_file_location("render_episode", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--benchmark", "3", "--n-auv", "3"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("3 AUVs, 3 frames 768x384: render ") and "step + render" in out


def test_gymnasium_envs_render_by_themselves_in_human_mode(monkeypatch):
    """Gymnasium's convention: with render_mode="human" reset and step draw the frame."""
    import gymnasium as gym

    env = gym.make("auv_formation_env/FormationSingle-v1", render_mode="human", horizon=1.0)
    calls = []
    monkeypatch.setattr(type(env.unwrapped), "render", lambda self: calls.append(1))
    env.reset(seed=0)
    env.step(np.zeros(3, dtype=np.float32))
    assert len(calls) == 2
    plain = gym.make("auv_formation_env/FormationSingle-v1", render_mode="rgb_array", horizon=1.0)
    monkeypatch.setattr(type(plain.unwrapped), "render", lambda self: calls.append(1))
    plain.reset(seed=0)
    plain.step(np.zeros(3, dtype=np.float32))
    assert len(calls) == 2  # rgb_array frames only on request
