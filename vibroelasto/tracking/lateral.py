"""Coarse lateral (and axial) shift of the whole image between frames.

A hand-held probe slides sideways as well as vibrating along its axis; speckle then
decorrelates between frames and the axial tracker flags windows for a reason it cannot see.
This estimates the rigid in-plane shift of the envelope image between frames by phase
correlation (the normalised cross-power spectrum's inverse transform peaks at the shift;
Kuglin and Hines, 1975), to a fraction of a line pitch by a parabola through the peak and
its neighbours on each axis, so a user sees when the probe slid.
"""
from __future__ import annotations

import numpy as np

#: Shift estimates per second of scan (a hand slides slowly; the vibration is axial).
ESTIMATES_PER_S = 20.0
#: Envelope samples along depth kept for the correlation (mean pooling down to about this).
AXIAL_BINS = 256
#: Exponent of the cross-power spectrum's normalisation (1: pure phase correlation, whose
#: needle-sharp peak biases a parabolic sub-line estimate; 0: plain correlation).
WHITENING = 0.5


def envelope_image(rf_frame, *, axial_bins: int = AXIAL_BINS) -> tuple[np.ndarray, int]:
    """A coarse envelope of each line: the rectified RF averaged over ``q`` samples, ``q``
    chosen to leave about ``axial_bins`` samples along depth (8 for 2048 samples, an RF
    period at 5 MHz and 40 MHz; the mean of a rectified period is 2/pi of the envelope).
    ``(image (n_lines, n_bins), q)``. A fiftieth of the Hilbert transform's cost."""
    rf = np.asarray(rf_frame)
    q = max(1, rf.shape[1] // int(axial_bins))
    n = (rf.shape[1] // q) * q
    env = np.abs(rf[:, :n].astype(np.float32, copy=False))
    return env.reshape(rf.shape[0], -1, q).mean(axis=2, dtype=np.float64), q


def _peak_offset(c_minus, c0, c_plus) -> float:
    den = c_minus - 2 * c0 + c_plus
    return 0.0 if den >= 0 else float(np.clip(0.5 * (c_minus - c_plus) / den, -0.5, 0.5))


def phase_shift(a, b) -> tuple[float, float, float]:
    """Rigid shift of image ``b`` relative to ``a`` (both ``(n_lines, n_bins)``), in
    ``(lines, bins, peak)``: ``b[x] ~ a[x - shift]`` (+ lines: towards larger line index);
    ``peak`` is the correlation surface's maximum (near 1 for a pure shift, near 0 when
    nothing correlates)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    win = np.outer(np.hanning(a.shape[0]), np.hanning(a.shape[1]))
    fa = np.fft.rfft2((a - a.mean()) * win)
    fb = np.fft.rfft2((b - b.mean()) * win)
    cross = fb * np.conj(fa)
    cross /= np.maximum(np.abs(cross), 1e-300) ** WHITENING
    r = np.fft.irfft2(cross, s=a.shape)
    # |r| is at most sqrt(ra(0) rb(0)), the images' own surfaces at zero shift (Cauchy-
    # Schwarz on |fa|^(1-w) |fb|^(1-w)): the peak divided by it is 1 for a pure shift
    ra = np.fft.irfft2(np.abs(fa) ** (2 - 2 * WHITENING), s=a.shape)[0, 0]
    rb = np.fft.irfft2(np.abs(fb) ** (2 - 2 * WHITENING), s=a.shape)[0, 0]
    r = r / max(np.sqrt(ra * rb), 1e-300)
    i, j = np.unravel_index(int(np.argmax(r)), r.shape)
    n0, n1 = r.shape
    di = _peak_offset(r[(i - 1) % n0, j], r[i, j], r[(i + 1) % n0, j])
    dj = _peak_offset(r[i, (j - 1) % n1], r[i, j], r[i, (j + 1) % n1])
    si = (i + n0 // 2) % n0 - n0 // 2 + di
    sj = (j + n1 // 2) % n1 - n1 // 2 + dj
    return float(si), float(sj), float(r[i, j])


def lateral_shift(scan, *, estimates_per_s: float = ESTIMATES_PER_S):
    """Cumulative lateral shift of the image from frame 0, per frame, metres.

    Frames ``stride`` apart are compared (``stride`` giving about ``estimates_per_s``
    estimates per second, every frame pair at low frame rates), their shifts summed and
    interpolated linearly to every frame. Returns ``(shift_m (n_frames,), peak
    (n_estimates,), stride)``; ``peak`` is each comparison's phase-correlation maximum.
    """
    n = scan.n_frames
    stride = max(1, int(round(scan.frame_rate_hz / estimates_per_s)))
    idx = list(range(0, n, stride))
    if idx[-1] != n - 1:
        idx.append(n - 1)
    pitch = float(scan.line_pitch_m)
    prev = envelope_image(scan.frames(0, 1)[0])[0]
    total = [0.0]
    peaks = []
    for k in idx[1:]:
        cur = envelope_image(scan.frames(k, k + 1)[0])[0]
        s_lines, _, peak = phase_shift(prev, cur)
        total.append(total[-1] + s_lines * pitch)
        peaks.append(peak)
        prev = cur
    shift = np.interp(np.arange(n), idx, total)
    return shift, np.asarray(peaks), stride
