"""Does the guarded reference stay upright outside the benchmark's tiers?

Benchmark v1's target: zero diverged episodes for PPC + RSIOP (guarded) and PPC + oracle on
any scenario file with the paper's vehicles (or mild per-AUV variations of their masses and
limits) whose delays stay below 5 s. The tiers are one such family; this script runs others,
written as scenario files the way a user would (the three kinds the issue tried, and more):

- ``bernoulli_long``: the paper's formation, every link a constant 4.5 s delay, Bernoulli loss
  30 %, one message per 0.5 s;
- ``harmonic_4s``: the paper's formation, harmonic delays 4.0 +- 0.8 s (max 4.8 s), bursty
  (Gilbert-Elliott) loss about 40 %, one message per 0.2 s;
- ``acoustic_n8``: eight AUVs (wedge, layered graph), acoustic delays (distance / 1500 m/s +
  1 s processing + up to 1 s jitter, bounded at 4.9 s), bursty loss about 20 %;
- ``per_auv_limits``: the paper's scenario with per-AUV actuator limits 0.7-1.2x and masses
  0.9-1.1x (added mass scaled alike);
- ``mixed_n6``: six AUVs (wedge, tree graph), per-AUV masses and limits as above, constant
  4.9 s delays, Bernoulli loss 20 %, 0.5 s period, currents 2x.

Each runs ``--episodes`` test episodes (seeds from 10^9; +-1 m initial offsets drawn per
episode) of 300 s for the paper's controller, the guarded one and the guarded oracle, and prints
diverged counts and the IQM held IAE. The files are written to ``--out`` (to re-run or edit)::

    python benchmarks/guard_scenarios.py --episodes 10 --out runs/guard-scenarios
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from auv_formation_env.env_core import RandomizeSpec
from auv_formation_env.scenario import Scenario, builtin, from_dict, generate
from baselines.config import TEST_SEED_BASE
from baselines.scoring import evaluate
from baselines.stats import flat_metrics, iqm

POLICIES = {
    "reference": "PPC + RSIOP (paper)",
    "ppc-guarded": "PPC + RSIOP (guarded)",
    "ppc-guarded-oracle": "PPC + oracle (bound)",
}

MASS_KEYS = ("mass", "m11", "m22", "m33", "m_q", "m_r")


def _links(d: dict, delay: dict, loss: dict, period: float | None) -> dict:
    for link in d["links"]:
        if link["from"] != 0:  # the leader's links carry no delay
            link["delay"] = dict(delay)
            link["loss"] = dict(loss)
            if period is not None:
                link["period"] = period
            else:
                link.pop("period", None)
    return d


def _per_auv(d: dict, mass: list[float], limit: list[float]) -> dict:
    for k, auv in enumerate(d["auv"]):
        veh = dict(d["vehicle"])
        for key in MASS_KEYS:
            veh[key] = veh[key] * mass[k % len(mass)]
        act = dict(d["actuator"])
        act["u_max"] = [u * limit[k % len(limit)] for u in act["u_max"]]
        auv["vehicle"], auv["actuator"] = veh, act
    return d


def scenarios() -> dict[str, Scenario]:
    """The scenario files of the module docstring."""
    ge = lambda p_gb, p_bg: {  # noqa: E731 - bursty loss: bad state loses everything
        "model": "gilbert_elliott",
        "p_good_bad": p_gb,
        "p_bad_good": p_bg,
        "loss_good": 0.05,
        "loss_bad": 1.0,
    }
    mass = [0.9, 1.1, 1.0, 0.95, 1.05, 0.92]
    limit = [0.7, 1.2, 1.0, 0.85, 1.1, 0.8]
    out = {}
    d = _links(
        builtin("paper").to_dict(),
        {"model": "constant", "bias": 4.5},
        {"model": "bernoulli", "p": 0.3},
        0.5,
    )
    out["bernoulli_long"] = from_dict(dict(d, name="bernoulli_long"))
    d = _links(
        builtin("paper").to_dict(),
        {"model": "harmonic", "bias": 4.0, "cos": [[0.8, 0.05, 0.0]]},
        ge(0.1, 0.2),
        0.2,
    )
    out["harmonic_4s"] = from_dict(dict(d, name="harmonic_4s"))
    base8 = generate(8, shape="wedge", graph="layered").to_dict()
    d = _links(
        base8,
        {
            "model": "acoustic",
            "sound_speed": 1500.0,
            "processing": 1.0,
            "jitter": 1.0,
            "max_delay": 4.9,
        },
        ge(0.05, 0.25),
        None,
    )
    out["acoustic_n8"] = from_dict(dict(d, name="acoustic_n8"))
    d = _per_auv(builtin("paper").to_dict(), mass, limit)
    out["per_auv_limits"] = from_dict(dict(d, name="per_auv_limits"))
    d = _per_auv(generate(6, shape="wedge", graph="tree").to_dict(), mass, limit)
    d = _links(d, {"model": "constant", "bias": 4.9}, {"model": "bernoulli", "p": 0.2}, 0.5)
    d["disturbance"]["scale"] = 2.0
    out["mixed_n6"] = from_dict(dict(d, name="mixed_n6"))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=10, help="episodes per scenario (default 10)")
    p.add_argument("--horizon", type=float, default=300.0, help="episode length [s] (300)")
    p.add_argument("--out", type=Path, default=None, help="write the scenario files here")
    p.add_argument("--only", nargs="*", default=None, help="scenario names (default: all)")
    args = p.parse_args()
    scs = scenarios()
    if args.only:
        scs = {k: v for k, v in scs.items() if k in args.only}
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        for name, sc in scs.items():
            sc.save(args.out / f"{name}.toml")
    spread = RandomizeSpec(
        delay=None, loss=(0.0, 0.0), current_scale=(1.0, 1.0), shapes=(), initial_spread=1.0
    )
    t0 = time.perf_counter()
    print(
        f"{'scenario':16s} {'policy':24s} {'diverged':>9s} {'IQM held IAE':>13s} "
        f"{'mean inside':>11s}  wall"
    )
    total = {k: 0 for k in POLICIES}
    for name, sc in scs.items():
        for pol, label in POLICIES.items():
            t1 = time.perf_counter()
            res = evaluate(
                pol,
                sc,
                episodes=args.episodes,
                seed=TEST_SEED_BASE,
                horizon=args.horizon,
                randomize=spread,
                record=False,
            )
            flat = [flat_metrics(m) for m in res["episodes"]]
            div = sum(bool(f["diverged"]) for f in flat)
            total[pol] += div
            held = np.array([f["iae_held_total"] for f in flat])
            inside = np.mean([f["inside_funnel"] for f in flat])
            print(
                f"{name:16s} {label:24s} {div:4d}/{args.episodes:<4d} {iqm(held):13.1f} "
                f"{inside:11.3f}  {time.perf_counter() - t1:.0f} s",
                flush=True,
            )
    n = args.episodes * len(scs)
    print("diverged in all: " + ", ".join(f"{POLICIES[k]} {v}/{n}" for k, v in total.items()))
    print(f"wall {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
