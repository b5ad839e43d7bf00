"""Layouts shared by the kernel's phases, the metrics and the Python side.

- :class:`PackedRow`: the one declaration of a packed float64 parameter row (``Simulation.prm``,
  ``act``, ``lrow``, ``gm``, ``faults``, ``ctl``, ``est``, ``mpar``): a numpy structured dtype
  whose fields name the columns, with each field's unit and meaning. The integer column
  constants the compiled code reads (``C_K1``, ``L_PERIOD``, ...) stay plain module-level ints
  (numba freezes globals at compile time) and are derived from it (``C_K1 =
  CTL_ROW.offset("k1")``), so the compiled code is what it was with hand-written numbers;
  Python reads and writes the rows by name through :meth:`PackedRow.view`
  (:meth:`Simulation.params_view <auv_formation_env.core.Simulation.params_view>`).
- The positions of each counter in the accumulator rows (``Simulation.acc``, ``lacc``,
  ``facc``) and the packed metrics settings.

A module of its own so that no physics phase imports the metrics (issue 26).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Column", "PackedRow", "METRICS_ROW"]


@dataclass(frozen=True)
class Column:
    """One named field of a :class:`PackedRow`: ``size`` consecutive float64 values, or a
    C-ordered block of the given shape (``size`` its number of values)."""

    name: str
    shape: int | tuple[int, ...]
    unit: str
    meaning: str

    @property
    def size(self) -> int:
        """Number of float64 columns."""
        return int(np.prod(self.shape))


class PackedRow:
    """A packed float64 row ``(width,)`` with named fields (codes and flags are stored as
    floats, as the kernel reads them).

    Args:
        name: the row's name (the :class:`~auv_formation_env.core.Simulation` attribute).
        columns: ``(field, size, unit, meaning)`` per field, in column order; the fields tile
            the row without gaps (``size``: an int, or a shape for a block such as
            ``(K, 3)``).

    Attributes:
        dtype: the numpy structured dtype, one ``float64`` field (``size`` 1) or subarray
            ``(size,)`` per field; ``itemsize == 8 * width``.
        width: number of float64 columns.
    """

    def __init__(
        self, name: str, columns: Sequence[tuple[str, int | tuple[int, ...], str, str]]
    ) -> None:
        self.name = name
        self.columns = tuple(Column(*c) for c in columns)
        spec = [(c.name, "<f8") if c.shape == 1 else (c.name, "<f8", c.shape) for c in self.columns]
        self.dtype = np.dtype(spec)
        self.width = self.dtype.itemsize // 8
        self._offsets = {c.name: self.dtype.fields[c.name][1] // 8 for c in self.columns}

    def __repr__(self) -> str:
        return f"PackedRow({self.name!r}, width={self.width})"

    @property
    def names(self) -> tuple[str, ...]:
        """The field names, in column order."""
        return tuple(c.name for c in self.columns)

    def offset(self, field: str) -> int:
        """The first column of ``field`` (a plain int, for the compiled code's constants)."""
        return self._offsets[field]

    def size(self, field: str) -> int:
        """The number of columns of ``field``."""
        return self.columns[self.names.index(field)].size

    def view(self, rows: np.ndarray) -> np.ndarray:
        """The structured view ``(...)`` of packed rows ``(..., width)`` float64 (no copy:
        writing a field writes the rows; ``rows`` must be C-contiguous in its last axis)."""
        if rows.dtype != np.float64 or rows.ndim < 1 or rows.shape[-1] != self.width:
            raise ValueError(
                f"{self.name}: packed rows must be float64 (..., {self.width}), got "
                f"{rows.dtype} {rows.shape}"
            )
        return rows.view(self.dtype)[..., 0]

    def pack(self, values: Mapping[str, object]) -> np.ndarray:
        """One packed row ``(width,)`` float64 from a value for every field (by name)."""
        missing = set(self.names) - set(values)
        extra = set(values) - set(self.names)
        if missing or extra:
            raise KeyError(
                f"{self.name}: missing fields {sorted(missing)}, unknown {sorted(extra)}"
            )
        row = np.zeros(self.width)
        rec = self.view(row)
        for c in self.columns:
            rec[c.name] = values[c.name]
        return row

    def table(self) -> str:
        """The fields as a markdown table: column(s), field, unit, meaning."""
        lines = ["| columns | field | unit | meaning |", "|---|---|---|---|"]
        for c in self.columns:
            k = self.offset(c.name)
            cols = str(k) if c.size == 1 else f"{k}-{k + c.size - 1}"
            lines.append(f"| {cols} | `{c.name}` | {c.unit or '-'} | {c.meaning} |")
        return "\n".join(lines)


#: Per-AUV accumulators ``acc (B, N, N_ACC)``, 3 values (axes or channels) from each offset:
#: IAE, funnel exits, last time outside the settling band, steady-state max, max applied input,
#: saturated steps, input total variation, the previous applied input; then one value each: the
#: steps with the true error outside its funnel (any axis), the same from ``steady_from`` on, and
#: the funnel recoveries of the guarded controller.
A_IAE, A_EXIT, A_LASTV, A_SSMAX, A_MAXT, A_SAT, A_TV, A_PREVT = 0, 3, 6, 9, 12, 15, 18, 21
A_OUT, A_OUTSS, A_REC = 24, 25, 26
N_ACC = 27
#: Per-link accumulators ``lacc (B, L, N_LACC)``: packets sent, lost, dropped (overflow),
#: delivered; the sum and max of the newest sample's age; the last time the prediction's
#: position / velocity error was outside its band.
LK_SENT, LK_LOST, LK_OVER, LK_DELIV, LK_AGESUM, LK_AGEMAX, LK_SETP, LK_SETV = range(8)
N_LACC = 8
#: Per-formation accumulators ``facc (B, N_FACC)``: max over time of sum_i |e_i| per axis, and the
#: end of the last accumulated interval [s].
FA_MAXSUM, FA_END = 0, 3
N_FACC = 4
#: Packed :class:`~auv_formation_env.metrics.MetricsConfig` ``Simulation.mpar (N_MPAR,)``.
METRICS_ROW = PackedRow(
    "mpar",
    [
        ("settle_band", 1, "m", "formation-error band of the settling time"),
        ("steady_from", 1, "s", "start of the steady-state window (at most half the horizon)"),
        ("pred_band_pos", 1, "m", "prediction position-error band of the link settling time"),
        ("pred_band_vel", 1, "m/s, rad/s", "prediction velocity-error band of the same"),
    ],
)
M_SETTLE_BAND = METRICS_ROW.offset("settle_band")
M_STEADY_FROM = METRICS_ROW.offset("steady_from")
M_BAND_POS = METRICS_ROW.offset("pred_band_pos")
M_BAND_VEL = METRICS_ROW.offset("pred_band_vel")
N_MPAR = METRICS_ROW.width
