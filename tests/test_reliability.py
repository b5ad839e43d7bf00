"""Reliability (issue 19): bounded memory, output sets, divergence, signals, file modes."""

from __future__ import annotations

import numpy as np
import pytest

from auv_formation_env import runner
from auv_formation_env import scenario as scn
from auv_formation_env.cli import main as cli


def test_a_run_whose_records_would_not_fit_is_refused_with_the_numbers(capsys):
    # 1e7 s of the paper scenario: numpy was asked for 298 GiB and died with a traceback
    assert (
        cli(["simulate", "--scenario", "paper", "--horizon", "1e7", "--out", "x", "--quiet"]) == 2
    )
    err = capsys.readouterr().err
    assert "the records of this run would need 1,438.0 GiB (1000000001 records" in err
    assert "GiB of memory is available" in err and "--record-every" in err
    assert "Traceback" not in err


def test_the_offered_record_stride_fits(monkeypatch):
    sc = scn.paper()
    need = runner.record_bytes(501, 1, 4, 4)  # 5 s at every step
    monkeypatch.setattr(runner, "available_memory", lambda: need)  # half of it may be used
    with pytest.raises(runner.MemoryBudgetError) as info:
        runner.run(sc, horizon=5.0)
    stride = int(str(info.value).split("--record-every ")[1].split(":")[0])
    assert stride == 3  # 168 records of 1544 bytes fit in need / 2, 251 do not
    assert runner.record_bytes(500 // stride + 1, 1, 4, 4) <= need / 2
    assert runner.record_bytes(500 // (stride - 1) + 1, 1, 4, 4) > need / 2
    res = runner.run(sc, horizon=5.0, record_every=stride)
    assert res.records.t.size == 500 // stride + 1


def test_evaluate_traces_that_would_not_fit_are_refused(monkeypatch):
    from baselines.scoring import evaluate

    monkeypatch.setattr(runner, "available_memory", lambda: 1000)
    with pytest.raises(runner.MemoryBudgetError, match="--no-plots"):
        evaluate("reference", "paper", episodes=1, horizon=1.0)
    assert evaluate("reference", "paper", episodes=1, horizon=1.0, record=False)["episodes"]


# --------------------------------------------------------------------------- output sets


def _snapshot(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


@pytest.mark.long
def test_an_interrupted_reproduce_leaves_the_previous_set_untouched(tmp_path, monkeypatch, capsys):
    import auv_formation_env.report as report

    out = tmp_path / "out"
    args = ["reproduce", "--out", str(out), "--horizon", "2", "--quiet"]
    assert cli(args) == 0
    before = _snapshot(out)
    assert {"metrics.json", "report.md", "manifest.json", "fig06_trajectories.png"} <= set(before)

    def interrupted(*a, **k):  # Ctrl-C after metrics.json was written, before report.md
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "render_report", interrupted)
    assert cli(["reproduce", "--out", str(out), "--horizon", "3", "--quiet", "--no-figures"]) == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "interrupted; nothing was written" in err
    assert _snapshot(out) == before  # old and new files never mixed
    assert [p.name for p in out.iterdir() if p.is_dir()] == []  # no staging left
    monkeypatch.undo()
    # a complete --no-figures run replaces the set: the old figures go
    assert cli(["reproduce", "--out", str(out), "--horizon", "3", "--quiet", "--no-figures"]) == 0
    assert set(_snapshot(out)) == {"metrics.json", "report.md", "manifest.json"}
    from auv_formation_env.atomic import read_manifest

    man = read_manifest(out, verify=True)
    assert man is not None and set(man["files"]) == {"metrics.json", "report.md"}


def test_files_of_no_output_set_are_left_alone_and_a_set_without_manifest_is_not_trusted(
    tmp_path, capsys
):
    import json

    out = tmp_path / "e"
    (tmp_path / "e").mkdir()
    (out / "notes.txt").write_text("mine")
    args = ["evaluate", "--policy", "reference", "--episodes", "1", "--horizon", "1"]
    assert cli(args + ["--out", str(out), "--no-plots"]) == 0
    assert (out / "notes.txt").read_text() == "mine"
    assert cli(args + ["--out", str(out), "--no-plots"]) == 0
    assert "nothing to do" in capsys.readouterr().out
    (out / "manifest.json").unlink()  # as after an interrupted commit: recomputed
    assert cli(args + ["--out", str(out), "--no-plots"]) == 0
    assert "nothing to do" not in capsys.readouterr().out
    assert json.loads((out / "manifest.json").read_text())["complete"] is True


def _diverging_scenario():
    # AUV2 starts pitched up at 1.4 rad and pitching at 1 rad/s: it goes over 90 deg at once
    d = scn.tomllib.loads(scn.paper().to_toml())
    d["auv"][1]["eta0"][3], d["auv"][1]["nu0"][3] = 1.4, 1.0
    return scn.from_dict(d)


@pytest.mark.long
def test_a_diverged_simulate_still_writes_its_metrics_marked_and_names_the_run(tmp_path, capsys):
    import json

    path = tmp_path / "bad.toml"
    _diverging_scenario().save(path)
    out = tmp_path / "o"
    assert cli(["simulate", "--scenario", str(path), "--out", str(out), "--horizon", "5",
                "--quiet"]) == 1  # fmt: skip
    err = capsys.readouterr().err
    assert f"the run of {path} (ppc + rsiop, at t = 0.17 s) diverged" in err
    assert "Traceback" not in err
    run = json.loads((out / "metrics.json").read_text())["run"]
    assert run["diverged"] is True and run["diverged_at"] == pytest.approx(0.17)
    assert run["duration"] == pytest.approx(0.18) and run["iae"]["x"] > 0
    assert (out / "formation_errors.png").exists() and (out / "manifest.json").exists()


def test_a_diverged_reproduce_run_is_written_marked_and_named(tmp_path, monkeypatch, capsys):
    import json

    import auv_formation_env.report as report

    real = report.run

    def run(scenario, ctl, est, **kw):  # backstepping gets the diverging start
        return real(_diverging_scenario() if ctl.kind == "backstepping" else scenario, ctl, est,
                    **kw)  # fmt: skip

    monkeypatch.setattr(report, "run", run)
    out = tmp_path / "r"
    assert cli(["reproduce", "--out", str(out), "--horizon", "3", "--quiet", "--no-figures"]) == 1
    err = capsys.readouterr().err
    assert "run backstepping_delayed (at t = 0.17 s) diverged" in err
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["runs"]["backstepping_delayed"]["diverged"] is True
    assert doc["runs"]["ppc_rsiop"]["diverged"] is False
    backstepping_claim = doc["claims"][4]
    assert (
        not backstepping_claim["reproduced"]
        and "diverged at t = 0.17 s" in (backstepping_claim["measured"])
    )
    assert "**Diverged runs**" in (out / "report.md").read_text()


@pytest.mark.parametrize("command", ["simulate", "reproduce"])
def test_an_unwritable_out_is_refused_before_the_run(tmp_path, monkeypatch, capsys, command):
    import auv_formation_env.report as report
    import auv_formation_env.runner as runner_mod

    def never(*a, **k):
        raise AssertionError("ran before checking --out")

    monkeypatch.setattr(runner_mod, "run", never)
    monkeypatch.setattr(report, "reproduce", never)
    blocker = tmp_path / "file"
    blocker.write_text("")  # a path under a regular file: not writable, even for root
    args = [command, "--out", str(blocker / "out"), "--quiet"]
    args += ["--scenario", "paper"] if command == "simulate" else []
    assert cli(args) == 2
    err = capsys.readouterr().err
    assert "error" in err and "Not a directory" in err and "Traceback" not in err


@pytest.mark.long
def test_sigint_during_reproduce_exits_130_with_one_line(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    # the child gets the default SIGINT disposition: a test suite started in the background of a
    # non-interactive shell inherits SIGINT ignored, Python then installs no KeyboardInterrupt
    # handler, and the reproduction runs to the end (exit 0: seen when CI ran that way)
    proc = subprocess.Popen(
        [sys.executable, "-m", "auv_formation_env.cli", "reproduce", "--out", str(out),
         "--horizon", "300", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    deadline = time.time() + 120
    while not any(out.glob(".incomplete-*")) and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().count("\n") == 0, err
    assert "interrupted" in err
    assert list(out.iterdir()) == []


# --------------------------------------------------------------------------- file modes


@pytest.mark.long
@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o027, 0o640), (0o077, 0o600)])
def test_written_files_respect_the_umask(tmp_path, mask, mode):
    import os
    import stat

    from auv_formation_env import atomic

    old = os.umask(mask)
    try:
        f = atomic.write_text(tmp_path / "a.txt", "x")
        out = tmp_path / "sim"
        assert cli(["simulate", "--scenario", "paper", "--horizon", "1", "--quiet", "--out",
                    str(out)]) == 0  # fmt: skip
        scenario = tmp_path / "s.toml"
        scn.paper().save(scenario)
    finally:
        os.umask(old)
    files = [f, scenario] + [p for p in out.iterdir() if p.is_file()]
    assert len(files) >= 6
    for p in files:
        assert stat.S_IMODE(p.stat().st_mode) == mode, p


def test_pickled_statistics_and_buffers_are_refused_without_allow_pickle(tmp_path):
    pytest.importorskip("stable_baselines3")
    from baselines.policy_io import UnsafePolicyError, load_replay_buffer, load_vecnormalize

    pkl = tmp_path / "old.pkl"
    pkl.write_bytes(b"not even read")
    with pytest.raises(UnsafePolicyError, match="statistics of an older run.*--allow-pickle"):
        load_vecnormalize(pkl, None)
    with pytest.raises(UnsafePolicyError, match="replay buffer of an older run.*--allow-pickle"):
        load_replay_buffer(None, pkl)


# ----------------------------------------------------------------------------- issue 27, item 1-2


def _commit(out, files: dict[str, str], legacy=()):
    from auv_formation_env import atomic

    with atomic.OutputSet(out, "test", legacy) as oset:
        for name, text in files.items():
            oset.path(name).write_text(text)
        oset.commit()


def test_a_crafted_manifest_cannot_delete_outside_out(tmp_path):
    """A manifest naming ``../x`` or an absolute path makes the next commit delete nothing
    outside ``--out`` (at d549392 both files were deleted)."""
    import json

    out = tmp_path / "out"
    out.mkdir()
    precious = tmp_path / "precious.txt"
    precious.write_text("mine")
    victim = tmp_path / "victim"
    victim.write_text("mine too")
    doc = {"complete": True, "files": {"../precious.txt": "x", str(victim): "x"}}
    (out / "manifest.json").write_text(json.dumps(doc))
    _commit(out, {"a.txt": "new"})
    assert precious.read_text() == "mine" and victim.read_text() == "mine too"
    assert (out / "a.txt").read_text() == "new"


def test_only_unchanged_files_of_our_previous_set_are_deleted(tmp_path):
    """A stale file of our previous set goes; one the user edited since, or one that merely
    matches a legacy pattern, stays (at d549392 a user's ``fig_thesis_final.png`` was
    deleted)."""
    out = tmp_path / "out"
    _commit(out, {"old.txt": "ours", "edited.txt": "ours"})
    (out / "edited.txt").write_text("the user's now")
    (out / "fig_thesis_final.png").write_bytes(b"user figure")
    _commit(out, {"new.txt": "ours"}, legacy=("fig_*.png",))
    assert not (out / "old.txt").exists()
    assert (out / "edited.txt").read_text() == "the user's now"
    assert (out / "fig_thesis_final.png").read_bytes() == b"user figure"
    assert (out / "new.txt").exists()


def test_a_manifest_with_a_path_in_it_is_not_ours(tmp_path):
    from auv_formation_env import atomic

    (tmp_path / "manifest.json").write_text('{"complete": true, "files": {"../a": "x"}}')
    assert atomic.read_manifest(tmp_path) is None


@pytest.mark.parametrize("command", ["simulate", "reproduce"])
def test_a_huge_record_stride_is_refused_with_one_line(tmp_path, capsys, command):
    """Issue 27, item 12: at d549392 an OverflowError traceback."""
    from auv_formation_env import cli

    args = [command, "--record-every", "9223372036854775808", "--out", str(tmp_path / "o")]
    with pytest.raises(SystemExit) as exc:
        cli.main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--record-every" in err and "must be from 1 to 2147483647" in err
    assert "Traceback" not in err


@pytest.mark.long
@pytest.mark.parametrize("kind", ["fifo", "device", "link to a device in a group"])
def test_a_policy_that_is_no_regular_file_is_refused_without_hanging(tmp_path, kind):
    """Issue 27, item 6: a FIFO or a device as the policy (or a group's seed linking to one) is
    refused with one line and exit 2; it used to hang in the digest, which read it first."""
    import os
    import subprocess
    import sys

    pytest.importorskip("stable_baselines3")
    if kind == "fifo":
        policy = tmp_path / "fifo"
        os.mkfifo(policy)
        cmd = ["evaluate", "--policy", str(policy), "--episodes", "1", "--horizon", "1"]
    elif kind == "device":
        policy = "/dev/zero"
        cmd = ["evaluate", "--policy", policy, "--episodes", "1", "--horizon", "1"]
    else:
        (tmp_path / "grp" / "seed_0").mkdir(parents=True)
        (tmp_path / "grp" / "seed_0" / "model.zip").symlink_to("/dev/zero")
        cmd = ["benchmark", "--policy", str(tmp_path / "grp"), "--suite", "quick"]
        cmd += ["--episodes", "1", "--horizon", "1"]
    p = subprocess.run(
        [sys.executable, "-m", "auv_formation_env.cli", *cmd, "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 2, p.stderr[-2000:]
    last = p.stderr.strip().splitlines()[-1]
    assert "only regular files are read" in last and ("FIFO" in last or "device" in last)
    assert "Traceback" not in p.stderr


def test_sha256_file_refuses_a_fifo_before_reading(tmp_path):
    import os

    from baselines.digest import sha256_file

    os.mkfifo(tmp_path / "f")
    with pytest.raises(ValueError, match="is a FIFO; only regular files are read"):
        sha256_file(tmp_path / "f")
    (tmp_path / "g").write_bytes(b"abc")
    assert sha256_file(tmp_path / "g").startswith("ba7816bf")  # SHA-256 of "abc"


def _crafted_policy(tmp_path, edit):
    """The shipped seed-0 model with its stored settings changed by ``edit(data)``."""
    import json
    import zipfile
    from pathlib import Path

    src = Path(__file__).resolve().parents[1] / "baselines/policies/ppo_guarded/seed_0/model.zip"
    out = tmp_path / "crafted.zip"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(out, "w") as zout:
        for item in zin.infolist():
            raw = zin.read(item.filename)
            if item.filename == "data":
                data = json.loads(raw)
                edit(data)
                raw = json.dumps(data).encode()
            zout.writestr(item, raw)
    return out


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d["policy_kwargs"].update(net_arch=[60000, 60000]), "network parameters"),
        (lambda d: d["observation_space"].update(_shape=[2000000000]), "at most 1,000,000"),
        (lambda d: d["policy_kwargs"].update(net_arch=[-3]), "integers >= 1"),
    ],
)
def test_a_policy_asking_for_huge_networks_is_refused_before_allocating(tmp_path, edit, match):
    """Issue 27, item 7: the stored settings bound what is allocated, with the numbers (a
    190 KB zip with net_arch=[60000, 60000] used to allocate 14.4 GB)."""
    pytest.importorskip("stable_baselines3")
    from baselines.policy_io import load_sb3

    with pytest.raises(ValueError, match=match):
        load_sb3(_crafted_policy(tmp_path, edit))


def test_the_parameter_bound_admits_the_shipped_policies():
    import json
    import zipfile
    from pathlib import Path

    from baselines.policy_io import MAX_POLICY_PARAMETERS, parameter_count

    root = Path(__file__).resolve().parents[1] / "baselines/policies"
    zips = sorted(root.rglob("model.zip"))
    assert zips
    for z in zips:
        data = json.loads(zipfile.ZipFile(z).read("data"))
        n = parameter_count(data, str(z))
        # 40 -> 64 -> 64 -> 3 (and the value head) is about 7.5k parameters per network
        assert 5_000 < n < MAX_POLICY_PARAMETERS


@pytest.mark.parametrize(
    "args, name",
    [
        (["--n-epochs", "0"], "n_epochs"),
        (["--batch-size", "1"], "batch_size"),
        (["--net-arch", "-3"], "net_arch"),
        (["--net-arch", "0"], "net_arch"),
        (["--threads", "100000"], "threads"),
        (["--gamma", "5"], "gamma"),
        (["--gamma", "nan"], "gamma"),
        (["--log-std-init", "nan"], "log_std_init"),
        (["--seed", "12345678901234567890"], "seed"),
    ],
)
def test_bad_training_settings_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, args, name):
    """Issue 27, item 10: each used to give a traceback (exit 1), a segfault (threads) or be
    accepted (gamma 5, net_arch 0), and left a config.json that refused the corrected rerun."""
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_:  # argparse's error: usage, then one line
        cli(["train", "--steps", "1000", *args, "--out", str(out)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert f"{name} must be" in err[-1] and "Traceback" not in "\n".join(err)
    assert not out.exists() or not any(out.iterdir())


def test_backend_ray_without_the_extra_names_it(monkeypatch):
    """Issue 27, item 14: --backend ray without Ray gave a ModuleNotFoundError traceback."""
    import builtins

    pytest.importorskip("stable_baselines3")
    from baselines import ray_backend

    real = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ModuleNotFoundError("No module named 'ray'", name="ray")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(ValueError, match=r"needs the distributed extra \(ray is missing\)"):
        ray_backend.evaluate_ray("reference", episodes=1, horizon=1.0)


def test_an_out_name_too_long_is_refused_with_one_line(tmp_path, capsys):
    """Issue 27, item 14: a 300-character --out gave an OSError traceback (simulate)."""
    out = tmp_path / ("x" * 300)
    with pytest.raises(SystemExit) as exit_:
        cli(
            ["simulate", "--scenario", "paper", "--horizon", "1", "--no-figures", "--out", str(out)]
        )
    assert exit_.value.code == 2
    assert "File name too long" in capsys.readouterr().err.strip().splitlines()[-1]


def test_non_finite_metrics_from_finite_inputs_are_a_marked_divergence(tmp_path, capsys):
    """Issue 27, item 8: an offset of 1e308 overflowed the IAE; simulate wrote IAE null beside
    "diverged": false and a complete manifest, then crashed with a TypeError."""
    import json
    from pathlib import Path

    src = Path(__file__).resolve().parents[1] / "examples/scenarios/wedge6.toml"
    text = src.read_text().replace(
        "offset = { x = -8.0, y = 8.0, z = 0.0 }", "offset = { x = 1e308, y = 8.0, z = 0.0 }", 1
    )
    (tmp_path / "huge.toml").write_text(text)
    out = tmp_path / "o"
    args = ["simulate", "--scenario", str(tmp_path / "huge.toml"), "--horizon", "3"]
    assert cli([*args, "--no-figures", "--quiet", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "diverged" in err[0]
    m = json.loads((out / "metrics.json").read_text())["run"]
    assert m["diverged"] is True and m["success"] is False
    assert "iae.x" in m["nonfinite_metrics"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["diverged"] == ["run"]


def test_evaluate_refuses_episodes_with_non_finite_metrics_with_one_line(tmp_path, capsys):
    """Issue 27, item 8: evaluate crashed with a TypeError on the overflowed IAE."""
    from pathlib import Path

    pytest.importorskip("stable_baselines3")
    src = Path(__file__).resolve().parents[1] / "examples/scenarios/wedge6.toml"
    text = src.read_text().replace(
        "offset = { x = -8.0, y = 8.0, z = 0.0 }", "offset = { x = 1e308, y = 8.0, z = 0.0 }", 1
    )
    (tmp_path / "huge.toml").write_text(text)
    args = ["evaluate", "--policy", "reference", "--scenario", str(tmp_path / "huge.toml")]
    args += ["--episodes", "1", "--horizon", "3", "--out", str(tmp_path / "o")]
    assert cli(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "non-finite metrics (iae.x" in err[-1] and "Traceback" not in "\n".join(err)


def test_non_finite_normalisation_statistics_are_refused(tmp_path):
    """Issue 27, item 13: a NaN variance was accepted (an obscure torch crash later) and an
    infinite one saved in a checkpoint as "var": Infinity."""
    import json
    from types import SimpleNamespace

    pytest.importorskip("stable_baselines3")
    from baselines.policy_io import load_vecnormalize, save_vecnormalize

    env = SimpleNamespace(ret_rms=SimpleNamespace(mean=0.0, var=float("inf"), count=10.0))
    with pytest.raises(ValueError, match="reward statistics are not finite"):
        save_vecnormalize(env, tmp_path / "s.json")
    assert not (tmp_path / "s.json").exists()
    doc = {
        "format": "auv-formation-vecnormalize-1", "norm_obs": False, "norm_reward": True,
        "clip_obs": 10.0, "clip_reward": 10.0, "gamma": 0.99, "epsilon": 1e-8,
        "ret_rms": {"mean": 0.0, "var": float("nan"), "count": 5.0}, "returns": [0.0],
    }  # fmt: skip
    (tmp_path / "nan.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="reward statistics are not finite"):
        load_vecnormalize(tmp_path / "nan.json", venv=None)


@pytest.mark.parametrize("where", ["no folder", "too long", "a folder"])
def test_bench_checks_its_out_before_running(tmp_path, capsys, monkeypatch, where):
    """Issue 27, item 14: bench --out was checked only after the whole benchmark ran."""
    from auv_formation_env import bench

    monkeypatch.setattr(bench, "Simulation", None)  # nothing may run before the check
    out = {
        "no folder": tmp_path / "missing" / "b.json",
        "too long": tmp_path / ("x" * 300),
        "a folder": tmp_path,
    }[where]
    assert cli(["bench", "--quick", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "auv-formation bench: error: --out" in err


def test_a_model_that_does_not_fit_the_env_says_so_without_suggesting_pickles():
    """Issue 27, item 14: a shape mismatch on resume suggested --allow-pickle."""
    from pathlib import Path
    from types import SimpleNamespace

    pytest.importorskip("stable_baselines3")
    from gymnasium import spaces

    from baselines.policy_io import SpaceMismatchError, load_sb3

    model = Path(__file__).resolve().parents[1] / "baselines/policies/ppo_guarded/seed_0/model.zip"
    env = SimpleNamespace(
        observation_space=spaces.Box(-10, 10, (48,), np.float32),
        action_space=spaces.Box(-1, 1, (3,), np.float32),
    )
    with pytest.raises(SpaceMismatchError, match=r"shape \(40,\), the environment's \(48,\)") as e:
        load_sb3(model, env=env, training=True)
    assert "allow-pickle" not in str(e.value)
