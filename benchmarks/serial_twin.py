"""A serially compiled twin of the simulation kernel: is it bit-identical, and how fast is it?

Builds ``_kernel``'s Python function again under another qualified name (its own numba cache
entry) with the kernel's options minus ``parallel``, runs the determinism test's recipe (300
residual-mode steps, random actions, 20-40 % loss) through the parallel kernel and through the
twin for 1, 3 and 5 formations, prints both digests, then times one formation's ``core.step``
with each (3 s, twice, alternating). The measurements are in the docs' performance page::

    NUMBA_THREADING_LAYER=omp python benchmarks/serial_twin.py
"""

from __future__ import annotations

import hashlib
import time
import types

import numba as nb
import numpy as np

from auv_formation_env import core, threads
from auv_formation_env.env_core import FormationCore, RandomizeSpec


def serial_twin(dispatcher):
    """``dispatcher``'s function compiled without ``parallel`` (``prange`` runs as ``range``)."""
    py = dispatcher.py_func
    name = py.__name__ + "_serial"
    f = types.FunctionType(py.__code__, py.__globals__, name, py.__defaults__, py.__closure__)
    f.__qualname__, f.__module__ = name, py.__module__
    opts = {k: v for k, v in dispatcher.targetoptions.items() if k not in ("parallel", "nopython")}
    return nb.njit(cache=True, **opts)(f)


def main() -> int:
    kernel = core._kernel
    twin = serial_twin(kernel)
    use = {"twin": False}
    original = threads.call_kernel

    def call(dispatcher, args, batch, what):
        if use["twin"] and dispatcher is kernel:
            return twin(*args)
        return original(dispatcher, args, batch, what)

    core.call_kernel = call

    def digest(n_env: int, steps: int = 300) -> str:
        c = FormationCore(num_envs=n_env, randomize=RandomizeSpec(loss=(0.2, 0.4)), horizon=60.0)
        c.reset(seeds=list(range(11, 11 + n_env)))
        rng = np.random.default_rng(0)
        h = hashlib.sha256()
        for _ in range(steps):
            r = c.step(rng.uniform(-1, 1, (n_env, c.n_auv, 3)))
            h.update(r.obs.tobytes())
            h.update(r.reward.tobytes())
        h.update(c.sim.x.tobytes())
        return h.hexdigest()[:16]

    t0 = time.perf_counter()
    use["twin"] = True
    digest(1, steps=2)
    print(f"twin compiled or loaded in {time.perf_counter() - t0:.0f} s")
    for n_env in (1, 3, 5):
        use["twin"] = False
        a = digest(n_env)
        use["twin"] = True
        b = digest(n_env)
        print(f"{n_env} formation(s): parallel {a}  twin {b}  identical: {a == b}")
    for which in (False, True, False, True):
        use["twin"] = which
        c = FormationCore(num_envs=1, horizon=300.0)
        c.reset(seeds=[1])
        zero = np.zeros((1, c.n_auv, 3))
        t0, n = time.perf_counter(), 0
        while time.perf_counter() - t0 < 3.0 and n < 2900:
            c.step(zero)
            n += 1
        rate = n / (time.perf_counter() - t0)
        print(f"{'twin    ' if which else 'parallel'} {rate:,.0f} core steps/s (one formation)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
