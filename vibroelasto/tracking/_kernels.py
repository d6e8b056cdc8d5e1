"""Numba kernels: zero-mean NCC along A-lines, guided search, sub-sample estimators.

One compiled signature per kernel (float32 frames, int64 window starts, float64 priors),
so the first call compiles once and later runs load the cache.

Lags are in samples: lag ``L`` compares the pre-frame window ``pre[s:s+W]`` with the
post-frame samples ``post[s+L:s+L+W]``; a positive lag means the echo moved deeper.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

# Sub-sample estimators (the kernel's integer codes).
NONE, PARABOLIC, COSINE, SINC = 0, 1, 2, 3
ESTIMATORS = {"none": NONE, "parabolic": PARABOLIC, "cosine": COSINE, "sinc": SINC}

# Bit flags of one estimate.
FLAG_ZERO_VARIANCE = 1   # the pre-frame window (or every candidate) has no variance
FLAG_RECOVERED = 2       # guided search failed; a full search replaced it
FLAG_EXPANDED = 4        # the peak sat on the search edge; the range was widened
FLAG_EDGE = 8            # the peak sits on the largest search range or the end of the line

# Band-limited ("sinc") interpolation of the correlation: half-width in lags, grid
# resolution, and the band (cycles per sample) over which the kernel is exact.
SINC_HALF = 4
SINC_PHASES = 128
SINC_BAND = 0.25


def sinc_table(half: int = SINC_HALF, phases: int = SINC_PHASES,
               band: float = SINC_BAND) -> np.ndarray:
    """Interpolation weights ``T[k, m]``: rho(t_k) = sum_m T[k, m] rho(m - half).

    ``t_k = -1 + k / phases`` spans one sample either side of the integer peak. Each row
    is the least-squares fractional-delay filter (a truncated sinc, optimally windowed)
    that delays every frequency in [0, band] cycles/sample by ``t_k``: the correlation
    of echoes sampled at more than twice their highest frequency (band 0.25 = 10 MHz at
    40 MHz sampling) is reproduced between its samples.
    """
    m = np.arange(-half, half + 1)
    f = np.linspace(0.0, band, 200)
    e = np.exp(2j * np.pi * f[:, None] * m[None, :])
    a = np.vstack([e.real, e.imag])
    t = -1.0 + np.arange(2 * phases + 1) / phases
    y = np.exp(2j * np.pi * f[:, None] * t[None, :])
    w, *_ = np.linalg.lstsq(a, np.vstack([y.real, y.imag]), rcond=None)
    return np.ascontiguousarray(w.T, dtype=np.float64)


@nb.njit(cache=True, fastmath=True, inline="always")
def _dot(a0, line, p, w):
    acc = np.float32(0.0)
    for i in range(w):
        acc += a0[i] * line[p + i]
    return acc


@nb.njit(cache=True, inline="always")
def _ncc(a0, ea, line, cs, cs2, p, w):
    # rho(L) = sum (a - mean a) b / sqrt(Ea Eb), Eb = sum b^2 - (sum b)^2 / W (cumulative sums)
    sb = cs[p + w] - cs[p]
    eb = (cs2[p + w] - cs2[p]) - sb * sb / w
    raw = cs2[p + w] - cs2[p]
    if eb <= 1e-10 * raw or raw <= 0.0:
        return 0.0
    return _dot(a0, line, p, w) / math.sqrt(ea * eb)


@nb.njit(cache=True)
def _scan(a0, ea, line, cs, cs2, s, w, lo, hi, buf):
    best = -2.0
    bi = lo
    for lag in range(lo, hi + 1):
        r = _ncc(a0, ea, line, cs, cs2, s + lag, w)
        buf[lag - lo] = r
        if r > best:
            best = r
            bi = lag
    return bi, best


@nb.njit(cache=True)
def _full(a0, ea, line, cs, cs2, s, w, centre, half, max_half, lmin, lmax, buf):
    """Search centre +- half; widen (doubling) while the peak sits on the range edge.

    Returns (peak lag, peak rho, flags, first lag held in ``buf``, last lag in ``buf``).
    """
    flag = 0
    while True:
        lo = max(centre - half, lmin)
        hi = min(centre + half, lmax)
        bi, best = _scan(a0, ea, line, cs, cs2, s, w, lo, hi, buf)
        at_edge = (bi == lo and lo > lmin) or (bi == hi and hi < lmax)
        if not at_edge:
            return bi, best, flag, lo, hi
        if half >= max_half:
            return bi, best, flag | FLAG_EDGE, lo, hi
        half = min(2 * half, max_half)
        flag |= FLAG_EXPANDED


@nb.njit(cache=True, inline="always")
def _rho_at(a0, ea, line, cs, cs2, s, w, lag, buf, blo, bhi):
    if blo <= lag <= bhi:
        return buf[lag - blo]
    return _ncc(a0, ea, line, cs, cs2, s + lag, w)


@nb.njit(cache=True)
def _refine(a0, ea, line, cs, cs2, s, w, bi, r0, lmin, lmax, estimator, table, vals,
            buf, blo, bhi):
    """Fractional offset of the peak from integer lag ``bi``; (offset, flag)."""
    if estimator == NONE:
        return 0.0, 0
    if bi - 1 < lmin or bi + 1 > lmax:
        return 0.0, FLAG_EDGE
    rm = _rho_at(a0, ea, line, cs, cs2, s, w, bi - 1, buf, blo, bhi)
    rp = _rho_at(a0, ea, line, cs, cs2, s, w, bi + 1, buf, blo, bhi)
    den = rm - 2.0 * r0 + rp
    # parabolic: d = (rho- - rho+) / (2 (rho- - 2 rho0 + rho+))
    d = 0.5 * (rm - rp) / den if den < 0.0 else 0.0
    d = min(max(d, -0.5), 0.5)
    if estimator == PARABOLIC:
        return d, 0
    half = (table.shape[1] - 1) // 2
    if estimator == COSINE or bi - half < lmin or bi + half > lmax:
        # cosine fit: w0 = arccos((rho- + rho+) / (2 rho0)),
        #             d = -arctan((rho- - rho+) / (2 rho0 sin w0)) / w0
        c = (rm + rp) / (2.0 * r0) if r0 > 0.0 else 2.0
        if -1.0 < c < 1.0:
            w0 = math.acos(c)
            d = -math.atan((rm - rp) / (2.0 * r0 * math.sin(w0))) / w0
        return min(max(d, -0.5), 0.5), 0
    # band-limited interpolation: rho(t) = sum_m T(t, m) rho(bi + m), maximised on a
    # 1/PHASES grid from the parabolic guess, then a parabola through the finest points.
    for m in range(-half, half + 1):
        vals[m + half] = _rho_at(a0, ea, line, cs, cs2, s, w, bi + m, buf, blo, bhi)
    nph = (table.shape[0] - 1) // 2
    k = int(round((d + 1.0) * nph))
    k = min(max(k, 1), 2 * nph - 1)
    fk = _interp(table, vals, k)
    fl = _interp(table, vals, k - 1)
    fr = _interp(table, vals, k + 1)
    for _ in range(2 * nph):
        if fl > fk and k > 1:
            k -= 1
            fr = fk
            fk = fl
            fl = _interp(table, vals, k - 1)
        elif fr > fk and k < 2 * nph - 1:
            k += 1
            fl = fk
            fk = fr
            fr = _interp(table, vals, k + 1)
        else:
            break
    den = fl - 2.0 * fk + fr
    frac = 0.5 * (fl - fr) / den if den < 0.0 else 0.0
    return -1.0 + (k + frac) / nph, 0


@nb.njit(cache=True, inline="always")
def _interp(table, vals, k):
    acc = 0.0
    for m in range(table.shape[1]):
        acc += table[k, m] * vals[m]
    return acc


@nb.njit(cache=True, parallel=True)
def track_pair(pre, post, starts, prior, w, half, max_half, guided_half, recover_rho,
               estimator, table, shift, rho, flags):
    """Track every window of every line from ``pre`` to ``post`` (float32 (lines, samples)).

    starts : (lines, windows) int64, window start in ``pre``.
    prior : (lines, windows) float64, the predicted lag of each window (previous estimate);
        the full search is centred on it.
    guided_half : lags either side of the window above's estimate; 0 = full search only.
    Outputs: shift (lag + fraction, float64), rho (peak NCC, float32), flags (uint8).
    """
    n_lines, n = pre.shape
    n_win = starts.shape[1]
    for li in nb.prange(n_lines):
        line = post[li]
        cs = np.empty(n + 1, np.float64)
        cs2 = np.empty(n + 1, np.float64)
        cs[0] = 0.0
        cs2[0] = 0.0
        for i in range(n):
            v = np.float64(line[i])
            cs[i + 1] = cs[i] + v
            cs2[i + 1] = cs2[i] + v * v
        a0 = np.empty(w, np.float32)
        buf = np.empty(2 * max_half + 2, np.float64)
        vals = np.empty(table.shape[1], np.float64)
        above_ok = False
        above = 0.0
        for j in range(n_win):
            s = starts[li, j]
            mean = 0.0
            raw = 0.0
            for i in range(w):
                v = np.float64(pre[li, s + i])
                mean += v
                raw += v * v
            mean /= w
            ea = 0.0
            for i in range(w):
                v = np.float64(pre[li, s + i]) - mean
                a0[i] = np.float32(v)
                ea += v * v
            lmin = -s
            lmax = n - w - s
            if ea <= 1e-10 * raw or raw <= 0.0:
                shift[li, j] = prior[li, j]
                rho[li, j] = 0.0
                flags[li, j] = FLAG_ZERO_VARIANCE
                above_ok = False
                continue
            flag = 0
            if guided_half > 0 and above_ok:
                c = int(round(above))
                blo = max(c - guided_half, lmin)
                bhi = min(c + guided_half, lmax)
                bi, best = _scan(a0, ea, line, cs, cs2, s, w, blo, bhi, buf)
                at_edge = (bi == blo and blo > lmin) or (bi == bhi and bhi < lmax)
                if best < recover_rho or at_edge:
                    # recovery: a full search centred on the temporal prior
                    c2 = min(max(int(round(prior[li, j])), lmin), lmax)
                    bi2, best2, f2, lo2, hi2 = _full(a0, ea, line, cs, cs2, s, w, c2, half,
                                                     max_half, lmin, lmax, buf)
                    flag |= FLAG_RECOVERED | f2
                    blo, bhi = lo2, hi2
                    if best2 >= best or not (lo2 <= bi <= hi2):
                        bi, best = bi2, best2
            else:
                c = min(max(int(round(prior[li, j])), lmin), lmax)
                bi, best, f2, blo, bhi = _full(a0, ea, line, cs, cs2, s, w, c, half, max_half,
                                               lmin, lmax, buf)
                flag |= f2
            if best <= 0.0:
                # every candidate is constant (or anti-correlated): no usable match
                shift[li, j] = prior[li, j]
                rho[li, j] = 0.0
                flags[li, j] = flag | FLAG_ZERO_VARIANCE
                above_ok = False
                continue
            frac, f3 = _refine(a0, ea, line, cs, cs2, s, w, bi, best, lmin, lmax,
                               estimator, table, vals, buf, blo, bhi)
            shift[li, j] = bi + frac
            rho[li, j] = best
            flags[li, j] = flag | f3
            above = bi + frac
            above_ok = best >= recover_rho


def warm_up() -> None:
    """Call each kernel once on tiny arrays (compiles, or loads the on-disk cache)."""
    from vibroelasto.tracking.quality import flag_outliers

    pre = np.zeros((1, 32), np.float32)
    pre[0, ::3] = 1.0
    starts = np.zeros((1, 1), np.int64)
    prior = np.zeros((1, 1))
    shift, rho = np.empty((1, 1)), np.empty((1, 1), np.float32)
    flags, out = np.empty((1, 1), np.uint8), np.empty((1, 1), np.bool_)
    track_pair(pre, pre, starts, prior, 8, 2, 4, 1, 0.5, SINC, sinc_table(), shift, rho, flags)
    flag_outliers(shift, rho, flags, 0.5, 1.0, out)
