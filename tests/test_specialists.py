"""Issue 30: specialists (``train --tier``) on their tier's own episodes and seed range, their
benchmark track, and the no-harm flag (a learned row worse than its own reference)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytestmark = pytest.mark.rl

from auv_formation_env.env_core import DEFAULT_SEED_HIGH, FormationCore  # noqa: E402
from auv_formation_env.randomize import draw_scenario  # noqa: E402
from baselines import benchmark as bm  # noqa: E402
from baselines.config import (  # noqa: E402
    TEST_SEED_BASE,
    TIERS,
    TRAIN_SEED_HIGH,
    VALIDATION_SEED_BASE,
    TrainConfig,
)
from baselines.digest import scenario_digest  # noqa: E402
from baselines.train import main as train_main  # noqa: E402
from baselines.train import make_env  # noqa: E402


def test_the_three_seed_ranges_are_disjoint():
    assert TRAIN_SEED_HIGH <= VALIDATION_SEED_BASE < TEST_SEED_BASE
    # the validation split takes at most this many episodes before reaching the test seeds
    assert TEST_SEED_BASE - VALIDATION_SEED_BASE >= 10**6


def test_train_tier_draws_training_seeds_of_the_tier_only():
    """Every episode of a specialist's env (first and later) is seeded below the validation
    range, is the tier's draw for that seed, and has the tier's size; a generalist keeps the
    unbounded range of the runs made before tiers existed."""
    cfg = TrainConfig(tier="long_delays", num_formations=3, horizon=0.2, seed=5)
    env = make_env(cfg)
    core = env.core
    assert core.episode_seed_high == TRAIN_SEED_HIGH and core.n_auv == 4
    env.reset()
    tier = TIERS["long_delays"]
    base = core.base  # the tier's scenario at the training horizon
    assert scenario_digest(base) == scenario_digest(tier.scenario().replace(horizon=0.2))
    seen: set[int] = set(core.sim.seeds.tolist())
    assert seen == {5, 6, 7}  # seed + formation
    zero = np.zeros((env.num_envs, 3), dtype=np.float32)
    for _ in range(40):  # 0.2 s episodes: 20 restarts of each formation
        env.step_async(zero)
        env.step_wait()
        seen |= set(core.sim.seeds.tolist())
    assert len(seen) > 40
    assert all(0 <= s < TRAIN_SEED_HIGH for s in seen)
    for b in range(core.num_envs):  # the scenario is the tier's draw for the episode's seed
        s = int(core.sim.seeds[b])
        want = draw_scenario(base, tier.randomize, np.random.default_rng([s, 1]))
        assert scenario_digest(core.sim.scenarios[b]) == scenario_digest(want)
    big = make_env(TrainConfig(tier="n16", num_formations=32, horizon=0.2))
    assert big.core.n_auv == 16 and big.core.num_envs == 8  # as many slots as 32 x 4
    assert make_env(TrainConfig(horizon=0.2)).core.episode_seed_high == DEFAULT_SEED_HIGH


def test_episode_seed_high_bounds_the_drawn_seeds_and_is_checked():
    core = FormationCore("paper", num_envs=2, horizon=0.1, episode_seed_high=3)
    drawn = set()
    for _ in range(30):
        core.reset()
        drawn |= set(core.sim.seeds.tolist())
    assert drawn <= {0, 1, 2} and len(drawn) > 1
    for bad in (0, -1, 1.5, True, 2**62 + 1):
        with pytest.raises(ValueError, match="episode_seed_high must be an integer"):
            FormationCore("paper", episode_seed_high=bad)


def test_the_env_adapters_draw_their_later_episodes_below_episode_seed_high():
    """PettingZoo, Gymnasium and TorchRL envs pass episode_seed_high to the core and draw
    their own later seeds below it (a BenchMARL task keeps out of the validation range so)."""
    from auv_formation_env.gym_env import FormationEnv
    from auv_formation_env.pettingzoo_env import FormationParallelEnv

    for env in (
        FormationParallelEnv(horizon=0.1, episode_seed_high=4),
        FormationEnv(horizon=0.1, episode_seed_high=4),
    ):
        drawn = set()
        env.reset(seed=100)
        assert env.core.sim.seeds.tolist() == [100]  # a given seed is used as it is
        for _ in range(20):
            env.reset()
            drawn |= set(env.core.sim.seeds.tolist())
        assert drawn <= {0, 1, 2, 3} and len(drawn) > 1, (type(env).__name__, drawn)
    pytest.importorskip("torchrl")
    from auv_formation_env.torchrl_env import FormationTorchEnv

    env = FormationTorchEnv(num_envs=2, horizon=0.1, episode_seed_high=4)
    env.set_seed(50)
    env.reset()
    assert env.core.sim.seeds.tolist() == [50, 51]
    drawn = set()
    for _ in range(10):
        env.reset()
        drawn |= set(env.core.sim.seeds.tolist())
    assert drawn <= {0, 1, 2, 3} and len(drawn) > 1


def test_train_tier_refuses_unknown_tiers_and_contradictions(capsys):
    with pytest.raises(SystemExit) as exc:
        train_main(["--tier", "n32", "--steps", "1"])
    assert exc.value.code == 2
    assert "invalid choice: 'n32'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="tier must be one of"):
        TrainConfig(tier="n32")
    with pytest.raises(ValueError, match="leave scenario at 'randomized'"):
        TrainConfig(tier="n8", scenario="paper")
    with pytest.raises(ValueError, match="sizes must be \\[8\\]"):
        TrainConfig(tier="n8", sizes=[4, 8])
    with pytest.raises(ValueError, match="below the validation seeds"):
        TrainConfig(tier="paper", seed=TRAIN_SEED_HIGH - 2, num_formations=4)
    assert TrainConfig(tier="n8").sizes == [8]
    # a config saved before tiers existed is a generalist
    doc = TrainConfig().to_dict()
    doc.pop("tier")
    assert TrainConfig(**doc).tier is None


def _row(tier, policy, iqm, lo, hi, seeds=1, reference="PPC + RSIOP (guarded)"):
    return {
        "tier": tier,
        "policy": policy,
        "training_seeds": seeds,
        "reference": reference if seeds else None,
        "summary": {"iae_held_total": {"iqm": iqm, "iqm_ci95": [lo, hi]}},
    }


def test_harmful_rows_are_those_wholly_above_their_reference():
    ref = _row("n16", "PPC + RSIOP (guarded)", 100.0, 95.0, 105.0, seeds=0)
    rows = [
        ref,
        _row("n16", "above", 120.0, 106.0, 130.0),  # harmful
        _row("n16", "overlaps", 110.0, 104.0, 116.0),  # within the intervals: not flagged
        _row("n16", "better", 80.0, 70.0, 90.0),
        _row("n8", "elsewhere", 500.0, 490.0, 510.0),  # no reference row on n8: no verdict
    ]
    flagged = bm.harmful_rows(rows)
    assert [h["policy"] for h in flagged] == ["above"]
    assert flagged[0]["reference"] == "PPC + RSIOP (guarded)"
    assert flagged[0]["reference_iqm_ci95"] == [95.0, 105.0]


def _constant_policy(
    tmp_path, name: str, value: float, tier: str | None = None, sizes: list[int] | None = None
):
    """A PPO residual policy whose deterministic action is ``value`` on every channel (zero
    weights into its mean, bias ``value``), with a training config beside it."""
    import torch
    from stable_baselines3 import PPO

    out = tmp_path / name
    cfg = TrainConfig(
        out=str(out), num_formations=1, horizon=1.0, n_steps=8, batch_size=8,
        tensorboard=False, tier=tier, sizes=sizes or TrainConfig().sizes,
    )  # fmt: skip
    model = PPO("MlpPolicy", make_env(cfg), n_steps=8, batch_size=8, device="cpu", seed=0)
    with torch.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.fill_(value)
    out.mkdir(parents=True)
    model.save(out / "model.zip")
    cfg.save(out / "config.json")
    return out / "model.zip"


def test_the_benchmark_flags_a_constant_residual_and_not_a_zero_one(tmp_path, capsys):
    harm = _constant_policy(tmp_path, "push", -1.0)  # full reverse surge, pitch and yaw
    zero = _constant_policy(tmp_path, "zero", 0.0)
    rows = bm.run_benchmark(
        "quick",
        ["ppc-guarded", str(harm), str(zero)],
        out=tmp_path / "bench",
    )
    by = {r["policy"]: r for r in rows if r["tier"] == "paper"}
    ref = by["PPC + RSIOP (guarded)"]["summary"]["iae_held_total"]["iqm"]
    assert by["residual RL: zero"]["summary"]["iae_held_total"]["iqm"] == pytest.approx(
        ref, rel=1e-9
    )
    assert by["residual RL: push"]["summary"]["iae_held_total"]["iqm"] > ref
    flagged = bm.harmful_rows(rows)
    assert [(h["tier"], h["policy"]) for h in flagged] == [
        ("paper", "residual RL: push"),
        ("loss_50", "residual RL: push"),
    ]
    out = capsys.readouterr().out
    assert "WARNING: residual RL: push is harmful on paper" in out
    assert "residual RL: zero is harmful" not in out
    table = (tmp_path / "bench" / "table.md").read_text()
    assert "residual RL: push (**harmful**)" in table and "**Harmful rows**" in table
    saved = json.loads((tmp_path / "bench" / "results.json").read_text())
    assert {
        (r["tier"], r["policy"]): r["harmful"]
        for r in saved
        if r["tier"] == "paper"
        if r.get("training_seeds")
    } == {("paper", "residual RL: push"): True, ("paper", "residual RL: zero"): False}


def test_a_specialist_group_is_scored_on_its_tier_only(tmp_path):
    """A seed group trained with --tier is labelled a specialist and has rows on its tier
    only; a group mixing tiers is refused."""
    group = tmp_path / "spec_loss50"
    for s in (0, 1):
        m = _constant_policy(tmp_path / f"s{s}", "run", 0.0, tier="loss_50")
        (group / f"seed_{s}").mkdir(parents=True)
        for f in m.parent.iterdir():
            shutil.copy(f, group / f"seed_{s}" / f.name)
    assert bm.policy_tier(group) == "loss_50"
    rows = bm.run_benchmark("quick", ["ppc-guarded", str(group)], out=tmp_path / "bench")
    labels = {(r["tier"], r["policy"]) for r in rows}
    assert ("loss_50", "residual RL: spec_loss50 (specialist, 2 seeds)") in labels
    assert ("loss_50", "residual RL: spec_loss50 seed_0 (specialist)") in labels
    assert not any(t == "paper" and "spec_loss50" in p for t, p in labels)
    assert ("paper", "PPC + RSIOP (guarded)") in labels
    other = _constant_policy(tmp_path / "s2", "run", 0.0, tier="paper")
    (group / "seed_2").mkdir()
    for f in other.parent.iterdir():
        shutil.copy(f, group / "seed_2" / f.name)
    with pytest.raises(ValueError, match="trained on different tiers"):
        bm.expand_policies([str(group)])
    shutil.rmtree(group / "seed_2")
    n16 = tmp_path / "spec_n16"
    (n16 / "seed_0").mkdir(parents=True)
    m = _constant_policy(tmp_path / "s3", "run", 0.0, tier="n16")
    for f in m.parent.iterdir():
        shutil.copy(f, n16 / "seed_0" / f.name)
    with pytest.raises(ValueError, match="specialist of tier 'n16', which suite 'quick' does not"):
        bm.run_benchmark("quick", ["ppc-guarded", str(n16)], out=tmp_path / "bench2")
    assert not (tmp_path / "bench2").exists()  # refused before anything ran or was written


def _validate_module():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "benchmarks" / "validate.py"
    spec = importlib.util.spec_from_file_location("validate", path)
    val = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(val)
    return val


def test_a_specialist_is_selected_on_its_own_tier(tmp_path):
    """validate.py --select picks a specialist's checkpoint on its tier's validation episodes
    (a generalist on SELECT_TIERS); --tier overrides; an unknown tier is refused."""
    from baselines.train import train

    val = _validate_module()
    cfg = TrainConfig(
        steps=256, out=str(tmp_path / "run"), num_formations=1, horizon=2.0, tier="loss_50",
        checkpoint_every=128, n_steps=32, batch_size=64, tensorboard=False,
    )  # fmt: skip
    train(cfg, progress=False)
    run = tmp_path / "run"
    assert val.selection_tiers(run) == ("loss_50",)
    assert val.selection_tiers(run, "n8") == ("n8",)
    with pytest.raises(KeyError, match="unknown tier"):
        val.selection_tiers(run, "n32")
    rec = val.select(run, tmp_path / "cells", episodes=1, horizon=1.0)
    assert rec["tiers"] == ["loss_50"]
    assert all(set(c["gap_closed"]) == {"loss_50"} for c in rec["candidates"])


def test_a_recurrent_policy_trains_and_scores_through_evaluate_and_benchmark(tmp_path):
    """algo=recurrent_ppo: RecurrentPPO trains, loads without unpickling, and evaluates with
    one hidden state per AUV slot from zero at each episode's start: a batch of episodes
    scores each as it scores alone, and scoring twice gives the same bits."""
    pytest.importorskip("sb3_contrib")
    from baselines.policy_io import is_recurrent, load_policy
    from baselines.scoring import evaluate
    from baselines.train import train

    cfg = TrainConfig(
        algo="recurrent_ppo", steps=128, out=str(tmp_path / "lstm"), num_formations=1,
        horizon=2.0, n_steps=32, batch_size=64, lstm_hidden_size=8, tensorboard=False,
        checkpoint_every=64,
    )  # fmt: skip
    path = train(cfg, progress=False)
    model = load_policy(path)
    assert is_recurrent(model) and type(model).__name__ == "RecurrentPPO"
    kw = dict(scenario=TIERS["loss_50"].scenario(), horizon=3.0, record=False)
    kw["randomize"] = TIERS["loss_50"].randomize
    both = evaluate(str(path), episodes=2, seed=7, **kw)
    first = evaluate(str(path), episodes=1, seed=7, **kw)
    second = evaluate(str(path), episodes=1, seed=8, **kw)

    def iae(res):
        return [sum(e["iae"].values()) for e in res["episodes"]]

    assert iae(both) == pytest.approx(iae(first) + iae(second), rel=1e-9)
    assert iae(evaluate(str(path), episodes=2, seed=7, **kw)) == iae(both)
    rows = bm.run_benchmark("quick", [str(path)], out=tmp_path / "bench", episodes=1, horizon=2.0)
    assert {r["policy"] for r in rows} == {"residual RL: lstm"}
    assert TrainConfig.load(tmp_path / "lstm" / "config.json").algo == "recurrent_ppo"
    with pytest.raises(ValueError, match="algo must be one of"):
        TrainConfig(algo="lstm")


def test_a_slot_history_policy_trains_and_scores_with_its_observation(tmp_path):
    """--slot-history: the training env observes the history, the policy's config carries it,
    and evaluate rebuilds the same observation (a policy of another width is refused)."""
    from baselines.policy_io import check_policy_spaces, load_policy
    from baselines.scoring import evaluate
    from baselines.train import train

    cfg = TrainConfig(
        steps=128, out=str(tmp_path / "hist"), num_formations=1, horizon=2.0, n_steps=32,
        batch_size=64, tensorboard=False, checkpoint_every=64, slot_history=3,
        slot_history_stride=2,
    )  # fmt: skip
    env = make_env(cfg)
    k = env.core.n_slots
    assert env.observation_space.shape == (24 + 8 * k * 4,)
    path = train(cfg, progress=False)
    model = load_policy(path)
    assert check_policy_spaces(model, "hist", 3) == k
    with pytest.raises(ValueError, match=r"\(24 \+ 8 K x 3,\)"):
        check_policy_spaces(model, "hist", 2)  # 64 slot entries are not 8 K x 3
    res = evaluate(str(path), "paper", episodes=1, seed=3, horizon=1.0, record=False)
    assert np.isfinite(res["summary"]["iae_total"]["mean"])
    doc = TrainConfig().to_dict()
    for key in ("slot_history", "slot_history_stride"):
        doc.pop(key)
    assert TrainConfig(**doc).slot_history == 0  # a config saved before it: the v1 observation


def test_outside_its_training_sizes_a_residual_is_off_unless_extrapolated(tmp_path, capsys):
    """A learned policy acts only on the formation sizes its training had: elsewhere evaluate
    runs the reference alone and says why, the benchmark labels the row (and it is not
    harmful), validate keys the cell apart; --extrapolate applies the residual anyway."""
    from baselines.evaluate import build_parser
    from baselines.policy_io import policy_sizes
    from baselines.scoring import evaluate

    push8 = _constant_policy(tmp_path, "push8", -1.0, sizes=[8])
    assert policy_sizes(push8) == [8]
    assert policy_sizes(_constant_policy(tmp_path, "n16", 0.0, tier="n16")) == [16]
    assert policy_sizes(_constant_policy(tmp_path, "four", 0.0)) == [4]

    def iae(res):
        return [sum(e["iae"].values()) for e in res["episodes"]]

    kw = dict(episodes=2, seed=3, horizon=2.0, record=False)
    ref = evaluate("ppc-guarded", "paper", **kw)
    off = evaluate(str(push8), "paper", **kw)
    assert "N = 4 is outside the formation sizes" in off["residual_off"]
    assert "(8)" in off["residual_off"] and "extrapolate" in off["residual_off"]
    assert iae(off) == pytest.approx(iae(ref), rel=1e-9)
    on = evaluate(str(push8), "paper", extrapolate=True, **kw)
    assert on["residual_off"] is None
    assert min(np.subtract(iae(on), iae(ref))) > 0  # the residual acts: full reverse hurts
    assert ref["residual_off"] is None

    rows = bm.run_benchmark("quick", ["ppc-guarded", str(push8)], out=tmp_path / "bench")
    learned = [r for r in rows if r.get("training_seeds")]
    assert {r["policy"] for r in learned} == {"residual RL: push8" + bm.OFF_LABEL}
    assert not bm.harmful_rows(rows)
    assert (
        "residual off: N outside its training sizes"
        in (tmp_path / "bench" / "table.md").read_text()
    )
    rows = bm.run_benchmark(
        "quick", ["ppc-guarded", str(push8)], out=tmp_path / "bench_x", extrapolate=True
    )
    assert [(h["tier"], h["policy"]) for h in bm.harmful_rows(rows)] == [
        ("paper", "residual RL: push8"),
        ("loss_50", "residual RL: push8"),
    ]
    args = build_parser().parse_args(["--policy", str(push8), "--out", "x", "--extrapolate"])
    assert args.extrapolate
    group = tmp_path / "group8"
    for k in (0, 1):  # two seeds whose residual is off: one sample of the reference's episodes
        shutil.copytree(push8.parent, group / f"seed_{k}")
    rows = bm.run_benchmark("quick", ["ppc-guarded", str(group)], out=tmp_path / "bench_g")
    agg = next(r for r in rows if r["tier"] == "paper" and r.get("training_seeds") == 2)
    seed = next(r for r in rows if r["tier"] == "paper" and "seed_0" in r["policy"])
    assert agg["policy"] == "residual RL: group8 (2 seeds)" + bm.OFF_LABEL
    assert agg["summary"]["iae_held_total"] == seed["summary"]["iae_held_total"]

    val = _validate_module()
    a = val.cell("paper", str(push8), 1, 2.0, tmp_path / "cells")
    b = val.cell("paper", str(push8), 1, 2.0, tmp_path / "cells", extrapolate=True)
    assert a["residual_off"] and b["residual_off"] is None
    assert len(list((tmp_path / "cells").iterdir())) == 2  # two keys, two cells


def test_an_oracle_slot_policy_trains_and_scores_with_its_observation(tmp_path):
    """--oracle-slots: the training env observes the slots' estimation errors after the v1
    observation, the config carries it, evaluate rebuilds that observation, a policy of the
    other width is refused, and a config saved before it exists means the v1 observation."""
    from baselines.policy_io import check_policy_spaces, load_policy
    from baselines.scoring import evaluate
    from baselines.train import train

    cfg = TrainConfig(
        steps=64, out=str(tmp_path / "oracle"), num_formations=1, horizon=2.0, n_steps=32,
        batch_size=64, tensorboard=False, checkpoint_every=64, oracle_slots=True,
    )  # fmt: skip
    env = make_env(cfg)
    k = env.core.n_slots
    assert env.observation_space.shape == (24 + 8 * k + 6 * k,)
    path = train(cfg, progress=False)
    model = load_policy(path)
    assert check_policy_spaces(model, "oracle", 0, True) == k
    with pytest.raises(ValueError, match=r"\(24 \+ 8 K,\)"):
        check_policy_spaces(model, "oracle")
    res = evaluate(str(path), "paper", episodes=1, seed=3, horizon=1.0, record=False)
    assert np.isfinite(res["summary"]["iae_total"]["mean"])
    rows = bm.run_benchmark("quick", [str(path)], out=tmp_path / "bench", episodes=1, horizon=1.0)
    learned = {r["policy"] for r in rows if r.get("training_seeds")}
    assert learned == {"residual RL: oracle (oracle observation: not on board)"}
    doc = TrainConfig().to_dict()
    doc.pop("oracle_slots")
    assert TrainConfig(**doc).oracle_slots is False
    with pytest.raises(ValueError, match="oracle_slots must be true or false"):
        TrainConfig(oracle_slots="yes")


def test_the_readme_table_marks_rows_whose_residual_was_off():
    """benchmarks/results_table.py: a row with the off label shares its policy's column and is
    marked "off"; a specialist's column is blank on the other tiers."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "benchmarks" / "results_table.py"
    spec = importlib.util.spec_from_file_location("results_table", path)
    rt = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rt)
    assert rt.OFF_LABEL == bm.OFF_LABEL

    def row(tier, policy, value):
        return {
            "tier": tier,
            "policy": policy,
            "summary": {"iae_held_total": {"iqm": value}, "success": {"mean": 0.5}},
        }

    text = rt.table(
        [
            row("paper", "PPC + RSIOP (guarded)", 315.0),
            row("paper", "residual RL: g (3 seeds)", 293.0),
            row("n16", "PPC + RSIOP (guarded)", 9073.0),
            row("n16", "residual RL: g (3 seeds)" + bm.OFF_LABEL, 9073.0),
            row("n16", "residual RL: s (specialist, 3 seeds)", 9000.0),
        ]
    )
    lines = text.splitlines()
    assert lines[0] == "| tier | guarded PPC | RL g (3 seeds) | RL s (specialist, 3 seeds) |"
    assert lines[2] == "| paper | 315 (0.50) | 293 (0.50) |  |"
    assert lines[3] == "| n16 | 9073 (0.50) | 9073 (0.50) off | 9000 (0.50) |"
