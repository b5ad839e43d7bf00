"""auv-formation-env: formation control of underactuated AUVs under acoustic delays.

A batched, compiled simulation of the 5-DOF AUV formation of the source paper (prescribed-
performance formation tracking under time-varying communication delays), its reference
controllers, and RL environments on top.
"""

from __future__ import annotations

__version__ = "0.1.0"

from . import scenario
from .scenario import Scenario, ScenarioError, load

__all__ = ["Scenario", "ScenarioError", "load", "scenario", "__version__"]
