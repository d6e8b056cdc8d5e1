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

import dataclasses
from dataclasses import dataclass

import numpy as np

from vibroelasto.tracking.result import TrackingQuality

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


def quality_tally(scan) -> QualityTally:
    """An empty tally for ``scan`` (its false-peak threshold a quarter wavelength)."""
    return QualityTally(FALSE_PEAK_WAVELENGTHS * scan.speed_of_sound_m_s
                        / scan.center_frequency_hz)


def measure_quality(scan, params, tally: QualityTally):
    """The figures of a finished tracking run of ``scan`` (an RFScan) with ``params``:
    the ``tally`` of its blocks, the lateral shift of the image and the forward-backward
    consistency. Returns ``(TrackingQuality, lateral shift (n_frames,) in metres)``."""
    from vibroelasto.tracking.lateral import lateral_shift

    figures = tally.figures()
    shift, peaks, stride = lateral_shift(scan)
    figures.update(lateral_shift_max_m=float(np.max(np.abs(shift))),
                   lateral_correlation_min=float(peaks.min()) if peaks.size else 1.0,
                   lateral_stride_frames=int(stride))
    figures.update(consistency(scan, params,
                               quarter_wavelength_m=figures["false_peak_threshold_m"]))
    return TrackingQuality(**figures), shift


#: Frame pairs, evenly spread over the scan, on which :func:`consistency` runs.
CONSISTENCY_PAIRS = 16


def consistency(scan, params, *, quarter_wavelength_m: float,
                n_pairs: int = CONSISTENCY_PAIRS) -> dict:
    """Forward-backward consistency and correlation after warping, on up to ``n_pairs``
    frame pairs ``(k, k + 1)`` evenly spread over ``scan`` (an RFScan), each tracked
    forward (k to k + 1) and backward (k + 1 to k) with ``params`` in reference mode.

    - ``forward_backward_rms_m``: RMS over the windows unflagged both ways of
      ``f(z) + b(z + f(z))`` (``f`` the forward displacement of the window at ``z``,
      ``b`` the backward one interpolated along depth): a true displacement field gives 0
      up to jitter; a false peak in either direction gives about one RF period.
    - ``forward_backward_inconsistent_fraction``: the share of those windows where it
      exceeds ``quarter_wavelength_m``.
    - ``warped_correlation_mean``: the mean over pairs and lines of the correlation of
      frame k with frame k + 1 warped back by the forward displacement (interpolated to
      every sample, cubic spline), over the depth the windows span: 1 where the estimates
      explain the frame's change; lower where the echoes decorrelated or the estimates
      are wrong.
    - ``consistency_pairs``: how many pairs entered.
    """
    from scipy.ndimage import map_coordinates

    from vibroelasto.tracking.track import track

    n = scan.n_frames - 1
    firsts = np.unique(np.linspace(0, n - 1, min(n_pairs, n)).round().astype(int))
    p = dataclasses.replace(params, mode="reference", replace_outliers=False, lateral=False)
    kw = dict(sampling_frequency_hz=scan.sampling_frequency_hz,
              speed_of_sound_m_s=scan.speed_of_sound_m_s, params=p)
    dz = scan.speed_of_sound_m_s / (2.0 * scan.sampling_frequency_hz)
    errs, warped = [], []
    for k in firsts:
        pair = np.asarray(scan.frames(int(k), int(k) + 2), np.float32)
        fwd = track(pair, **kw)
        bwd = track(pair[::-1], **kw)
        z = fwd.depth_m / dz                                  # window centres, samples
        f = fwd.displacement_m[1] / dz
        b = bwd.displacement_m[1] / dz
        ok = ~fwd.outlier[1] & ~bwd.outlier[1]
        for li in range(pair.shape[1]):
            back = np.interp(z + f[li], z, b[li])
            errs.append((f[li] + back)[ok[li]])
            u = np.interp(np.arange(pair.shape[2]), z, f[li])
            lo, hi = int(z[0]), int(z[-1]) + 1
            pre = pair[0, li, lo:hi].astype(np.float64)
            post = map_coordinates(pair[1, li].astype(np.float64),
                                   [np.arange(lo, hi) + u[lo:hi]], order=3, mode="nearest")
            pre, post = pre - pre.mean(), post - post.mean()
            den = np.sqrt(np.dot(pre, pre) * np.dot(post, post))
            if den > 0:
                warped.append(float(np.dot(pre, post) / den))
    e = np.concatenate(errs) * dz if errs else np.zeros(0)
    return {"forward_backward_rms_m": float(np.sqrt(np.mean(e ** 2))) if e.size else 0.0,
            "forward_backward_inconsistent_fraction":
                float(np.mean(np.abs(e) > quarter_wavelength_m)) if e.size else 0.0,
            "warped_correlation_mean": float(np.mean(warped)) if warped else 0.0,
            "consistency_pairs": int(len(firsts))}
