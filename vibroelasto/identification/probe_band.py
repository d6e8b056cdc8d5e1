"""Finding the band(s) an unknown probe moves in, from the tracked motion alone.

Tracking measures motion relative to the probe, ``y_i = x_i - x_cs``: the probe's own
motion is a component **common to every node, with equal amplitude and phase**. The
tissue's motion, driven through the chain by the force, is not: its amplitude falls with
depth. And the compression ``d = y_0 - y_{n-1}`` holds no probe motion at all.

Per frequency, the cross-spectral matrix of the nodes' relative motion is conditioned on
``d`` (Welch estimates, pooled over every line: the probe is the same for all of them):

    S_c = S_yy - S_yd S_dd^-1 S_dy.

With a single force driving the tissue, the tissue's part is coherent with ``d`` and
removed; what is left is the probe's motion that is *not* coherent with the force,
``P 1 1^T``, plus the tracking noise, ``s2 I``. Hence, with ``n`` nodes,

    P(f)  = (1' S_c 1 - tr S_c) / (n (n - 1))     (common power, noise-free estimate)
    s2(f) = (tr S_c - 1' S_c 1 / n) / (n - 1)     (per-node incoherent power)
    share(f) = (1' S_c 1 / n) / tr S_c            (1: pure common mode; 1/n: white noise)

A bin is the probe's when ``share >= min_share`` and ``P`` is at least ``min_snr_db``
above the median of ``s2`` over all bins (the noise floor). Adjacent bins merge into a
band, widened by the spectral window's half-width each side (leakage). A band is claimed
only if there are at most ``max_bands`` of them, each at most ``max_width_hz`` wide:
common motion over a wide band is not a vibrator's tone, and restricting the probe to it
would not remove the near degeneracy anyway.

What this cannot see: probe motion *coherent with the force* (a probe pushed back by the
vibrator's reaction) is removed with the tissue by the conditioning and looks like tissue;
only the model can tell it apart. :func:`band_residual_check` tests the claim afterwards
on the banded fit's residual (ratio form: an unmodelled probe acceleration is common to
every row, the acceleration noise is not).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ProbeBandDecision:
    """The outcome of :func:`detect_probe_band`.

    Attributes
    ----------
    bands_hz : tuple of (lo, hi)
        Claimed bands (empty: none claimed).
    tones_hz : tuple of float
        The strongest frequency of each band, refined on the 8x zero-padded periodogram
        of the deepest node's relative motion (which the probe dominates there).
    reason : str
        One sentence: why these bands, or why none.
    evidence : dict
        Per claimed (or strongest rejected) peak: centre (Hz), common power (m^2 per bin),
        SNR over the noise floor (dB), common share; plus the spectral resolution and the
        counts used. JSON-serialisable.
    """
    bands_hz: tuple
    reason: str
    evidence: dict = field(default_factory=dict)
    tones_hz: tuple = ()

    @property
    def claimed(self) -> bool:
        return len(self.bands_hz) > 0


def common_mode_spectrum(y, frame_rate_hz, *, segment_s=None):
    """Conditioned common-mode spectrum of relative motion ``y (n_frames, n_lines, n_nodes)``.

    Returns ``(f_hz, P, s2, share, nperseg)``: the common power and per-node incoherent
    power (m^2/Hz, summed over lines) and the common share, per Welch bin.
    """
    from scipy import signal

    y = np.asarray(y, dtype=float)
    n_frames, n_lines, n = y.shape
    T = n_frames / frame_rate_hz
    seg_s = min(4.0, T / 4.0) if segment_s is None else float(segment_s)
    nper = max(16, min(n_frames // 2, int(round(seg_s * frame_rate_hz))))
    y = y - y.mean(axis=0)
    d = y[:, :, 0] - y[:, :, -1]
    kw = dict(fs=frame_rate_hz, nperseg=nper, noverlap=nper // 2, window="blackmanharris",
              detrend=False, axis=0)
    # only the trace and the sum of the conditioned matrix are needed:
    #   tr S_c   = sum_i S_ii - sum_i |S_id|^2 / S_dd
    #   1' S_c 1 = S_uu - |S_ud|^2 / S_dd,  u = sum_i y_i
    u = y.sum(axis=2)
    f, Sdd = signal.welch(d, **kw)                               # (n_f, n_lines)
    _, Sii = signal.welch(y, **kw)                               # (n_f, n_lines, n)
    _, Sid = signal.csd(y, d[:, :, None], **kw)
    _, Suu = signal.welch(u, **kw)
    _, Sud = signal.csd(u, d, **kw)
    with np.errstate(invalid="ignore", divide="ignore"):
        tr_l = Sii.sum(axis=2) - (np.abs(Sid) ** 2).sum(axis=2) / Sdd
        tot_l = Suu - np.abs(Sud) ** 2 / Sdd
    tr = np.where(np.isfinite(tr_l), tr_l, 0.0).sum(axis=1)     # pooled over lines
    tot = np.where(np.isfinite(tot_l), tot_l, 0.0).sum(axis=1)
    P = (tot - tr) / (n * (n - 1))
    s2 = (tr - tot / n) / (n - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(tr > 0, tot / n / tr, 0.0)
    return f, P, s2, share, nper


def detect_probe_band(y, frame_rate_hz, *, min_share=0.98, min_snr_db=20.0,
                      min_prominence_db=20.0, edge_db=20.0, max_bands=3, max_width_hz=4.0,
                      max_hz=None, segment_s=None) -> ProbeBandDecision:
    """Decide the band(s) of the unknown probe's motion (see the module docstring).

    Parameters
    ----------
    y : (n_frames, n_lines, n_nodes)
        Tissue motion relative to the probe, metres (at least 3 nodes).
    frame_rate_hz : float
        Frame rate.
    min_share : float
        Smallest common share (equal amplitude and phase across nodes) of a probe bin.
    min_snr_db : float
        Smallest common power over the noise floor, dB.
    min_prominence_db : float
        Smallest common power over its local median (the ``3 Hz`` or 8 bins each side
        beyond the window's main lobe of +-4 bins), dB: a tone stands out of whatever
        broadband common motion is left.
    edge_db : float
        A band holds the adjacent common-mode bins (share and SNR as above) within
        ``edge_db`` of its peak, plus one bin each side; the peak's tone itself is held
        whole by the Slepian sequences at its refined frequency (see ``tones_hz``).
    max_bands, max_width_hz : int, float
        Claim only narrowband motion: at most this many bands, each at most
        ``max(max_width_hz, 8 resolution)`` wide (after widening for leakage).
    max_hz : float or None
        Ignore bins above this (the derivative estimator's passband).
    """
    n_frames = np.shape(y)[0]
    if n_frames < 64 or np.shape(y)[2] < 3:
        return ProbeBandDecision((), f"{n_frames} frames of {np.shape(y)[2]} nodes are too few "
                                     "to estimate the common-mode spectrum (need 64 frames, "
                                     "3 nodes)", {})
    f, P, s2, share, nper = common_mode_spectrum(y, frame_rate_hz, segment_s=segment_s)
    df = frame_rate_hz / nper
    use = f > 0
    if max_hz is not None:
        use &= f <= max_hz
    floor = float(np.median(s2[f > 0])) if np.any(f > 0) else 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        snr_db = 10 * np.log10(np.maximum(P, 0) / floor) if floor > 0 else np.full_like(P, np.inf)
    half = max(8, int(np.ceil(3.0 / df)))
    Pp = np.maximum(P, floor * 1e-3 if floor > 0 else 1e-300)
    ring = 4                          # Blackman-Harris main lobe: +-4 bins, left out
    base = use & (share >= min_share) & (snr_db >= min_snr_db)
    hit = np.zeros(f.size, dtype=bool)
    for _ in range(max_bands + 2):
        # a strong peak (with its main lobe) must not raise a weaker neighbour's local
        # median: the bins already claimed are left out of it, and the test repeated
        masked = hit.copy()
        for j in np.flatnonzero(hit):
            masked[max(j - ring, 0):j + ring + 1] = True
        local = np.empty(f.size)
        for i in range(f.size):
            nb = np.r_[max(i - ring - half, 1):max(i - ring, 1), i + ring + 1:
                       min(i + ring + half + 1, f.size)]
            nb = nb[~masked[nb]]
            local[i] = np.median(Pp[nb]) if nb.size else Pp[i]
        prom_db = 10 * np.log10(Pp / local)
        new = base & (prom_db >= min_prominence_db)
        if np.array_equal(new | hit, hit):
            break
        hit |= new
    ev = {"resolution_hz": float(df), "segment_frames": int(nper),
          "noise_floor_m2_per_hz": floor, "min_share": float(min_share),
          "min_snr_db": float(min_snr_db),
          "min_prominence_db": float(min_prominence_db), "n_probe_bins": int(hit.sum())}
    # peaks = runs of adjacent hit bins
    runs = []
    idx = np.flatnonzero(hit)
    if idx.size:
        start = prev = idx[0]
        for i in idx[1:]:
            if i != prev + 1:
                runs.append((start, prev))
                start = i
            prev = i
        runs.append((start, prev))
    peaks = []
    for a, b in runs:
        sel = slice(a, b + 1)
        k = a + int(np.argmax(P[sel]))
        # grow over the adjacent bins that are common mode too and within edge_db
        keep = base & (P >= P[k] * 10 ** (-edge_db / 10))
        c0, c1 = k, k
        while c0 - 1 >= 0 and keep[c0 - 1]:
            c0 -= 1
        while c1 + 1 < f.size and keep[c1 + 1]:
            c1 += 1
        lo = max(f[c0] - df, 0.0)
        hi = f[c1] + df
        peaks.append({"band_hz": [float(lo), float(hi)], "centre_hz": float(f[k]),
                      "common_power_m2_per_hz": float(P[k]), "snr_db": float(snr_db[k]),
                      "prominence_db": float(prom_db[k]), "share": float(share[k])})
    # merge bands that overlap after widening
    merged = []
    for p in peaks:
        if merged and p["band_hz"][0] <= merged[-1]["band_hz"][1]:
            m = merged[-1]
            m["band_hz"][1] = p["band_hz"][1]
            if p["snr_db"] > m["snr_db"]:
                m.update({key: p[key] for key in ("centre_hz", "common_power_m2_per_hz",
                                                  "snr_db", "prominence_db", "share")})
        else:
            merged.append(dict(p, band_hz=list(p["band_hz"])))
    ev["peaks"] = merged
    if not merged:
        best = int(np.argmax(np.where(use, snr_db, -np.inf))) if np.any(use) else 0
        ev["strongest_bin"] = {"f_hz": float(f[best]), "snr_db": float(snr_db[best]),
                               "prominence_db": float(prom_db[best]),
                               "share": float(share[best])}
        strong = use & (snr_db >= min_snr_db)
        ev["max_share_above_snr"] = float(share[strong].max()) if strong.any() else 0.0
        return ProbeBandDecision((), "no narrowband common-mode (equal-amplitude, in-phase) "
                                     f"motion: no bin at least {min_snr_db:g} dB above the noise "
                                     f"floor and {min_prominence_db:g} dB above its neighbours "
                                     f"has a common share >= {min_share:g} (largest share "
                                     f"{ev['max_share_above_snr']:.3f})", ev)
    width_limit = max(float(max_width_hz), 8 * df)
    ev["max_width_hz"] = width_limit
    wide = [m for m in merged if m["band_hz"][1] - m["band_hz"][0] > width_limit]
    if len(merged) > max_bands or wide:
        return ProbeBandDecision((), f"common-mode motion in {len(merged)} band(s), "
                                     f"{len(wide)} wider than {width_limit:g} Hz: broadband "
                                     "probe motion, not a vibrator's tone; no band claimed", ev)
    bands = tuple((m["band_hz"][0], m["band_hz"][1]) for m in merged)
    tones = _refine_tones(np.asarray(y, float), frame_rate_hz, bands)
    for m, f0 in zip(merged, tones):
        m["tone_hz"] = f0
    txt = ", ".join(f"{lo:.3g}-{hi:.3g} Hz ({m['snr_db']:.0f} dB, share {m['share']:.3f})"
                    for (lo, hi), m in zip(bands, merged))
    return ProbeBandDecision(bands, f"probe band(s) found from the common-mode spectrum: {txt}",
                             ev, tones)


def _refine_tones(y, frame_rate_hz, bands):
    """Peak of the deepest node's 8x zero-padded Hann periodogram within each band."""
    deep = y[:, :, -1] - y[:, :, -1].mean(axis=0)
    n = deep.shape[0]
    nfft = 8 * n
    spec = (np.abs(np.fft.rfft(deep * np.hanning(n)[:, None], nfft, axis=0)) ** 2).sum(axis=1)
    f = np.fft.rfftfreq(nfft, 1.0 / frame_rate_hz)
    out = []
    for lo, hi in bands:
        sel = (f >= lo) & (f <= hi)
        out.append(float(f[sel][np.argmax(spec[sel])]) if sel.any() else 0.5 * (lo + hi))
    return tuple(out)
