"""The thread policy (threads.py): threading layer, thread counts per batch, fork safety, the
kernel lock, and the compile announcement."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import numba
import numpy as np
import pytest

import auv_formation_env as afe
from auv_formation_env import threads
from auv_formation_env.core import Simulation, _kernel
from auv_formation_env.scenario import builtin


def _run(code: str, **env: str) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    full.update(env)
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=full
    )


# A small parallel function: the layer and fork behaviour do not depend on the kernel, and a
# subprocess would otherwise wait for the simulation kernel's cache.
_PAR = """
import numba, numpy as np
@numba.njit(parallel=True)
def f(x):
    for i in numba.prange(x.shape[0]):
        x[i] = np.sin(x[i])
    return x.sum()
f(np.ones(1000))
"""


def test_layer_is_workqueue_by_default():
    r = _run("import auv_formation_env\n" + _PAR + "print(numba.threading_layer())")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "workqueue"


def test_user_layer_is_respected():
    r = _run(
        "import auv_formation_env\n" + _PAR + "print(numba.threading_layer())",
        NUMBA_THREADING_LAYER="omp",
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "omp"


def test_fork_after_a_parallel_region():
    """With the default layer, a process that ran a parallel region forks, and the child runs
    parallel code (GNU OpenMP aborts the child instead)."""
    code = (
        "import auv_formation_env, os\n" + _PAR + "pid = os.fork()\n"
        "if pid == 0:\n"
        "    f(np.ones(1000)); os._exit(7)\n"
        "_, st = os.waitpid(pid, 0)\n"
        "print(os.waitstatus_to_exitcode(st))\n"
    )
    r = _run(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "7", r.stderr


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


def test_single_formation_runs_on_one_thread(monkeypatch):
    """Structural check of the policy: a PettingZoo step (one formation) calls the kernel with
    numba's thread count 1, a large batch with all threads; the count is restored after."""
    seen = []
    real = threads.kernel_threads

    def spy(batch):
        ctx = real(batch)

        class Wrapped:
            def __enter__(self):
                ctx.__enter__()
                seen.append((batch, numba.get_num_threads()))

            def __exit__(self, *exc):
                return ctx.__exit__(*exc)

        return Wrapped()

    monkeypatch.setattr(threads, "kernel_threads", spy)
    before = numba.get_num_threads()
    env = afe.parallel_env(scenario="paper")
    env.reset(seed=0)
    env.step({a: np.zeros(3, np.float32) for a in env.agents})
    assert seen and all(n == 1 for b, n in seen if b == 1)
    sim = Simulation(builtin("paper"), batch=threads.PARALLEL_FROM)
    sim.advance(1)
    big = [n for b, n in seen if b == threads.PARALLEL_FROM]
    assert big and big[-1] == min(numba.config.NUMBA_NUM_THREADS, threads.PARALLEL_FROM)
    assert numba.get_num_threads() == before


def test_concurrent_python_threads_are_safe():
    """Two Python threads stepping their own batches at once (the workqueue layer would abort
    the process on concurrent parallel launches) give the results of a serial run."""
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
    assert capsys.readouterr().err == ""

    @numba.njit(cache=False)
    def fresh(x):
        return x + 1.0

    threads.announce_compile(fresh, (1.0,), "test")
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "compiling the test kernel" in err
    threads.announce_done("test")
    assert "test kernel compiled in" in capsys.readouterr().err
    # the kernel is compiled: no line
    threads.announce_compile(_kernel, (), "simulation")
    assert capsys.readouterr().err == ""


def test_fast_layer_for_commands_that_never_fork():
    """use_fast_layer switches to GNU OpenMP before numba's threads run, and not when the user
    chose a layer or the threads already run."""
    code = (
        "import auv_formation_env, numba\n"
        "from auv_formation_env import threads\n"
        "print(threads.use_fast_layer())\n" + _PAR + "print(numba.threading_layer())\n"
        "print(threads.use_fast_layer())\n"
    )
    r = _run(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "omp", "False"]
    r = _run(code, NUMBA_THREADING_LAYER="workqueue")
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "workqueue", "False"]


def test_console_script_uses_the_fast_layer_and_main_does_not():
    """The console script (a process of its own) switches to GNU OpenMP; cli.main called inside
    another program (a test, a notebook) leaves the layer alone."""
    code = (
        "import sys, numba\n"
        "from auv_formation_env import cli\n"
        "sys.argv = ['auv-formation', 'bench', '--help']\n"
        "try:\n"
        "    cli.{fn}()\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(numba.config.THREADING_LAYER)\n"
    )
    r = _run(code.format(fn="entry"))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "omp"
    r = _run(code.format(fn="main"))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "workqueue"


@pytest.mark.parametrize("layer", ["omp", "workqueue"])
def test_kernel_calls_leave_torchs_thread_count_alone(layer):
    """numba's omp layer sets the calling thread's OpenMP count at each launch (torch reads the
    same count); call_kernel restores it, for one-thread and all-thread batches."""
    pytest.importorskip("torch")
    # torch has run (and read its count) before numba's first contact, the kernel call (as in
    # an env): that is when numba's start of its threads changed torch's count (checked)
    code = (
        "import torch\ntorch.set_num_threads(1)\ntorch.tanh(torch.ones(4))\n"
        "assert torch.get_num_threads() == 1\nimport auv_formation_env\n"
        "from auv_formation_env import threads\n"
        + _PAR.replace("f(np.ones(1000))", "")
        + "seen = []\n"
        "for batch in (1, 1000, 1):\n"
        "    threads.call_kernel(f, (np.ones(1000),), batch, 'test')\n"
        "    seen.append(torch.get_num_threads())\n"
        "torch.set_num_threads(2)\n"
        "threads.call_kernel(f, (np.ones(1000),), 1, 'test')\n"
        "seen.append(torch.get_num_threads())\n"
        "print(numba.threading_layer(), seen)\n"
    )
    r = _run(code, NUMBA_THREADING_LAYER=layer)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[0] == layer
    assert r.stdout.strip().endswith("[1, 1, 1, 2]"), r.stdout
