"""Kalman filter + Rauch-Tung-Striebel smoother of a linear Gaussian model.

The covariance recursion does not depend on the data, so for many series measured on
the same time grid with the same model (every node of every line) the gains are
computed once and only the mean recursions run on all series together.
The tests compare it with filterpy run one series at a time (tests/identification/
_filterpy_reference.py).
"""
from __future__ import annotations

import numpy as np


def _gains(n, F, Q, H, R, P0):
    """Filter gains K_k, predicted and filtered covariances, and smoother gains C_k."""
    d = F.shape[0]
    K = np.empty((n, d, 1))
    Pp = np.empty((n, d, d))
    Pf = np.empty((n, d, d))
    P = P0
    for k in range(n):
        if k:
            P = F @ P @ F.T + Q                       # P_k|k-1 = F P F' + Q
        Pp[k] = P
        S = H @ P @ H.T + R                           # S = H P H' + R
        K[k] = P @ H.T / S                            # K = P H' S^-1 (scalar measurement)
        P = (np.eye(d) - K[k] @ H) @ P                # P_k|k = (I - K H) P_k|k-1
        Pf[k] = P
    C = np.empty((n, d, d))
    for k in range(n - 1):
        C[k] = Pf[k] @ F.T @ np.linalg.inv(Pp[k + 1])  # C_k = P_k|k F' P_k+1|k^-1
    return K, C


def diffuse_prior():
    """Diffuse prior (unit measurement variance): start at the first sample."""
    return np.diag([1e2, 1e6, 1e10])


def rts_vectorised(z, F, Q, H, R):
    """Smooth every column of ``z`` (n_samples, n_series); returns x, v, a smoothed."""
    z = np.asarray(z, dtype=float)
    n, m = z.shape
    scale = float(np.max(np.abs(z))) or 1.0
    zs = z / scale                                   # the model is linear: work in O(1) units
    P0 = diffuse_prior()
    K, C = _gains(n, F, Q, H, R, P0)
    d = F.shape[0]
    xf = np.empty((n, d, m))
    x = np.zeros((d, m))
    x[0] = zs[0]
    for k in range(n):
        if k:
            x = F @ x                                 # x_k|k-1 = F x_k-1|k-1
        x = x + K[k] @ (zs[k][None, :] - H @ x)       # x_k|k = x + K (z - H x)
        xf[k] = x
    xsm = xf[-1]
    out = np.empty((n, d, m))
    out[-1] = xsm
    for k in range(n - 2, -1, -1):
        # x_k|N = x_k|k + C_k (x_k+1|N - F x_k|k)
        xsm = xf[k] + C[k] @ (xsm - F @ xf[k])
        out[k] = xsm
    out *= scale
    return out[:, 0], out[:, 1], out[:, 2]
