"""Render an episode of the reference controller to a GIF or MP4 (needs ``imageio``; MP4 also
needs ``imageio-ffmpeg``), or measure the renderer's frames/s.

    python examples/render_episode.py --out episode.gif --horizon 60 --every 5
    python examples/render_episode.py --benchmark 600 --n-auv 16

``--benchmark K`` renders K frames, one after every control step (as
``gymnasium.wrappers.RecordVideo`` does), and prints the frames/s of ``render()`` alone and of
step + render; it writes no file.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import auv_formation_env as afe


def make_env(n_auv: int, horizon: float):
    """The ParallelEnv in ``rgb_array`` mode: the default 4-AUV scenario, or a generated wedge
    with a layered graph for other N (episodes do not end at a funnel exit)."""
    if n_auv == 4:
        return afe.parallel_env(render_mode="rgb_array", horizon=horizon)
    from auv_formation_env import scenario as scn

    sc = scn.generate(n_auv, graph="layered", horizon=horizon)
    return afe.parallel_env(render_mode="rgb_array", scenario=sc, terminate_on_exit=False)


def benchmark(env, frames: int) -> tuple[float, float]:
    """``(render frames/s, step + render frames/s)`` over ``frames`` steps (episodes restart)."""
    zero = {a: np.zeros(3, dtype=np.float32) for a in env.possible_agents}
    env.reset(seed=0)
    env.render()  # the first frame builds the figure
    t_render = t_all = 0.0
    for k in range(frames):
        t0 = time.perf_counter()
        if not env.agents:
            env.reset(seed=k)
        env.step({a: zero[a] for a in env.agents})
        t1 = time.perf_counter()
        frame = env.render()
        t2 = time.perf_counter()
        t_render += t2 - t1
        t_all += t2 - t0
    assert frame.dtype == np.uint8 and frame.ndim == 3
    return frames / t_render, frames / t_all


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("episode.gif"))
    p.add_argument("--horizon", type=float, default=60.0, help="episode length [s]")
    p.add_argument("--every", type=int, default=5, help="render every k-th control step")
    p.add_argument("--fps", type=int, default=10)
    p.add_argument("--n-auv", type=int, default=4, help="formation size (4: default scenario)")
    p.add_argument("--benchmark", type=int, default=0, metavar="K", help="time K frames")
    args = p.parse_args(argv)
    if args.every < 1 or args.fps < 1 or args.n_auv < 1 or args.benchmark < 0:
        p.error("--every, --fps and --n-auv must be >= 1, --benchmark >= 0")
    if args.benchmark:
        env = make_env(args.n_auv, max(args.horizon, 300.0))
        fps_render, fps_all = benchmark(env, args.benchmark)
        shape = env.render().shape
        env.close()
        print(
            f"{args.n_auv} AUVs, {args.benchmark} frames {shape[1]}x{shape[0]}: "
            f"render {fps_render:.1f} frames/s, step + render {fps_all:.1f} frames/s"
        )
        return 0
    try:
        import imageio.v2 as imageio
    except ImportError:  # pragma: no cover - optional dependency
        raise SystemExit("this example needs imageio: pip install imageio") from None
    env = make_env(args.n_auv, args.horizon)
    env.reset(seed=0)
    frames = [env.render()]
    k = 0
    while env.agents:
        env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
        k += 1
        if k % args.every == 0:
            frames.append(env.render())
    env.close()
    if args.out.suffix.lower() == ".mp4":
        imageio.mimsave(args.out, frames, fps=args.fps)
    else:
        imageio.mimsave(args.out, frames, duration=1.0 / args.fps, loop=0)
    print(f"wrote {args.out} ({len(frames)} frames)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
