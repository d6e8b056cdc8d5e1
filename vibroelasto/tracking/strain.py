"""Axial strain: least-squares slope of displacement over K consecutive windows."""
from __future__ import annotations

import numpy as np


def axial_strain(displacement_m, depth_m, *, n_windows: int = 5) -> np.ndarray:
    """Axial strain, the least-squares slope d(displacement)/d(depth) over ``n_windows``.

    Parameters
    ----------
    displacement_m : (..., n_depths) array
        Displacement in metres along the last axis (e.g. ``Displacements.displacement_m``).
    depth_m : (n_depths,) array
        Depth of each sample of the last axis, in metres, increasing.
    n_windows : int
        K, the number of consecutive windows in each fit (>= 2). The fit for window j
        spans windows ``j - K//2 .. j - K//2 + K - 1``, cut at the ends of the line
        (so the first and last fits use fewer windows, never fewer than 2).

    Returns
    -------
    strain : array, same shape as ``displacement_m`` (dimensionless; positive where the
        tissue is stretched along depth). float64 for float64 input, else float32.

    Examples
    --------
    A displacement growing 1 um per mm of depth is a strain of 1e-3 (construction):

    >>> import numpy as np
    >>> from vibroelasto.tracking import axial_strain
    >>> depth = np.arange(10) * 1e-3
    >>> axial_strain(1e-3 * depth, depth, n_windows=5)[:3]
    array([0.001, 0.001, 0.001])
    """
    u = np.asarray(displacement_m)
    z = np.asarray(depth_m, dtype=np.float64)
    if z.ndim != 1 or u.shape[-1:] != z.shape:
        raise ValueError(f"depth_m has shape {z.shape}; it must be 1-D with one depth per "
                         f"entry of the last axis of displacement_m {u.shape}")
    if int(n_windows) != n_windows or n_windows < 2:
        raise ValueError(f"{n_windows=} must be an integer >= 2 (a slope needs two points)")
    n = z.size
    if n < 2:
        raise ValueError(f"displacement_m has {n} window(s) per line; a slope needs 2")
    if np.any(np.diff(z) <= 0):
        raise ValueError("depth_m must increase strictly")
    k = min(int(n_windows), n)
    lo = np.clip(np.arange(n) - k // 2, 0, None)
    hi = np.minimum(lo + k, n)
    lo = np.maximum(hi - k, 0)
    uf = u.astype(np.float64, copy=False)
    zc = z - z.mean()     # centred depths keep the sums well conditioned

    def window_sum(v):
        c = np.concatenate([np.zeros(v.shape[:-1] + (1,)), np.cumsum(v, axis=-1)], axis=-1)
        return c[..., hi] - c[..., lo]

    m = (hi - lo).astype(np.float64)
    sz, szz = window_sum(zc), window_sum(zc * zc)
    su, szu = window_sum(uf), window_sum(uf * zc)
    # slope = (m sum(z u) - sum(z) sum(u)) / (m sum(z^2) - sum(z)^2)
    slope = (m * szu - sz * su) / (m * szz - sz * sz)
    return slope if u.dtype == np.float64 else slope.astype(np.float32)
