"""The thread policy (threads.py): no threading layer, one compiled body on any number of
threads, thread counts per batch, fork safety, thread safety, the compile announcement."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import threading

import numba
import numpy as np
import pytest

import auv_formation_env as afe
from auv_formation_env import kernel, threads
from auv_formation_env.core import Simulation
from auv_formation_env.env_core import FormationCore, RandomizeSpec
from auv_formation_env.scenario import builtin


def _run(code: str, **env: str) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    full.update(env)
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=full
    )


def _recipe_digest(n_env: int, steps: int = 120) -> str:
    """The determinism recipe: random residuals, 20-40 % loss, acoustic-rate delays."""
    c = FormationCore(num_envs=n_env, randomize=RandomizeSpec(loss=(0.2, 0.4)), horizon=60.0)
    c.reset(seeds=list(range(11, 11 + n_env)))
    rng = np.random.default_rng(0)
    h = hashlib.sha256()
    for _ in range(steps):
        r = c.step(rng.uniform(-1, 1, (n_env, c.n_auv, 3)))
        h.update(r.obs.tobytes())
        h.update(r.reward.tobytes())
    h.update(c.sim.x.tobytes())
    return h.hexdigest()


@pytest.mark.long
@pytest.mark.parametrize("n_env", [1, 3, 64])
def test_one_thread_and_split_batches_give_identical_bytes(n_env, monkeypatch):
    """The same compiled body on the calling thread alone and split over worker threads (every
    batch split, however small): identical bytes."""
    monkeypatch.setattr(threads, "PARALLEL_FROM", 1)
    try:
        threads.set_num_threads(1)
        serial = _recipe_digest(n_env)
    finally:
        threads.set_num_threads(None)
    split = _recipe_digest(n_env)
    assert serial == split
    if n_env == 1:  # nothing to split: the same recipe on a worker thread instead
        out = []
        t = threading.Thread(target=lambda: out.append(_recipe_digest(1)))
        t.start()
        t.join()
        assert out == [serial]


@pytest.mark.long
def test_no_threading_layer_is_ever_started():
    """Structural: stepping one formation and a batch split over every thread never launches
    numba's threading layer (no parallel region exists), and one formation never hands off to a
    worker thread."""
    code = (
        "import numpy as np, auv_formation_env as afe\n"
        "from auv_formation_env import threads\n"
        "from auv_formation_env.core import Simulation\n"
        "from auv_formation_env.scenario import builtin\n"
        "from numba.np.ufunc import parallel\n"
        "handed = []\n"
        "real = threads._workers.get\n"
        "threads._workers.get = lambda n: handed.append(n) or real(n)\n"
        "env = afe.parallel_env(scenario='paper')\n"
        "env.reset(seed=0)\n"
        "for _ in range(3):\n"
        "    env.step({a: np.zeros(3, np.float32) for a in env.agents})\n"
        "single = list(handed)\n"
        "Simulation(builtin('paper'), batch=64).advance(5)\n"
        "print(single, len(handed) > 0 or threads.get_num_threads() == 1,\n"
        "      getattr(parallel, '_is_initialized', False))\n"
    )
    r = _run(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["[]", "True", "False"], r.stdout


@pytest.mark.long
@pytest.mark.parametrize("layer", ["", "omp"])
def test_fork_after_a_large_batch(layer):
    """A process that stepped a large batch on every thread forks; the child steps an env and
    a split batch (its own worker threads) and exits 0, whatever NUMBA_THREADING_LAYER says
    (GNU OpenMP aborted such a child when the kernel was a parallel region)."""
    code = (
        "import os, numpy as np, auv_formation_env as afe\n"
        "from auv_formation_env.core import Simulation\n"
        "from auv_formation_env.scenario import builtin\n"
        "Simulation(builtin('paper'), batch=64).advance(20)\n"
        "pid = os.fork()\n"
        "if pid == 0:\n"
        "    env = afe.parallel_env(scenario='paper')\n"
        "    env.reset(seed=1)\n"
        "    env.step({a: np.zeros(3, np.float32) for a in env.agents})\n"
        "    Simulation(builtin('paper'), batch=16).advance(5)\n"
        "    os._exit(0)\n"
        "_, st = os.waitpid(pid, 0)\n"
        "print(os.waitstatus_to_exitcode(st))\n"
    )
    r = _run(code, **({"NUMBA_THREADING_LAYER": layer} if layer else {}))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "0", r.stderr


def test_threads_for_policy():
    limit = numba.config.NUMBA_NUM_THREADS
    for b in range(1, threads.PARALLEL_FROM):
        assert threads.threads_for(b) == 1
    assert threads.threads_for(10_000) == limit
    try:
        threads.set_num_threads(1)
        assert threads.threads_for(10_000) == 1
        assert threads.get_num_threads() == 1
    finally:
        threads.set_num_threads(None)
    assert threads.get_num_threads() == limit


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", 10**6])
def test_set_num_threads_refuses(bad):
    with pytest.raises(ValueError, match="num_threads must be an integer from 1"):
        threads.set_num_threads(bad)


def test_threads_of_a_split_batch_take_every_formation_once():
    """The driver's shared counter hands each formation to exactly one of the threads that call
    it at once: every formation of the batch advances exactly the steps asked for."""
    for n_b in (4, 7, 64):
        sim = Simulation(builtin("paper"), batch=n_b)
        sim.advance(7)
        assert np.all(sim.step_index == 7)
        assert threads.threads_for(n_b) == min(threads.get_num_threads(), n_b)


def test_concurrent_python_threads_are_safe():
    """Two Python threads stepping their own split batches at once give the results of a
    serial run."""
    sc = builtin("paper")
    b = max(threads.PARALLEL_FROM, 4)
    ref = Simulation(sc, batch=b)
    ref.advance(200)
    sims = [Simulation(sc, batch=b) for _ in range(2)]
    errors = []

    def work(s):
        try:
            for _ in range(20):
                s.advance(10)
        except Exception as exc:  # noqa: BLE001 - collected and asserted below
            errors.append(exc)

    ts = [threading.Thread(target=work, args=(s,)) for s in sims]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert not errors
    for s in sims:
        np.testing.assert_array_equal(s.state, ref.state)


def test_compile_announcement(capsys):
    """Nothing is printed when the kernel is already compiled or cached; a dispatcher with no
    code and no cache entry gets the one line."""
    sim = Simulation(builtin("paper"))
    sim.advance(1)
    capsys.readouterr()
    sim.advance(1)
    Simulation(builtin("paper"))
    assert capsys.readouterr().err == ""

    @numba.njit(cache=False)
    def fresh(x):
        return x + 1.0

    threads.announce_compile(fresh, (1.0,), "test")
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "compiling the test kernel" in err
    threads.announce_done("test")
    assert "test kernel compiled in" in capsys.readouterr().err
    # the body is compiled: no line
    threads.announce_compile(kernel.step_formation, (np.uint64(0), ()), "simulation")
    assert capsys.readouterr().err == ""


def test_use_fast_layer_is_a_no_op():
    """Kept for compatibility: nothing to switch, the layer is left as the user set it."""
    code = (
        "import auv_formation_env, numba\n"
        "from auv_formation_env import threads\n"
        "print(threads.use_fast_layer(), numba.config.THREADING_LAYER)\n"
    )
    r = _run(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "default"]


@pytest.mark.long
def test_kernel_calls_leave_torchs_thread_count_alone():
    """No OpenMP runs in a kernel call: torch's thread count stays as set, for one formation
    and for a split batch."""
    pytest.importorskip("torch")
    code = (
        "import torch\ntorch.set_num_threads(1)\ntorch.tanh(torch.ones(4))\n"
        "from auv_formation_env.core import Simulation\n"
        "from auv_formation_env.scenario import builtin\n"
        "seen = []\n"
        "for batch in (1, 64, 1):\n"
        "    Simulation(builtin('paper'), batch=batch).advance(2)\n"
        "    seen.append(torch.get_num_threads())\n"
        "torch.set_num_threads(2)\n"
        "Simulation(builtin('paper'), batch=64).advance(2)\n"
        "seen.append(torch.get_num_threads())\n"
        "print(seen)\n"
    )
    r = _run(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[1, 1, 1, 2]", r.stdout


def test_parallel_env_steps_in_a_forked_vector_env():
    """Gymnasium's AsyncVectorEnv (fork) after the parent stepped an env of its own."""
    gym = pytest.importorskip("gymnasium")
    env = afe.parallel_env(scenario="paper")
    env.reset(seed=0)
    env.step({a: np.zeros(3, np.float32) for a in env.agents})
    vec = gym.make_vec(
        "auv_formation_env/FormationSingle-v1",
        num_envs=2,
        vectorization_mode="async",
        vector_kwargs={"context": "fork"},
    )
    try:
        vec.reset(seed=3)
        out = vec.step(np.zeros(vec.action_space.shape, np.float32))
        assert np.all(np.isfinite(out[0]))
    finally:
        vec.close()
