"""Tests of auv_formation_env.scenario: the paper scenario, TOML round trips, error messages."""

from __future__ import annotations

import math
from importlib import resources

import numpy as np
import pytest

from auv_formation_env import scenario as sc
from auv_formation_env import virtual_point as vp
from auv_formation_env.actuators import ActuatorParams
from auv_formation_env.communication import DelayModel, LinkConfig, LossModel
from auv_formation_env.dynamics import VehicleParams
from auv_formation_env.formation import SHAPES, shape_offsets, shape_positions
from auv_formation_env.scenario import ScenarioError
from auv_formation_env.signals import Harmonic

PAPER_TOML = resources.files("auv_formation_env").joinpath("scenarios", "paper.toml")


@pytest.fixture(scope="module")
def paper_text() -> str:
    return PAPER_TOML.read_text()


# --------------------------------------------------------------------------- the paper scenario


def test_shipped_file_equals_code(paper_text):
    code = sc.paper()
    assert sc.builtin("paper") == code
    assert sc.load("paper") == code
    assert sc.load(str(PAPER_TOML)) == code
    assert sc.loads(paper_text) == code


def test_paper_scenario_contents():
    s = sc.paper()
    assert s.n_auv == 4
    assert s.dt == 0.01 and s.horizon == 300.0 and s.n_steps == 30000
    assert s.graph.edges == ((1, 0), (2, 1), (3, 1), (4, 2), (4, 3))
    assert s.links[0] is None
    assert all(isinstance(link, LinkConfig) for link in s.links[1:])
    x0 = s.initial_state()
    assert x0.shape == (4, 10)
    np.testing.assert_array_equal(x0[:, 5:], np.zeros((4, 5)))
    np.testing.assert_array_equal(x0[:, 0], [-1.35, -8.75, 6.75, -2.35])
    # Delays tau21 = tau31 = 2 - 0.25 cos(pi t/600), tau42 = tau43 = 1.5 + 0.25 cos(pi t/600).
    for t in (0.0, 100.0, 600.0):
        c = math.cos(math.pi * t / 600)
        got = [link.delay.signal(t) for link in s.links[1:]]
        np.testing.assert_allclose(got, [2 - 0.25 * c] * 2 + [1.5 + 0.25 * c] * 2, atol=1e-12)
    # Disturbance of Section 5, e.g. the yaw channel.
    t = 7.0
    yaw = -math.sin(math.pi * t / 50 + math.pi / 3) - 4 * math.sin(math.pi * t / 100)
    assert s.disturbance.channels[4](t) == pytest.approx(yaw, abs=1e-12)
    assert s.vehicles == (VehicleParams.paper(),) * 4
    assert s.actuators == (ActuatorParams.paper(),) * 4


def test_initial_formation_error_sums_match_table_5():
    """With ell = 1.58, sum_i |e_i(0)| per axis equals the maxima of Table 5: (7.43, 6, 4)."""
    s = sc.paper()
    assert all(v.ell == 1.58 for v in s.vehicles)
    eta0 = np.asarray(s.eta0)
    y = np.vstack([s.leader(0.0)[0], vp.point(eta0, np.array([v.ell for v in s.vehicles]))])
    np.testing.assert_allclose(y[0], [0.0, 0.0, 0.0], atol=1e-12)
    e = np.zeros((s.n_auv, 3))
    for (i, j), off in zip(s.graph.edges, s.offsets, strict=True):
        e[i - 1] += y[i] - y[j] - off(0.0)[0]
    sums = np.abs(e).sum(axis=0)
    np.testing.assert_allclose(sums, [7.43, 6.0, 4.0], atol=1e-9)


# --------------------------------------------------------------------------- round trips


def test_to_toml_round_trip():
    s = sc.paper()
    assert sc.loads(s.to_toml()) == s
    assert sc.loads(sc.loads(s.to_toml()).to_toml()) == s


def test_round_trip_of_a_rich_scenario(tmp_path):
    base = sc.paper()
    links = (
        None,
        LinkConfig(
            DelayModel(model="acoustic", sound_speed=1450.0, processing=0.2, jitter=0.3),
            period=0.5,
            loss=LossModel(model="bernoulli", p=0.1),
        ),
        LinkConfig(
            DelayModel.constant(1.0),
            loss=LossModel(model="gilbert_elliott", p_good_bad=0.05, p_bad_good=0.3, loss_bad=0.8),
        ),
        LinkConfig(DelayModel.harmonic(Harmonic(1.0, 0.0, ((0.5, 0.1, 0.2),))), period=1.0),
        LinkConfig(DelayModel(model="constant", signal=Harmonic(0.5), max_delay=3.0)),
    )
    s = base.replace(
        name="rich",
        vehicles=(VehicleParams(), VehicleParams(m11=250.0, ell=2.0)) + (VehicleParams(),) * 2,
        actuators=(ActuatorParams(model="deadzone"),) * 3
        + (ActuatorParams(u_max=(50.0, 20.0, 10.0)),),
        links=links,
        horizon=12.5,
        dt=0.05,
        seed=42,
        nu0=((0.5, 0.0, 0.0, 0.0, 0.01),) + ((0.0,) * 5,) * 3,
    )
    back = sc.loads(s.to_toml())
    assert back == s
    path = tmp_path / "rich.toml"
    s.save(path)
    assert sc.load(path) == s


def test_formation_shape_supplies_missing_offsets(paper_text):
    text = paper_text.replace("seed = 0\n", 'seed = 0\nformation = { shape = "diamond" }\n')
    text = "\n".join(line for line in text.splitlines() if not line.startswith("offset ="))
    s = sc.loads(text)
    expected = shape_offsets(s.graph, shape_positions("diamond", 4, 8.0))
    assert s.offsets == expected


def test_replace_rejects_unknown_fields():
    with pytest.raises(ScenarioError, match="colour"):
        sc.paper().replace(colour="red")


def test_scenario_error_is_value_error():
    assert issubclass(ScenarioError, ValueError)


# --------------------------------------------------------------------------- malformed files

AUV0_ETA = "eta0 = [-1.35, 1.0, -1.0, 0.0, 0.0]"
AUV2_ETA = "eta0 = [6.75, -7.0, -3.0, 0.0, 0.0]"
LINK1 = "to = 2\nfrom = 1"
LINK2 = "to = 3\nfrom = 1"
DELAY_A = 'delay = { model = "harmonic", bias = 2.0, cos = [[-0.25, 0.005235987755982988, 0.0]] }'

MUTATIONS = [
    # unknown keys
    ("top-level", [('name = "paper"', 'name = "paper"\ncolour = "red"')], ["colour"]),
    ("in-auv", [(AUV0_ETA, AUV0_ETA + "\nspeed = 1.0")], ["auv[0]", "speed"]),
    ("in-links", [(LINK1, LINK1 + "\nweight = 2.0")], ["links[1]", "weight"]),
    ("in-vehicle", [("ell = 1.58", "ell = 1.58\nfins = 4")], ["vehicle", "fins"]),
    ("in-leader", [("z = { slope = -0.1 }", "z = { slop = -0.1 }")], ["leader.z", "slop"]),
    ("in-dist", [("gm_tau = 30.0", "gm_tau = 30.0\nroll = 1.0")], ["disturbance", "roll"]),
    # wrong types
    ("dt-string", [("dt = 0.01", 'dt = "0.01"')], ["'dt'", "number"]),
    ("mass-string", [("mass = 183.0", 'mass = "heavy"')], ["vehicle.mass", "number"]),
    ("seed-bool", [("seed = 0", "seed = true")], ["seed"]),
    ("eta0-string", [(AUV0_ETA, 'eta0 = "origin"')], ["auv[0].eta0"]),
    ("eta0-length", [(AUV0_ETA, "eta0 = [1.0, 2.0, 3.0]")], ["auv[0].eta0", "5 numbers"]),
    ("eta0-entry", [(AUV0_ETA, 'eta0 = [-1.35, 1.0, "a", 0.0, 0.0]')], ["auv[0].eta0[2]"]),
    ("to-float", [(LINK1, "to = 2.0\nfrom = 1")], ["links[1].to", "integer"]),
    ("name-int", [('name = "paper"', "name = 5")], ["'name'"]),
    ("horizon-nan", [("horizon = 300.0", "horizon = nan")], ["horizon", "finite"]),
    (
        "damping-list",
        [("linear_damping = [0.0, 0.0, 0.0, 0.0, 0.0]", "linear_damping = 1.0")],
        ["vehicle.linear_damping"],
    ),
    # negative / out-of-range values
    ("delay-negative-constant", [(DELAY_A, "delay = -1.0")], ["links[1].delay", ">= 0"]),
    (
        "delay-negative-harmonic",
        [(DELAY_A, DELAY_A.replace("bias = 2.0", "bias = 0.1"))],
        ["links[1].delay", ">= 0"],
    ),
    (
        "delay-too-fast",
        [(DELAY_A, DELAY_A.replace("0.005235987755982988", "5.0"))],
        ["links[1].delay", "slower than time"],
    ),
    (
        "delay-model",
        [(DELAY_A, DELAY_A.replace('"harmonic"', '"radio"'))],
        ["links[1].delay.model", "acoustic"],
    ),
    ("mass-zero", [("m11 = 188.0", "m11 = 0.0")], ["vehicle", "'m11'"]),
    ("mass-negative", [("mass = 183.0", "mass = -183.0")], ["vehicle", "'mass'"]),
    (
        "auv-mass",
        [(AUV2_ETA, AUV2_ETA + "\nvehicle = { m_q = -1.0 }")],
        ["auv[2].vehicle", "'m_q'"],
    ),
    (
        "u_max-negative",
        [("u_max = [100.0, 50.0, 25.0]", "u_max = [100.0, -50.0, 25.0]")],
        ["actuator", "u_max"],
    ),
    (
        "u_max-zero",
        [("u_max = [100.0, 50.0, 25.0]", "u_max = [0.0, 50.0, 25.0]")],
        ["actuator", "u_max"],
    ),
    (
        "actuator-model",
        [('model = "saturation"', 'model = "magic"')],
        ["actuator.model", "deadzone"],
    ),
    (
        "loss-p",
        [(DELAY_A, DELAY_A + '\nloss = { model = "bernoulli", p = 1.5 }')],
        ["links[1].loss", "'p'"],
    ),
    ("period", [(DELAY_A, DELAY_A + "\nperiod = -1.0")], ["links[1].period"]),
    ("seed-negative", [("seed = 0", "seed = -1")], ["seed"]),
    ("dt-gt-horizon", [("horizon = 300.0", "horizon = 0.001")], ["'dt'", "horizon"]),
    ("scale-negative", [("scale = 1.0", "scale = -1.0")], ["disturbance.scale"]),
    ("pitch", [(AUV0_ETA, "eta0 = [-1.35, 1.0, -1.0, 1.6, 0.0]")], ["auv[0].eta0", "pitch"]),
    ("pitch-auv2", [(AUV2_ETA, "eta0 = [6.75, -7.0, -3.0, -2.0, 0.0]")], ["auv[2].eta0", "pitch"]),
    # graph
    (
        "unrooted",
        [("to = 1\nfrom = 0", "to = 1\nfrom = 2")],
        ["links", "unreachable AUVs: [1, 2, 3, 4]"],
    ),
    (
        "unreachable",
        [(LINK1, "to = 2\nfrom = 3"), (LINK2, "to = 3\nfrom = 2")],
        ["links", "unreachable AUVs: [2, 3, 4]"],
    ),
    ("receiver", [("to = 4\nfrom = 2", "to = 7\nfrom = 2")], ["links", "receiver 7"]),
    ("duplicate", [(LINK2, LINK1)], ["links", "duplicate"]),
    (
        "leader-delay",
        [("to = 1\nfrom = 0", "to = 1\nfrom = 0\ndelay = 1.0")],
        ["links[0]", "delay"],
    ),
    (
        "missing-offset",
        [("to = 1\nfrom = 0\noffset = { x = 0.0, y = 0.0, z = 0.0 }", "to = 1\nfrom = 0")],
        ["links[0].offset", "missing"],
    ),
    ("missing-eta0", [(AUV0_ETA + "\n", "")], ["auv[0].eta0", "missing"]),
    (
        "shape",
        [("seed = 0", 'seed = 0\nformation = { shape = "blob" }')],
        ["formation.shape", *SHAPES],
    ),
    # TOML syntax
    ("syntax-eq", [("dt = 0.01", "dt = = 0.01")], ["not valid TOML"]),
    ("syntax-bracket", [("[vehicle]", "[vehicle")], ["not valid TOML"]),
    ("syntax-dup-key", [("dt = 0.01", "dt = 0.01\ndt = 0.02")], ["not valid TOML"]),
]


def _mutate(text: str, edits) -> str:
    for old, new in edits:
        assert old in text, f"mutation anchor not found: {old!r}"
        text = text.replace(old, new, 1)
    return text


@pytest.mark.parametrize("label, edits, expected", MUTATIONS, ids=[m[0] for m in MUTATIONS])
def test_malformed_file_raises_naming_the_key(paper_text, label, edits, expected):
    text = _mutate(paper_text, edits)
    assert text != paper_text
    with pytest.raises(ScenarioError) as info:
        sc.loads(text)
    msg = str(info.value)
    for part in expected:
        assert part in msg, f"{label}: {part!r} not in {msg!r}"


def test_missing_required_sections():
    with pytest.raises(ScenarioError, match="'auv'"):
        sc.loads('name = "x"\n[[links]]\nto = 1\nfrom = 0\noffset = [0.0, 0.0, 0.0]\n')
    with pytest.raises(ScenarioError, match="'links'"):
        sc.loads("[[auv]]\neta0 = [0.0, 0.0, 0.0, 0.0, 0.0]\n")


def test_minimal_file_uses_defaults():
    s = sc.loads(
        "[[auv]]\neta0 = [0.0, 0.0, 0.0, 0.0, 0.0]\n"
        "[[links]]\nto = 1\nfrom = 0\noffset = [1.0, 2.0, 3.0]\n"
    )
    assert s.n_auv == 1
    assert s.vehicles == (VehicleParams.paper(),)
    assert s.actuators == (ActuatorParams.paper(),)
    assert s.dt == 0.01 and s.horizon == 300.0 and s.seed == 0
    np.testing.assert_array_equal(s.offsets[0](5.0)[0], [1.0, 2.0, 3.0])


def test_load_missing_file_names_it(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError, match="nope.toml"):
        sc.load(missing)
    with pytest.raises(ScenarioError, match="unknown built-in"):
        sc.builtin("nope")


def test_scenario_constructor_validates():
    s = sc.paper()
    with pytest.raises(ScenarioError, match="'eta0'"):
        s.replace(eta0=s.eta0[:3])
    with pytest.raises(ScenarioError, match="'vehicles'"):
        s.replace(vehicles=s.vehicles[:2])
    with pytest.raises(ScenarioError, match="'links'"):
        s.replace(links=(LinkConfig(),) + s.links[1:])
    with pytest.raises(ScenarioError, match="'dt'"):
        s.replace(dt=-0.01)
    with pytest.raises(ScenarioError, match="'seed'"):
        s.replace(seed=-3)
    bad_pitch = (s.eta0[0][:3] + (1.6, 0.0),) + s.eta0[1:]
    with pytest.raises(ScenarioError, match="'eta0': pitch"):
        s.replace(eta0=bad_pitch)


# --------------------------------------------------------------------------- meaningless input


def _paper_dict():
    return sc.tomllib.loads(sc.paper().to_toml())


def _with(edit):
    d = _paper_dict()
    edit(d)
    return d


@pytest.mark.parametrize(
    "edit, key, allowed",
    [
        # max_delay = 0 on a 1.25-1.75 s link dropped every packet (IAE 160x, exit 0)
        (lambda d: d["links"][3]["delay"].update(max_delay=0.0), "links[3].delay.max_delay",
         "max_delay >= 1.75 s"),
        (lambda d: d["links"][1]["delay"].update(max_delay=2.0), "links[1].delay.max_delay",
         "max_delay >= 2.25 s"),
        (lambda d: d["links"][1].update(period=1e-9), "links[1].period", ">= 0.01 s"),
        (lambda d: d.update(faults=[{"kind": "auv_lost", "start": 400.0, "duration": 1.0,
                                     "auv": 2}]), "faults[0].start", "start < horizon"),
        (lambda d: d.update(faults=[{"kind": "actuator_stuck", "start": 1.0, "duration": 1.0,
                                     "auv": 2, "channel": "T1", "value": 1e9}]),
         "faults[0].value", "|value| <= 100"),
        (lambda d: d.update(faults=[{"kind": "actuator_limit", "start": 1.0, "duration": 1.0,
                                     "auv": 1, "channel": "T5", "value": 30.0}]),
         "faults[0].value", "|value| <= 25"),
        (lambda d: d["auv"][2].update(eta0=[1e300, 0.0, 0.0, 0.0, 0.0]), "auv[2].eta0",
         "within +-1e+06"),
        (lambda d: d["auv"][0].update(nu0=[500.0, 0.0, 0.0, 0.0, 0.0]), "auv[0].nu0",
         "within +-20"),
        (lambda d: d["auv"][0].update(eta0=[0.0, 0.0, 0.0, 0.0, 1e9]), "auv[0].eta0",
         "within +-1000"),
    ],
)  # fmt: skip
def test_meaningless_inputs_are_refused_naming_the_key_and_what_is_allowed(edit, key, allowed):
    with pytest.raises(ScenarioError) as info:
        sc.from_dict(_with(edit))
    msg = str(info.value)
    assert f"'{key}'" in msg and allowed in msg


def test_absurd_states_in_code_and_late_faults_after_a_horizon_change_are_refused():
    from auv_formation_env.faults import Fault

    s = sc.paper()
    with pytest.raises(ScenarioError, match=r"'eta0' row 1 .*within \+-1e\+06"):
        s.replace(eta0=(s.eta0[0], (1e300, 0.0, 0.0, 0.0, 0.0)) + s.eta0[2:])
    f = s.replace(faults=(Fault("link_outage", 10.0, 5.0, link=(2, 1)),))
    with pytest.raises(ScenarioError, match=r"'faults\[0\].start': 10 s is at or after"):
        f.replace(horizon=5.0)
    assert f.replace(horizon=12.0).horizon == 12.0  # a fault running past the horizon is fine


def test_links_whose_messages_never_arrive_warn():
    d = _paper_dict()
    d["horizon"] = 5.0
    d["links"][1]["delay"] = 1000.0
    d["links"][2]["period"] = 1e6
    with pytest.warns(sc.ScenarioWarning) as rec:
        sc.from_dict(d)
    text = " ".join(str(w.message) for w in rec)
    assert "'links[1].delay': its shortest delay 1000 s" in text
    assert "'links[2].period': 1e+06 s is not below the horizon 5 s" in text


def test_cli_refuses_max_delay_zero(tmp_path, capsys):
    from auv_formation_env.cli import main

    path = tmp_path / "my.toml"
    path.write_text(sc.from_dict(_paper_dict()).to_toml().replace(
        'bias = 1.5', 'bias = 1.5\nmax_delay = 0.0', 1))  # fmt: skip
    assert "max_delay = 0.0" in path.read_text()
    assert main(["simulate", "--scenario", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "max_delay': 0 s is below the link's largest delay" in err and "Traceback" not in err


# --------------------------------------------------------------------------- overflow, files


def test_integer_overflow_and_deep_nesting_are_scenario_errors():
    d = _paper_dict()
    d["vehicle"]["mass"] = 10**400
    with pytest.raises(ScenarioError, match="'vehicle.mass': 401-digit integer"):
        sc.from_dict(d)
    d = _paper_dict()
    d["seed"] = 10**400
    with pytest.raises(ScenarioError, match="'seed'"):
        sc.from_dict(d)
    with pytest.raises(ScenarioError, match="nests arrays or tables too deeply"):
        sc.loads("x = " + "[" * 100_000 + "]" * 100_000)
    with pytest.raises(ScenarioError, match="nests arrays or tables too deeply"):
        sc.loads("x = " + "{a = " * 100_000 + "1" + "}" * 100_000)


_READ = """
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))  # old code read /dev/zero to the end
from auv_formation_env import scenario
try:
    scenario.load(sys.argv[1])
except scenario.ScenarioError as exc:
    print("ScenarioError:", exc)
"""


@pytest.mark.long
@pytest.mark.parametrize("kind", ["device", "fifo", "directory", "large"])
def test_a_scenario_file_is_read_only_if_regular_and_small(tmp_path, kind):
    import os
    import subprocess
    import sys

    path = tmp_path / "s.toml"
    if kind == "device":
        path.symlink_to("/dev/zero")
    elif kind == "fifo":
        os.mkfifo(path)  # opening it for reading blocked forever
    elif kind == "directory":
        path.mkdir()
    else:
        with open(path, "wb") as fh:
            fh.truncate(sc.MAX_FILE_BYTES + 1)
    p = subprocess.run(
        [sys.executable, "-c", _READ, str(path)], capture_output=True, text=True, timeout=120
    )
    want = {"device": "is a device", "fifo": "is a FIFO", "directory": "is a directory",
            "large": f"at most {sc.MAX_FILE_BYTES} are read"}[kind]  # fmt: skip
    assert want in p.stdout, p.stdout + p.stderr


def test_a_bare_builtin_name_is_the_builtin_everywhere(tmp_path, monkeypatch):
    from auv_formation_env.cli import _load_scenario

    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper").write_text(sc.paper().replace(horizon=7.0).to_toml())
    assert sc.load("paper") == _load_scenario("paper") == sc.paper()
    assert sc.load("./paper").horizon == _load_scenario("./paper").horizon == 7.0
    assert sc.load(tmp_path / "paper").horizon == 7.0
