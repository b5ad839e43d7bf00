"""Bring your own controller: the on-board view, the protocol, its driver and the examples."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from auv_formation_env.controller_api import (
    ControllerDriver,
    ControllerError,
    ControllerLoadError,
    controller_period,
    is_controller_spec,
    load_controller,
)
from auv_formation_env.controllers import ControllerConfig
from auv_formation_env.core import Simulation
from auv_formation_env.onboard import EMPTY, FIELDS, LEADER, ORACLE_FIELDS, OnboardView
from auv_formation_env.runner import run
from auv_formation_env.scenario import builtin

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples" / "controllers"
sys.path.insert(0, str(EXAMPLES))

from numpy_ppc import NumpyPPC  # noqa: E402
from pd_formation import PDFormation  # noqa: E402
from predictor_ppc import DeadReckoningPPC  # noqa: E402


class Zero:
    """Zero forces every period."""

    def __init__(self, period=None):
        self.period = period

    def reset(self, view, seed):
        self.seed = np.array(seed)

    def act(self, view):
        return np.zeros(view.state.shape[:2] + (3,))


def _direct(scenario="paper", batch=1, **kw):
    none = ControllerConfig(kind="none")
    return Simulation(builtin(scenario), controller=none, mode="direct", batch=batch, **kw)


# ------------------------------------------------------------------------------- the view


def _doc_table(cls, start: str) -> dict[str, str]:
    """``{field: shape}`` of the table after the line containing ``start`` in the docstring."""
    doc = cls.__doc__
    rows, seen = {}, False
    for line in doc[doc.index(start) :].splitlines()[1:]:
        m = re.match(r"\s*\| `(\w+)` \| `(\([^`]*\))` \|", line)
        if m:
            rows[m.group(1)] = m.group(2)
            seen = True
        elif seen and not line.strip().startswith("|"):
            break
    return rows


def test_the_documented_view_table_is_the_arrays():
    sim = _direct(batch=2)
    view = OnboardView(sim, oracle=True)
    b, n, k, r = 2, sim.n_auv, view.n_slots, sim.history_size
    sizes = {"B": b, "N": n, "K": k, "R": r}
    main = _doc_table(OnboardView, "| field | shape | unit | meaning |")
    oracle = _doc_table(OnboardView, "With ``oracle=True``")
    assert tuple(main) == FIELDS
    assert tuple(oracle) == ORACLE_FIELDS
    for name, shape in {**main, **oracle}.items():
        want = tuple(
            sizes[s.strip()] if s.strip() in sizes else int(s)
            for s in shape.strip("()").split(",")
            if s.strip()
        )
        assert getattr(view, name).shape == want, name
    assert set(view.arrays()) == set(FIELDS + ORACLE_FIELDS)


def test_view_fields_are_read_only_and_oracle_fields_need_oracle():
    sim = _direct()
    view = OnboardView(sim)
    with pytest.raises(ValueError, match="read-only"):
        view.state[0, 0, 0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        view.estimate[...] = 0.0
    with pytest.raises(AttributeError, match="oracle field"):
        view.true_slot_state  # noqa: B018
    with pytest.raises(AttributeError, match="no field 'nope'"):
        view.nope  # noqa: B018
    with pytest.raises(ValueError, match="oracle must be True or False"):
        OnboardView(sim, oracle=1)
    with pytest.raises(ValueError, match="needs a Simulation in mode='direct'"):
        OnboardView(Simulation(builtin("paper")))


def test_view_slots_follow_the_graph_and_rebuild_the_kernels_error():
    sim = _direct()
    drv = ControllerDriver(NumpyPPC(), sim)
    drv.reset()
    for _ in range(300):
        drv.step()
    v = drv.view
    # the paper's graph: 1 <- leader, 2 <- 1, 3 <- 1, 4 <- 2, 4 <- 3 (AUV indices from 0)
    assert v.slot_sender[0].tolist() == [[LEADER, EMPTY], [0, EMPTY], [0, EMPTY], [1, 2]]
    assert v.n_neighbours[0].tolist() == [1, 1, 1, 2]
    used = v.slot_mask[..., None]
    # eq. (19) from the view's points: the kernel's perceived error
    e = np.where(used, v.point[:, :, None] - v.estimate_point - v.offset, 0.0).sum(axis=2)
    np.testing.assert_allclose(e, v.error, rtol=0, atol=1e-9)
    # the leader's slot holds the scenario's exact leader point; messages only on links
    assert np.isnan(v.message[0, 0, 0]).all() and np.isnan(v.estimate[0, 0, 0]).all()
    np.testing.assert_allclose(v.estimate_point[0, 0, 0], sim.o_lead[0, :3])
    assert np.isfinite(v.message[0, 3]).all()
    np.testing.assert_allclose(v.message_age, v.time[:, None, None] - v.message_time)
    # the newest history entry is the newest delivered sample (no smoothing in between?)
    assert (v.history_count[0, 1:, 0] > 0).all() and v.history_count[0, 0, 0] == 0
    assert np.all(np.diff(v.history_time[0, 3, 0, : v.history_count[0, 3, 0]]) <= 0)
    # offsets: the scenario's d_21 = (-10, -5 cos(pi t / 300) - 5, ...) at t
    t = v.time[0]
    np.testing.assert_allclose(v.offset[0, 1, 0, :2], [-10.0, -5 * np.cos(np.pi * t / 300) - 5])


class Recorder:
    """NumpyPPC that keeps every field of the view, per call."""

    def __init__(self):
        self.inner, self.period, self.rows = NumpyPPC(), None, []

    def reset(self, view, seed):
        self.inner.reset(view, seed)

    def act(self, view):
        self.rows.append({k: np.array(a, copy=True) for k, a in view.arrays().items()})
        return self.inner.act(view)


@pytest.mark.long
def test_the_view_holds_no_true_neighbour_state():
    """AUV 1 (index 0) jumps 3 m in one run only: until a message sent after the jump can
    arrive (its links' delays are >= 1.75 s), every other AUV's rows of every field are the
    same in both runs; the oracle fields (and the true error) see the jump at once."""
    runs = []
    for jump in (False, True):
        sim = _direct()
        rec = Recorder()
        drv = ControllerDriver(rec, sim, oracle=True)
        drv.reset()
        for _ in range(200):
            drv.step()
        if jump:
            sim.x[0, 0, 0] += 3.0
        rec.rows.clear()
        for _ in range(100):  # 1 s
            drv.step()
        runs.append(rec.rows)
    oracle_seen = False
    for a, b in zip(*runs, strict=True):
        for name in FIELDS:
            x, y = a[name], b[name]
            if x.ndim >= 2 and x.shape[1] == 4:  # per AUV: the others' rows
                np.testing.assert_array_equal(x[:, 1:], y[:, 1:], err_msg=name)
            else:
                np.testing.assert_array_equal(x, y, err_msg=name)
        oracle_seen |= not np.array_equal(a["true_slot_state"][:, 1:], b["true_slot_state"][:, 1:])
        oracle_seen |= not np.array_equal(a["true_error"][:, 1:], b["true_error"][:, 1:])
    assert oracle_seen, "the oracle fields should see the jump"


# -------------------------------------------------------------------- the examples


@pytest.mark.long
def test_numpy_ppc_reproduces_the_compiled_ppc():
    """Run every dt, the numpy port tracks the compiled PPC: over 60 s of the paper scenario
    the states stay within 1e-6 (measured: 3e-11 at 30 s, 5e-6 over the 300 s horizon) and
    the IAE within 1e-6 relative (the issue asks 0.1 %)."""
    sc = builtin("paper")
    ref = run(sc, horizon=60.0)
    mine = run(sc, controller=NumpyPPC(), horizon=60.0)
    assert np.abs(ref.records.state - mine.records.state).max() < 1e-6
    iae_ref, iae = sum(ref.metrics["iae"].values()), sum(mine.metrics["iae"].values())
    assert abs(iae - iae_ref) <= 1e-6 * iae_ref
    assert mine.params["controller"]["label"] == "NumpyPPC"
    assert mine.params["controller"]["oracle"] is False


@pytest.mark.long
@pytest.mark.parametrize("ctl", [PDFormation(), DeadReckoningPPC(period=0.1)])
def test_the_other_examples_keep_formation(ctl):
    res = run(builtin("paper"), controller=ctl, horizon=60.0)
    zero = run(builtin("paper"), controller=Zero(), horizon=60.0)
    assert not res.metrics["diverged"]
    assert sum(res.metrics["iae"].values()) < 0.5 * sum(zero.metrics["iae"].values())


def test_python_controller_is_deterministic():
    a = run(builtin("paper"), controller=PDFormation(), horizon=20.0, seed=3)
    b = run(builtin("paper"), controller=PDFormation(), horizon=20.0, seed=3)
    assert a.records.state.tobytes() == b.records.state.tobytes()


# -------------------------------------------------------------------- the protocol


class Constant(Zero):
    def __init__(self, force, period=None):
        super().__init__(period)
        self.force = force

    def act(self, view):
        return np.broadcast_to(self.force, view.state.shape[:2] + (3,))


def test_forces_beyond_the_limits_are_saturated_by_the_actuators_and_counted():
    res = run(builtin("paper"), controller=Constant([500.0, 0.0, 0.0]), horizon=2.0)
    cmd, app = res.records.command[0], res.records.applied[0]
    assert np.all(cmd[:-1, :, 0] == 500.0)  # the command is not rescaled
    assert np.all(app[:-1, :, 0] == 100.0)  # the actuator saturates it (u_max 100 N)
    assert res.metrics["saturated_fraction"]["T1"] == 1.0  # and counted (every step)


def test_period_is_a_multiple_of_dt():
    assert controller_period(Zero(), 0.01) == (1, 0.01)
    assert controller_period(Zero(0.1), 0.01)[0] == 10
    with pytest.raises(ValueError, match="multiple of the scenario's dt"):
        controller_period(Zero(0.015), 0.01)
    with pytest.raises(ValueError, match="finite number > 0"):
        controller_period(Zero(-1.0), 0.01)
    with pytest.raises(ValueError, match="must be a number"):
        controller_period(Zero(True), 0.01)
    res = run(builtin("paper"), controller=Zero(0.5), horizon=2.0)
    assert res.params["controller"]["period"] == pytest.approx(0.5)


class Bad(Zero):
    def __init__(self, what):
        super().__init__()
        self.what = what

    def act(self, view):
        if self.what == "raise":
            raise KeyError("boom")
        if self.what == "shape":
            return np.zeros((4, 3))
        if self.what == "text":
            return "forces"
        out = np.zeros(view.state.shape[:2] + (3,))
        if view.step[0] >= 5:
            out[1, 2, 1] = np.nan
        return out


@pytest.mark.parametrize(
    "what, match",
    [
        ("raise", r"controller Bad raised at step 0 \(t = 0 s\).*KeyError: 'boom'"),
        ("shape", r"controller Bad at step 0.*shape \(B, N, 3\) = \(2, 4, 3\).*got shape \(4, 3\)"),
        ("text", r"controller Bad at step 0.*must return numbers"),
        ("nan", r"controller Bad at step 5 .*non-finite force for formation 1 .*AUV 2"),
    ],
)
def test_a_bad_controller_stops_the_run_naming_it(what, match):
    sim = _direct(batch=2)
    drv = ControllerDriver(Bad(what), sim)
    drv.reset()
    with pytest.raises(ControllerError, match=match):
        for _ in range(10):
            drv.step()


def test_driver_needs_direct_mode_and_a_controller():
    with pytest.raises(ValueError, match="mode='direct'"):
        ControllerDriver(Zero(), Simulation(builtin("paper")))
    with pytest.raises(TypeError, match="no reset or act"):
        ControllerDriver(object(), _direct())
    with pytest.raises(TypeError, match="ControllerConfig or a Python controller"):
        run(builtin("paper"), controller="ppc")
    with pytest.raises(ValueError, match="oracle=True is an option of Python controllers"):
        run(builtin("paper"), oracle=True, horizon=1.0)


def test_reset_gets_the_seeds():
    sim = _direct(batch=3, seeds=[7, 8, 9])
    ctl = Zero()
    ControllerDriver(ctl, sim).reset()
    assert ctl.seed.tolist() == [7, 8, 9]


# -------------------------------------------------------------------- loading


def test_load_controller_with_toml_and_json_arguments(tmp_path):
    (tmp_path / "a.toml").write_text("kp = 0.4\nperiod = 0.2\n")
    (tmp_path / "a.json").write_text(json.dumps({"kp": 0.3}))
    c = load_controller("pd_formation:PDFormation", tmp_path / "a.toml")
    assert (c.kp, c.period) == (0.4, 0.2)
    assert load_controller("pd_formation:PDFormation", tmp_path / "a.json").kp == 0.3
    assert load_controller("pd_formation:PDFormation", {"kp": 0.1}).kp == 0.1
    assert is_controller_spec("a.b:C") and not is_controller_spec("runs/a.zip")


@pytest.mark.parametrize(
    "spec, args, match",
    [
        ("no_colon", None, "is named 'package.module:Class'"),
        ("not_a_module_here:X", None, "module 'not_a_module_here' does not import"),
        ("pd_formation:Nope", None, "has no 'Nope'"),
        ("pd_formation:np", None, "is not a class or function"),
        ("pd_formation:np.random.default_rng", None, "no reset or act method"),
        ("pd_formation:PDFormation", {"nope": 1}, r"PDFormation\(\*\*\['nope'\]\) failed"),
        ("pd_formation:PDFormation", "missing.toml", "no controller arguments file"),
        ("pd_formation:PDFormation", "bad.toml", "does not parse"),
        ("pd_formation:PDFormation", "list.json", "must hold a table"),
        ("pd_formation:PDFormation", "args.yaml", "must end in .toml or .json"),
    ],
)
def test_load_controller_refusals(tmp_path, spec, args, match):
    (tmp_path / "bad.toml").write_text("kp = = 1")
    (tmp_path / "list.json").write_text("[1, 2]")
    (tmp_path / "args.yaml").write_text("kp: 1")
    if isinstance(args, str):
        args = tmp_path / args
    with pytest.raises(ControllerLoadError, match=match):
        load_controller(spec, args)


def _cli(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "auv_formation_env.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
    )


@pytest.mark.long
def test_simulate_runs_a_python_controller_and_writes_the_usual_files(tmp_path):
    base = ["simulate", "--scenario", "paper", "--horizon", "3", "--quiet"]
    py = _cli(*base, "--controller", "pd_formation:PDFormation", "--out", str(tmp_path / "py"),
              cwd=EXAMPLES)  # fmt: skip
    assert py.returncode == 0, py.stderr
    ref = _cli(*base, "--out", str(tmp_path / "ref"), cwd=EXAMPLES)
    assert ref.returncode == 0, ref.stderr
    assert sorted(p.name for p in (tmp_path / "py").iterdir()) == sorted(
        p.name for p in (tmp_path / "ref").iterdir()
    )
    doc = json.loads((tmp_path / "py" / "metrics.json").read_text())
    assert doc["run"]["params"]["controller"]["class"] == "pd_formation:PDFormation"


@pytest.mark.long
@pytest.mark.parametrize(
    "extra, match",
    [
        (["--controller", "nope_mod:X"], "module 'nope_mod' does not import"),
        (["--controller", "bad"], "neither a built-in controller"),
        (["--controller-args", "x.toml"], "--controller-args is for a Python controller"),
        (["--oracle-view"], "--oracle-view is for a Python controller"),
        (["--controller", "pd_formation:PDFormation", "--decay", "0.1"], "--decay sets"),
    ],
)
def test_simulate_refusals(tmp_path, extra, match):
    res = _cli("simulate", "--scenario", "paper", "--horizon", "1", "--quiet", "--out",
               str(tmp_path / "o"), *extra, cwd=EXAMPLES)  # fmt: skip
    assert res.returncode == 2
    assert re.search(match, res.stderr), res.stderr
    assert not (tmp_path / "o" / "metrics.json").exists()


def test_step_forces_writes_the_forces_unscaled():
    from auv_formation_env.env_core import FormationCore, NonFiniteAction

    core = FormationCore(scenario="paper", num_envs=2, action_mode="direct",
                         controller=ControllerConfig(kind="none"))  # fmt: skip
    core.reset(seeds=[0, 1])
    f = np.zeros((2, 4, 3))
    f[..., 0] = 300.0
    core.step_forces(f)
    assert np.all(core.sim.o_cmd[..., 0] == 300.0) and np.all(core.sim.o_app[..., 0] == 100.0)
    with pytest.raises(NonFiniteAction):
        core.step_forces(np.full((2, 4, 3), np.nan))
    with pytest.raises(ValueError, match=r"forces must have shape \(2, 4, 3\)"):
        core.step_forces(np.zeros((4, 3)))
    res = FormationCore(scenario="paper", num_envs=1)
    with pytest.raises(ValueError, match="action_mode='direct'"):
        res.step_forces(np.zeros((1, 4, 3)))


# -------------------------------------------------------------- evaluate and benchmark


@pytest.mark.long
def test_evaluate_scores_a_python_controller_like_the_built_in():
    from baselines.scoring import evaluate

    ref = evaluate("ppc-rsiop", "paper", episodes=2, horizon=20.0, record=False)
    mine = evaluate("numpy_ppc:NumpyPPC", "paper", episodes=2, horizon=20.0, record=False)
    for a, b in zip(ref["episodes"], mine["episodes"], strict=True):
        for key in ("iae_held", "iae"):
            for axis in "xyz":
                assert b[key][axis] == pytest.approx(a[key][axis], rel=1e-6)
        assert b["funnel_exit_steps_total"] == a["funnel_exit_steps_total"]
    assert mine["policy"] == "NumpyPPC" and mine["controller"]["class"] == "numpy_ppc:NumpyPPC"
    obj = evaluate(PDFormation(period=0.2), "paper", episodes=1, horizon=2.0, record=True)
    assert obj["control_period"] == pytest.approx(0.2) and obj["traces"].shape[0] == 10
    with pytest.raises(ValueError, match="acts at its own period"):
        evaluate("numpy_ppc:NumpyPPC", "paper", episodes=1, horizon=1.0, control_period=0.1)
    with pytest.raises(ValueError, match="are for Python controllers"):
        evaluate("reference", "paper", episodes=1, horizon=1.0, oracle_view=True)


@pytest.mark.long
def test_benchmark_rows_for_python_controllers(tmp_path, monkeypatch):
    from baselines.benchmark import run_benchmark

    monkeypatch.chdir(EXAMPLES)
    out = tmp_path / "b"
    rows = run_benchmark("quick", ["reference", "numpy_ppc:NumpyPPC"], out)
    by = {(r["tier"], r["policy"]): r for r in rows}
    for tier in ("paper", "loss_50"):
        ref = by[(tier, "PPC + RSIOP (paper)")]["summary"]["iae_held_total"]["mean"]
        mine = by[(tier, "NumpyPPC")]["summary"]["iae_held_total"]["mean"]
        assert mine == pytest.approx(ref, rel=1e-6)
        assert by[(tier, "NumpyPPC")]["training_seeds"] == 0
    assert {"table.md", "results.csv", "results.json", "iae.png"} <= {p.name for p in out.iterdir()}
    assert "| NumpyPPC |" in (out / "table.md").read_text()
    with pytest.raises(ValueError, match="local backend only"):
        run_benchmark("quick", ["numpy_ppc:NumpyPPC"], tmp_path / "r", backend="ray")
    with pytest.raises(ValueError, match="controller_args is for Python controllers"):
        run_benchmark("quick", ["reference"], tmp_path / "r", controller_args="x.toml")
    with pytest.raises(ControllerLoadError, match="does not import"):
        run_benchmark("quick", ["no_such_module_here:X"], tmp_path / "r")
    assert not (tmp_path / "r").exists()


@pytest.mark.long
def test_evaluate_command_refusals(tmp_path):
    def ev(*a):
        return subprocess.run(
            [sys.executable, "-m", "baselines.evaluate", "--scenario", "paper", "--episodes",
             "1", "--horizon", "1", "--no-plots", "--out", str(tmp_path / "o"), *a],
            capture_output=True, text=True, cwd=EXAMPLES,
            env={**__import__("os").environ, "PYTHONPATH": str(ROOT)},
        )  # fmt: skip

    r = ev("--policy", "reference", "--oracle-view")
    assert r.returncode != 0 and "are for a Python controller" in r.stderr
    r = ev("--policy", "numpy_ppc:NumpyPPC", "--backend", "ray")
    assert r.returncode != 0 and "local backend only" in r.stderr
    r = ev("--policy", "pd_formation:PDFormation")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "o" / "results.json").read_text())["policy"] == "PDFormation"
