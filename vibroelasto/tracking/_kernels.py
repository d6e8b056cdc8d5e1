"""Numba kernels: zero-mean NCC along A-lines, guided search, sub-sample estimators.

One compiled signature per kernel (float32 frames, int64 window starts, float64 priors),
so the first call compiles once and later runs load the cache.

Lags are in samples: lag ``L`` compares the pre-frame window ``pre[s:s+W]`` with the
post-frame samples ``post[s+L:s+L+W]``; a positive lag means the echo moved deeper.

The helpers stay in this one module, long as it is: Numba's on-disk cache of a kernel is
invalidated by a change to the kernel's own file only, so a helper moved to another
module and edited there would leave a stale compiled kernel in a developer's cache.
"""
from __future__ import annotations

import concurrent.futures
import math
import threading
from typing import NamedTuple

import numba as nb
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import populate_array

from vibroelasto._util.blas import single_blas_thread

@intrinsic
def _prefetch(typingctx, arr, idx):
    """Hint the CPU to bring ``arr[idx]`` into the caches (LLVM's prefetch, read, high
    locality); no effect on results."""
    if not isinstance(arr, types.Array) or arr.ndim != 1 or not isinstance(idx, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        aryty = sig.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        ptr = cgutils.get_item_pointer2(
            context, builder, data=ary.data, shape=cgutils.unpack_tuple(builder, ary.shape),
            strides=cgutils.unpack_tuple(builder, ary.strides), layout=aryty.layout,
            inds=[args[1]], wraparound=False, boundscheck=False)
        i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fn = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
            "llvm.prefetch.p0i8")
        builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return types.none(arr, idx), codegen


@intrinsic
def _fetch_add(typingctx, arr, val):
    """Atomically add ``val`` to ``arr[0]`` (int64) and return the value before."""
    if not (isinstance(arr, types.Array) and arr.dtype == types.int64 and arr.ndim == 1
            and isinstance(val, types.Integer)):
        return None

    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        v = context.cast(builder, args[1], sig.args[1], types.int64)
        return builder.atomic_rmw("add", ary.data, v, "seq_cst")

    return types.int64(arr, val), codegen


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
SINC_HALF = 3
SINC_PHASES = 128
SINC_BAND = 0.25


def sinc_table(half: int = SINC_HALF, phases: int = SINC_PHASES,
               band: float = SINC_BAND) -> np.ndarray:
    """Interpolation weights ``T[k, m, q]``: the q-th derivative of rho at ``t_k`` is
    ``sum_m T[k, m, q] rho(m - half)``, q = 0, 1, 2, 3.

    ``t_k = -1 + k / phases`` spans one sample either side of the integer peak. Each
    column is the least-squares fractional-delay filter (a truncated sinc, optimally
    windowed) that reproduces ``exp(2 pi i f t_k)`` (and its t-derivatives) for every
    frequency in [0, band] cycles/sample: the correlation of echoes sampled at more than
    twice their highest frequency (band 0.25 = 10 MHz at 40 MHz sampling) is reproduced,
    with its slope, curvature and third derivative, between its samples. The four
    derivatives of one row are contiguous: one Taylor step reads one row.
    """
    m = np.arange(-half, half + 1)
    f = np.linspace(0.0, band, 200)
    e = np.exp(2j * np.pi * f[:, None] * m[None, :])
    a = np.vstack([e.real, e.imag])
    t = -1.0 + np.arange(2 * phases + 1) / phases
    out = []
    with single_blas_thread():   # small problems: threaded, they took 0.3 s, not 3 ms
        for q in range(4):
            y = (2j * np.pi * f[:, None]) ** q * np.exp(2j * np.pi * f[:, None] * t[None, :])
            w, *_ = np.linalg.lstsq(a, np.vstack([y.real, y.imag]), rcond=None)
            out.append(w.T)
    return np.ascontiguousarray(np.stack(out, axis=-1), dtype=np.float64)


# Integer peaks within this of the best are refined too (a peak half a sample from the
# nearest lag loses up to 1 - cos(pi f0 / fs) of its height, 0.076 at f0 = fs / 8).
RIVAL = 0.1

# Floating-point licence for every kernel: reassociation (so the dot products vectorize)
# and contraction to FMA, but no assumption that values are finite. The helpers of the
# window loop are inlined into it at Numba IR level (no calls per window); the loop itself
# (_line_pass) is inlined by LLVM (see there).
FASTMATH = {"reassoc", "contract", "nsz", "arcp"}

# The normalisation runs over the lags in whole blocks of this many (one vector).
LAG_BLOCK = 8

COUNTS = ("estimates", "recovered", "expanded", "edge", "zero_variance", "outliers")


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _prepare(line, s, w, a0):
    """Zero-mean copy of ``line[s:s+w]`` into ``a0``; returns (energy, raw sum of squares)."""
    # a slice, so that the loop indices are provably non-negative: no wraparound
    # select per element, and the loops vectorize (contiguous loads, not gathers)
    seg = line[s:s + w]
    sm, raw = _window_sums(line, s, w)
    mean = np.float32(sm / w)
    for i in range(w):
        a0[i] = seg[i] - mean
    # Ea = sum (a - mean)^2 = sum a^2 - (sum a)^2 / W
    return raw - sm * sm / w, raw


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _dot(a0, line, p, w):
    seg = line[p:p + w]
    acc = np.float32(0.0)
    for i in range(w):
        acc += a0[i] * seg[i]
    return acc


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _xcorr(a0, line, p0, nl, w, buf):
    """buf[k] = sum_i a0[i] line[p0 + k + i] for k < nl (float32 products and sums).

    Lags in blocks of 8 (then 4, then 1): one pass over the window loads each a0[i]
    once for the 8 lags of a block and keeps 8 vector accumulators, so the loads of a0
    and the horizontal sums are shared (a block may run past ``nl`` while it stays on
    the line; the extra lags are dropped)."""
    n = line.size
    k = 0
    while k < nl:
        left = nl - k
        if left > 4 and p0 + k + 7 + w <= n:
            seg = line[p0 + k:p0 + k + w + 7]
            c0 = c1 = c2 = c3 = c4 = c5 = c6 = c7 = np.float32(0.0)
            for i in range(w):
                a = a0[i]
                c0 += a * seg[i]
                c1 += a * seg[i + 1]
                c2 += a * seg[i + 2]
                c3 += a * seg[i + 3]
                c4 += a * seg[i + 4]
                c5 += a * seg[i + 5]
                c6 += a * seg[i + 6]
                c7 += a * seg[i + 7]
            buf[k] = c0
            buf[k + 1] = c1
            buf[k + 2] = c2
            buf[k + 3] = c3
            buf[k + 4] = c4
            if left > 5:
                buf[k + 5] = c5
            if left > 6:
                buf[k + 6] = c6
            if left > 7:
                buf[k + 7] = c7
            k += 8
        elif left > 1 and p0 + k + 3 + w <= n:
            seg = line[p0 + k:p0 + k + w + 3]
            c0 = c1 = c2 = c3 = np.float32(0.0)
            for i in range(w):
                a = a0[i]
                c0 += a * seg[i]
                c1 += a * seg[i + 1]
                c2 += a * seg[i + 2]
                c3 += a * seg[i + 3]
            buf[k] = c0
            buf[k + 1] = c1
            if left > 2:
                buf[k + 2] = c2
            if left > 3:
                buf[k + 3] = c3
            k += 4
        else:
            buf[k] = _dot(a0, line, p0 + k, w)
            k += 1


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _window_sums(line, p0, w):
    seg = line[p0:p0 + w]
    sb = 0.0
    sb2 = 0.0
    for i in range(w):
        v = np.float64(seg[i])
        sb += v
        sb2 += v * v
    return sb, sb2


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _rho(num, ea, sb, sb2, w):
    eb = sb2 - sb * sb / w
    if eb > 1e-10 * sb2 and sb2 > 0.0:
        return num / math.sqrt(ea * eb)
    return 0.0


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _scan(a0, ea, line, s, w, lo, hi, buf, eb):
    """buf[k] = rho(lo + k) for lags lo..hi (inclusive), zero-mean NCC

    rho(L) = sum (a - mean a) b / sqrt(Ea Eb), Eb = sum b^2 - (sum b)^2 / W,
    with the post-frame window sums slid one sample per lag (``eb`` is scratch of at
    least 2 nl + 2 LAG_BLOCK, ``buf`` of nl + LAG_BLOCK). The slide is split so that only
    the running sums are serial: the per-lag increments are a loop without dependences,
    and the two running sums are independent one-add chains. The normalisation runs
    over whole blocks of LAG_BLOCK lags (the lags past hi padded with empty windows), so
    it is vector code without a scalar remainder."""
    nl = hi - lo + 1
    nb = (nl + LAG_BLOCK - 1) // LAG_BLOCK * LAG_BLOCK
    p0 = s + lo
    _xcorr(a0, line, p0, nl, w, buf)
    seg = line[p0:p0 + nl - 1 + w]
    # sum b and sum b^2 per lag, in two slices (indices provably non-negative)
    s1v = eb[:nb]
    s2v = eb[nb:2 * nb]
    sb, sb2 = _window_sums(seg, 0, w)
    # increments of sum b and sum b^2 from lag k to k + 1 (exact products of float32)
    for k in range(nl - 1):
        vin = np.float64(seg[k + w])
        vout = np.float64(seg[k])
        s1v[k] = vin - vout
        s2v[k] = vin * vin - vout * vout
    for k in range(nl - 1):
        d1 = s1v[k]
        d2 = s2v[k]
        s1v[k] = sb
        s2v[k] = sb2
        sb += d1
        sb2 += d2
    s1v[nl - 1] = sb
    s2v[nl - 1] = sb2
    for k in range(nl, nb):
        s1v[k] = 0.0
        s2v[k] = 0.0
        buf[k] = 0.0
    # rho = num / sqrt(Ea Eb) in float64, whose range holds the product for any float32
    # samples; a window without variance gets rho = 0 (a select, not a branch: the loop
    # runs over whole blocks of lags and vectorizes)
    for k in range(nb):
        e, ok = _energy(s1v[k], s2v[k], w)
        r = buf[k] / math.sqrt(max(ea * e, 1e-300))
        buf[k] = r if ok else 0.0


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _energy(s1, s2, w):
    """Eb = sum b^2 - (sum b)^2 / W from the sums, and whether the window has variance."""
    e = s2 - s1 * s1 / w
    return e, (e > 1e-10 * s2) & (s2 > 0.0)


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _rho_at(a0, ea, line, s, w, lag):
    sb, sb2 = _window_sums(line, s + lag, w)
    return _rho(np.float64(_dot(a0, line, s + lag, w)), ea, sb, sb2, w)


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _peak(buf, blo, lo, hi):
    best = -2.0
    bi = lo
    for lag in range(lo, hi + 1):
        r = buf[lag - blo]
        if r > best:
            best = r
            bi = lag
    return bi, best


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _search(a0, ea, line, s, w, c, half, max_half, lmin, lmax, buf, widen_rho, eb):
    """Peak over c +- half, widened (doubling, up to max_half) while the peak sits on the
    range edge or its correlation is below ``widen_rho`` (the motion may be larger than
    the range). Returns (peak lag, peak rho, flags, first and last lag held in buf)."""
    flag = 0
    while True:
        lo = max(c - half, lmin)
        hi = min(c + half, lmax)
        _scan(a0, ea, line, s, w, lo, hi, buf, eb)
        bi, best = _peak(buf, lo, lo, hi)
        at_edge = (bi == lo and lo > lmin) or (bi == hi and hi < lmax)
        covers = lo == lmin and hi == lmax
        if not at_edge and (best >= widen_rho or covers):
            return bi, best, flag, lo, hi
        if half >= max_half or covers:
            return bi, best, flag | (FLAG_EDGE if at_edge else 0), lo, hi
        half = min(2 * half, max_half)
        flag |= FLAG_EXPANDED


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _interp4(table, vals, k):
    """rho and its first three derivatives at row ``k`` of the table: one pass over the
    taps (a fixed count for the default table, so the loop unrolls); the four sums are
    independent, so they run side by side."""
    f0 = f1 = f2 = f3 = 0.0
    if table.shape[1] == 2 * SINC_HALF + 1:
        for m in range(2 * SINC_HALF + 1):
            v = vals[m]
            f0 += table[k, m, 0] * v
            f1 += table[k, m, 1] * v
            f2 += table[k, m, 2] * v
            f3 += table[k, m, 3] * v
    else:
        for m in range(table.shape[1]):
            v = vals[m]
            f0 += table[k, m, 0] * v
            f1 += table[k, m, 1] * v
            f2 += table[k, m, 2] * v
            f3 += table[k, m, 3] * v
    return f0, f1, f2, f3


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _parabolic(rm, r0, rp):
    """Vertex of the parabola through (-1, rm), (0, r0), (1, rp): (offset, value)."""
    den = rm - 2.0 * r0 + rp
    # d = (rho- - rho+) / (2 (rho- - 2 rho0 + rho+))
    d = 0.5 * (rm - rp) / den if den < 0.0 else 0.0
    d = min(max(d, -0.5), 0.5)
    # value at the vertex: rho0 - (rho- - rho+) d / 4
    return d, min(r0 - 0.25 * (rm - rp) * d, 1.0)


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _taps(a0, ea, line, s, w, buf, blo, bhi, bi, half, vals):
    """vals[m + half] = rho(bi + m), m = -half..half: from ``buf`` (lags blo..bhi) where
    it holds them, computed otherwise."""
    for m in range(-half, half + 1):
        lag = bi + m
        vals[m + half] = buf[lag - blo] if blo <= lag <= bhi else _rho_at(a0, ea, line, s,
                                                                           w, lag)


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _sinc_peak(table, vals, r0):
    """Band-limited interpolation of rho from its samples ``vals`` about the integer peak
    (value ``r0``): (offset of the maximum, value there).

    rho(t) = sum_m T(t, m) rho(bi + m). Its maximum is where the third-order Taylor
    expansion of rho about the table row t_k nearest the parabolic guess has zero slope,
    rho'(t_k + e) = f1 + f2 e + f3 e^2 / 2 = 0, at the root nearest 0: one row, read
    once (the guess is within a few hundredths of a sample and the rows 1/PHASES apart,
    so the fourth-order term left out moves the peak by well under 1e-4 sample)."""
    half = (table.shape[1] - 1) // 2
    d, _ = _parabolic(vals[half - 1], r0, vals[half + 1])
    nph = (table.shape[0] - 1) // 2
    k = min(max(int(round((d + 1.0) * nph)), 0), 2 * nph)
    f0, f1, f2, f3 = _interp4(table, vals, k)
    if f2 >= 0.0:
        return d, min(max(f0, r0), 1.0)
    disc = f2 * f2 - 2.0 * f1 * f3
    # the stable form of the root nearest zero (f2 < 0, so the denominator is the larger
    # of the two in magnitude); Newton's step where the quadratic has no real root
    e = -2.0 * f1 / (f2 - math.sqrt(disc)) if disc >= 0.0 else -f1 / f2
    e = min(max(e, -0.5), 0.5)
    t = min(max(-1.0 + k / nph + e, -1.0), 1.0)
    f0 = f0 + e * (f1 + e * (0.5 * f2 + e * f3 / 6.0))
    return t, min(max(f0, r0), 1.0)


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _has_rival(buf, blo, bhi, cand, top):
    """Whether a local maximum of rho other than ``cand`` lies within RIVAL of ``top``
    (strictly inside blo..bhi)."""
    # the tests combined with & (no short-circuit): no data-dependent branch per lag,
    # whose mispredictions cost more than the few comparisons
    found = False
    thr = top - RIVAL
    for lag in range(blo + 1, bhi):
        k = lag - blo
        r = buf[k]
        found |= (lag != cand) & (r > thr) & (r >= buf[k - 1]) & (r >= buf[k + 1])
    return found


# _refine, _replace and _flag_outliers are called, not inlined: the rare path (rival
# peaks, windows at a line end) and once per line and frame; inlined at Numba's level
# they cost about 4.5 s of the kernel's cold compilation and gained no speed
# (docs/tracking.md, "Speed")
@nb.njit(cache=True, fastmath=FASTMATH)
def _refine(a0, ea, line, s, w, buf, blo, bhi, bi, r0, lmin, lmax, estimator, table,
            vals):
    """Fractional offset of the peak from integer lag ``bi``; (offset, peak rho, flag).

    ``buf`` holds rho for lags blo..bhi; others are computed as needed. The peak rho is
    the estimator's value at its maximum (at most 1), or ``r0`` without refinement."""
    if estimator == NONE:
        return 0.0, r0, 0
    if bi - 1 < lmin or bi + 1 > lmax:
        return 0.0, r0, FLAG_EDGE
    rm = buf[bi - 1 - blo] if bi - 1 >= blo else _rho_at(a0, ea, line, s, w, bi - 1)
    rp = buf[bi + 1 - blo] if bi + 1 <= bhi else _rho_at(a0, ea, line, s, w, bi + 1)
    d, peak = _parabolic(rm, r0, rp)
    if estimator == PARABOLIC:
        return d, peak, 0
    half = (table.shape[1] - 1) // 2
    if estimator == COSINE or bi - half < lmin or bi + half > lmax:
        # cosine fit: w0 = arccos((rho- + rho+) / (2 rho0)),
        #             d = -arctan((rho- - rho+) / (2 rho0 sin w0)) / w0
        c = (rm + rp) / (2.0 * r0) if r0 > 0.0 else 2.0
        if -1.0 < c < 1.0:
            w0 = math.acos(c)
            d = -math.atan((rm - rp) / (2.0 * r0 * math.sin(w0))) / w0
        return min(max(d, -0.5), 0.5), peak, 0
    _taps(a0, ea, line, s, w, buf, blo, bhi, bi, half, vals)
    t, peak = _sinc_peak(table, vals, r0)
    return t, peak, 0


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _median_neighbours(x, hard, j, n_win):
    """Median of the entries j-2, j-1, j+1, j+2 of ``x`` that are not ``hard``-flagged
    (up to four); (median, how many entered it)."""
    k = 0
    total = 0.0
    lo = np.inf
    hi = -np.inf
    for jj in (j - 2, j - 1, j + 1, j + 2):
        if 0 <= jj < n_win and not hard[jj]:
            v = x[jj]
            total += v
            lo = min(lo, v)
            hi = max(hi, v)
            k += 1
    if k == 4:
        return 0.5 * (total - lo - hi), k
    if k == 3:
        return total - lo - hi, k
    if k == 0:
        return 0.0, k
    return total / k, k


@nb.njit(cache=True, fastmath=FASTMATH)
def _replace(x, bad, fallback):
    """Flagged entries of ``x`` by linear interpolation (in window index) between the
    nearest unflagged ones; the nearest one beyond the last; ``fallback`` if none."""
    n = x.size
    prev = -1
    for j in range(n + 1):
        if j < n and bad[j]:
            continue
        for jj in range(prev + 1, j):
            if prev < 0 and j >= n:
                x[jj] = fallback[jj]
            elif prev < 0:
                x[jj] = x[j]
            elif j >= n:
                x[jj] = x[prev]
            else:
                t = (jj - prev) / (j - prev)
                x[jj] = (1 - t) * x[prev] + t * x[j]
        prev = j


class TrackSettings(NamedTuple):
    """The kernel's scalars (lengths in samples), built once per tracker from its
    :class:`~vibroelasto.tracking.params.SampleGrid` (``SampleGrid.kernel_settings``).

    A named tuple of typed fields is one argument of one Numba type, so the kernel
    compiles once for any values; the fields are named where a call spelled 12 positional
    scalars (two of them floats that could be swapped and still run).
    """
    window: int              # W, samples per correlation window
    half: int                # half-range of the full search, lags
    max_half: int            # the full search widens (doubling) up to this, lags
    guided_half: int         # lags either side of the window above's estimate; 0 = no guided search
    recovery_rho: float      # guided peaks below this are redone with a full search
    min_rho: float           # peaks below this are flagged
    jump: float              # continuity threshold, samples
    axial_step_m: float      # metres per sample, c / (2 fs)
    estimator: int           # NONE, PARABOLIC, COSINE or SINC
    accumulate: bool         # frame to frame (windows follow the tissue), else against frame 0
    replace: bool            # flagged estimates replaced from their unflagged neighbours


class Workspace(NamedTuple):
    """Scratch arrays of one kernel thread (allocated by :func:`_workspace`)."""
    a0: np.ndarray           # (W,) float32, zero-mean pre-frame window
    pline: np.ndarray        # (samples,) float32, the line in the pre frame
    line: np.ndarray         # (samples,) float32, the line in the post frame
    buf: np.ndarray          # rho per lag of the widest search, float64
    eb: np.ndarray           # post-window sums per lag (two halves), float64
    vals: np.ndarray         # (taps,) float64, the taps of one refinement
    taps: np.ndarray         # (windows, taps) float64, the deferred sinc refinements
    pend: np.ndarray         # (windows,) bool, a sinc refinement is deferred
    shift: np.ndarray        # (windows,) float64, the line's estimates, samples
    rho: np.ndarray          # (windows,) float64, their peak correlation
    flags: np.ndarray        # (windows,) uint8, FLAG_* bits
    hard: np.ndarray         # (windows,) bool, failed the window's own tests
    bad: np.ndarray          # (windows,) bool, flagged
    jumped: np.ndarray       # (windows,) bool, the second continuity pass
    starts: np.ndarray       # (windows,) int64, each window's start in the pre frame
    npre: np.ndarray         # (2 RESEARCH_LINES + 1, samples) float32, lines around: pre frame
    npost: np.ndarray        # the same lines in the post frame
    nvalid: np.ndarray       # (2 RESEARCH_LINES + 1,) bool, the line exists
    a2: np.ndarray           # (2 RESEARCH_LINES + 1, 2 W) float32, their zero-mean windows
    cen: np.ndarray          # (windows,) float64, expected lags of a re-search
    cline: np.ndarray        # (samples,) float32, a stretched post-frame line (companding)
    rsum: np.ndarray         # (3, lags of the widest search + 1 block) float64, a re-search's sums


@nb.njit(cache=True, inline="always")
def _workspace(cfg, n, n_win, n_taps):
    """Scratch for one thread: lines of ``n`` samples, ``n_win`` windows, ``n_taps`` sinc
    taps (every entry is written before it is read). Allocated in the kernel: LLVM then
    knows that the arrays do not overlap (each from its own allocation), which passed
    in from Python it does not (the full search 7 % slower)."""
    # lags of the widest search (the full search widened, the guided search, a
    # re-search) + 1 block
    n_buf = 2 * max(cfg.max_half, cfg.half, cfg.guided_half) + 2 + LAG_BLOCK
    return Workspace(
        np.empty(cfg.window, np.float32), np.empty(n, np.float32), np.empty(n, np.float32),
        np.empty(n_buf, np.float64), np.empty(2 * n_buf, np.float64),
        np.empty(n_taps, np.float64), np.empty((n_win, n_taps), np.float64),
        np.empty(n_win, np.bool_), np.empty(n_win, np.float64), np.empty(n_win, np.float64),
        np.empty(n_win, np.uint8), np.empty(n_win, np.bool_), np.empty(n_win, np.bool_),
        np.empty(n_win, np.bool_), np.empty(n_win, np.int64),
        np.empty((2 * RESEARCH_LINES + 1, n), np.float32),
        np.empty((2 * RESEARCH_LINES + 1, n), np.float32),
        np.zeros(2 * RESEARCH_LINES + 1, np.bool_),
        np.empty((2 * RESEARCH_LINES + 1, 2 * cfg.window), np.float32),
        np.empty(n_win, np.float64), np.empty(n, np.float32),
        np.empty((3, n_buf), np.float64))


@nb.njit(cache=True, inline="always")
def _borrowed_workspace(ws):
    return Workspace(_borrowed(ws.a0), _borrowed(ws.pline), _borrowed(ws.line),
                     _borrowed(ws.buf), _borrowed(ws.eb), _borrowed(ws.vals),
                     _borrowed(ws.taps), _borrowed(ws.pend), _borrowed(ws.shift),
                     _borrowed(ws.rho), _borrowed(ws.flags), _borrowed(ws.hard),
                     _borrowed(ws.bad), _borrowed(ws.jumped), _borrowed(ws.starts),
                     _borrowed(ws.npre), _borrowed(ws.npost), _borrowed(ws.nvalid),
                     _borrowed(ws.a2), _borrowed(ws.cen), _borrowed(ws.cline),
                     _borrowed(ws.rsum))


@intrinsic
def _keep_alive(typingctx, owner):
    """Nothing, but a use of ``owner``: Numba releases a variable after its last use, so
    the arrays borrowed from ``owner`` stay valid up to this call."""
    def codegen(context, builder, sig, args):
        return context.get_dummy_value()

    return types.none(owner), codegen


@intrinsic
def _borrowed(typingctx, arr):
    """``arr`` without its reference count (a null NRT meminfo): its views then need no
    atomic increment and decrement each (one per slice of the window loop: 20 % of the
    kernel's time, measured with perf). Only while something else holds ``arr``: the
    caller, for the kernel's arguments; :func:`_keep_alive`, for its scratch."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, sig, args):
        src = context.make_array(sig.args[0])(context, builder, args[0])
        out = context.make_array(sig.return_type)(context, builder)
        populate_array(out, data=src.data, shape=src.shape, strides=src.strides,
                       itemsize=src.itemsize, meminfo=None)
        return out._getvalue()

    return arr(arr), codegen


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _load_line(block, block16, k, li, line):
    """Frame ``k`` of line ``li`` into ``line`` as float32 (int16 converted here)."""
    n = line.size
    if block16.shape[0] > 0:
        r16 = block16[k, li]
        for i in range(n):
            line[i] = np.float32(r16[i])
    else:
        r32 = block[k, li]
        for i in range(n):
            line[i] = r32[i]


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _track_window(cfg, ws, pline, line, table, s, c_prior, above, above_ok, j):
    """Search and refine window ``j`` (start ``s`` in the pre-frame line ``pline``) in the
    post-frame ``line``, the full search centred on ``c_prior``: writes ws.shift[j],
    ws.rho[j], ws.pend[j] and ORs into ws.flags[j]; returns (estimate the window below
    is guided by, whether it may be)."""
    w = cfg.window
    n = line.size
    a0, buf, eb = ws.a0, ws.buf, ws.eb
    tab_half = (table.shape[1] - 1) // 2
    ea, raw = _prepare(pline, s, w, a0)
    lmin = -s
    lmax = n - w - s
    if ea <= 1e-10 * raw or raw <= 0.0:
        ws.shift[j] = c_prior
        ws.rho[j] = 0.0
        ws.flags[j] |= FLAG_ZERO_VARIANCE
        return above, False
    flag = 0
    # guided: window above's estimate +- guided_half, no widening; otherwise (and as
    # recovery when the guided peak is weak or on its edge) the full search centred on
    # the temporal prior, widened while needed
    guided_now = cfg.guided_half > 0 and above_ok
    for attempt in range(2):
        if guided_now:
            c = min(max(int(round(above)), lmin), lmax)
            h0, h1, widen = cfg.guided_half, cfg.guided_half, -1.0
        else:
            c = min(max(int(round(c_prior)), lmin), lmax)
            h0, h1, widen = cfg.half, cfg.max_half, cfg.min_rho
        bi, best, f2, blo, bhi = _search(a0, ea, line, s, w, c, h0, h1, lmin, lmax, buf,
                                         widen, eb)
        if guided_now and (best < cfg.recovery_rho or f2 != 0):
            guided_now = False
            flag |= FLAG_RECOVERED
            continue
        flag |= f2
        break
    if best <= 0.0:
        # every candidate is constant (or anti-correlated): no usable match
        ws.shift[j] = c_prior
        ws.rho[j] = 0.0
        ws.flags[j] |= flag | FLAG_ZERO_VARIANCE
        return above, False
    # refine the integer peak; a peak straddling two lags can lose the integer argmax to
    # a side lobe one RF period away, so every other local maximum within RIVAL of the
    # best integer value is refined too, and the highest interpolated peak wins
    top = best
    cand = bi
    if (cfg.estimator == SINC and bi - tab_half >= lmin and bi + tab_half <= lmax
            and not _has_rival(buf, blo, bhi, cand, top)):
        # the usual case, refined after the line's search (_finish_sinc); the window
        # below is guided by the integer peak
        _taps(a0, ea, line, s, w, buf, blo, bhi, bi, tab_half, ws.taps[j])
        ws.pend[j] = True
        ws.shift[j] = bi
        ws.rho[j] = best
        ws.flags[j] |= flag
        return bi, best >= cfg.recovery_rho
    frac, peak, f3 = 0.0, -2.0, 0
    for lag in range(blo - 1, bhi):
        if lag >= blo:
            if cfg.estimator == NONE:
                break
            r = buf[lag - blo]
            if not (lag != cand and lag > blo and r > top - RIVAL
                    and r >= buf[lag - blo - 1] and r >= buf[lag - blo + 1]):
                continue
        else:
            lag = cand          # first pass: the integer peak itself
            r = top
        fr2, pk2, f4 = _refine(a0, ea, line, s, w, buf, blo, bhi, lag, r, lmin, lmax,
                               cfg.estimator, table, ws.vals)
        if pk2 > peak:
            bi, frac, peak, f3 = lag, fr2, pk2, f4
    ws.shift[j] = bi + frac
    ws.rho[j] = peak
    ws.flags[j] |= flag | f3
    return bi + frac, peak >= cfg.recovery_rho


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _finish_sinc(ws, table):
    """The deferred band-limited refinements: independent of each other, so their
    dependency chains (a division, a table row, a square root) overlap."""
    for j in range(ws.shift.size):
        if ws.pend[j]:
            frac, peak = _sinc_peak(table, ws.taps[j], ws.rho[j])
            ws.shift[j] += frac
            ws.rho[j] = peak


@nb.njit(cache=True, fastmath=FASTMATH)
def _flag_outliers(cfg, ws, fallback):
    """Quality flags into ws.bad; returns whether any is set (the caller re-searches the
    windows only the continuity test flagged, :func:`_research`, then replaces what is
    still flagged from ``fallback`` and the neighbours when ``cfg.replace``).

    Flagged: no variance, peak on the edge, low correlation (each a failure of the window
    itself), or a break of continuity: further than ``jump`` from the median of the up
    to two neighbours each side that did not fail themselves. A failed neighbour is no
    reference: with it in the median, two failed windows side by side flagged the good
    ones next to them as well. So the continuity test runs twice: against the neighbours
    that passed the window's own tests, then a window it flagged is cleared if it agrees
    with the neighbours that passed every test (this only clears flags, so it cannot
    spread them)."""
    shift, flags, hard, bad, jumped = ws.shift, ws.flags, ws.hard, ws.bad, ws.jumped
    n_win = shift.size
    any_bad = False
    for j in range(n_win):
        hard[j] = ((flags[j] & (FLAG_ZERO_VARIANCE | FLAG_EDGE)) != 0
                   or ws.rho[j] < cfg.min_rho)
    for j in range(n_win):
        b = hard[j]
        if not b and n_win > 1:
            med, n_ref = _median_neighbours(shift, hard, j, n_win)
            b = n_ref > 0 and abs(shift[j] - med) > cfg.jump
        bad[j] = b
    for j in range(n_win):
        b = bad[j]
        if b and not hard[j]:
            med, n_ref = _median_neighbours(shift, bad, j, n_win)
            b = n_ref == 0 or abs(shift[j] - med) > cfg.jump
        jumped[j] = b
        any_bad = any_bad or b
    for j in range(n_win):
        bad[j] = jumped[j]
    return any_bad


# Re-search of flagged windows (:func:`_research`): the stages tried in order, each
# (lines either side summed into the correlation, window length in windows).
RESEARCH_STAGES = ((0, 1), (1, 1), (2, 1), (1, 2), (2, 2))
#: Lines either side of a line that a re-search may sum over (the largest stage's).
RESEARCH_LINES = 2
#: Rounds of re-search per line and frame (a window accepted in one round is a
#: neighbour the next round can centre on).
RESEARCH_ROUNDS = 2
#: A stage over several lines whose highest correlation is this far below ``min_rho``
#: ends the window's re-search (the later stages, averages over more data, would not
#: reach it).
RESEARCH_HOPELESS = 0.25


@nb.njit(cache=True, fastmath=FASTMATH)
def _load_neighbours(cfg, ws, prev, block, block16, ref, k, li):
    """The pre and post frames of lines ``li - RESEARCH_LINES .. li + RESEARCH_LINES``
    into ws.npre, ws.npost (float32); ws.nvalid says which lines exist."""
    n_lines, n = prev.shape
    use16 = block16.shape[0] > 0
    for q in range(2 * RESEARCH_LINES + 1):
        lq = li - RESEARCH_LINES + q
        ok = 0 <= lq < n_lines
        ws.nvalid[q] = ok
        if not ok:
            continue
        _load_line(block, block16, k, lq, ws.npost[q])
        if not cfg.accumulate:
            src = ref[lq]
            for i in range(n):
                ws.npre[q, i] = src[i]
        elif k == 0:
            src = prev[lq]
            for i in range(n):
                ws.npre[q, i] = src[i]
        elif use16:
            r16 = block16[k - 1, lq]
            for i in range(n):
                ws.npre[q, i] = np.float32(r16[i])
        else:
            r32 = block[k - 1, lq]
            for i in range(n):
                ws.npre[q, i] = r32[i]


@nb.njit(cache=True, fastmath=FASTMATH)
def _add_scan_sums(a0, line, s, w, lo, nl, tmp, num, eb, sb2):
    """Add to num[k], eb[k], sb2[k] (k < nl) the numerator sum a0 b, the energy
    Eb = sum b^2 - (sum b)^2 / W and sum b^2 of the post-frame window at lag lo + k (the
    blocked cross-correlation of :func:`_xcorr`; the window sums slid one sample a lag)."""
    p0 = s + lo
    _xcorr(a0, line, p0, nl, w, tmp)
    t1, t2 = _window_sums(line, p0, w)
    for k in range(nl):
        num[k] += tmp[k]
        eb[k] += t2 - t1 * t1 / w
        sb2[k] += t2
        if k + 1 < nl:
            vin = np.float64(line[p0 + k + w])
            vout = np.float64(line[p0 + k])
            t1 += vin - vout
            t2 += vin * vin - vout * vout


@nb.njit(cache=True, fastmath=FASTMATH)
def _research_one(cfg, ws, table, j, c, h, m):
    """One re-search of window ``j`` about the expected lag ``c``: the zero-mean NCC
    summed over lines ``li - h .. li + h`` (numerators and energies summed, one
    correlation coefficient for the block), the window ``m`` windows long and centred on
    window j's, over lags ``c +- half`` (the full search's half-range). Accepted only if
    the highest correlation of that range is the lobe continuity expects: its refined peak
    within ``jump`` of ``c``, inside the range, at least ``min_rho``, and no other local
    maximum more than ``jump`` from it within RIVAL / 2 of its height (a rival lobe makes
    the choice a guess). Returns (accepted, estimate, peak): the peak accepted, or the
    range's highest correlation (``min_rho`` where the stage could not run)."""
    w0 = cfg.window
    w = w0 * m
    n = ws.npre.shape[1]
    s = ws.starts[j] - (w - w0) // 2
    if s < 0 or s + w > n:
        return False, 0.0, cfg.min_rho
    ci = int(round(c))
    lo = max(ci - cfg.half, -s)
    hi = min(ci + cfg.half, n - w - s)
    if hi - lo < 2:
        return False, 0.0, cfg.min_rho
    ea = 0.0
    for q in range(RESEARCH_LINES - h, RESEARCH_LINES + h + 1):
        if ws.nvalid[q]:
            e, _ = _prepare(ws.npre[q], s, w, ws.a2[q])
            ea += e
    if ea <= 0.0:
        return False, 0.0, cfg.min_rho
    buf = ws.buf
    nl = hi - lo + 1
    num, eb, sb2 = ws.rsum[0], ws.rsum[1], ws.rsum[2]
    for k in range(nl):
        num[k] = 0.0
        eb[k] = 0.0
        sb2[k] = 0.0
    for q in range(RESEARCH_LINES - h, RESEARCH_LINES + h + 1):
        if ws.nvalid[q]:
            _add_scan_sums(ws.a2[q], ws.npost[q], s, w, lo, nl, ws.eb, num, eb, sb2)
    best = -2.0
    bi = lo
    for k in range(nl):
        r = num[k] / math.sqrt(ea * eb[k]) if eb[k] > 1e-10 * sb2[k] and sb2[k] > 0.0 else 0.0
        buf[k] = r
        if r > best:
            best = r
            bi = lo + k
    if bi == lo or bi == hi or best < cfg.min_rho:
        return False, 0.0, best
    half = SINC_HALF
    if cfg.estimator == SINC and bi - half >= lo and bi + half <= hi:
        for q in range(2 * half + 1):
            ws.vals[q] = buf[bi - half + q - lo]
        frac, peak = _sinc_peak(table, ws.vals, best)
    elif cfg.estimator != NONE:
        frac, peak = _parabolic(buf[bi - 1 - lo], best, buf[bi + 1 - lo])
    else:
        frac, peak = 0.0, best
    new = bi + frac
    if peak < cfg.min_rho or abs(new - c) > cfg.jump:
        return False, 0.0, best
    for lag in range(lo + 1, hi):
        r = buf[lag - lo]
        if (abs(lag - new) > cfg.jump and r > peak - 0.5 * RIVAL
                and r >= buf[lag - lo - 1] and r >= buf[lag - lo + 1]):
            return False, 0.0, best
    return True, new, peak


@nb.njit(cache=True, fastmath=FASTMATH)
def _research(cfg, ws, table):
    """Flagged windows searched again about the lag their line expects there, with more
    data when their own window is not enough (ws.npre / ws.npost hold the frames of the
    lines around, :func:`_load_neighbours`). A freehand scan decorrelates: a window can
    lose its peak to a side lobe one RF period away, or fall below ``min_rho``, while the
    tissue around it still tracks. The expected lag is the median of the window's
    unflagged neighbours (two each side), or where fewer than two are unflagged the
    interpolation of the line's unflagged estimates. The stages of RESEARCH_STAGES are
    tried in order (the window alone, then summed over 3 and 5 lines, then twice as long)
    and the first that :func:`_research_one` accepts replaces the estimate, unflagged;
    otherwise the window stays flagged. Windows without variance and peaks on the edge of
    the line or the largest search are not re-searched. Returns whether any window is
    still flagged."""
    shift, bad, flags = ws.shift, ws.bad, ws.flags
    n_win = shift.size
    cen = ws.cen
    for _ in range(RESEARCH_ROUNDS):
        n_good = 0
        for j in range(n_win):
            cen[j] = shift[j]
            n_good += not bad[j]
        if n_good == 0:
            break
        _replace(cen, bad, shift)
        changed = False
        for j in range(n_win):
            if not bad[j] or (flags[j] & (FLAG_ZERO_VARIANCE | FLAG_EDGE)) != 0:
                continue
            med, n_ref = _median_neighbours(shift, bad, j, n_win)
            c = med if n_ref >= 2 else cen[j]
            for h, m in RESEARCH_STAGES:
                ok, new, peak = _research_one(cfg, ws, table, j, c, h, m)
                if ok:
                    shift[j] = new
                    ws.rho[j] = peak
                    bad[j] = False
                    changed = True
                    break
                if h > 0 and peak < cfg.min_rho - RESEARCH_HOPELESS:
                    # summed over lines the correlation is an average; more lines or
                    # samples do not raise it by this much: a region of noise, not a
                    # weak window (one line alone says too little to tell)
                    break
        if not changed:
            break
    any_bad = False
    for j in range(n_win):
        any_bad = any_bad or bad[j]
    return any_bad


# Companding (:func:`_companded_pass`): a line and frame whose share of flagged windows
# is still above COMPAND_TRIGGER after the re-search (or whose strain is COMPAND_STRAIN) is
# tracked again with its post-frame line stretched by axial strains of the grid
# +-COMPAND_STEP .. +-COMPAND_MAX (COMPAND_COARSE first, then steps about the best), and
# the strain that flags fewest windows is kept if its first pass alone flags at most
# COMPAND_GAIN of what stays flagged without a stretch (the strain explains the failure;
# a decorrelated patch, which no stretch repairs, keeps the unstretched estimates).
COMPAND_TRIGGER = 0.2
COMPAND_STEP = 0.01
COMPAND_MAX = 0.08
COMPAND_GAIN = 0.5
#: ... or whose unflagged estimates show an axial strain of at least this (the uncompanded
#: search may then flag little yet let false peaks through).
COMPAND_STRAIN = 0.015
#: Frames of a line not tried again after a try that no stretch helped.
COMPAND_WAIT = 16
#: The strains tried first (each sign), and what the best of them must leave flagged (a
#: share of the unstretched line's) for the grid's steps about it to be tried, up to
#: COMPAND_REFINE steps either side.
COMPAND_COARSE = (0.02, 0.05)
COMPAND_COARSE_GAIN = 0.75
COMPAND_REFINE = 2


@nb.njit(cache=True, fastmath=FASTMATH)
def _line_strain(ws):
    """The median slope of the line's estimates between neighbouring windows that are both
    unflagged (samples per sample: the axial strain); 0 where fewer than half the pairs
    are."""
    n_win = ws.shift.size
    m = 0
    for j in range(n_win - 1):
        if not ws.bad[j] and not ws.bad[j + 1] and ws.starts[j + 1] > ws.starts[j]:
            ws.cen[m] = (ws.shift[j + 1] - ws.shift[j]) / (ws.starts[j + 1] - ws.starts[j])
            m += 1
    if m < max(1, (n_win - 1) // 2):
        return 0.0
    # the median by insertion sort of the few slopes in place (ws.cen is scratch): what
    # np.median returns, without its selection routines to compile (1.3 s of the kernel's)
    v = ws.cen
    for i in range(1, m):
        x = v[i]
        q = i - 1
        while q >= 0 and v[q] > x:
            v[q + 1] = v[q]
            q -= 1
        v[q + 1] = x
    if m % 2:
        return v[m // 2]
    return (v[m // 2 - 1] + v[m // 2]) / 2


@nb.njit(cache=True, fastmath=FASTMATH)
def _compand(line, eps, out, table):
    """``out[i] = line(i (1 + eps))``: the line stretched by the axial strain ``eps``
    about its first sample, band-limited interpolation (the sinc table's value rows: the
    frame's echoes below SINC_BAND cycles per sample), zero past the line's end."""
    n = line.size
    half = (table.shape[1] - 1) // 2
    nph = (table.shape[0] - 1) // 2
    for i in range(n):
        t = i * (1.0 + eps)
        k0 = int(math.floor(t))
        k = int(round((t - k0 + 1.0) * nph))
        if k > 2 * nph:
            k = 2 * nph
        acc = 0.0
        for m in range(2 * half + 1):
            q = k0 + m - half
            if 0 <= q < n:
                acc += table[k, m, 0] * line[q]
        out[i] = np.float32(acc)


# The window loop exists once, here: the first pass of every line and frame runs it inlined
# into track_lines, the rare passes (each strain the companding tries; the line again when
# none helped) through _line_pass_called. Numba compiles it once and LLVM inlines it
# (forceinline, the ``alwaysinline`` attribute): no call per line, and the speed of a loop
# written in track_lines (benchmarks/tracking.py --against the kernel before, in memory:
# guided 10.3x / full 7.5x numpy against 10.2x / 7.5x, load 2-3; the estimates are the
# same bit for bit). Called without inlining it ran at 0.6-0.8x (the workspace's arrays
# come in as arguments that LLVM cannot prove apart).
#
# Measured with Numba's compile events (inclusive time per function), the cold compile of
# track_lines went to: the loop inlined at Numba's IR level into both track_lines and the
# old _line_pass (the IR copied, typed and lowered twice; the copy alone, copy.deepcopy of
# every block with the whole scope, quadratic in the function's size, was a third of the
# time under cProfile); _companded_pass compiled twice, the second time for an argument
# typed Literal[int](0) (n_left started as a literal 0: about 8 s); np.median in
# _line_strain (1.3 s, now an insertion sort). Every kernel now has one signature. Cold
# compile (an empty NUMBA_CACHE_DIR, alternating in the same minutes, load 3.5-4.2):
# 35.6 and 47.3 s before, 20.3 and 18.6 s after.
@nb.njit(cache=True, fastmath=FASTMATH, error_model="numpy", forceinline=True)
def _line_pass(cfg, ws, pline, line, table, total_row, prior_row, base, eps, nx16, nx32):
    """Every window of a line tracked into ``line`` (the post frame stretched by ``eps``,
    or as it is for 0): the first pass's loop, its full search centred on the previous
    estimate in the stretched coordinates; then the flags. Returns how many are flagged.

    The next frame's line (``nx16`` if it has samples, else ``nx32``; both empty: none)
    is brought into the cache while this one is tracked, a share of it per window."""
    w = cfg.window
    n = line.size
    n_win = base.size
    use16 = nx16.size > 0
    pf = use16 or nx32.size > 0
    pf_share = (n + n_win - 1) // n_win              # samples prefetched per window
    pf_stride = 32 if use16 else 16                  # samples per 64-byte cache line
    ws.flags[:] = 0
    ws.pend[:] = False
    above_ok = False
    above = 0.0
    for j in range(n_win):
        if pf:
            for q in range(j * pf_share, min((j + 1) * pf_share, n), pf_stride):
                if use16:
                    _prefetch(nx16, q)
                else:
                    _prefetch(nx32, q)
        if cfg.accumulate:
            pos = base[j] + int(round(total_row[j]))
            s = min(max(pos, 0), n - w)
            if s != pos:
                ws.flags[j] = FLAG_EDGE
        else:
            s = base[j]
        ws.starts[j] = s
        zc = s + 0.5 * (w - 1)
        c_prior = (prior_row[j] - eps * zc) / (1.0 + eps)
        above, above_ok = _track_window(cfg, ws, pline, line, table, s, c_prior, above,
                                        above_ok, j)
    _finish_sinc(ws, table)
    _flag_outliers(cfg, ws, prior_row)
    n_bad = 0
    for j in range(base.size):
        n_bad += ws.bad[j]
    return n_bad


@nb.njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _line_pass_called(cfg, ws, pline, line, table, total_row, prior_row, base, eps):
    """:func:`_line_pass` without the prefetch, called: the rare path's passes (each
    strain the companding tries, and the line again when none helped) share this one
    inlined copy of the window loop instead of one each (4 more copies of it for LLVM to
    optimise, about 4 s of the cold compilation); a call per line costs nothing measurable,
    and _companded_pass receives the workspace as an argument either way."""
    no16 = np.empty(0, np.int16)
    no32 = np.empty(0, np.float32)
    return _line_pass(cfg, ws, pline, line, table, total_row, prior_row, base, eps, no16,
                      no32)


@nb.njit(cache=True, fastmath=FASTMATH)
def _companded_pass(cfg, ws, pline, line, table, total_row, prior_row, base, n_left,
                    strained):
    """A line and frame under large strain (more than COMPAND_TRIGGER of its windows still
    flagged): at a few per cent strain a window's echoes stretch by several samples across
    it and the correlation at the true lag collapses. The post-frame line is stretched by
    each strain of the grid (:func:`_compand`) and the line tracked again
    (:func:`_line_pass`); the strain that flags fewest windows is kept if it flags at most
    COMPAND_GAIN x ``n_left``, what the unstretched line leaves flagged (at most ``n_left``
    where the line's estimates show the strain, ``strained``), and its estimates re-searched over the lines around
    (their post frames stretched the same) and converted to increments in the unstretched
    line: a window centred at ``zc`` found ``d`` further in the stretched line moved
    ``d + eps (zc + d)``. Returns whether it was kept (ws then holds its estimates and
    flags; otherwise ws is left for the caller to redo)."""
    best_eps = 0.0
    best = n_left + 1 if strained else int(COMPAND_GAIN * n_left) + 1
    # coarse strains first; the grid's steps about the best of them only where it helps
    # (a region of noise, which no stretch repairs, then costs four passes, not the grid)
    coarse_eps = 0.0
    coarse = n_left + 1
    for mag in COMPAND_COARSE:
        for sign in (-1.0, 1.0):
            eps = sign * mag
            _compand(line, eps, ws.cline, table)
            n_bad = _line_pass_called(cfg, ws, pline, ws.cline, table, total_row,
                                      prior_row, base, eps)
            if n_bad < coarse:
                coarse, coarse_eps = n_bad, eps
    if coarse_eps == 0.0 or (not strained and coarse > COMPAND_COARSE_GAIN * n_left):
        return False
    if coarse < best:
        best, best_eps = coarse, coarse_eps
    for q in range(-COMPAND_REFINE, COMPAND_REFINE + 1):
        eps = round((coarse_eps + q * COMPAND_STEP) / COMPAND_STEP) * COMPAND_STEP
        if q == 0 or eps == 0.0 or abs(eps) > COMPAND_MAX + 1e-12:
            continue
        _compand(line, eps, ws.cline, table)
        n_bad = _line_pass_called(cfg, ws, pline, ws.cline, table, total_row, prior_row,
                                  base, eps)
        if n_bad < best:
            best, best_eps = n_bad, eps
    if best_eps == 0.0:
        return False
    _compand(line, best_eps, ws.cline, table)
    _line_pass_called(cfg, ws, pline, ws.cline, table, total_row, prior_row, base, best_eps)
    for r in range(2 * RESEARCH_LINES + 1):
        if ws.nvalid[r]:
            for i in range(line.size):
                ws.cline[i] = ws.npost[r, i]
            _compand(ws.cline, best_eps, ws.npost[r], table)
    _research(cfg, ws, table)
    w = cfg.window
    for j in range(base.size):
        zc = ws.starts[j] + 0.5 * (w - 1)
        ws.shift[j] = ws.shift[j] + best_eps * (zc + ws.shift[j])
    return True


@nb.njit(cache=True, fastmath=FASTMATH, inline="always")
def _store(cfg, ws, total, prior, disp_out, rho_out, outlier_out, replaced_out, counts,
           k, li):
    """The line's estimates into the state and the outputs of frame ``k``; the counts
    (in registers, added once per line and frame)."""
    n_rec = n_exp = n_edge = n_zero = n_bad = 0
    n_win = ws.shift.size
    for j in range(n_win):
        if cfg.accumulate:
            total[li, j] += ws.shift[j]
        else:
            total[li, j] = ws.shift[j]
        prior[li, j] = ws.shift[j]
        disp_out[k, li, j] = np.float32(total[li, j] * cfg.axial_step_m)
        rho_out[k, li, j] = np.float32(ws.rho[j])
        outlier_out[k, li, j] = ws.bad[j]
        replaced_out[k, li, j] = cfg.replace and ws.bad[j]
        f = ws.flags[j]
        n_rec += (f & FLAG_RECOVERED) != 0
        n_exp += (f & FLAG_EXPANDED) != 0
        n_edge += (f & FLAG_EDGE) != 0
        n_zero += (f & FLAG_ZERO_VARIANCE) != 0
        n_bad += ws.bad[j]
    counts[li, 0] += n_win
    counts[li, 1] += n_rec
    counts[li, 2] += n_exp
    counts[li, 3] += n_edge
    counts[li, 4] += n_zero
    counts[li, 5] += n_bad


# error_model "numpy": a float division by zero gives inf or nan instead of raising
# (no test per division, as in Numba's parallel loop bodies, where this kernel ran
# before); every division here is guarded or by a non-zero count.
@nb.njit(cache=True, nogil=True, fastmath=FASTMATH, error_model="numpy")
def track_lines(cfg, prev, block, block16, ref, base, total, prior, table, disp_out,
                rho_out, outlier_out, replaced_out, counts, wait, next_line):
    """Track lines through a block of frames, taking the next untracked line from the
    shared counter ``next_line`` (int64[1], atomically incremented) until none is left;
    run by each of the threads of :func:`track_block`.

    cfg : TrackSettings.
    prev : (lines, samples) float32, the frame before the block's first.
    block, block16 : (frames, lines, samples) float32 and int16: the block, in whichever
        of the two has frames (the other is empty; int16 samples are converted line by
        line here, so the block is never converted whole). Tracked in order: frame k from
        frame k - 1 (``prev`` for k = 0) when ``cfg.accumulate``, else from ``ref``
        (frame 0).
    ref : (lines, samples) float32, frame 0.
    base : (windows,) int64 window starts in frame 0.
    total : (lines, windows) float64, displacement from frame 0 in samples (updated).
    prior : (lines, windows) float64, the last estimate of each window, on which the full
        search is centred (updated): the frame-to-frame increment when accumulating
        (windows then start at base + rint(total) in the previous frame), else the total.
    table : the sinc table (:func:`sinc_table`).
    Outputs (frames, lines, windows): disp_out (total x axial step, float32 metres),
    rho_out (peak NCC), outlier_out, replaced_out (bool); counts (lines, 6) int64
    accumulates COUNTS; wait (lines,) int64, frames before each line's next companding
    try (updated).
    """
    # every array borrowed (the caller holds them): views without reference counting
    prev, block, block16, ref = (_borrowed(prev), _borrowed(block), _borrowed(block16),
                                 _borrowed(ref))
    base, total, prior, table = _borrowed(base), _borrowed(total), _borrowed(prior), \
        _borrowed(table)
    disp_out, rho_out = _borrowed(disp_out), _borrowed(rho_out)
    outlier_out, replaced_out = _borrowed(outlier_out), _borrowed(replaced_out)
    counts, next_line, wait = _borrowed(counts), _borrowed(next_line), _borrowed(wait)
    use16 = block16.shape[0] > 0
    n_frames = block16.shape[0] if use16 else block.shape[0]
    n_lines, n = prev.shape
    n_win = base.size
    scratch = _workspace(cfg, n, n_win, table.shape[1])
    ws = _borrowed_workspace(scratch)
    no16 = np.empty(0, np.int16)
    no32 = np.empty(0, np.float32)
    # the line's pre and post frames, in float32 (swapped from frame to frame)
    pline, line = ws.pline, ws.line
    while True:
        li = _fetch_add(next_line, 1)
        if li >= n_lines:
            break
        src = prev[li] if cfg.accumulate else ref[li]
        for i in range(n):
            pline[i] = src[i]
        for k in range(n_frames):
            if k > 0 and cfg.accumulate:
                pline, line = line, pline
            _load_line(block, block16, k, li, line)
            # the line of the next frame is brought into the cache while this one is
            # tracked, a share of it per window (its copy above then finds it there)
            last = k + 1 == n_frames
            nx16 = block16[k + 1, li] if use16 and not last else no16
            nx32 = block[k + 1, li] if not use16 and not last else no32
            if _line_pass(cfg, ws, pline, line, table, total[li], prior[li], base, 0.0,
                          nx16, nx32):
                _load_neighbours(cfg, ws, prev, block, block16, ref, k, li)
                still = _research(cfg, ws, table)
                # int64 from the start: a literal 0 here had Numba compile the whole of
                # _companded_pass a second time, for an argument typed Literal[int](0)
                n_left = np.int64(0)
                for j in range(n_win):
                    n_left += ws.bad[j]
                strained = abs(_line_strain(ws)) >= COMPAND_STRAIN
                if (strained or n_left > COMPAND_TRIGGER * n_win) and wait[li] > 0:
                    wait[li] -= 1
                elif strained or n_left > COMPAND_TRIGGER * n_win:
                    if _companded_pass(cfg, ws, pline, line, table, total[li], prior[li],
                                       base, n_left, strained):
                        still = False
                        for j in range(n_win):
                            still = still or ws.bad[j]
                    else:
                        # the unstretched line's estimates again (the strains tried
                        # overwrote them); no stretch helped: the line's next
                        # COMPAND_WAIT frames are not tried (a region of noise, which
                        # no stretch repairs, would cost every frame the whole grid)
                        # (the lines around are still as loaded: only a kept
                        # stretch changes them)
                        wait[li] = COMPAND_WAIT
                        _line_pass_called(cfg, ws, pline, line, table, total[li],
                                          prior[li], base, 0.0)
                        still = _research(cfg, ws, table)
                if still and cfg.replace:
                    _replace(ws.shift, ws.bad, prior[li])
            _store(cfg, ws, total, prior, disp_out, rho_out, outlier_out, replaced_out,
                   counts, k, li)
    _keep_alive(scratch)


_POOL_LOCK = threading.Lock()
_POOL: list = []        # [(threads, ThreadPoolExecutor)], grown on demand


def _pool(n_workers: int) -> concurrent.futures.ThreadPoolExecutor:
    """A thread pool of at least ``n_workers`` threads (kept for later calls)."""
    with _POOL_LOCK:
        if not _POOL or _POOL[0][0] < n_workers:
            if _POOL:
                _POOL.pop()[1].shutdown(wait=False)
            _POOL.append((n_workers, concurrent.futures.ThreadPoolExecutor(
                n_workers, thread_name_prefix="vibroelasto-track")))
        return _POOL[0][1]


def track_block(settings: TrackSettings, n_threads: int, *, prev, block, block16, ref,
                base, total, prior, table, disp_out, rho_out, outlier_out, replaced_out,
                counts, wait) -> None:
    """Track every window of every line through a block of frames (the arguments of
    :func:`track_lines`) on ``n_threads`` threads (at most one per line).

    Lines are independent: each thread takes the next untracked line from a shared
    counter and tracks it through the block (one start and join per block, not per
    frame), so a thread slowed by other work (the reader thread, another process) takes
    fewer lines. The kernel runs without the GIL; the calling thread is one of the
    threads.
    """
    n_workers = max(1, min(n_threads, prev.shape[0]))
    arrays = dict(prev=prev, block=block, block16=block16, ref=ref, base=base, total=total,
                  prior=prior, table=table, disp_out=disp_out, rho_out=rho_out,
                  outlier_out=outlier_out, replaced_out=replaced_out, counts=counts,
                  wait=wait, next_line=np.zeros(1, np.int64))
    others = []
    if n_workers > 1:
        pool = _pool(n_workers - 1)
        others = [pool.submit(track_lines, settings, **arrays) for _ in range(n_workers - 1)]
    try:
        track_lines(settings, **arrays)
    finally:
        for f in others:
            f.result()


def warm_up() -> None:
    """Call the kernel once on tiny arrays (compiles, or loads the on-disk cache)."""
    pre = np.zeros((1, 32), np.float32)
    pre[0, ::3] = 1.0
    cfg = TrackSettings(window=8, half=2, max_half=4, guided_half=1, recovery_rho=0.5,
                        min_rho=0.5, jump=1.0, axial_step_m=1.0, estimator=SINC,
                        accumulate=True, replace=False)
    f32 = np.empty((1, 1, 1), np.float32)
    b = np.empty((1, 1, 1), np.bool_)
    track_block(cfg, 1, prev=pre, block=pre[None], block16=np.empty((0, 1, 32), np.int16),
                ref=pre, base=np.zeros(1, np.int64), total=np.zeros((1, 1)),
                prior=np.zeros((1, 1)), table=sinc_table(), disp_out=f32,
                rho_out=f32.copy(), outlier_out=b, replaced_out=b.copy(),
                counts=np.zeros((1, len(COUNTS)), np.int64), wait=np.zeros(1, np.int64))
