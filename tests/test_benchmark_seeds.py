"""Seed groups in the benchmark: one row per training seed, an aggregate row over the seeds,
and the fraction of the reference-to-bound gap a learned row closes."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import baselines.benchmark as bm  # noqa: E402
from baselines import scoring  # noqa: E402
from baselines.config import BENCHMARK_CONTROLLERS, CONTROLLERS, V0_POLICY  # noqa: E402
from baselines.stats import aggregate, iqm  # noqa: E402


def _row(tier, policy, per_episode, seeds=1, iqm_held=None, exits=0.0):
    summary = {k: {"mean": float(np.mean(v)), "ci95": 0.0} for k, v in per_episode.items()}
    if iqm_held is not None:
        summary["iae_held_total"] = {"mean": iqm_held, "ci95": 0.0, "iqm": iqm_held}
        summary["funnel_exit_steps_held"] = {"mean": exits, "ci95": 0.0}
    return {
        "tier": tier,
        "policy": policy,
        "summary": summary,
        "episodes": len(next(iter(per_episode.values()))),
        "training_seeds": seeds,
        "per_episode": per_episode,
        "wall_s": 1.0,
    }


def test_aggregate_seeds_equals_numpy_on_the_pooled_matrix():
    rng = np.random.default_rng(3)
    mats = {k: rng.uniform(100, 900, (6, 3)) for k in bm.AGGREGATED}
    mats["cost"] = rng.uniform(0, 1, (6, 3))
    members = [
        _row("paper", f"residual RL: g seed_{s}", {k: list(m[:, s]) for k, m in mats.items()})
        for s in range(3)
    ]
    agg = bm.aggregate_seeds(members, "g")
    assert agg["policy"] == "residual RL: g (3 seeds)" and agg["training_seeds"] == 3
    for k, m in mats.items():
        assert agg["summary"][k]["mean"] == pytest.approx(m.mean(), rel=1e-12)
    h = agg["summary"]["iae_held_total"]
    m = mats["iae_held_total"]
    assert h["iqm"] == pytest.approx(iqm(m), rel=1e-12)
    # the pooled IQM trims the int(25 %) = 4 lowest and highest of all 18 entries
    assert h["iqm"] == pytest.approx(np.sort(m.ravel())[4:14].mean(), rel=1e-12)
    assert h["iqm_ci95"] == aggregate(m)["iqm"]["ci95"]  # strata = seeds
    assert h["median"] == pytest.approx(np.median(m))
    lo, hi = agg["seed_spread"]["iae_held_total"]["mean"]
    assert lo == pytest.approx(m.mean(axis=0).min()) and hi == pytest.approx(m.mean(axis=0).max())
    assert "cost" not in agg["seed_spread"]  # spread only for the aggregated metrics


def test_aggregate_seeds_refuses_unequal_episode_counts():
    a = _row("paper", "a", {k: [1.0, 2.0] for k in bm.AGGREGATED})
    b = _row("paper", "b", {k: [1.0, 2.0, 3.0] for k in bm.AGGREGATED})
    with pytest.raises(ValueError, match="different episode counts"):
        bm.aggregate_seeds([a, b], "g")


def test_gap_closed_known_numbers():
    ep = {"iae_held_total": [0.0]}
    rows = [
        _row("t", CONTROLLERS["ppc-guarded"].label, ep, seeds=0, iqm_held=700.0, exits=100.0),
        _row("t", CONTROLLERS["ppc-guarded-oracle"].label, ep, seeds=0, iqm_held=300.0),
        _row("t", "residual RL: x", ep, seeds=1, iqm_held=500.0, exits=80.0),
        _row("t", "residual RL: y (3 seeds)", ep, seeds=3, iqm_held=800.0),
        _row("u", "residual RL: x", ep, seeds=1, iqm_held=1.0),  # no reference rows: skipped
    ]
    gaps = {g["policy"]: g for g in bm.gap_closed(rows)}
    assert set(gaps) == {"residual RL: x", "residual RL: y (3 seeds)"}
    assert gaps["residual RL: x"]["gap_closed"] == pytest.approx(0.5)
    assert gaps["residual RL: x"]["exits_held"] == 80.0
    assert gaps["residual RL: x"]["reference_exits_held"] == 100.0
    assert gaps["residual RL: y (3 seeds)"]["gap_closed"] == pytest.approx(-0.25)


def test_expand_policies_rows_and_refusals(tmp_path):
    group = tmp_path / "grp"
    for s in (10, 2):
        (group / f"seed_{s}").mkdir(parents=True)
        (group / f"seed_{s}" / "model.zip").write_bytes(b"")
    rows = bm.expand_policies(["ppc-guarded", str(group)])
    assert [r[1] for r in rows] == [
        "PPC + RSIOP (guarded)",
        "residual RL: grp seed_2",  # numeric seed order
        "residual RL: grp seed_10",
    ]
    assert [r[2] for r in rows] == [None, str(group), str(group)]  # the group: its directory
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no seed_"):
        bm.expand_policies([str(tmp_path / "empty")])
    with pytest.raises(ValueError, match="not a controller"):
        bm.expand_policies([str(tmp_path / "missing.zip")])
    with pytest.raises(ValueError, match="same row label"):
        bm.expand_policies([str(group), str(group)])


def test_a_seed_group_gives_per_seed_rows_and_their_aggregate(tmp_path):
    group = tmp_path / "grp"
    for s in (0, 1):
        (group / f"seed_{s}").mkdir(parents=True)
        for name in ("model.zip", "config.json"):
            shutil.copy(V0_POLICY.parent / name, group / f"seed_{s}" / name)
    pols = ["ppc-guarded", "ppc-guarded-oracle", str(group)]
    rows = bm.run_benchmark("quick", policies=pols, out=tmp_path / "b", episodes=2, horizon=1.0)
    paper = {r["policy"]: r for r in rows if r["tier"] == "paper"}
    s0, s1 = paper["residual RL: grp seed_0"], paper["residual RL: grp seed_1"]
    agg = paper["residual RL: grp (2 seeds)"]
    assert agg["training_seeds"] == 2 and s0["training_seeds"] == 1
    for k in ("iae_held_total", "cost", "success"):
        want = np.mean([s0["summary"][k]["mean"], s1["summary"][k]["mean"]])
        assert agg["summary"][k]["mean"] == pytest.approx(want, rel=1e-12)
    table = (tmp_path / "b" / "table.md").read_text()
    assert "residual RL: grp (2 seeds)" in table and "Gap closed" in table
    saved = json.loads((tmp_path / "b" / "results.json").read_text())
    assert {r["policy"] for r in saved} >= {"residual RL: grp (2 seeds)"}
    assert all("gap_closed" in r for r in saved if r["training_seeds"] > 0)


def test_policy_threads_runs_the_policy_on_one_torch_thread_and_restores():
    import torch

    from baselines.scoring import policy_threads

    old = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with policy_threads(object()):
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
        with policy_threads(None):  # a reference controller: torch untouched
            assert torch.get_num_threads() == 2
        with pytest.raises(RuntimeError), policy_threads(object()):
            raise RuntimeError("a failing episode")
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(old)


def test_naming_a_reference_row_with_policy_does_not_duplicate_it(tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr(bm, "run_benchmark", lambda suite, policies, *a, **k: seen.append(policies))
    assert bm.main(["--suite", "quick", "--out", str(tmp_path), "--policy", "ppc-guarded"]) == 0
    assert seen == [list(BENCHMARK_CONTROLLERS)]


def test_a_policy_named_by_another_path_reuses_its_cells(tmp_path, monkeypatch):
    import os

    pol = tmp_path / "pol"
    pol.mkdir()
    for name in ("model.zip", "config.json"):
        shutil.copy(V0_POLICY.parent / name, pol / name)
    kw = dict(out=tmp_path / "b", episodes=1, horizon=1.0)
    bm.run_benchmark("quick", policies=[str(pol / "model.zip")], **kw)

    def fail(*a, **k):
        raise AssertionError("recomputed")

    monkeypatch.setattr(scoring, "evaluate", fail)
    monkeypatch.chdir(tmp_path)
    assert not os.path.isabs("pol/model.zip")
    bm.run_benchmark("quick", policies=["pol/model.zip"], **kw)  # same file: cells reused
