"""Layouts shared by the kernel's phases and the metrics: the positions of each counter in the
accumulator rows (``Simulation.acc``, ``lacc``, ``facc``) and of each field of the packed metrics
settings. A module of its own so that no physics phase imports the metrics (issue 26).
"""

from __future__ import annotations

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
#: Packed :class:`MetricsConfig` ``(N_MPAR,)``.
M_SETTLE_BAND, M_STEADY_FROM, M_BAND_POS, M_BAND_VEL = range(4)
N_MPAR = 4
