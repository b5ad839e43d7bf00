"""The gate of the kernel carve (issue 17): digests, cold compile and ns per agent-step, side by
side for two source trees (e.g. main and the carve). Prints its figures.

    python benchmarks/carve_gate.py digests [--out FILE]     # this tree's digests (JSON)
    python benchmarks/carve_gate.py gate --a TREE_A --b TREE_B [--rounds 2]

``digests`` runs a fixed set of closed loops (the paper's PPC + RSIOP, the guarded controller
and its guards one by one, every estimator, backstepping, start-up variants, dead-zone
actuators, every fault, Bernoulli and Gilbert-Elliott losses, acoustic delays, Gauss-Markov
currents, tabulated trajectories, actions in every mode, the RL core) and prints the SHA-256 of
every state, output, accumulator and record of each; two trees agree bit for bit when every
digest does.

``gate`` runs, for each round, tree A then tree B, each in a fresh subprocess with
``PYTHONPATH=TREE`` and an empty numba cache (``NUMBA_CACHE_DIR``, a new temporary directory:
a cold compile, and the trees' own caches are left alone): the time of the first simulation
call (the cold compile of the simulation kernel), then, compiled, the best of ``repeat`` timed
runs of batched closed loops, in ns per agent-step (one AUV advanced one ``dt`` with its
controller, its predictors and its share of the links). A, B, A, B, ... so that a machine
load affects both alike. It also runs ``digests`` in each tree and compares them.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# ---------------------------------------------------------------------------- digests


#: Arrays renamed since the gate's first baseline (issue 26: new name -> old name), hashed
#: under their old names so that trees before and after the rename compare.
_OLD_NAME = {
    "newest_state": "n_state",
    "newest_send": "n_send",
    "g0_scored": "g0m",
    "recovered_at": "foff",
    "step_index": "kb",
}
#: Output arrays added since (issue 25's on-board views): not hashed, so that the older trees,
#: which do not have them, compare on everything they share.
_ADDED = frozenset({"o_lead", "o_off"})


def _hash_arrays(h, obj) -> None:
    arrays = {
        _OLD_NAME.get(name, name): v
        for name, v in vars(obj).items()
        if isinstance(v, np.ndarray) and name not in _ADDED
    }
    for name in sorted(arrays):
        h.update(name.encode())
        h.update(np.ascontiguousarray(arrays[name]).tobytes())


def _cases():
    """``name -> (scenario, controller, estimator, mode, n_steps, action_scale)``."""
    from auv_formation_env import scenario as scn
    from auv_formation_env.actuators import ActuatorParams
    from auv_formation_env.communication import DelayModel, LinkConfig, LossModel
    from auv_formation_env.controllers import ControllerConfig, Guards
    from auv_formation_env.disturbances import Disturbance
    from auv_formation_env.estimators import EstimatorConfig
    from auv_formation_env.faults import Fault
    from auv_formation_env.formation import Trajectory

    paper = scn.paper()

    def links(sc, link):
        return sc.replace(links=tuple(None if j == 0 else link for _, j in sc.graph.edges))

    def shifted(axis, d, auv=1):
        eta = [list(r) for r in paper.eta0]
        eta[auv][axis] += d
        return paper.replace(eta0=tuple(map(tuple, eta)))

    ge = LossModel(model="gilbert_elliott", p_good_bad=0.05, p_bad_good=0.3, loss_bad=0.8)
    gm = Disturbance(
        channels=Disturbance.paper().channels, gm_sigma=(2.0, 1.0, 0.5, 0.5, 0.5), gm_tau=10.0
    )
    lossy = links(paper, LinkConfig(DelayModel.constant(0.8), loss=ge)).replace(disturbance=gm)
    acoustic = links(
        paper,
        LinkConfig(
            DelayModel(model="acoustic", sound_speed=60.0, processing=0.35, jitter=0.1),
            period=0.05,
            loss=LossModel(model="bernoulli", p=0.2),
        ),
    )
    deadzone = paper.replace(
        actuators=tuple(ActuatorParams(model="deadzone") for _ in range(paper.n_auv))
    )
    faults = paper.replace(
        faults=(
            Fault("link_outage", 2.0, 3.0, link=(2, 1)),
            Fault("burst_loss", 1.0, 6.0, link=(4, 2), value=0.5),
            Fault("delay_spike", 3.0, 2.0, link=(3, 1), value=1.0),
            Fault("actuator_stuck", 1.0, 2.0, auv=2, channel="T1", value=30.0),
            Fault("actuator_gain", 2.0, 4.0, auv=3, channel="T4", value=0.5),
            Fault("actuator_limit", 0.5, 5.0, auv=4, channel="T5", value=5.0),
            Fault("auv_lost", 6.0, 3.0, auv=3),
        )
    )
    n8 = scn.generate(8, graph="tree", delay=2.0, loss=ge, disturbance=gm, seed=3)
    layered = scn.generate(6, shape="line", graph="layered", delay=1.0, seed=5)

    def leader_fn(t):
        return np.array([0.5 * t, 2.0 * np.sin(0.1 * t), 0.2 * t]), np.array(
            [0.5, 0.2 * np.cos(0.1 * t), 0.2]
        )

    tabulated = paper.replace(
        leader=Trajectory(function=leader_fn),
        offsets=(Trajectory(function=lambda t: (np.array([-4.0, 2.0, 0.0]), np.zeros(3))),)
        + paper.offsets[1:],
        disturbance=Disturbance(function=lambda t: 0.3 * np.sin(np.arange(5) + 0.2 * t)),
    )
    rs, gd = EstimatorConfig(), ControllerConfig.guarded()
    ppc = ControllerConfig()
    return {
        "paper ppc rsiop": (paper, ppc, rs, "reference", 1500, 0.0),
        "paper oracle": (paper, ppc, EstimatorConfig(kind="oracle"), "reference", 800, 0.0),
        "paper delayed": (paper, ppc, EstimatorConfig(kind="delayed"), "reference", 800, 0.0),
        "paper dead reckoning": (
            paper, ppc, EstimatorConfig(kind="dead-reckoning"), "reference", 800, 0.0,
        ),
        "paper rsiop aic": (
            paper, ppc, EstimatorConfig(order_selection="aic", order=3), "reference", 800, 0.0,
        ),
        "paper rsiop components acceleration": (
            paper, ppc, EstimatorConfig(model="components", prior="acceleration", order=3),
            "reference", 800, 0.0,
        ),
        "paper backstepping": (
            paper, ControllerConfig(kind="backstepping"), rs, "reference", 800, 0.0,
        ),
        "paper first_message hold": (
            acoustic, ControllerConfig(funnel_start="first_message", startup="hold"), rs,
            "reference", 800, 0.0,
        ),
        "paper zeta limits": (
            paper, ControllerConfig(zeta_limit=(1.0, 0.2, 0.2)), rs, "reference", 800, 0.0,
        ),
        "guarded paper": (paper, gd, rs, "reference", 1500, 0.0),
        "guarded shifted z25 envelope": (
            shifted(2, 25.0), ControllerConfig.guarded(
                guards=Guards(theta_max=0.35, recovery=False, antiwindup=False)
            ), EstimatorConfig(kind="oracle"), "reference", 1500, 0.0,
        ),
        "guarded shifted x8 recovery": (
            shifted(0, 8.0), ControllerConfig.guarded(
                guards=Guards(theta_max=None, antiwindup=False)
            ), rs, "reference", 1500, 0.0,
        ),
        "guarded paper antiwindup": (
            paper, ControllerConfig.guarded(guards=Guards(theta_max=None, recovery=False)),
            EstimatorConfig(kind="oracle"), "reference", 1500, 0.0,
        ),
        "guarded n8 lossy": (n8, gd, rs, "reference", 1200, 0.0),
        "paper n8 lossy": (n8, ppc, rs, "reference", 1200, 0.0),
        "lossy gm residual": (lossy, ppc, rs, "residual", 800, 20.0),
        "acoustic bernoulli direct": (acoustic, ppc, rs, "direct", 600, 40.0),
        "deadzone": (deadzone, ppc, rs, "reference", 800, 0.0),
        "deadzone guarded residual": (deadzone, gd, rs, "residual", 800, 30.0),
        "faults": (faults, ppc, rs, "reference", 1000, 0.0),
        "faults guarded": (faults, gd, rs, "reference", 1000, 0.0),
        "layered line": (layered, ppc, rs, "reference", 600, 0.0),
        "tabulated leader offset current": (tabulated, ppc, rs, "reference", 600, 0.0),
    }  # fmt: skip


def digests() -> dict[str, str]:
    """The digest of every case of :func:`_cases` (and of the RL core)."""
    from auv_formation_env.core import Simulation
    from auv_formation_env.runner import summarize

    out = {}
    for name, (sc, ctl, est, mode, n, scale) in _cases().items():
        sim = Simulation(sc, controller=ctl, estimator=est, batch=2, mode=mode)
        h = hashlib.sha256()
        rng = np.random.default_rng(0)
        done = 0
        while done < n:
            m = min(97, n - done)
            act = rng.uniform(-scale, scale, sim.u_ext.shape) if scale else None
            rec = sim.run(n_steps=sim.k + m, record_every=3) if act is None else None
            if act is not None:
                sim.advance(m, action=act)
            done += m
            if rec is not None:
                _hash_arrays(h, rec)
            if sim.status.max() >= 0:
                break
        _hash_arrays(h, sim)
        h.update(json.dumps([summarize(sim, b) for b in range(sim.n_b)], sort_keys=True).encode())
        sim.reset(seeds=[7, 8])
        sim.advance(50)
        _hash_arrays(h, sim)
        out[name] = h.hexdigest()[:20]
    out["rl core default (test_determinism)"] = _rl_digest(False)
    out["rl core paper controller (v0)"] = _rl_digest(True)
    return out


def _rl_digest(paper_controller: bool) -> str:
    from auv_formation_env.controllers import ControllerConfig
    from auv_formation_env.env_core import FormationCore, RandomizeSpec

    ctl = ControllerConfig() if paper_controller else None
    core = FormationCore(
        num_envs=3, randomize=RandomizeSpec(loss=(0.2, 0.4)), horizon=20.0, controller=ctl
    )
    core.reset(seeds=[11, 12, 13])
    rng = np.random.default_rng(0)
    h = hashlib.sha256()
    for _ in range(60):
        r = core.step(rng.uniform(-1, 1, (3, core.n_auv, 3)))
        h.update(r.obs.tobytes())
        h.update(r.reward.tobytes())
    h.update(core.sim.x.tobytes())
    return h.hexdigest()[:20]


# ---------------------------------------------------------------------------- timing


def timing(repeat: int) -> dict:
    """Cold first call (run this in a process with an empty numba cache), then ns per
    agent-step of batched closed loops."""
    from auv_formation_env.controllers import ControllerConfig
    from auv_formation_env.core import Simulation
    from auv_formation_env.estimators import EstimatorConfig
    from auv_formation_env.scenario import generate, paper

    res = {}
    t0 = time.perf_counter()
    sim = Simulation(paper())
    sim.advance(1)
    res["first_call_s"] = time.perf_counter() - t0
    cases = {
        "paper B=64 ppc": (paper(), ControllerConfig(), 64, 1000),
        "paper B=64 guarded": (paper(), ControllerConfig.guarded(), 64, 1000),
        "n16 tree B=64 ppc": (
            generate(16, shape="wedge", graph="tree", delay=0.5, delay_amplitude=0.1),
            ControllerConfig(),
            64,
            300,
        ),
    }
    for name, (sc, ctl, b, n) in cases.items():
        s = Simulation(sc, controller=ctl, estimator=EstimatorConfig(), batch=b)
        s.advance(10)
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            s.advance(n)
            best = min(best, time.perf_counter() - t0)
        res[name] = best / (b * sc.n_auv * n) * 1e9
    return res


def _sub(tree: str, what: str, env: dict | None = None, args: tuple = ()) -> dict:
    e = {**os.environ, "PYTHONPATH": tree, **(env or {})}
    cmd = [sys.executable, str(Path(__file__).resolve()), what, *args]
    p = subprocess.run(cmd, env=e, capture_output=True, text=True, timeout=3600, cwd=tree)
    if p.returncode != 0:
        raise RuntimeError(f"{tree} {what}: {p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def gate(a: str, b: str, rounds: int, repeat: int, skip_digests: bool, threads: int) -> int:
    ok = True
    if not skip_digests:
        da, db = _sub(a, "digests"), _sub(b, "digests")
        print(f"digests: A = {a}, B = {b}")
        for k in da:
            same = da[k] == db.get(k)
            ok &= same
            print(f"  {'same' if same else 'DIFFER':6s} {k:40s} {da[k]}  {db.get(k)}")
    runs: dict[str, list[dict]] = {a: [], b: []}
    for r in range(rounds):
        for tree in (a, b):
            with tempfile.TemporaryDirectory(prefix="carve-gate-cache-") as cache:
                env = {"NUMBA_CACHE_DIR": cache, "NUMBA_NUM_THREADS": str(threads)}
                t = _sub(tree, "timing", env, ("--repeat", str(repeat)))
            runs[tree].append(t)
            print(
                f"round {r + 1} {'A' if tree == a else 'B'}: "
                + ", ".join(f"{k} {v:.1f}" for k, v in t.items()),
                flush=True,
            )
    print(
        f"\nA = {a}, B = {b}; {rounds} rounds interleaved A, B, A, B, ...; each a fresh process "
        f"with an empty numba cache, {threads} numba thread(s); ns per agent-step: best of "
        f"{repeat}; the table gives the median over the rounds"
    )
    print(f"{'':28s} {'A median':>10s} {'B median':>10s} {'B/A':>7s}  (A runs; B runs)")
    for k in runs[a][0]:
        va = [t[k] for t in runs[a]]
        vb = [t[k] for t in runs[b]]
        ma, mb = statistics.median(va), statistics.median(vb)
        unit = "s" if k.endswith("_s") else "ns/agent-step"
        print(
            f"{k:28s} {ma:10.2f} {mb:10.2f} {mb / ma:7.3f}  ({', '.join(f'{v:.1f}' for v in va)}; "
            f"{', '.join(f'{v:.1f}' for v in vb)}) [{unit}]"
        )
        ok &= mb / ma <= 1.05
    print("gate:", "met" if ok else "NOT met")
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("digests")
    d.add_argument("--out", type=Path)
    t = sub.add_parser("timing")
    t.add_argument("--repeat", type=int, default=7)
    g = sub.add_parser("gate")
    g.add_argument("--a", required=True)
    g.add_argument("--b", required=True)
    g.add_argument("--rounds", type=int, default=2)
    g.add_argument("--repeat", type=int, default=7)
    g.add_argument("--skip-digests", action="store_true")
    g.add_argument("--threads", type=int, default=1, help="numba threads of the timed runs")
    ns = ap.parse_args(argv)
    if ns.cmd == "digests":
        res = digests()
        if ns.out:
            ns.out.write_text(json.dumps(res, indent=1) + "\n")
        print(json.dumps(res))
        return 0
    if ns.cmd == "timing":
        print(json.dumps(timing(ns.repeat)))
        return 0
    return gate(ns.a, ns.b, ns.rounds, ns.repeat, ns.skip_digests, ns.threads)


if __name__ == "__main__":
    raise SystemExit(main())
