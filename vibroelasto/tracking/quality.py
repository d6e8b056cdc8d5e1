"""Quality of the estimates.

The outlier rules run inside the tracking kernel (``_kernels.track_block``), line by line:
an estimate is flagged when its window has no variance, its peak sits on the edge of the
largest search range or the end of the line (or its tissue has left the line), its peak
correlation is below ``TrackingParams.min_correlation``, or it lies further than
``TrackingParams.jump_m`` from the median of the two windows either side on the line (in
accumulate mode the frame-to-frame increment is tested). With
``TrackingParams.replace_outliers`` the flagged estimates are replaced by linear
interpolation between the nearest unflagged windows of the line, and stay flagged.
"""
from __future__ import annotations

import numpy as np


def outlier_fraction(outlier: np.ndarray) -> float:
    """Fraction of flagged estimates, frame 0 excluded."""
    o = np.asarray(outlier)
    return float(o[1:].mean()) if o.shape[0] > 1 else 0.0
