"""Hostile input everywhere a user can reach: scenario dicts, env arguments, actions, the CLI.

Property-based (hypothesis): nothing may raise anything but a clear ``ValueError`` (of which
``ScenarioError`` is one), and a valid input never produces NaN in the state.
"""

from __future__ import annotations

import copy
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import auv_formation_env as afe
from auv_formation_env import scenario as scn
from auv_formation_env.cli import main as cli
from auv_formation_env.core import Simulation

PAPER_DICT = scn.tomllib.loads(scn.paper().to_toml())

WEIRD = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
    st.lists(st.floats(-1e6, 1e6), max_size=6),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


def _paths(d, prefix=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(d, list):
        for k, v in enumerate(d):
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))


PATHS = list(_paths(PAPER_DICT))


def _set(d, path, value):
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = value


@pytest.mark.long
@settings(max_examples=300, deadline=None, database=None, suppress_health_check=list(HealthCheck))
@given(path=st.sampled_from(PATHS), value=WEIRD)
def test_mutated_scenario_dicts_give_a_scenario_or_a_clear_error(path, value):
    d = copy.deepcopy(PAPER_DICT)
    _set(d, path, value)
    try:
        sc = scn.from_dict(d)
    except scn.ScenarioError as exc:
        assert str(exc)  # a message, naming the key (checked per kind in test_scenario)
        return
    except ValueError as exc:  # pragma: no cover - must be a ScenarioError
        pytest.fail(f"ValueError that is not a ScenarioError for {path}={value!r}: {exc}")
    # a valid scenario runs without NaN, or the core refuses it clearly (e.g. buffers for a
    # delay of a day would not fit in memory)
    try:
        sim = Simulation(sc.replace(horizon=min(sc.horizon, 2.0)) if sc.horizon > sc.dt else sc)
    except scn.ScenarioError as exc:
        assert str(exc)
        return
    sim.advance(min(50, sim.max_steps))
    assert np.all(np.isfinite(sim.state)) or (sim.status >= 0).any()


MEANINGFUL_DICT = copy.deepcopy(PAPER_DICT)
MEANINGFUL_DICT["horizon"] = 20.0
MEANINGFUL_DICT["links"][1]["period"] = 0.5
MEANINGFUL_DICT["links"][2]["delay"]["max_delay"] = 3.0
MEANINGFUL_DICT["faults"] = [
    {"kind": "actuator_stuck", "start": 5.0, "duration": 2.0, "auv": 2, "channel": "T4"},
    {"kind": "actuator_limit", "start": 5.0, "duration": 2.0, "auv": 3, "channel": "T1",
     "value": 10.0},
]  # fmt: skip
MEANINGFUL_PATHS = (
    [("horizon",), ("dt",)]
    + [("links", k, "delay", "max_delay") for k in (1, 2, 3, 4)]
    + [("links", k, "period") for k in (1, 2, 3, 4)]
    + [("faults", f, key) for f in (0, 1) for key in ("start", "value", "duration")]
    + [("auv", i, key, c) for i in range(4) for key in ("eta0", "nu0") for c in (0, 1, 2, 4)]
)
HUGE = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),
    st.floats(-1e4, 1e4),
    st.integers(-(10**400), 10**400),
    st.sampled_from([0.0, 1e-9, 1e6, 1e300, -1e300, 10**400]),
)


@pytest.mark.long
@settings(max_examples=300, deadline=None, database=None, suppress_health_check=list(HealthCheck))
@given(path=st.sampled_from(MEANINGFUL_PATHS), value=HUGE)
def test_meaningless_values_of_item_7_keys_are_refused(path, value):
    """The keys where a valid-looking value used to be meaningless (issue 19, item 7): any value
    gives a ScenarioError or a scenario in which every one of them means something."""
    import warnings

    d = copy.deepcopy(MEANINGFUL_DICT)
    _set(d, path, value)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", scn.ScenarioWarning)
            sc = scn.from_dict(d)
    except scn.ScenarioError as exc:
        assert str(exc)
        return
    for link in sc.links:
        if link is None:
            continue
        amp = sum(abs(a) for a, _, _ in link.delay.signal.terms)
        if link.delay.max_delay is not None:
            assert link.delay.max_delay >= link.delay.signal.bias + amp - 1e-12
        assert link.period is None or link.period >= sc.dt * (1 - 1e-9)
    for f in sc.faults:
        assert f.start < sc.horizon
        lim = sc.actuators[f.auv - 1].u_max[("T1", "T4", "T5").index(f.channel)]
        assert abs(f.value) <= lim
    eta0, nu0 = np.asarray(sc.eta0), np.asarray(sc.nu0)
    assert np.abs(eta0[:, :3]).max() <= scn.MAX_POSITION and np.abs(eta0[:, 4]).max() <= 1e3
    assert np.abs(nu0[:, :3]).max() <= scn.MAX_SPEED and np.abs(nu0[:, 3:]).max() <= 10.0


@settings(max_examples=200, deadline=None, database=None)
@given(
    shape=st.sampled_from([(3,), (4,), (1, 3), (), (3, 1)]),
    fill=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5)),
    dtype=st.sampled_from(["float32", "float64", "int64", "bool", "complex128", "object"]),
)
def test_hostile_actions_are_rejected_or_clipped_never_nan(shape, fill, dtype):
    env = _ENV
    env.reset(seed=0)
    act = {a: np.zeros(3, dtype=np.float32) for a in env.agents}
    try:
        with np.errstate(all="ignore"):
            bad = np.full(shape, fill).astype(dtype)
    except (TypeError, ValueError, OverflowError):
        return
    act["auv_2"] = bad
    try:
        env.step(act)
    except ValueError as exc:
        assert str(exc)
    assert np.all(np.isfinite(env.core.sim.x))


_ENV = afe.parallel_env(horizon=5.0)
_AEC = afe.env(horizon=5.0)


@settings(max_examples=100, deadline=None, database=None)
@given(
    turn=st.integers(0, 3),
    shape=st.sampled_from([(3,), (4,), (1, 3), (), (3, 1)]),
    fill=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5)),
    dtype=st.sampled_from(["float32", "float64", "int64", "bool", "complex128", "object"]),
)
def test_hostile_aec_actions_are_refused_at_their_agent_and_the_env_goes_on(
    turn, shape, fill, dtype
):
    aec = _AEC
    aec.reset(seed=0)
    zero = np.zeros(3, dtype=np.float32)
    for _ in range(turn):
        aec.step(zero)
    agent = aec.agent_selection
    try:
        with np.errstate(all="ignore"):
            bad = np.full(shape, fill).astype(dtype)
    except (TypeError, ValueError, OverflowError):
        return
    try:
        aec.step(bad)
    except ValueError as exc:
        # refused at the agent's own step, naming it; it is still to act
        assert agent in str(exc) and aec.agent_selection == agent
        aec.step(zero)
    for _ in range(3 - turn + 4):  # the rest of this cycle and a whole next one
        aec.step(zero)
    assert aec.agent_selection == "auv_1"
    assert np.all(np.isfinite(aec.unwrapped.core.sim.x))


def _seed_envs():
    from auv_formation_env.env_core import FormationCore
    from auv_formation_env.gym_env import FormationSingleEnv, FormationVectorEnv

    kw = dict(randomize=True, horizon=5.0)
    return {
        "parallel": afe.parallel_env(**kw),
        "aec": afe.env(**kw),
        "single": FormationSingleEnv(**kw),
        "vector": FormationVectorEnv(num_envs=2, **kw),
        "core": FormationCore(**kw),
    }


def _reset(env, seed):
    """Reset with ``seed`` (the core takes a list); the observations as one array."""
    if isinstance(env, afe.env_core.FormationCore):
        return env.reset(seeds=None if seed is None else [seed])
    if env is _SEED_ENVS["aec"]:
        env.reset(seed=seed)
        return np.stack([env.observe(a) for a in env.agents])
    obs = env.reset(seed=seed)[0]
    return np.stack(list(obs.values())) if isinstance(obs, dict) else obs


def _after_seed_5(env):
    """The observations of ``reset()`` that follows ``reset(seed=5)``."""
    _reset(env, 5)
    return _reset(env, None)


_SEED_ENVS = _seed_envs()
_SEED_WANT = {k: _after_seed_5(e) for k, e in _SEED_ENVS.items()}  # on fresh envs

SEEDS = st.one_of(
    st.integers(-(2**70), 2**70),
    st.integers(2**62 - 4, 2**62 + 4),
    st.integers(2**63 - 2, 2**64 + 2),
    st.sampled_from([np.int64(-1), np.uint64(2**63), np.int64(2**62), np.int32(3)]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=3),
    st.lists(st.integers(0, 3), max_size=3),
)


@pytest.mark.long
@settings(max_examples=60, deadline=None, database=None)
@given(seed=SEEDS)
def test_hostile_seeds_are_refused_before_anything_changes_in_every_adapter(seed):
    for name, env in _SEED_ENVS.items():
        _reset(env, 5)
        try:
            _reset(env, seed)
        except ValueError as exc:
            assert "seed" in str(exc)
            _reset(env, 5)
        else:
            # accepted: an integer in [0, 2**62) (a vector env's s + b too), or a list that
            # holds one per formation
            if isinstance(seed, list):
                assert name == "vector" and len(seed) == 2
            else:
                top = 2**62 - (2 if name == "vector" else 1)
                assert isinstance(seed, (int, np.integer)) and not isinstance(seed, bool)
                assert 0 <= seed <= top
            _reset(env, 5)
        # a refused (or any) seed leaves no trace: reset() continues the stream of seed 5
        np.testing.assert_array_equal(_reset(env, None), _SEED_WANT[name], err_msg=name)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(control_period=-0.1),
        dict(control_period=float("nan")),
        dict(horizon=0.0),
        dict(horizon=float("inf")),
        dict(residual_authority=0.0),
        dict(action_mode=None),
        dict(scenario=42),
        dict(randomize="yes"),
        dict(max_neighbours=0),
    ],
)
def test_bad_env_arguments_raise_clear_errors(kwargs):
    with pytest.raises(ValueError) as info:
        afe.parallel_env(**kwargs)
    assert str(info.value)


@pytest.mark.parametrize(
    "text, match",
    [
        ("", "auv"),  # N = 0: no [[auv]]
        ('name = "x"\n[[auv]]\neta0 = [0, 0, 0, 0, 0]\n', "links"),
        (
            "[[auv]]\neta0 = [0, 0, 0, 0, 0]\n[[auv]]\neta0 = [1, 0, 0, 0, 0]\n"
            "[[links]]\nto = 1\nfrom = 0\n[[links]]\nto = 2\nfrom = 2\n",
            "self-loop",
        ),
        ("[[auv]]\neta0 = [0, 0, 0, 0, 0]\n[[links]]\nto = 1\nfrom = 1\n", "self-loop"),
        (
            "horizon = -5\n[[auv]]\neta0 = [0, 0, 0, 0, 0]\n[[links]]\nto = 1\nfrom = 0\n"
            "offset = { x = 0.0, y = 0.0, z = 0.0 }\n",
            "horizon",
        ),
    ],
)
def test_degenerate_scenario_files(text, match):
    with pytest.raises(scn.ScenarioError, match=match):
        scn.loads(text)


def test_single_auv_scenario_runs():
    text = (
        "[[auv]]\neta0 = [-1.58, 0, 0, 0, 0]\n[[links]]\nto = 1\nfrom = 0\n"
        "offset = { x = 0.0, y = 0.0, z = 0.0 }\n"
    )
    sc = scn.loads(text)
    sim = Simulation(sc)
    sim.advance(500)
    assert np.all(np.isfinite(sim.state))


@pytest.mark.long
def test_cli_bad_paths_exit_nonzero_without_traceback(tmp_path):
    # an --out under a regular file cannot be created whoever runs the test (chmod does not
    # stop root, and CI runs as root: the read-only cases were skipped there)
    blocker = tmp_path / "file"
    blocker.write_text("")
    for args in (
        ["simulate", "--scenario", str(tmp_path / "missing.toml"), "--out", str(tmp_path)],
        ["simulate", "--scenario", "paper", "--out", str(blocker / "x"), "--horizon", "1",
         "--quiet"],
        ["reproduce", "--out", str(blocker / "y"), "--horizon", "1", "--quiet", "--no-figures"],
        ["faults", "--out", str(blocker / "z"), "--horizon", "1"],
        ["evaluate", "--policy", "reference", "--episodes", "1", "--horizon", "1", "--out",
         str(blocker / "w")],
    ):  # fmt: skip
        p = subprocess.run(
            [sys.executable, "-m", "auv_formation_env.cli", *args],
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert p.returncode == 2, (args, p.stderr)
        assert "Traceback" not in p.stderr, p.stderr
        assert "error" in p.stderr
        assert not (blocker / "x").exists()


def test_cli_out_that_is_a_file_is_refused_before_any_run(tmp_path, capsys):
    f = tmp_path / "results"
    f.write_text("")
    for cmd in (["reproduce"], ["simulate", "--scenario", "paper"], ["faults"]):
        with pytest.raises(SystemExit) as info:
            cli([*cmd, "--out", str(f)])
        assert info.value.code == 2
        assert "is a file, not a directory" in capsys.readouterr().err
    # bench's --out is a JSON file, so an existing file is fine there (not run here)


def test_cli_scenario_file_that_is_not_utf8_gets_a_clear_error(tmp_path, capsys):
    f = tmp_path / "bin.toml"
    f.write_bytes(b"\xff\xfe dt = 0.01")
    assert cli(["simulate", "--scenario", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "is not UTF-8 text" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "args, message",
    [
        (["reproduce", "--out", "x", "--horizon", "nan"], "--horizon: must be a finite number"),
        (["reproduce", "--out", "x", "--decay", "-1"], "--decay: must be a finite number"),
        (["simulate", "--scenario"], "expected one argument"),
        (["simulate", "--scenario", "paper", "--seed", "-1", "--out", "x"], "--seed: must be >= 0"),
        (["simulate", "--scenario", "paper", "--seed", "1.5", "--out", "x"], "expected an integer"),
        (
            ["evaluate", "--policy", "reference", "--seed", "-3", "--episodes", "1", "--out", "x"],
            "--seed: must be >= 0",
        ),
    ],
)
def test_cli_rejects_bad_numbers(capsys, args, message):
    with pytest.raises(SystemExit) as info:
        cli(args)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
