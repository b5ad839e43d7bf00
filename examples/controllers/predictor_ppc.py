"""The paper's PPC with an estimator of your own: dead reckoning from the newest message.

:class:`NumpyPPC` reads the neighbours through one method, ``neighbours(view)``; this class
overrides it. Instead of the built-in estimate (RSIOP), each neighbour's state now is the
newest message it sent, carried forward over the message's age along the kinematics (1),
``eta_dot = J(eta) nu``, with the reported velocity ``nu`` held. Any estimator fits the same
place: it gets the messages (``view.message``, ``view.history`` and their send times) and
returns the perceived error and the feed-forward.

    auv-formation simulate --scenario paper --controller predictor_ppc:DeadReckoningPPC
"""

from __future__ import annotations

import numpy as np
from numpy_ppc import NumpyPPC

from auv_formation_env.dynamics import kinematics_matrix
from auv_formation_env.onboard import LEADER
from auv_formation_env.virtual_point import point, point_rate


class DeadReckoningPPC(NumpyPPC):
    """PPC on neighbour states dead-reckoned from their newest messages (``substeps`` Euler
    steps over each message's age)."""

    def __init__(self, substeps_prediction=10, **ppc):
        super().__init__(**ppc)
        self.n_pred = int(substeps_prediction)

    def predict(self, view):
        """Each slot's sender state now ``(B, N, K, 10)`` from its newest message."""
        x = view.message.copy()
        h = (view.message_age / self.n_pred)[..., None]
        for _ in range(self.n_pred):
            eta_dot = np.einsum("...ij,...j->...i", kinematics_matrix(x[..., :5]), x[..., 5:])
            x[..., :5] += h * eta_dot
        return x

    def neighbours(self, view):
        x = self.predict(view)
        y_hat, yd_hat = point(x[..., :5], view.slot_ell), point_rate(x, view.slot_ell)
        leader = (view.slot_sender == LEADER)[..., None]  # the leader is exact
        y_hat = np.where(leader, view.estimate_point, y_hat)
        yd_hat = np.where(leader, view.estimate_point_rate, yd_hat)
        used = view.slot_mask[..., None]
        e = np.where(used, view.point[:, :, None] - y_hat - view.offset, 0.0).sum(axis=2)
        ff = np.where(used, yd_hat + view.offset_rate, 0.0).sum(axis=2)
        return e, ff
