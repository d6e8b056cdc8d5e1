"""The reference the vectorized smoother is tested against: filterpy's Kalman filter and
RTS smoother, one series at a time (an independent implementation of the same model)."""
from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from vibroelasto.identification._kalman import diffuse_prior


def rts_filterpy(z, F, Q, H, R):
    """The same smoother with filterpy, one series at a time (reference implementation)."""
    z = np.asarray(z, dtype=float)
    n, m = z.shape
    scale = float(np.max(np.abs(z))) or 1.0
    out = np.empty((n, 3, m))
    for j in range(m):
        kf = KalmanFilter(dim_x=3, dim_z=1)
        kf.F, kf.Q, kf.H, kf.R = F, Q, H, R
        kf.x = np.array([[z[0, j] / scale], [0.0], [0.0]])
        kf.P = diffuse_prior()
        # filterpy predicts before each update; the first update uses x0, P0 as the prior,
        # as _gains does, so give it one step "backwards" via an identity first predict.
        mu, cov, _, _ = kf.batch_filter(z[:, j] / scale, Fs=[np.eye(3)] + [F] * (n - 1),
                                        Qs=[np.zeros((3, 3))] + [Q] * (n - 1))
        xs, _, _, _ = kf.rts_smoother(mu, cov, Fs=[F] * n, Qs=[Q] * n)
        out[:, :, j] = xs[:, :, 0]
    out *= scale
    return out[:, 0], out[:, 1], out[:, 2]
