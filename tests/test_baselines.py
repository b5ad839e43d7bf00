"""Residual RL baselines: the SB3 VecEnv adapter, training, resume, evaluation, benchmark."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.env_checker import check_env  # noqa: E402, F401

from auv_formation_env import scenario as scn  # noqa: E402
from auv_formation_env.cli import main as cli  # noqa: E402
from auv_formation_env.env_core import RandomizeSpec  # noqa: E402
from auv_formation_env.runner import run  # noqa: E402
from baselines import scoring  # noqa: E402
from baselines.benchmark import TIERS, run_benchmark  # noqa: E402
from baselines.config import TEST_SEED_BASE, V0_POLICY, TrainConfig  # noqa: E402
from baselines.policy_io import policy_env_settings  # noqa: E402
from baselines.sb3_vec_env import FormationSB3VecEnv  # noqa: E402
from baselines.scoring import evaluate  # noqa: E402
from baselines.train import train  # noqa: E402


@pytest.mark.parametrize("n", [2, 4, 8])
def test_vec_env_shapes_and_sb3_trains_on_it(n):
    # two neighbour slots whatever N: one policy serves every formation size
    sc = scn.generate(n, graph="layered")
    env = FormationSB3VecEnv(num_formations=3, scenario=sc, horizon=2.0, max_neighbours=2)
    assert env.num_envs == 3 * n
    obs = env.reset()
    assert obs.shape == (3 * n, 40) and obs.dtype == np.float32
    env.step_async(np.zeros((3 * n, 3), dtype=np.float32))
    o, r, d, infos = env.step_wait()
    assert o.shape == (3 * n, 40) and r.shape == (3 * n,) and d.shape == (3 * n,)
    assert len(infos) == 3 * n and "cost" in infos[0]
    model = PPO("MlpPolicy", env, n_steps=8, batch_size=24, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=3 * n * 16)
    assert model.num_timesteps >= 3 * n * 16


def test_vec_env_autoresets_whole_formations():
    env = FormationSB3VecEnv(num_formations=2, horizon=0.3)
    first = env.reset()
    for _ in range(3):
        env.step_async(np.zeros((8, 3), dtype=np.float32))
        obs, _, dones, infos = env.step_wait()
    assert dones.all()
    assert infos[0]["TimeLimit.truncated"] is True
    assert "terminal_observation" in infos[5] and infos[5]["episode"]["l"] == 3
    # the restarted formations begin again at t = 0 (same seeds stream -> new seeds)
    assert np.all(env.core.sim.step_index == 0)
    assert obs.shape == first.shape


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_train_save_evaluate_and_resume(tmp_path, algo):
    cfg = TrainConfig(
        algo=algo,
        steps=2048,
        out=str(tmp_path / algo),
        num_formations=2,
        horizon=5.0,
        checkpoint_every=1024,
        n_steps=64,
        batch_size=256,
        learning_starts=256,
        buffer_size=5000,
        tensorboard=False,
    )
    path = train(cfg, progress=False)
    assert path.exists()
    saved = json.loads((tmp_path / algo / "config.json").read_text())
    assert saved["algo"] == algo and saved["steps"] == 2048
    res = evaluate(str(path), "paper", episodes=2, seed=0, horizon=3.0)
    assert len(res["episodes"]) == 2 and np.isfinite(res["summary"]["iae_total"]["mean"])
    ckpts = sorted((tmp_path / algo / "checkpoints").glob(f"{algo}_*_steps.zip"))
    assert ckpts
    resumed = TrainConfig(**{**cfg.to_dict(), "steps": 4096, "resume": str(ckpts[-1])})
    train(resumed, progress=False)
    stats = json.loads((tmp_path / algo / "train_stats.json").read_text())
    assert stats["resumed_from"] >= 1024
    assert stats["timesteps"] >= 4096


def test_evaluate_uses_the_policys_training_authority_and_period(tmp_path):
    # a policy trained at another residual authority and control period must be scored at
    # those, not at the defaults (0.2, 0.1 s): it was silently rescaled before
    cfg = TrainConfig(
        steps=256,
        out=str(tmp_path / "ppo"),
        num_formations=2,
        horizon=3.0,
        control_period=0.2,
        residual_authority=0.5,
        checkpoint_every=128,
        n_steps=16,
        batch_size=64,
        tensorboard=False,
    )
    path = train(cfg, progress=False)
    ckpt = sorted((tmp_path / "ppo" / "checkpoints").glob("*.zip"))[-1]
    for policy in (path, ckpt):  # the config is beside the model, or one level up
        assert policy_env_settings(policy) == {
            "residual_authority": 0.5,
            "control_period": 0.2,
            "reference": "guarded",
            "slot_history": 0,
            "slot_history_stride": 10,
            "oracle_slots": False,
        }
    res = evaluate(str(path), "paper", episodes=1, seed=0, horizon=2.0, record=False)
    assert res["residual_authority"] == 0.5 and res["control_period"] == pytest.approx(0.2)
    assert res["controller"] == "ppc-guarded"  # it was trained on the guarded reference
    same = evaluate(
        str(path), "paper", episodes=1, seed=0, horizon=2.0, record=False,
        residual_authority=0.5, control_period=0.2,
    )  # fmt: skip
    assert same["episodes"][0]["iae"] == res["episodes"][0]["iae"]
    # an explicit value wins (for studies of the authority)
    other = evaluate(
        str(path), "paper", episodes=1, seed=0, horizon=2.0, record=False, residual_authority=0.1
    )
    assert other["residual_authority"] == 0.1
    # no config beside a model: refused (it would act at the defaults without a word) unless
    # the defaults are accepted explicitly
    lone = tmp_path / "lone" / "model.zip"
    lone.parent.mkdir()
    lone.write_bytes(path.read_bytes())
    with pytest.raises(ValueError, match="no training config.json.*--accept-default-settings"):
        policy_env_settings(lone)
    with pytest.raises(ValueError, match="no training config.json"):
        evaluate(str(lone), "paper", episodes=1, horizon=1.0, record=False)
    defaults = {
        "residual_authority": 0.2,
        "control_period": 0.1,
        "reference": "guarded",
        "slot_history": 0,
        "slot_history_stride": 10,
        "oracle_slots": False,
    }
    assert policy_env_settings(lone, accept_defaults=True) == defaults
    (lone.parent / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="training config"):
        policy_env_settings(lone)


def test_iae_held_charges_a_diverged_formation_to_the_horizon():
    # AUV2 starts pitched up at 1.4 rad and pitching at 1 rad/s: it goes over 90 deg at once
    d = scn.tomllib.loads(scn.paper().to_toml())
    d["auv"][1]["eta0"][3], d["auv"][1]["nu0"][3] = 1.4, 1.0
    res = evaluate("reference", scn.from_dict(d), episodes=1, horizon=60.0)
    ep = res["episodes"][0]
    assert ep["diverged"] and ep["duration"] < 1.0
    frozen = np.abs(res["traces"][-1, 0])  # (N, 3): the frozen formation's last true error
    assert np.isfinite(frozen).all() and frozen.sum() > 0
    for c, ax in enumerate("xyz"):
        want = ep["iae"][ax] + (60.0 - ep["duration"]) * frozen[:, c].sum()
        assert ep["iae_held"][ax] == pytest.approx(want, rel=1e-12)
        assert ep["iae_held"][ax] > 5 * ep["iae"][ax]
    # the frozen errors are metres: by t = 60 s the funnel (0.34 m wide) excludes them
    assert ep["funnel_exit_steps_held"] > ep["funnel_exit_steps_total"]
    flat = res["summary"]["iae_held_total"]["mean"]
    assert flat == pytest.approx(sum(ep["iae_held"].values()))
    # nothing diverged: the held IAE is the IAE
    ok = evaluate("reference", "paper", episodes=1, horizon=2.0, record=False)["episodes"][0]
    assert not ok["diverged"] and ok["iae_held"] == ok["iae"]
    assert ok["funnel_exit_steps_held"] == ok["funnel_exit_steps_total"]


@pytest.mark.parametrize("start", ["zero", "first_message"])
def test_held_exit_steps_match_the_kernels_count_for_a_held_error(start):
    # a static leader, no currents, no control: the AUVs rest and their true errors stay what
    # they were, so the kernel's own exit count after step k must equal the held count from k
    from auv_formation_env.controllers import ControllerConfig
    from auv_formation_env.core import Simulation
    from auv_formation_env.runner import held_exit_steps, summarize

    d = scn.tomllib.loads(scn.paper().to_toml())
    d["leader"] = {"x": {"bias": 0.0}, "y": {"bias": 0.0}, "z": {"bias": 0.0}}
    d["disturbance"]["scale"] = 0.0
    for link in d["links"]:
        link["offset"] = {ax: {"bias": v.get("bias", 0.0)} for ax, v in link["offset"].items()}
    d["horizon"] = 60.0
    sc = scn.from_dict(d)
    ctl = ControllerConfig(kind="none", funnel_start=start)
    full = Simulation(sc, controller=ctl)
    full.run()
    part = Simulation(sc, controller=ctl)
    part.advance(400)  # past every AUV's first message, so each funnel clock has started
    np.testing.assert_array_equal(part.o_err, full.o_err)  # the errors did not move
    held = held_exit_steps(part, 0, part.o_err[0], 60.0)
    total = summarize(full, 0)["funnel_exit_steps_total"]
    assert 0 < held < total
    assert summarize(part, 0)["funnel_exit_steps_total"] + held == total
    assert held_exit_steps(part, 0, part.o_err[0], 4.0) == 0  # nothing left to count


def test_evaluate_reference_equals_the_closed_loop_runner():
    res = evaluate("reference", "paper", episodes=1, seed=0, horizon=30.0, record=False)
    m = run(scn.paper(), horizon=30.0, seed=0).metrics
    got = res["episodes"][0]
    for key in ("iae", "max_sum_abs_error", "max_abs_input", "funnel_exit_steps"):
        assert got[key] == m[key], key


def test_evaluate_cli_writes_results(tmp_path):
    out = tmp_path / "eval"
    args = ["evaluate", "--policy", "backstepping", "--episodes", "2", "--horizon", "3"]
    assert cli(args + ["--out", str(out)]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["controller"] == "backstepping" and len(doc["episodes"]) == 2
    assert (out / "results.csv").read_text().startswith("episode,seed,iae_x")
    assert len(list(out.glob("episode_*.png"))) == 2
    assert cli(["evaluate", "--policy", "missing.zip", "--out", str(out)]) == 2


def test_benchmark_quick_suite(tmp_path):
    rows = run_benchmark("quick", out=tmp_path, episodes=2, horizon=3.0)
    tiers = {r["tier"] for r in rows}
    assert tiers == {"paper", "loss_50"}
    table = (tmp_path / "table.md").read_text()
    assert "PPC + RSIOP" in table and "+-" in table
    assert (tmp_path / "iae.png").exists() and (tmp_path / "results.csv").exists()


def test_sigterm_saves_a_checkpoint_and_auto_resume_continues(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    cmd = [
        sys.executable, "-m", "baselines.train", "--algo", "ppo", "--steps", "50000000",
        "--num-formations", "2", "--horizon", "5", "--n-steps", "64", "--batch-size", "256",
        "--tensorboard", "false", "--out", str(out), "--quiet",
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    while not (out / "config.json").exists() and time.time() < deadline:
        time.sleep(0.5)
    time.sleep(8.0)  # let it learn a little
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 128 + signal.SIGTERM, stderr  # never 0: the model is not done
    assert "interrupted by signal" in stdout and "Traceback" not in stderr
    stats = json.loads((out / "train_stats.json").read_text())
    assert stats["interrupted_by_signal"] == signal.SIGTERM
    ckpts = list((out / "checkpoints").glob("ppo_*_steps.zip"))
    assert ckpts and not (out / "model.zip").exists()
    done = stats["timesteps"]
    cfg = TrainConfig.load(out / "config.json")
    cfg.steps = done + 512
    cfg.resume = "auto"
    train(cfg, progress=False)
    stats = json.loads((out / "train_stats.json").read_text())
    assert stats["resumed_from"] == done and stats["timesteps"] >= done + 512
    assert (out / "model.zip").exists()


def test_benchmark_resumes_finished_cells(tmp_path, monkeypatch):
    run_benchmark("quick", policies=["reference"], out=tmp_path, episodes=2, horizon=2.0)
    cells = sorted((tmp_path / "cells").glob("*.json"))
    assert len(cells) == 2

    def fail(*a, **k):
        raise AssertionError("recomputed a finished cell")

    monkeypatch.setattr(scoring, "evaluate", fail)
    rows = run_benchmark("quick", policies=["reference"], out=tmp_path, episodes=2, horizon=2.0)
    assert len(rows) == 2
    with pytest.raises(AssertionError, match="recomputed"):  # other settings: not reused
        run_benchmark("quick", policies=["reference"], out=tmp_path, episodes=3, horizon=2.0)


def test_benchmark_recomputes_a_cell_whose_tier_changed(tmp_path, monkeypatch):
    import baselines.benchmark as bm

    run_benchmark("quick", policies=["reference"], out=tmp_path, episodes=2, horizon=2.0)
    changed = dict(bm.TIERS)
    changed["paper"] = bm.Tier(
        "paper",
        "other",
        randomize=RandomizeSpec(
            delay=None, loss=(0.0, 0.0), current_scale=(1.0, 1.0), shapes=(), initial_spread=0.5
        ),
    )
    monkeypatch.setattr(bm, "TIERS", changed)

    def fail(*a, **k):
        raise AssertionError("recomputed")

    monkeypatch.setattr(scoring, "evaluate", fail)
    with pytest.raises(AssertionError, match="recomputed"):
        run_benchmark("quick", policies=["reference"], out=tmp_path, episodes=2, horizon=2.0)


@pytest.mark.parametrize("tier", [t for t in TIERS if t != "paper"])
def test_every_tier_but_the_papers_draws_distinct_episodes(tier):
    """Ten copies of one trajectory would show a CI of 0: each test episode must differ."""
    t = TIERS[tier]
    res = evaluate(
        "reference", t.scenario(), episodes=2, seed=TEST_SEED_BASE, horizon=8.0,
        randomize=t.randomize, record=False,
    )  # fmt: skip
    a, b = (ep["iae"] for ep in res["episodes"])
    assert a != b


def test_evaluate_cli_skips_a_finished_run(tmp_path, capsys):
    out = tmp_path / "e"
    args = ["evaluate", "--policy", "reference", "--episodes", "1", "--horizon", "1"]
    assert cli(args + ["--out", str(out), "--no-plots"]) == 0
    first = (out / "results.json").stat().st_mtime_ns
    assert cli(args + ["--out", str(out), "--no-plots"]) == 0
    assert "nothing to do" in capsys.readouterr().out
    assert (out / "results.json").stat().st_mtime_ns == first


def test_profile_training_reports_the_environment_share(capsys):
    import re

    from baselines import profile_training

    assert profile_training.main(["--steps", "256"]) == 0
    out = capsys.readouterr().out
    m = re.search(
        r"PPO (\d+) timesteps in ([\d.]+) s .*environment ([\d.]+) s = ([\d.]+) % of the wall "
        r"time \((\d+) step_wait and (\d+) reset calls timed\)",
        out,
    )
    assert m, out
    timesteps, total, env_s, share = int(m[1]), float(m[2]), float(m[3]), float(m[4])
    calls, resets = int(m[5]), int(m[6])
    # every VecEnv step of the run was timed (128 transitions each, 256 timesteps asked, one
    # rollout of n_steps = 128 per slot: 16384), and the one reset of learn()
    assert timesteps == 128 * 128 and calls == timesteps // 128 and resets == 1
    assert 0.0 < env_s < total and abs(share - 100.0 * env_s / total) <= 100 * 0.1 / total + 0.1
    ms = re.search(r"environment ([\d.]+) ms, SB3 ([\d.]+) ms", out)
    env_ms, sb3_ms = float(ms[1]), float(ms[2])
    assert env_ms * calls == pytest.approx(1e3 * env_s, abs=0.05 * calls + 50)
    assert (env_ms + sb3_ms) * calls == pytest.approx(1e3 * total, abs=0.01 * calls + 50)
    assert "per VecEnv step (128 transitions)" in out
    # the v0 policy's own settings, not the dataclass defaults
    shipped = json.loads(profile_training.V0_CONFIG.read_text())
    assert f"'n_epochs': {shipped['n_epochs']}" in out
    assert f"'num_formations': {shipped['num_formations']}" in out


def test_profile_training_takes_any_ppo_config(tmp_path, capsys):
    from baselines import profile_training

    path = tmp_path / "config.json"
    TrainConfig(n_epochs=1, num_formations=2, net_arch=[8], batch_size=256).save(path)
    assert profile_training.main(["--steps", "64", "--config", str(path)]) == 0
    out = capsys.readouterr().out
    assert "'n_epochs': 1" in out and "'net_arch': [8]" in out
    assert "per VecEnv step (8 transitions)" in out
    TrainConfig(algo="sac").save(path)
    with pytest.raises(SystemExit) as info:
        profile_training.main(["--config", str(path)])
    assert info.value.code == 2
    assert "sac config" in capsys.readouterr().err


def test_both_shipped_policies_load_and_act_with_their_own_authority():
    from baselines.config import V0_POLICY_A03

    want = {V0_POLICY: 0.2, V0_POLICY_A03: 0.3}
    iae = {}
    for path, authority in want.items():
        assert path.exists(), path
        # trained before v1: on the paper's controller, and scored on it
        assert policy_env_settings(path) == {
            "residual_authority": authority,
            "control_period": 0.1,
            "reference": "paper",
            "slot_history": 0,
            "slot_history_stride": 10,
            "oracle_slots": False,
        }
        res = evaluate(str(path), "paper", episodes=1, seed=0, horizon=5.0, record=False)
        assert res["residual_authority"] == authority
        iae[path] = res["episodes"][0]["iae"]
        # each differs from the reference: the residual acts
        ref = evaluate("reference", "paper", episodes=1, seed=0, horizon=5.0, record=False)
        assert iae[path] != ref["episodes"][0]["iae"]
    assert iae[V0_POLICY] != iae[V0_POLICY_A03]


def _tiny(out, **kw) -> TrainConfig:
    base = dict(
        steps=256, out=str(out), num_formations=2, horizon=3.0, checkpoint_every=128,
        n_steps=16, batch_size=64, tensorboard=False,
    )  # fmt: skip
    base.update(kw)
    return TrainConfig(**base)


def test_a_run_owns_its_directory_and_auto_resume_skips_another_runs_checkpoints(tmp_path):
    import shutil

    from baselines.rundir import RunDirectoryError, checkpoint_info

    a, b = tmp_path / "a", tmp_path / "b"
    train(_tiny(a, steps=512), progress=False)
    train(_tiny(b, seed=1), progress=False)
    run_b = json.loads((b / "config.json").read_text())["run_id"]
    assert run_b and run_b != json.loads((a / "config.json").read_text())["run_id"]
    # a fresh run into a directory holding a run is refused, naming the ways out
    with pytest.raises(RunDirectoryError, match="--resume auto.*--overwrite"):
        train(_tiny(b, seed=2), progress=False)
    # run A's newest checkpoint (512 steps) lands in B's directory: auto-resume must not take it
    shutil.copy(a / "checkpoints" / "ppo_512_steps.zip", b / "checkpoints" / "ppo_512_steps.zip")
    train(_tiny(b, seed=1, steps=384, resume="auto"), progress=False)
    stats = json.loads((b / "train_stats.json").read_text())
    assert stats["resumed_from"] == 256 and stats["run_id"] == run_b
    assert checkpoint_info(b / "model.zip")["run_id"] == run_b
    assert json.loads((b / "config.json").read_text())["run_id"] == run_b
    for ck in (b / "checkpoints").glob("ppo_*_steps.zip"):
        want = checkpoint_info(a / "checkpoints" / "ppo_512_steps.zip")["run_id"]
        assert checkpoint_info(ck)["run_id"] == (want if ck.name == "ppo_512_steps.zip" else run_b)
    # --overwrite replaces the run: a new id, the old checkpoints gone
    train(_tiny(b, seed=3), progress=False, overwrite=True)
    assert json.loads((b / "config.json").read_text())["run_id"] not in (run_b, None)
    assert not (b / "checkpoints" / "ppo_512_steps.zip").exists()


def test_auto_resume_falls_back_when_the_newest_checkpoint_is_truncated(tmp_path, capsys):
    out = tmp_path / "run"
    train(_tiny(out), progress=False)
    for f in (out / "checkpoints" / "ppo_256_steps.zip", out / "model.zip"):
        data = f.read_bytes()
        f.write_bytes(data[: len(data) // 2])  # a disk-full or killed copy
    train(_tiny(out, steps=384, resume="auto"), progress=False)
    stats = json.loads((out / "train_stats.json").read_text())
    assert stats["resumed_from"] == 128
    assert stats["resumed_from_checkpoint"].endswith("ppo_128_steps.zip")
    assert "trying the previous checkpoint" in capsys.readouterr().out


def test_resume_refuses_another_algorithms_checkpoint_and_bad_booleans(tmp_path, capsys):
    out = tmp_path / "run"
    train(_tiny(out), progress=False)
    ck = str(out / "checkpoints" / "ppo_128_steps.zip")
    args = ["train", "--algo", "sac", "--resume", ck, "--out", str(tmp_path / "s"), "--quiet"]
    assert cli(args + ["--tensorboard", "false"]) == 2
    err = capsys.readouterr().err
    assert "is a ppo checkpoint; this is --algo sac" in err and "Traceback" not in err
    for flag in ("--tensorboard", "--normalize-reward"):
        with pytest.raises(SystemExit) as info:
            cli(["train", flag, "flase", "--out", str(tmp_path / "x")])
        assert info.value.code == 2
        assert "expected true or false, got 'flase'" in capsys.readouterr().err


def test_the_progress_bar_ends_at_the_step_count_the_run_reaches(tmp_path, capsys):
    from baselines.train import planned_timesteps

    cfg = _tiny(tmp_path / "run", steps=200)  # not a multiple of the 128-step rollout
    train(cfg, progress=True)
    done = json.loads((tmp_path / "run" / "train_stats.json").read_text())["timesteps"]
    assert done == planned_timesteps(cfg, 0, 8) == 256
    err = capsys.readouterr().err
    counts = [tuple(map(int, m)) for m in __import__("re").findall(r"(\d+)/(\d+) \[", err)]
    assert counts and all(n <= total == 256 for n, total in counts)
    assert counts[-1] == (256, 256)


def test_evaluate_recomputes_when_the_scenario_file_is_edited(tmp_path, capsys):
    path = tmp_path / "my.toml"
    d = scn.tomllib.loads(scn.paper().to_toml())
    path.write_text(scn.Scenario.to_toml(scn.from_dict(d)))
    out = tmp_path / "e"
    args = ["evaluate", "--policy", "reference", "--scenario", str(path), "--episodes", "1"]
    args += ["--horizon", "4", "--out", str(out), "--no-plots"]
    assert cli(args) == 0
    first = json.loads((out / "results.json").read_text())["summary"]["iae_total"]["mean"]
    assert cli(args) == 0 and "nothing to do" in capsys.readouterr().out
    for link in d["links"][1:]:  # the delays, longer
        link["delay"]["bias"] += 1.0
    path.write_text(scn.from_dict(d).to_toml())
    assert cli(args) == 0
    assert "nothing to do" not in capsys.readouterr().out
    second = json.loads((out / "results.json").read_text())["summary"]["iae_total"]["mean"]
    fresh = tmp_path / "fresh"
    assert cli(args[:-3] + ["--out", str(fresh), "--no-plots"]) == 0
    assert (
        second == json.loads((fresh / "results.json").read_text())["summary"]["iae_total"]["mean"]
    )
    assert second != first


def test_benchmark_recomputes_a_cell_when_the_policys_config_changes(tmp_path, monkeypatch):
    import shutil

    pol = tmp_path / "pol"
    pol.mkdir()
    for name in ("model.zip", "config.json"):
        shutil.copy(V0_POLICY.parent / name, pol / name)
    kw = dict(policies=[str(pol / "model.zip")], out=tmp_path / "b", episodes=1, horizon=1.0)
    run_benchmark("quick", **kw)

    def fail(*a, **k):
        raise AssertionError("recomputed")

    monkeypatch.setattr(scoring, "evaluate", fail)
    run_benchmark("quick", **kw)  # same policy, same config: the cells are reused
    cfg = json.loads((pol / "config.json").read_text())
    cfg["residual_authority"] = 0.3
    (pol / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(AssertionError, match="recomputed"):
        run_benchmark("quick", **kw)


def test_a_corrupt_benchmark_cell_is_recomputed(tmp_path, capsys):
    kw = dict(policies=["reference"], out=tmp_path, episodes=1, horizon=1.0)
    first = run_benchmark("quick", **kw)
    for cell, junk in zip(
        sorted((tmp_path / "cells").glob("*.json")), ("[1, 2]", '{"key'), strict=True
    ):
        cell.write_text(junk)
    again = run_benchmark("quick", **kw)
    assert capsys.readouterr().out.count("ignoring the unreadable cell") == 2
    assert [r["summary"] for r in again] == [r["summary"] for r in first]


def _crafted_policy(tmp_path, **entries):
    """The shipped model with pickled entries replaced by ones that create a marker file."""
    import base64
    import io
    import os
    import pickle
    import shutil
    import zipfile

    marker = tmp_path / "code_ran"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    blob = base64.b64encode(pickle.dumps(Payload())).decode()
    pol = tmp_path / "crafted"
    pol.mkdir(exist_ok=True)
    shutil.copy(V0_POLICY.parent / "config.json", pol / "config.json")
    buf = io.BytesIO()
    with zipfile.ZipFile(V0_POLICY) as zin, zipfile.ZipFile(buf, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "data":
                doc = json.loads(data)
                for key in entries:
                    doc.setdefault(key, {":type:": "x"})[":serialized:"] = blob
                data = json.dumps(doc).encode()
            zout.writestr(item, data)
    (pol / "model.zip").write_bytes(buf.getvalue())
    return pol / "model.zip", marker


def test_a_crafted_policy_file_does_not_run_its_code(tmp_path, capsys):
    path, marker = _crafted_policy(tmp_path, lr_schedule=1, observation_space=1)
    args = ["evaluate", "--policy", str(path), "--episodes", "1", "--horizon", "1", "--no-plots"]
    assert cli(args + ["--out", str(tmp_path / "e")]) == 0  # rebuilt from plain data: it runs
    assert not marker.exists()
    # an entry that can only be unpickled is refused, naming the way to load trusted files
    path, marker = _crafted_policy(tmp_path, payload=1)
    assert cli(args[:2] + [str(path)] + args[3:] + ["--out", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err
    assert "'payload' is a pickle" in err and "--allow-pickle" in err and not marker.exists()
    for cmd in ("evaluate", "benchmark", "train"):
        with pytest.raises(SystemExit):
            cli([cmd, "--help"])
        assert "can run code when loaded" in capsys.readouterr().out


def test_a_loaded_policy_acts_as_sb3_loads_it():
    from baselines.policy_io import load_sb3

    obs = np.random.default_rng(0).uniform(-3, 3, (64, 40)).astype(np.float32)
    a = PPO.load(V0_POLICY, device="cpu").predict(obs, deterministic=True)[0]
    b = load_sb3(V0_POLICY).predict(obs, deterministic=True)[0]
    np.testing.assert_array_equal(a, b)


def test_policies_that_are_pickles_or_do_not_fit_are_refused(tmp_path, capsys):
    from baselines.policy_io import UnsafePolicyError, load_policy

    rl = tmp_path / "rllib"
    rl.mkdir()
    (rl / "AUV_FORMATION_RLLIB").write_text("shared")
    with pytest.raises(UnsafePolicyError, match="RLlib checkpoint.*--allow-pickle"):
        load_policy(rl)
    # a policy of another environment (Pendulum: 3 observations, 1 action)
    pend = tmp_path / "pend"
    pend.mkdir()
    PPO("MlpPolicy", "Pendulum-v1", n_steps=16, batch_size=16, device="cpu").save(pend / "m.zip")
    TrainConfig().save(pend / "config.json")
    args = ["evaluate", "--policy", str(pend / "m.zip"), "--episodes", "1", "--horizon", "1"]
    assert cli(args + ["--out", str(tmp_path / "e")]) == 2
    err = capsys.readouterr().err
    assert "was not trained on this environment: it observes shape (3,)" in err
    assert "max_neighbours" not in err


def test_configs_saved_before_the_guarded_reference_mean_the_paper(tmp_path):
    """A training config without 'reference' (every policy trained before v1) rides on the
    paper's controller, as it was trained; new configs default to the guarded one."""
    import json

    from baselines.config import TrainConfig

    cfg = TrainConfig()
    assert cfg.reference == "guarded" and cfg.controller().guards is not None
    doc = cfg.to_dict()
    del doc["reference"]
    (tmp_path / "config.json").write_text(json.dumps(doc))
    old = TrainConfig.load(tmp_path / "config.json")
    assert old.reference == "paper" and old.controller().guards is None
    with pytest.raises(ValueError, match="reference must be one of"):
        TrainConfig(reference="best")


def test_training_reward_weights_reach_the_env_and_old_configs_keep_the_envs_reward(tmp_path):
    """The config's reward weights are the training env's RewardConfig (the IAE-integrand term
    changes the reward by exactly w_abs * sum |e|); a config saved before the weights existed
    trains on the envs' reward; negative weights are refused naming the field."""
    import json

    from auv_formation_env.env_core import RewardConfig
    from baselines.train import make_env

    base = dict(num_formations=2, horizon=2.0, scenario="paper")
    plain = make_env(TrainConfig(**base))
    weighted = make_env(TrainConfig(**base, reward_abs=0.5, reward_exit=2.0))
    assert plain.core.reward_config == RewardConfig()
    assert weighted.core.reward_config == RewardConfig(exit_penalty=2.0, w_abs=0.5)
    for env in (plain, weighted):
        env.reset()
    act = np.zeros((plain.num_envs, 3))
    for _ in range(3):
        plain.step_async(act)
        _, r0, _, info = plain.step_wait()
        weighted.step_async(act)
        _, r1, _, _ = weighted.step_wait()
    err = plain.core.sim.o_err.reshape(-1, 3)  # the true error, slot order = formation, AUV
    outside = np.array([i["cost"] for i in info])
    expect = r0 + 10.0 * outside - 2.0 * outside - 0.5 * np.abs(err).sum(axis=1)
    assert np.abs(err).sum() > 0.1  # the term is not vacuous here
    np.testing.assert_allclose(r1, expect, rtol=1e-5, atol=1e-5)  # float32 rewards
    doc = TrainConfig().to_dict()
    for k in ("reward_error", "reward_effort", "reward_exit", "reward_abs"):
        del doc[k]
    (tmp_path / "config.json").write_text(json.dumps(doc))
    assert TrainConfig.load(tmp_path / "config.json").reward() == RewardConfig()
    with pytest.raises(ValueError, match="reward_abs must be a finite number >= 0"):
        TrainConfig(reward_abs=-0.1)
    with pytest.raises(ValueError, match="reward_exit must be a finite number >= 0"):
        TrainConfig(reward_exit=float("nan"))


def test_training_on_several_sizes_concatenates_one_core_per_size():
    """--sizes: one core per size, its slots one after the other; each part steps exactly as
    the same core alone (seeded seed + k * stride); bad sizes and mismatched envs are refused."""
    from baselines.config import SIZE_SEED_STRIDE, fleet_scenario
    from baselines.sb3_vec_env import ConcatSB3VecEnv
    from baselines.train import make_env, train_distribution

    cfg = TrainConfig(num_formations=4, sizes=[4, 8], horizon=1.0, seed=3)
    assert cfg.formations_per_size() == {4: 4, 8: 2}
    env = make_env(cfg)
    assert isinstance(env, ConcatSB3VecEnv) and env.num_envs == 4 * 4 + 2 * 8
    common = dict(horizon=1.0, residual_authority=0.2, action_mode="residual")
    common.update(controller=cfg.controller(), randomize=train_distribution())
    alone = [
        FormationSB3VecEnv(num_formations=4, seed=3, **common),
        FormationSB3VecEnv(
            num_formations=2, seed=3 + SIZE_SEED_STRIDE, scenario=fleet_scenario(8), **common
        ),
    ]
    rng = np.random.default_rng(0)
    obs = env.reset()
    obs_alone = np.concatenate([e.reset() for e in alone])
    np.testing.assert_array_equal(obs, obs_alone)
    ended = 0
    for _ in range(12):  # past the 1 s horizon: both parts restart their formations
        act = rng.uniform(-1, 1, (env.num_envs, 3)).astype(np.float32)
        env.step_async(act)
        obs, rew, done, infos = env.step_wait()
        alone[0].step_async(act[:16])
        alone[1].step_async(act[16:])
        parts = [e.step_wait() for e in alone]
        np.testing.assert_array_equal(obs, np.concatenate([p[0] for p in parts]))
        np.testing.assert_array_equal(rew, np.concatenate([p[1] for p in parts]))
        np.testing.assert_array_equal(done, np.concatenate([p[2] for p in parts]))
        assert len(infos) == env.num_envs
        ended += int(done.sum())
    assert ended == env.num_envs  # every slot restarted once, at 1 s
    assert TrainConfig().sizes == [4] and isinstance(make_env(TrainConfig()), FormationSB3VecEnv)
    for bad in ([], [4, 4], [1], [4.0], "4"):
        with pytest.raises(ValueError, match="sizes must be distinct integers >= 2"):
            TrainConfig(sizes=bad)
    with pytest.raises(ValueError, match="need scenario 'randomized'"):
        TrainConfig(sizes=[4, 8], scenario="paper")
    small = FormationSB3VecEnv(num_formations=1, max_neighbours=3)
    with pytest.raises(ValueError, match="same max_neighbours"):
        ConcatSB3VecEnv([alone[0], small])


def test_validation_split_is_its_own_seed_range(tmp_path, capsys):
    """benchmarks/validate.py scores on episodes seeded from VALIDATION_SEED_BASE (neither the
    training's small seeds nor the test range), reuses its cells, and prints the gap closed."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "benchmarks" / "validate.py"
    spec = importlib.util.spec_from_file_location("validate", path)
    val = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(val)
    assert 1_000_000 < val.VALIDATION_SEED_BASE < TEST_SEED_BASE
    tier = TIERS["loss_50"]
    row = val.cell("loss_50", "ppc-guarded", 2, 2.0, tmp_path)
    direct = evaluate(
        "ppc-guarded",
        tier.scenario(),
        episodes=2,
        seed=val.VALIDATION_SEED_BASE,
        horizon=2.0,
        randomize=tier.randomize,
        record=False,
    )
    got = row["summary"]["iae_held_total"]["mean"]
    assert got == pytest.approx(direct["summary"]["iae_held_total"]["mean"], rel=1e-12)
    test_range = evaluate(
        "ppc-guarded", tier.scenario(), episodes=2, seed=TEST_SEED_BASE, horizon=2.0,
        randomize=tier.randomize, record=False,
    )  # fmt: skip
    assert got != test_range["summary"]["iae_held_total"]["mean"]
    assert val.cell("loss_50", "ppc-guarded", 2, 2.0, tmp_path) == row  # from its cell
    assert val.main(["--out", str(tmp_path), "--episodes", "2", "--horizon", "2",
                     "--tiers", "loss_50"]) == 0  # fmt: skip
    assert "loss_50" in capsys.readouterr().out
    assert val.main(["--out", str(tmp_path), "--policy", str(tmp_path / "none.zip")]) == 2


def test_checkpoint_selection_on_the_validation_split(tmp_path, capsys):
    """--select scores every checkpoint and the final model on SELECT_TIERS (not paper), makes
    the best one model.zip, keeps the final model as model_final.zip, records every score, and
    selects from the same candidates when run again."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "benchmarks" / "validate.py"
    spec = importlib.util.spec_from_file_location("validate", path)
    val = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(val)
    assert "paper" not in val.SELECT_TIERS
    cfg = TrainConfig(
        steps=256, out=str(tmp_path / "run"), num_formations=1, horizon=2.0,
        checkpoint_every=128, n_steps=32, batch_size=64, tensorboard=False,
    )  # fmt: skip
    train(cfg, progress=False)
    run = tmp_path / "run"
    final = (run / "model.zip").read_bytes()
    rec = val.select(run, tmp_path / "cells", episodes=1, horizon=1.0)
    files = [c["file"] for c in rec["candidates"]]
    assert files[-1] == "model_final.zip" and len(files) >= 3
    assert all(set(c["gap_closed"]) == set(val.SELECT_TIERS) for c in rec["candidates"])
    best = max(rec["candidates"], key=lambda c: c["score"])
    assert rec["chosen"] == best["file"]
    src = (
        run / "model_final.zip"
        if best["file"] == "model_final.zip"
        else run / "checkpoints" / best["file"]
    )
    assert (run / "model.zip").read_bytes() == src.read_bytes()
    assert (run / "model_final.zip").read_bytes() == final  # nothing the user made is lost
    assert json.loads((run / "selection.json").read_text()) == rec
    again = val.select(run, tmp_path / "cells", episodes=1, horizon=1.0)
    assert [c["file"] for c in again["candidates"]] == files and again["chosen"] == rec["chosen"]
    assert (run / "model_final.zip").read_bytes() == final
    assert val.main(["--out", str(tmp_path / "cells"), "--select", str(tmp_path)]) == 2
    assert "has no model.zip" in capsys.readouterr().err


def test_benchmark_figure_takes_an_interval_that_misses_its_estimate(tmp_path):
    """A percentile interval that does not contain the IQM (seen on n8 with the paper's
    controller) draws a bar with a zero-length error bar instead of raising."""
    from baselines import benchmark

    def row(tier, iqm, lo, hi):
        return {
            "tier": tier,
            "policy": "p",
            "summary": {"iae_held_total": {"iqm": iqm, "iqm_ci95": [lo, hi]}},
        }

    benchmark._figure([row("a", 10.0, 11.0, 12.0), row("b", 5.0, 4.0, 6.0)], tmp_path / "f.png")
    assert (tmp_path / "f.png").stat().st_size > 0


def test_overwrite_deletes_only_what_a_run_wrote(tmp_path):
    """Issue 27, item 3: --overwrite on a folder holding no run deleted all of checkpoints/ and
    tb/ (a user's checkpoints/resnet_epoch90.pt too)."""
    from baselines.rundir import RunDirectoryError

    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    (out / "tb").mkdir()
    mine = [out / "checkpoints" / "resnet_epoch90.pt", out / "tb" / "notes.txt"]
    for f in mine:
        f.write_text("a user's file")
    with pytest.raises(RunDirectoryError, match="holds files but no run"):
        train(_tiny(out), progress=False, overwrite=True)
    assert all(f.read_text() == "a user's file" for f in mine)
    # beside a real run: the run's files go, the user's stay
    for f in mine:
        f.unlink()
        f.parent.rmdir()
    train(_tiny(out), progress=False)
    (out / "tb").mkdir(exist_ok=True)
    for f in mine:
        f.write_text("a user's file")
    assert (out / "checkpoints" / "ppo_256_steps.zip").exists()
    train(_tiny(out, steps=128, seed=4), progress=False, overwrite=True)
    assert all(f.read_text() == "a user's file" for f in mine)
    assert not (out / "checkpoints" / "ppo_256_steps.zip").exists()
    assert (out / "checkpoints" / "ppo_128_steps.zip").exists()


def test_one_training_per_run_folder(tmp_path):
    """Issue 27, item 5: two processes trained into one folder at once (one run id, each
    overwriting the other's checkpoints, both exit 0)."""
    import json
    import os
    import socket
    import subprocess
    import sys

    from baselines.rundir import LOCK_NAME, RunDirectoryError

    out = tmp_path / "run"
    out.mkdir()
    host = socket.gethostname()
    (out / LOCK_NAME).write_text(json.dumps({"pid": os.getpid(), "host": host}))  # alive
    with pytest.raises(RunDirectoryError, match=f"in use by another training \\(pid {os.getpid()}"):
        train(_tiny(out), progress=False)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    (out / LOCK_NAME).write_text(json.dumps({"pid": int(dead), "host": host}))
    with pytest.raises(RunDirectoryError, match="not running .* delete"):
        train(_tiny(out), progress=False)
    assert not (out / "config.json").exists()  # refused before anything was written
    (out / LOCK_NAME).unlink()
    train(_tiny(out), progress=False)
    assert not (out / LOCK_NAME).exists()  # released at the end


def test_a_resume_keeps_the_runs_settings(tmp_path, capsys):
    """Issue 27, item 4: a run trained at residual authority 0.5, resumed without the flag,
    continued at 0.2 and rewrote config.json; a changed learning rate was written, not used."""
    from baselines.rundir import RunDirectoryError

    out = tmp_path / "run"
    train(_tiny(out, residual_authority=0.5), progress=False)
    before = json.loads((out / "config.json").read_text())
    # the command line without the flag: the run's 0.5 is kept (not the default 0.2)
    assert cli(["train", "--resume", "auto", "--steps", "384", "--out", str(out), "--quiet"]) == 0
    after = json.loads((out / "config.json").read_text())
    assert after["residual_authority"] == 0.5 and after["steps"] == 384
    assert {k: v for k, v in after.items() if k not in ("steps", "resume")} == {
        k: v for k, v in before.items() if k not in ("steps", "resume")
    }
    # a changed setting is refused, naming it, and nothing is rewritten
    assert cli(["train", "--resume", "auto", "--residual-authority", "0.9", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "residual_authority 0.9 (the run's: 0.5)" in err
    assert json.loads((out / "config.json").read_text()) == after
    with pytest.raises(RunDirectoryError, match=r"learning_rate 0.01 \(the run's: 0.0003\)"):
        train(_tiny(out, residual_authority=0.5, resume="auto", learning_rate=0.01))


def test_a_model_beside_another_runs_config_is_refused(tmp_path):
    """Issue 27, item 4: evaluate never compared the zip's run id with the config.json beside
    it, so a model copied into another run's folder was scored with that run's settings."""
    import shutil
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "baselines/policies/ppo_guarded_iae"
    shutil.copy(root / "seed_0" / "model.zip", tmp_path / "model.zip")
    shutil.copy(root / "seed_1" / "config.json", tmp_path / "config.json")
    with pytest.raises(ValueError, match="is a model of run .* but the config.json found for it"):
        policy_env_settings(tmp_path / "model.zip")
    shutil.copy(root / "seed_0" / "config.json", tmp_path / "config.json")
    assert policy_env_settings(tmp_path / "model.zip")["residual_authority"] > 0


def test_a_cached_cell_must_agree_with_its_episodes(tmp_path, capsys):
    """Issue 27, item 14: a cell missing summary.success crashed with a KeyError, and a
    hand-edited IQM of -5 was accepted; both are recomputed now, saying so."""
    kw = dict(policies=["reference"], out=tmp_path, episodes=2, horizon=1.0)
    first = run_benchmark("quick", **kw)
    a, b = sorted((tmp_path / "cells").glob("*.json"))
    doc = json.loads(a.read_text())
    del doc["row"]["summary"]["success"]
    a.write_text(json.dumps(doc))
    doc = json.loads(b.read_text())
    doc["row"]["summary"]["iae_held_total"]["iqm"] = -5.0
    b.write_text(json.dumps(doc))
    again = run_benchmark("quick", **kw)
    out = capsys.readouterr().out
    assert out.count("ignoring the unreadable cell") == 2 and "does not match its episodes" in out
    assert [r["summary"] for r in again] == [r["summary"] for r in first]
