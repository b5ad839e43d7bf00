"""Value checks shared by every configuration class (a leaf module: it imports nothing of ours).

They return ``bool`` so that each caller keeps its own message, which names the key and what is
allowed. Python ``bool`` is refused everywhere a number is expected (``True`` is not 1 s), and so
are strings, even ones that ``float`` would parse: a configuration value that is a string is a
mistake to report, not to guess at.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

__all__ = [
    "MAX_SEED",
    "SEED_RANGE",
    "is_count",
    "is_nonnegative",
    "is_positive",
    "is_real",
    "is_seed",
    "is_tuple_of",
    "whole_steps",
]

#: Seeds are below this bound (the same as :data:`auv_formation_env.scenario.MAX_SEED`): the
#: simulation keeps seeds in int64, and formation ``b`` of a batch seeded ``s`` (a vector env's
#: ``reset(seed=s)``, an evaluation's episodes, a scenario run in a batch) uses ``s + b``, which
#: the bound leaves room for.
MAX_SEED = 2**62

#: The allowed seeds, in words, for error messages.
SEED_RANGE = "an integer >= 0 and < 2**62"


def is_real(v: object) -> bool:
    """``v`` is a finite real number: a Python or numpy integer or float, not a bool."""
    return (
        isinstance(v, (int, float, np.integer, np.floating))
        and not isinstance(v, (bool, np.bool_))
        and math.isfinite(v)
    )


def is_positive(v: object) -> bool:
    """``v`` is a finite real number ``> 0`` (see :func:`is_real`)."""
    return is_real(v) and v > 0  # type: ignore[operator]


def is_nonnegative(v: object) -> bool:
    """``v`` is a finite real number ``>= 0`` (see :func:`is_real`)."""
    return is_real(v) and v >= 0  # type: ignore[operator]


def is_count(v: object, low: int = 1) -> bool:
    """``v`` is an integer (not a bool, not a float such as 1.5) that is ``>= low``."""
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= low


def is_seed(v: object) -> bool:
    """``v`` is a seed: an integer in ``[0, MAX_SEED)`` (not a bool, not a float such as 1.5)."""
    return is_count(v, 0) and v < MAX_SEED  # type: ignore[operator]


def is_tuple_of(v: object, k: int, check: Callable[[object], bool] = is_real) -> bool:
    """``v`` is a tuple, list or 1-D array of ``k`` values that each pass ``check``."""
    return isinstance(v, (tuple, list, np.ndarray)) and len(v) == k and all(check(x) for x in v)


def whole_steps(period: float, dt: float) -> int | None:
    """The number of steps of ``dt`` [s] in ``period`` [s] when it is a whole number >= 1 (to a
    relative 1e-9), else ``None`` (a period that is not a multiple of the step)."""
    n = int(round(period / dt))
    if n < 1 or abs(n * dt - period) > 1e-9 * max(1.0, period):
        return None
    return n
