"""The B-mode envelope of RF A-lines (the analytic signal's magnitude, log-compressed)."""
from __future__ import annotations

import numpy as np


def bmode_db(rf_frame, *, dynamic_range_db: float = 50.0) -> np.ndarray:
    """Log-compressed envelope of one RF frame, in dB below its maximum.

    Parameters
    ----------
    rf_frame : (n_lines, n_samples) array
        One frame of RF A-lines.
    dynamic_range_db : float
        Values below ``-dynamic_range_db`` are clipped to it.

    Returns
    -------
    (n_samples, n_lines) array in [-dynamic_range_db, 0] dB (image orientation).
    """
    from scipy.signal import hilbert

    rf = np.asarray(rf_frame, dtype=np.float64)
    if rf.ndim != 2:
        raise ValueError(f"rf_frame has shape {rf.shape}, expected (n_lines, n_samples)")
    if not dynamic_range_db > 0:
        raise ValueError(f"{dynamic_range_db=} must be > 0")
    envelope = np.abs(hilbert(rf, axis=-1))   # analytic-signal magnitude along each line
    peak = envelope.max()
    if peak <= 0:
        return np.full(rf.shape[::-1], -float(dynamic_range_db))
    db = 20.0 * np.log10(np.maximum(envelope / peak, 10 ** (-dynamic_range_db / 20)))
    return db.T
