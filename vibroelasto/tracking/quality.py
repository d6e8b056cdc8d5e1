"""Quality of the estimates: outlier flags and (on request) replacement from neighbours."""
from __future__ import annotations

import numba as nb
import numpy as np

from vibroelasto.tracking._kernels import FLAG_EDGE, FLAG_ZERO_VARIANCE


@nb.njit(cache=True)
def _median_neighbours(x, li, j, n_win):
    """Median of the (up to four) windows j-2, j-1, j+1, j+2 of line ``li``."""
    v = np.empty(4)
    k = 0
    for jj in (j - 2, j - 1, j + 1, j + 2):
        if 0 <= jj < n_win:
            v[k] = x[li, jj]
            k += 1
    s = np.sort(v[:k])
    return 0.5 * (s[(k - 1) // 2] + s[k // 2])


@nb.njit(cache=True, parallel=True)
def flag_outliers(x, rho, flags, min_rho, jump, out):
    """Flag estimates ``x`` (lines, windows) that are unreliable.

    An estimate is an outlier when its window had no variance, its peak sat on the edge of
    the largest search, its peak correlation is below ``min_rho``, or it lies more than
    ``jump`` (same unit as ``x``) from the median of its neighbours on the line.
    """
    n_lines, n_win = x.shape
    for li in nb.prange(n_lines):
        for j in range(n_win):
            bad = (flags[li, j] & (FLAG_ZERO_VARIANCE | FLAG_EDGE)) != 0 or rho[li, j] < min_rho
            if not bad and n_win > 1:
                bad = abs(x[li, j] - _median_neighbours(x, li, j, n_win)) > jump
            out[li, j] = bad


@nb.njit(cache=True, parallel=True)
def replace_outliers(x, outlier, fallback):
    """Replace flagged entries of ``x`` in place by linear interpolation (in window index)
    between the nearest unflagged windows of the line; beyond the last unflagged window
    the nearest one is copied; a line with none takes ``fallback``. Returns nothing."""
    n_lines, n_win = x.shape
    for li in nb.prange(n_lines):
        prev = -1
        for j in range(n_win + 1):
            if j < n_win and outlier[li, j]:
                continue
            # windows prev+1 .. j-1 are flagged
            for jj in range(prev + 1, j):
                if prev < 0 and j >= n_win:
                    x[li, jj] = fallback[li, jj]
                elif prev < 0:
                    x[li, jj] = x[li, j]
                elif j >= n_win:
                    x[li, jj] = x[li, prev]
                else:
                    t = (jj - prev) / (j - prev)
                    x[li, jj] = (1 - t) * x[li, prev] + t * x[li, j]
            prev = j


def outlier_fraction(outlier: np.ndarray) -> float:
    """Fraction of flagged estimates, frame 0 excluded."""
    o = np.asarray(outlier)
    return float(o[1:].mean()) if o.shape[0] > 1 else 0.0
