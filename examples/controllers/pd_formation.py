"""A PD law on the virtual point with constant-velocity delay compensation (about 40 lines).

Each neighbour's point is extrapolated from its newest message over the message's age at the
velocity it reported; the desired point velocity is the feed-forward minus a proportional
term on the formation error (19); a velocity loop (the "D" part) turns it into forces.

    auv-formation simulate --scenario paper --controller pd_formation:PDFormation
"""

from __future__ import annotations

import numpy as np

from auv_formation_env.onboard import LEADER
from auv_formation_env.virtual_point import j1_star, j2_star, point, point_rate


class PDFormation:
    def __init__(self, kp=0.5, kv=(300.0, 600.0, 600.0), period=0.1):
        self.kp, self.kv, self.period = kp, np.asarray(kv, float), period

    def reset(self, view, seed):
        pass

    def act(self, view):
        msg, age = view.message, view.message_age[..., None]  # (B, N, K, 10), (B, N, K, 1)
        y_hat = point(msg[..., :5], view.slot_ell) + age * point_rate(msg, view.slot_ell)
        yd_hat = point_rate(msg, view.slot_ell)
        leader = (view.slot_sender == LEADER)[..., None]  # the leader's point is exact
        y_hat = np.where(leader, view.estimate_point, y_hat)
        yd_hat = np.where(leader, view.estimate_point_rate, yd_hat)
        used = view.slot_mask[..., None]
        e = np.where(used, view.point[:, :, None] - y_hat - view.offset, 0.0).sum(axis=2)
        ff = np.where(used, yd_hat + view.offset_rate, 0.0).sum(axis=2)
        v_des = (ff - self.kp * e) / view.n_neighbours[..., None]  # desired point velocity
        eta, nu = view.state[..., :5], view.state[..., 5:]
        rhs = (v_des - j2_star(eta, nu))[..., None]
        nu_des = np.linalg.solve(j1_star(eta, view.ell), rhs)[..., 0]  # [u, q, r] wanted
        return self.kv * (nu_des - nu[..., [0, 3, 4]])
