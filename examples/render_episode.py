"""Render an episode of the reference controller to a GIF or MP4 (needs ``imageio``; MP4 also
needs ``imageio-ffmpeg``).

    python examples/render_episode.py --out episode.gif --horizon 60 --every 5
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import auv_formation_env as afe


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("episode.gif"))
    p.add_argument("--horizon", type=float, default=60.0, help="episode length [s]")
    p.add_argument("--every", type=int, default=5, help="render every k-th control step")
    p.add_argument("--fps", type=int, default=10)
    args = p.parse_args(argv)
    try:
        import imageio.v2 as imageio
    except ImportError:  # pragma: no cover - optional dependency
        raise SystemExit("this example needs imageio: pip install imageio") from None
    env = afe.parallel_env(render_mode="rgb_array", horizon=args.horizon)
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
