"""The shared value checks, and that every configuration class uses them the same way."""

from __future__ import annotations

import math

import numpy as np
import pytest

from auv_formation_env.actuators import ActuatorParams
from auv_formation_env.checks import (
    MAX_SEED,
    is_count,
    is_nonnegative,
    is_positive,
    is_real,
    is_seed,
    is_tuple_of,
    whole_steps,
)
from auv_formation_env.communication import DelayModel, LinkConfig
from auv_formation_env.controllers import ControllerConfig
from auv_formation_env.disturbances import Disturbance
from auv_formation_env.dynamics import VehicleParams
from auv_formation_env.env_core import RandomizeSpec, RewardConfig
from auv_formation_env.estimators import EstimatorConfig
from auv_formation_env.faults import Fault
from auv_formation_env.formation import shape_positions
from auv_formation_env.signals import Harmonic


@pytest.mark.parametrize("v", [0, 1, -3, 2.5, -1e300, np.float64(0.1), np.int32(7), np.float32(2)])
def test_is_real_accepts_finite_numbers(v):
    assert is_real(v)


@pytest.mark.parametrize(
    "v", [True, False, np.bool_(True), "1", b"1", None, math.nan, math.inf, -math.inf, [1], 1j]
)
def test_is_real_refuses_bools_strings_and_non_finite(v):
    assert not is_real(v)


def test_sign_checks_at_their_boundaries():
    assert is_positive(1e-300) and not is_positive(0) and not is_positive(0.0)
    assert is_nonnegative(0) and is_nonnegative(0.0) and not is_nonnegative(-1e-300)
    assert not is_positive(math.inf) and not is_nonnegative(math.nan)


def test_counts_and_seeds():
    assert is_count(1) and is_count(np.int64(5)) and not is_count(0)
    assert is_count(0, low=0) and not is_count(-1, low=0)
    for bad in (True, 1.0, 1.5, "1", None):
        assert not is_count(bad) and not is_seed(bad)
    assert is_seed(0) and not is_seed(-1)


def test_seeds_are_bounded_below_2_62_as_scenarios_are():
    from auv_formation_env import scenario

    # one bound for every seed: a scenario's, a reset's (2**63 used to pass here and wrap to a
    # negative int64 in the simulation); s + b of a batch stays in int64
    assert MAX_SEED == scenario.MAX_SEED == 2**62
    assert is_seed(2**62 - 1) and is_seed(np.int64(2**62 - 1)) and is_seed(np.uint64(5))
    for bad in (2**62, 2**63, 2**64 + 3, np.uint64(2**63), np.int64(-1)):
        assert not is_seed(bad)
    scenario.paper().replace(seed=2**62 - 1)  # the largest seed each accepts is the same
    with pytest.raises(ValueError, match="seed"):
        scenario.paper().replace(seed=2**62)


def test_tuple_of():
    assert is_tuple_of((1, 2.0, 3), 3) and is_tuple_of([1, 2, 3], 3) and is_tuple_of(np.ones(3), 3)
    assert not is_tuple_of((1, 2), 3) and not is_tuple_of("abc", 3)
    assert not is_tuple_of(np.ones((3, 1)), 3)  # rows are not numbers
    assert not is_tuple_of((1, 0, 3), 3, is_positive)
    assert is_tuple_of((0, 0, 0, 0, 0), 5, is_nonnegative)


# (constructor, field, a valid value): each refuses a bool, a numeric string and NaN in that
# field with a ValueError naming it, where the old checks took True as 1 and "2" as 2.0.
FIELDS = [
    (ControllerConfig, "decay", 0.05),
    (ControllerConfig, "clamp", 0.05),
    (ControllerConfig, "k1", (0.2, 0.1, 0.1)),
    (EstimatorConfig, "c1", 0.8),
    (EstimatorConfig, "floor", 0.0),
    (EstimatorConfig, "aic_every", 1.0),
    (VehicleParams, "mass", 183.0),
    (VehicleParams, "x_u", 16.65),
    (VehicleParams, "linear_damping", (0.0,) * 5),
    (ActuatorParams, "u_max", (100.0, 50.0, 25.0)),
    (ActuatorParams, "horizon", (200.0, 100.0, 50.0)),
    (Disturbance, "scale", 1.0),
    (Disturbance, "gm_tau", 10.0),
    (Disturbance, "gm_sigma", (0.0,) * 5),
    (DelayModel, "sound_speed", 1500.0),
    (DelayModel, "jitter", 0.0),
    (LinkConfig, "period", 0.1),
    (RewardConfig, "w_error", 1.0),
    (RandomizeSpec, "initial_spread", 1.0),
    (RandomizeSpec, "loss", (0.0, 0.3)),
    (Harmonic, "bias", 0.0),
    (Fault, "value", 0.5),
]


def _make(cls, name, value):
    kw = {name: value}
    if cls is Fault:
        kw.update(kind="actuator_gain", auv=1, start=0.0, duration=1.0, channel="T1")
    return cls(**kw)


@pytest.mark.parametrize(
    ("cls", "name", "good"), FIELDS, ids=[f"{c.__name__}.{n}" for c, n, _ in FIELDS]
)
def test_config_fields_refuse_bools_strings_and_nan(cls, name, good):
    _make(cls, name, good)  # the valid value is accepted
    scalar = not isinstance(good, tuple)
    for bad in (True, "2", math.nan) if scalar else ((True,) * len(good), ("1",) * len(good)):
        with pytest.raises(ValueError, match=name):
            _make(cls, name, bad)


def test_counts_in_configs_refuse_floats_and_bools():
    for kw in ({"order": 2.0}, {"order": True}, {"steps": 10.0}, {"aic_window": 40.0}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            EstimatorConfig(**kw)
    with pytest.raises(ValueError, match="diff_substeps"):
        ControllerConfig(diff_substeps=np.float64(10))
    with pytest.raises(ValueError, match="n >= 1"):
        shape_positions("line", 2.0)  # type: ignore[arg-type]
    # numpy integers are integers
    assert EstimatorConfig(order=np.int64(3), steps=np.int32(10)).order == 3


def test_whole_steps_serves_both_period_checks():
    """One test of "a whole number of steps" for a Python controller's period and the RL core's
    control period; each keeps its own message."""
    from auv_formation_env.controller_api import controller_period
    from auv_formation_env.env_core import FormationCore

    assert whole_steps(0.1, 0.01) == 10 and whole_steps(0.01, 0.01) == 1
    assert whole_steps(0.105, 0.01) is None and whole_steps(0.004, 0.01) is None

    class Ctl:
        period = 0.105

    with pytest.raises(
        ValueError, match=r"period 0.105 s must be a multiple of the scenario's dt \(0.01 s\)"
    ):
        controller_period(Ctl(), 0.01)
    Ctl.period = 0.2
    assert controller_period(Ctl(), 0.01) == (20, 0.2)
    with pytest.raises(
        ValueError, match="control_period 0.105 s must be a multiple of the scenario's dt 0.01 s"
    ):
        FormationCore("paper", num_envs=1, control_period=0.105)
