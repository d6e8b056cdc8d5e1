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

from dataclasses import dataclass

import numpy as np

#: A false peak: an unflagged estimate more than this many wavelengths (c / f0) from the
#: median of the five windows around it along the line.
FALSE_PEAK_WAVELENGTHS = 0.25
#: Windows either side of an estimate in its neighbourhood median (the median of five is
#: computed by a min/max network, so this is fixed).
FALSE_PEAK_HALF = 2


def outlier_fraction(outlier: np.ndarray) -> float:
    """Fraction of flagged estimates, frame 0 excluded."""
    o = np.asarray(outlier)
    return float(o[1:].mean()) if o.shape[0] > 1 else 0.0


def false_peak_mask(displacement_m, outlier, quarter_wavelength_m: float) -> np.ndarray:
    """Unflagged estimates further than ``quarter_wavelength_m`` from the median of the
    five windows around them along the line (``FALSE_PEAK_HALF`` either side, itself
    included; fewer at the ends of the line), ``(n_frames, n_lines, n_windows)`` bool.

    A quality figure that needs no truth: tracking errors of a wavelength's order are peak
    hopping (the correlation's next peak is half a wavelength away in depth), which the
    displacement's smoothness along depth exposes; a true displacement varies by far less
    than a quarter wavelength over five windows at the strains elastography images.
    """
    d = np.asarray(displacement_m, dtype=np.float32)
    h = FALSE_PEAK_HALF
    n = d.shape[2]
    med = np.empty_like(d)
    if n > 2 * h:                              # interior: the median of five, by min/max
        a, b, c, e, x = (d[:, :, i:n - 2 * h + i] for i in range(2 * h + 1))
        p = np.maximum(np.minimum(a, b), np.minimum(e, x))
        q = np.minimum(np.maximum(a, b), np.maximum(e, x))
        med[:, :, h:n - h] = np.maximum(np.minimum(p, q), np.minimum(np.maximum(p, q), c))
    for j in list(range(min(h, n))) + list(range(max(n - h, h), n)):
        med[:, :, j] = np.median(d[:, :, max(0, j - h):j + h + 1], axis=2)
    return (np.abs(d - med) > quarter_wavelength_m) & ~np.asarray(outlier, dtype=bool)


@dataclass
class QualityTally:
    """Truth-free quality of a tracking run, accumulated block by block of frames (frame 0,
    the reference, excluded): flagged estimates, false peaks among the unflagged ones
    (:func:`false_peak_mask`) and the mean peak correlation of the unflagged ones.

    ``quarter_wavelength_m``: ``FALSE_PEAK_WAVELENGTHS * c / f0`` of the scan.
    """
    quarter_wavelength_m: float
    estimates: int = 0
    flagged: int = 0
    false_peaks: int = 0
    correlation_sum: float = 0.0

    def update(self, first: int, displacement_m, correlation, outlier) -> None:
        skip = 1 if first == 0 else 0
        d = np.asarray(displacement_m)[skip:]
        o = np.asarray(outlier, dtype=bool)[skip:]
        c = np.asarray(correlation)[skip:]
        self.estimates += o.size
        self.flagged += int(o.sum())
        self.false_peaks += int(false_peak_mask(d, o, self.quarter_wavelength_m).sum())
        self.correlation_sum += float(np.sum(c[~o], dtype=np.float64))

    @property
    def unflagged(self) -> int:
        return self.estimates - self.flagged

    def figures(self) -> dict:
        """``flagged_fraction``, ``false_peak_fraction`` (of the unflagged estimates),
        ``unflagged_mean_correlation``, ``false_peak_threshold_m``."""
        n, u = max(self.estimates, 1), max(self.unflagged, 1)
        return {"flagged_fraction": self.flagged / n,
                "false_peak_fraction": self.false_peaks / u,
                "unflagged_mean_correlation": self.correlation_sum / u,
                "false_peak_threshold_m": self.quarter_wavelength_m}
