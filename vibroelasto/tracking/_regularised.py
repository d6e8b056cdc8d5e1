"""The regularised estimator for lines under large strain: dynamic programming along the
line over (displacement, local stretch), as a second pass of the NCC tracker.

The NCC search (``_kernels``) estimates each window alone, its prior the window above and
the previous frame; under a few per cent of strain a window's echoes stretch by several
samples across it, its correlation at the true lag collapses, and the search locks on a
side lobe one RF period away and follows it down the line. The kernel's companding
stretches the whole line by one strain, which repairs a uniform compression but not a
line whose strain changes along it (a stiff inclusion: 5 % around it, 1.25 % inside).

Here every window ``j`` of a line scores every integer displacement ``D`` of a band by
its best zero-mean NCC over local stretches (the post-frame window resampled at
``zc + D + (i - (W - 1) / 2) (1 + e)``, ``e`` in ``STRAINS``, from the post line upsampled
``UPSAMPLE`` times by its spectrum and interpolated linearly), and the path through the
windows minimising ``sum_j (1 - rho_j(D_j)) + LAMBDA sum_j (D_j - D_{j-1})^2`` with
``|D_j - D_{j-1}| <= ceil(MAX_STRAIN x window step) + 1`` is found by dynamic programming
(as AM2D's along depth, Rivaz et al., IEEE TMI 2011; there on every sample, here on the
tracker's windows). The band of window ``j`` is the band of the window above widened by
the largest step, then pruned to the displacements whose path cost is within
``BEAM_MARGIN`` of the best (a beam: a side lobe costs more than that, so the band stays a
few lobes wide instead of growing down the line). At the path's displacement the
estimate climbs to the local maximum of the correlation at the chosen stretch and is
refined by a parabola through it and its neighbours.

Flags stay the tracker's: an estimate is flagged where its window has no variance, its
correlation at the chosen stretch is below ``min_correlation``, it sits on the edge of
the first window's band, its own line correlates better by more than ``RIVAL``
elsewhere within the full search's range (a window whose own samples moved otherwise
than its neighbours'), or it lies further than ``jump_m`` from the median of its two neighbours either
side, carried to it by its stretch (the kernel's continuity test): the path's smoothness never unflags a window.

Measured (``benchmarks/large_strain.py``, 64 lines x 2048 samples, 30 dB; see
docs/tracking.md for the table): against the kernel alone it brings the 5 % inclusion
pair from 12.8 % flagged and 2.4 % wrong unflagged windows to the figures there; the
uniform compressions, which companding already tracks, are unchanged. Chosen over a
global regularised cost (GLUE), whose continuous optimisation needs the integer path
first (which is what this gives), and over coarse-to-fine stretching alone (the kernel's
companding: one strain per line), which fails where the strain varies along the line.
It costs far more per line than the search (every displacement of the band x 9
stretches), so the tracker runs it only on the lines and frames that need it
(``TrackingParams.regularisation``).
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

#: Local axial strains each window is resampled by (both signs: compression and extension).
STRAINS = np.round(np.arange(-0.08, 0.0801, 0.02), 4)
#: The largest strain a path may follow between neighbouring windows.
MAX_STRAIN = 0.10
#: Upsampling of the post line before linear interpolation (8 samples per RF period at
#: 40 MHz and 5 MHz become 32: the interpolation's error is then below 0.5 %).
UPSAMPLE = 4
#: Weight of the squared step between neighbouring windows' displacements (samples^-2):
#: a step of one RF period (8 samples) costs 1.3, more than any correlation difference;
#: the 2-sample steps of 5 % strain over a 39-sample window step cost 0.08.
LAMBDA = 0.02
#: A window is flagged where its own line correlates better than its path's estimate by
#: more than this further than ``jump`` from it (the kernel's RIVAL).
RIVAL = 0.1
#: Displacements kept in a window's band: path cost within this of the best.
BEAM_MARGIN = 1.0
#: Line-frames the tracker hands to this estimator (``regularisation="auto"``): more than
#: this share of its windows flagged by the search.
TRIGGER_FLAGGED = 0.1
#: Its estimates are kept where they flag at most this share of what the search flagged
#: (the kernel's companding rule, COMPAND_GAIN).
KEEP_GAIN = 0.5


def upsampled(line: np.ndarray) -> np.ndarray:
    """``line`` at ``UPSAMPLE`` times its sampling rate (zero-padded spectrum), float32."""
    n = line.shape[-1]
    spec = np.fft.rfft(np.asarray(line, np.float64), axis=-1)
    return (np.fft.irfft(spec, n=n * UPSAMPLE, axis=-1) * UPSAMPLE).astype(np.float32)


@nb.njit(cache=True, fastmath=True)
def _rho(a, ea, fine, up, centre, e, w):
    """Zero-mean NCC of the zero-mean pre window ``a`` (energy ``ea``) with the post
    samples at ``centre + (i - (w - 1) / 2) (1 + e)`` (samples; ``fine`` upsampled ``up``
    times, linear interpolation); -1 where they leave the line."""
    nf = fine.size
    h = 0.5 * (w - 1)
    p0 = (centre - h * (1.0 + e)) * up
    dp = (1.0 + e) * up
    if p0 < 0.0 or p0 + dp * (w - 1) > nf - 2:
        return -1.0
    s1 = 0.0
    s2 = 0.0
    num = 0.0
    for i in range(w):
        p = p0 + dp * i
        k = int(p)
        t = p - k
        b = fine[k] + t * (fine[k + 1] - fine[k])
        s1 += b
        s2 += b * b
        num += a[i] * b
    eb = s2 - s1 * s1 / w
    if eb <= 1e-12 * s2 or s2 <= 0.0:
        return -1.0
    return num / math.sqrt(ea * eb)


@nb.njit(cache=True, fastmath=True)
def _rho_lines(pres, fines, s, w, up, centre, e, a2):
    """The NCC of the window summed over the lines of ``pres``/``fines`` (numerators and
    energies summed: one coefficient for the block, as the kernel's re-search); ``a2``
    scratch ``(lines, w)``."""
    num = 0.0
    ea = 0.0
    eb = 0.0
    h = 0.5 * (w - 1)
    nf = fines.shape[1]
    p0 = (centre - h * (1.0 + e)) * up
    dp = (1.0 + e) * up
    if p0 < 0.0 or p0 + dp * (w - 1) > nf - 2:
        return -1.0
    for q in range(pres.shape[0]):
        m = 0.0
        for i in range(w):
            m += pres[q, s + i]
        m /= w
        s1 = 0.0
        s2 = 0.0
        for i in range(w):
            av = pres[q, s + i] - m
            ea += av * av
            p = p0 + dp * i
            k = int(p)
            t = p - k
            b = fines[q, k] + t * (fines[q, k + 1] - fines[q, k])
            s1 += b
            s2 += b * b
            num += av * b
        eb += s2 - s1 * s1 / w
    if eb <= 0.0 or ea <= 0.0:
        return -1.0
    return num / math.sqrt(ea * eb)


@nb.njit(cache=True)
def _centred(pre, s, w, a):
    """The window ``pre[s:s + w]`` less its mean, into ``a``; returns its energy."""
    m = 0.0
    for i in range(w):
        m += pre[s + i]
    m /= w
    ea = 0.0
    for i in range(w):
        a[i] = pre[s + i] - m
        ea += a[i] * a[i]
    return ea


@nb.njit(cache=True)
def dp_line(pres, fines, centre_line, up, starts, w, lo0, hi0, strains, max_step, lam,
            margin, min_rho, jump, rival_half, shift, rho, bad):
    """One line: writes ``shift`` (samples, the displacement of each window), ``rho`` (its
    correlation) and ``bad`` (flagged). ``pre`` the pre-frame line (float32), ``fine`` the
    post line upsampled ``up`` times, ``starts`` the windows' starts in the pre line,
    ``[lo0, hi0]`` the first window's band (integer displacements)."""
    pre = pres[centre_line]
    fine = fines[centre_line]
    n_win = starts.size
    n_e = strains.size
    width_max = (hi0 - lo0 + 1) + 2 * max_step * n_win
    cost = np.full((n_win, width_max), np.inf)
    back = np.zeros((n_win, width_max), np.int64)
    best_e = np.zeros((n_win, width_max), np.int64)
    lo = np.zeros(n_win, np.int64)
    hi = np.zeros(n_win, np.int64)
    zero = np.zeros(n_win, np.bool_)
    a = np.empty(w, np.float64)
    for j in range(n_win):
        s = starts[j]
        ea = _centred(pre, s, w, a)
        zero[j] = ea <= 1e-12
        zc = s + 0.5 * (w - 1)
        if j == 0:
            lo[j], hi[j] = lo0, hi0
        else:
            lo[j], hi[j] = lo[j - 1] - max_step, hi[j - 1] + max_step
        for d in range(lo[j], hi[j] + 1):
            r_best = -1.0
            e_best = 0
            if not zero[j]:
                for q in range(n_e):
                    r = _rho_lines(pres, fines, s, w, up, zc + d, strains[q], a)
                    if r > r_best:
                        r_best, e_best = r, q
            data = 1.0 - r_best
            k = d - lo[j]
            best_e[j, k] = e_best
            if j == 0:
                cost[j, k] = data
                continue
            c_min = np.inf
            arg = 0
            for dd in range(max(d - max_step, lo[j - 1]), min(d + max_step, hi[j - 1]) + 1):
                kk = dd - lo[j - 1]
                c = cost[j - 1, kk] + lam * (d - dd) * (d - dd)
                if c < c_min:
                    c_min, arg = c, kk
            cost[j, k] = data + c_min
            back[j, k] = arg
        # the beam: keep the band's displacements whose path cost is near the best
        c_best = np.inf
        for k in range(hi[j] - lo[j] + 1):
            c_best = min(c_best, cost[j, k])
        k0 = 0
        while cost[j, k0] > c_best + margin:
            k0 += 1
        k1 = hi[j] - lo[j]
        while cost[j, k1] > c_best + margin:
            k1 -= 1
        if k0 > 0:
            for k in range(k1 - k0 + 1):
                cost[j, k] = cost[j, k + k0]
                back[j, k] = back[j, k + k0]
                best_e[j, k] = best_e[j, k + k0]
        hi[j] = lo[j] + k1
        lo[j] = lo[j] + k0
        for k in range(hi[j] - lo[j] + 1, width_max):
            cost[j, k] = np.inf
    # the path, from the best end back up the line
    k = 0
    last = n_win - 1
    for kk in range(hi[last] - lo[last] + 1):
        if cost[last, kk] < cost[last, k]:
            k = kk
    path = np.empty(n_win, np.int64)
    for j in range(last, -1, -1):
        path[j] = k
        if j > 0:
            k = back[j, k]
    edge = np.zeros(n_win, np.bool_)
    for j in range(n_win):
        k = path[j]
        d = lo[j] + k
        # the first window's band is the only one with fixed ends (the others widen)
        edge[j] = j == 0 and (d == lo0 or d == hi0)
        s = starts[j]
        ea = _centred(pre, s, w, a)
        if zero[j]:
            shift[j] = d
            rho[j] = 0.0
            bad[j] = True
            continue
        e = strains[best_e[j, k]]
        zc = s + 0.5 * (w - 1)
        # climb to the local maximum at this stretch (the path's integer may sit beside
        # it, pulled by the step cost), then a parabola through it and its neighbours
        r0 = _rho(a, ea, fine, up, zc + d, e, w)
        for _ in range(4):
            rp = _rho(a, ea, fine, up, zc + d + 1, e, w)
            rm = _rho(a, ea, fine, up, zc + d - 1, e, w)
            if rp > r0 and rp >= rm:
                d += 1
                r0 = rp
            elif rm > r0:
                d -= 1
                r0 = rm
            else:
                break
        rp = _rho(a, ea, fine, up, zc + d + 1, e, w)
        rm = _rho(a, ea, fine, up, zc + d - 1, e, w)
        den = rm - 2.0 * r0 + rp
        frac = 0.0
        peak = r0
        if den < 0.0:
            frac = min(max(0.5 * (rm - rp) / den, -0.5), 0.5)
            peak = r0 - 0.25 * (rm - rp) * frac
        shift[j] = d + frac
        rho[j] = min(peak, 1.0)
        bad[j] = rho[j] < min_rho or edge[j]
        # the highest lobe of the window's own line within the full search's range must
        # be the path's (the kernel's re-search rule): a window whose own samples moved
        # otherwise than its neighbours' stays flagged, however smooth the path
        for dd in range(d - rival_half, d + rival_half + 1):
            if bad[j]:
                break
            if abs(dd - shift[j]) <= jump:
                continue
            for q in range(n_e):
                if _rho(a, ea, fine, up, zc + dd, strains[q], w) > rho[j] + RIVAL:
                    bad[j] = True
                    break
    # the kernel's continuity test, the neighbours carried to the window by its own
    # stretch (under 5 % strain two windows apart differ by 4 samples, beyond ``jump``):
    # further than ``jump`` from the median of the up to two neighbours either side that
    # did not fail themselves, each plus e_j (z_j - z_q)
    hard = bad.copy()
    vals = np.empty(4, np.float64)
    for j in range(n_win):
        if hard[j]:
            continue
        e = strains[best_e[j, path[j]]]
        nv = 0
        for q in (j - 2, j - 1, j + 1, j + 2):
            if 0 <= q < n_win and not hard[q]:
                vals[nv] = shift[q] + e * (starts[j] - starts[q])
                nv += 1
        if nv > 0 and abs(shift[j] - np.median(vals[:nv])) > jump:
            bad[j] = True


def needs_regularising(outlier) -> np.ndarray:
    """Which lines of one frame the regularised estimator redoes: those whose
    ``outlier`` row (the search's flags, ``(n_lines, n_windows)``) has more than
    ``TRIGGER_FLAGGED`` of its windows flagged. (A strain trigger as well, 1.5 %, cost
    1.2 s per uniformly compressed pair of 64 lines that the search already tracks and
    changed nothing: the estimates are kept only where they flag fewer windows.)"""
    return np.asarray(outlier, bool).mean(axis=1) > TRIGGER_FLAGGED


def regularise_line(pre, post, starts, *, window: int, step: int, centre: float,
                    half: int, min_rho: float, jump: float, centre_line=None):
    """The regularised estimates of one line: ``(shift (samples), rho, bad)`` per window,
    ``centre`` the displacement the first window's band is centred on (``half`` either
    side)."""
    n_win = len(starts)
    shift = np.empty(n_win)
    rho = np.empty(n_win)
    bad = np.empty(n_win, np.bool_)
    max_step = int(math.ceil(MAX_STRAIN * step)) + 1
    c = int(round(centre))
    pre = np.atleast_2d(np.asarray(pre, np.float32))
    post = np.atleast_2d(post)
    dp_line(pre, upsampled(post), (len(pre) - 1) // 2 if centre_line is None else centre_line, UPSAMPLE,
            np.asarray(starts, np.int64), int(window), c - int(half), c + int(half),
            STRAINS, max_step, LAMBDA, BEAM_MARGIN, float(min_rho), float(jump), int(half),
            shift, rho, bad)
    return shift, rho, bad
