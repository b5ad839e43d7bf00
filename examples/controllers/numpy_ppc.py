"""The paper's prescribed-performance controller (eqs. 19-28) in numpy, from the on-board view.

A port of the compiled ``ppc`` controller (``auv_formation_env/controllers.py``) that reads
only :class:`~auv_formation_env.onboard.OnboardView`: run every ``dt`` it reproduces the
built-in one (tests/test_controller_api.py says how closely). Vectorised over formations,
AUVs and channels: every array below is ``(B, N, 3)`` unless said otherwise.

    auv-formation simulate --scenario paper --controller numpy_ppc:NumpyPPC

(from this folder, or with it on ``PYTHONPATH``).
"""

from __future__ import annotations

import numpy as np


class NumpyPPC:
    """PPC with Table 4's gains; ``period`` [s] (None: every ``dt``, as the paper)."""

    def __init__(
        self,
        k1=(0.2, 0.1, 0.1),
        k2=(200.0, 200.0, 400.0),
        g0_large=5.1,
        g0_small=1.1,
        g_inf=0.1,
        decay=0.05,
        s0=1.0,
        s1=0.1,
        substeps=10,
        clamp=0.05,
        period=None,
    ):
        self.k1, self.k2 = np.asarray(k1, float), np.asarray(k2, float)
        self.g0_large, self.g0_small, self.g_inf = g0_large, g0_small, g_inf
        self.decay, self.s0, self.s1 = decay, s0, s1
        self.substeps, self.clamp = int(substeps), clamp
        self.period = period

    def reset(self, view, seed):
        self.first = True

    # -- the neighbour picture: override to bring your own estimator (see predictor_ppc.py)
    def neighbours(self, view):
        """Perceived error (19) and the feed-forward ``sum_j (y_hat_j_dot + d_ij_dot)``."""
        mask = view.slot_mask[..., None]
        ff = np.where(mask, view.estimate_point_rate + view.offset_rate, 0.0).sum(axis=2)
        return view.error, ff

    def act(self, view):
        h = self.period or view.dt
        e, ff = self.neighbours(view)
        b_i = view.n_neighbours[..., None].astype(float)
        if self.first:  # Table 4: the wide side of the funnel on the initial error's sign
            self.g0_up = np.where(e > 0.0, self.g0_large, self.g0_small)
            self.g0_lo = np.where(e > 0.0, self.g0_small, self.g0_large)
        # funnel (21) and the mapping (22)-(23), the error clamped inside the funnel
        ex = np.exp(-self.decay * view.time)[:, None, None]
        up = (self.g0_up - self.g_inf) * ex + self.g_inf
        lo = (self.g0_lo - self.g_inf) * ex + self.g_inf
        dup = -self.decay * (self.g0_up - self.g_inf) * ex
        dlo = -self.decay * (self.g0_lo - self.g_inf) * ex
        ec = np.clip(e, -lo * (1.0 - self.clamp), up * (1.0 - self.clamp))
        den = (up - ec) * (lo + ec)
        w1 = up * lo * ec / den
        p = (up * up * lo * lo + up * lo * ec * ec) / den**2
        q = (-(lo * dup + dlo * up) * ec**3 - (lo * lo * dup - up * up * dlo) * ec**2) / den**2
        # the virtual control (25): zeta = J1*^-1 (desired point velocity - J2*)
        x = view.state
        th, ps = x[..., 3], x[..., 4]
        u, v, w, qq, r = (x[..., c] for c in range(5, 10))
        cth, sth, cps, sps = np.cos(th), np.sin(th), np.cos(ps), np.sin(ps)
        ell = view.ell
        j2 = np.stack([-v * sps + w * sth * cps, v * cps + w * sth * sps, w * cth], axis=-1)
        d = ((-self.k1 * w1 - q) / p + ff) / b_i - j2
        zeta = np.stack(
            [
                cth * cps * d[..., 0] + cth * sps * d[..., 1] - sth * d[..., 2],
                (-sth * cps * d[..., 0] - sth * sps * d[..., 1] - cth * d[..., 2]) / ell,
                (-sps * d[..., 0] + cps * d[..., 1]) / ell,
            ],
            axis=-1,
        )
        if self.first:
            self.z0, self.z1 = zeta.copy(), np.zeros_like(zeta)
            self.first = False
        # Levant's differentiator (26): explicit Euler substeps with zeta held
        z_start = self.z0.copy()
        hs = h / self.substeps
        for _ in range(self.substeps):
            sg = np.sign(self.z0 - zeta)
            rate = -self.s0 * np.sqrt(np.abs(self.z0 - zeta)) * sg + self.z1
            self.z0 = self.z0 + hs * rate
            self.z1 = self.z1 - hs * self.s1 * sg
        zd = (self.z0 - z_start) / h
        # the control law (27)-(28) with the vehicle's own model
        pw = p * w1
        jt = np.stack(
            [
                cth * cps * pw[..., 0] + cth * sps * pw[..., 1] - sth * pw[..., 2],
                ell * (-sth * cps * pw[..., 0] - sth * sps * pw[..., 1] - cth * pw[..., 2]),
                ell * (-sps * pw[..., 0] + cps * pw[..., 1]),
            ],
            axis=-1,
        )
        m, dq, dl = view.mass, view.damping_quadratic, view.damping_linear
        au = np.abs(u)
        terms = np.stack(  # C* nu* + D* nu* + g* of the surge, pitch and yaw rows
            [
                m[..., 2] * w * qq - m[..., 1] * v * r + (dq[..., 0] * au + dl[..., 0]) * u,
                (m[..., 0] - m[..., 2]) * u * w
                + (dq[..., 3] * au + dl[..., 3]) * qq
                + view.restoring * sth,
                (m[..., 1] - m[..., 0]) * u * v + (dq[..., 4] * au + dl[..., 4]) * r,
            ],
            axis=-1,
        )
        nu_star = np.stack([u, qq, r], axis=-1)
        m_star = m[..., [0, 3, 4]]
        return (-self.k2 * (nu_star - z_start) - b_i * jt + terms + m_star * zd) / view.alpha
