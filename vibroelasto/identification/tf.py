"""Transfer-function elasticity (thesis 5.2; docs/theory.md section 5).

Motion is taken relative to a reference node ``r`` (default 0, nearest the probe, where
the image is best): ``y_i = x_i - x_r``; the probe's motion cancels exactly, whatever it
is. Element e joins nodes e and e+1; its compression is ``d_e = y_e - y_{e+1}`` (the
reference cancels again). At low frequency the same force passes through every element,
so ``d_e ~ f / k_e``; the transfer function from the total compression
``s = sum_e d_e`` to ``d_e`` tends to ``(1/k_e) / sum_l (1/k_l)``. Relative stiffness is
``k_e / k_0 = |H_0| / |H_e|`` with ``|H|`` averaged over the low band, element 0 (nearest
the probe) being the unit, as the MSD methods' ``k_1 = 1`` (``reference="element"``); or
(``reference="region"``, the default of the stage) relative to the median compliance of a
reference region, the shallowest well-tracked elements of the line.

Cross-spectra by Welch's method (:func:`scipy.signal.csd`), ``H = S_sd / S_ss`` and
coherence ``C = |S_sd|^2 / (S_ss S_dd)``; per line, so that the result is an image.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TransferFunctions:
    """Spectral estimates of one scan (lines x elements x frequencies)."""
    frequency_hz: np.ndarray          # (n_freq,)
    element_transfer: np.ndarray      # (n_lines, n_elements, n_freq) complex, s -> d_e
    element_coherence: np.ndarray     # (n_lines, n_elements, n_freq)
    node_transfer: np.ndarray | None  # (n_lines, n_nodes, n_freq) complex, s -> y_i
    node_coherence: np.ndarray | None  # (n_lines, n_nodes, n_freq); both None unless asked


def welch_segment(n_frames: int, frame_rate_hz: float, segment_s: float) -> int:
    """Welch segment length in frames: ``segment_s`` long, at most half the record."""
    return int(max(8, min(round(segment_s * frame_rate_hz), n_frames // 2)))


def _across_lines(a, half: int):
    """``a`` (n_freq, n_lines, ...) averaged over the ``2 half + 1`` lines about each line
    (fewer at the image's sides); ``a`` itself for ``half = 0``."""
    if half <= 0:
        return a
    c = np.cumsum(np.concatenate([np.zeros_like(a[:, :1]), a], axis=1), axis=1)
    n = a.shape[1]
    lo = np.clip(np.arange(n) - half, 0, n)
    hi = np.clip(np.arange(n) + half + 1, 0, n)
    shape = (1, n) + (1,) * (a.ndim - 2)
    return (c[:, hi] - c[:, lo]) / (hi - lo).reshape(shape)


def transfer_functions(displacement_m, frame_rate_hz: float, *, reference_node: int = 0,
                       segment_s: float = 2.0, nodes: bool = False,
                       line_average: int = 0) -> TransferFunctions:
    """Welch transfer functions and coherences from the total compression of each line.

    Parameters
    ----------
    displacement_m : (n_frames, n_lines, n_nodes)
        Node displacement relative to the probe (or to anything: it cancels), metres.
    nodes : bool
        Also the node transfer functions ``s -> y_i`` (for the frequency-response fit).
    line_average : int
        Lines either side whose spectra (auto and cross) are averaged with each line's
        before the ratios are formed: a regularisation across lines (stripes of the 1-D
        estimates average out; lateral resolution falls to ``2 line_average + 1`` lines).
        0: each line alone.
    """
    from scipy import signal

    x = np.asarray(displacement_m, dtype=float)
    y = x - x[:, :, reference_node:reference_node + 1]          # y_i = x_i - x_r
    d = y[:, :, :-1] - y[:, :, 1:]                              # d_e = y_e - y_{e+1}
    s = d.sum(axis=2)                                            # total compression
    nper = welch_segment(x.shape[0], frame_rate_hz, segment_s)
    kw = dict(fs=frame_rate_hz, nperseg=nper, axis=0, detrend="constant")
    avg = lambda a: _across_lines(a, int(line_average))          # noqa: E731
    f, pss = signal.welch(s, **kw)                               # (n_freq, n_lines)
    _, psd = signal.csd(s[:, :, None], d, **kw)                  # S_sd (n_freq, L, E)
    _, pdd = signal.welch(d, **kw)
    pss, psd, pdd = avg(pss), avg(psd), avg(pdd)
    tiny = np.finfo(float).tiny
    pss_ = np.maximum(pss, tiny)[:, :, None]
    H = psd / pss_
    C = np.abs(psd) ** 2 / np.maximum(pss_ * pdd, tiny)
    tr = lambda a: np.moveaxis(a, 0, -1)                         # noqa: E731
    Hy = Cy = None
    if nodes:
        _, psy = signal.csd(s[:, :, None], y, **kw)
        _, pyy = signal.welch(y, **kw)
        psy, pyy = avg(psy), avg(pyy)
        Hy = tr(psy / pss_)
        Cy = np.abs(psy) ** 2 / np.maximum(pss_ * pyy, tiny)
        Cy[:, :, reference_node] = 0.0                           # y_r = 0: no information
        Cy = tr(np.clip(Cy, 0, 1))
    return TransferFunctions(f, tr(H), tr(np.clip(C, 0, 1)), Hy, Cy)


def select_band(tf: TransferFunctions, *, band_hz=None, max_band_hz: float = 5.0,
                min_coherence: float = 0.9) -> np.ndarray:
    """Bins used per line, (n_lines, n_freq) bool.

    A given ``band_hz = (lo, hi)`` takes every bin in it; otherwise the bins above 0 and
    up to ``max_band_hz`` where the median coherence over the line's elements is at
    least ``min_coherence``.
    """
    f = tf.frequency_hz
    if band_hz is not None:
        inband = (f >= band_hz[0]) & (f <= band_hz[1]) & (f > 0)
        return np.broadcast_to(inband, tf.element_coherence.shape[::2]).copy()
    med = np.median(tf.element_coherence, axis=1)               # (n_lines, n_freq)
    return (f[None, :] > 0) & (f[None, :] <= max_band_hz) & (med >= min_coherence)


def reference_elements(n_lines: int, n_elements: int, *, reliable=None,
                       n_reference: int = 3) -> np.ndarray:
    """The reference region of every line, (n_lines, n_elements) bool.

    Per line, the ``n_reference`` shallowest elements that are ``reliable`` (both nodes
    well tracked); fewer where the line has fewer reliable elements; the ``n_reference``
    shallowest elements whatever their quality where it has none. ``reliable=None``: all
    elements are.
    """
    n_ref = int(min(max(n_reference, 1), n_elements))
    ok = (np.ones((n_lines, n_elements), dtype=bool) if reliable is None
          else np.asarray(reliable, dtype=bool))
    rank = np.cumsum(ok, axis=1)                                  # 1-based among reliable
    mask = ok & (rank <= n_ref)
    none = ~mask.any(axis=1)
    mask[none, :n_ref] = True
    return mask


def relative_stiffness(tf: TransferFunctions, band: np.ndarray, *, reference=None):
    """``k_e / k_ref`` and the mean in-band coherence per element, each (n_elements, n_lines).

    ``|H_e(f)|`` is extrapolated to f = 0 by a least-squares fit of ``h0 + h2 f^2`` over
    the band (inertia and damping enter the magnitude at order f^2), which removes the
    first-order bias of averaging over a band of finite width; with fewer than 3 bins
    the plain mean is used.

    ``reference`` : (n_lines, n_elements) bool or None
        The reference region of each line (:func:`reference_elements`): ``k_ref`` is the
        stiffness whose compliance is the median of the region's compliances ``|H_e|``
        (so that one badly tracked element cannot rescale its line). None: element 0
        alone, the thesis's ``k_e / k_0 = |H_0| / |H_e|``.
    """
    w = band[:, None, :].astype(float)                           # (L, 1, F)
    nb = w.sum(axis=2)                                           # (L, 1)
    H = np.abs(tf.element_transfer)
    u = (tf.frequency_hz ** 2)[None, None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        s0, s1, s2 = nb, (w * u).sum(axis=2), (w * u * u).sum(axis=2)
        t0, t1 = (w * H).sum(axis=2), (w * H * u).sum(axis=2)
        det = s0 * s2 - s1 * s1
        h0 = (s2 * t0 - s1 * t1) / det                           # [1, f^2] normal equations
        mag = np.where(nb >= 3, h0, t0 / nb)
        coh = (tf.element_coherence * w).sum(axis=2) / nb
        if reference is None:
            ref = mag[:, :1]                                      # |H_0|
        else:
            m = np.where(np.asarray(reference, dtype=bool) & (mag > 0), mag, np.nan)
            ref = np.full((mag.shape[0], 1), np.nan)
            has = np.isfinite(m).any(axis=1)
            ref[has, 0] = np.nanmedian(m[has], axis=1)            # median compliance
        k = ref / mag                                             # |H_ref| / |H_e|
    none = nb[:, 0] == 0
    k[none] = np.nan
    coh[none] = 0.0
    return k.T, coh.T
