"""Right-half-plane roots of quasi-polynomials ``D0(s) + exp(-tau s) D1(s)`` and their rightmost roots.

Counting uses the argument principle along the line ``Re s = shift``: with ``z = s - shift``,
``Q(z) = D0(z + shift) + exp(-tau shift) exp(-tau z) D1(z + shift)``; for a retarded
(``deg D1 < deg D0``) or a stable neutral (equal degrees, ``|lead D1 / lead D0| exp(-tau shift) <
1``) quasi-polynomial with real coefficients and no root on the line, the phase change of
``Q(j w)`` over ``w`` in ``[0, inf)`` is ``pi (n/2 - Z)``, ``n = deg D0``, ``Z`` the number of roots
right of the line. The phase is unwrapped on a grid dense enough for the delay only where
``|z| = |exp(-tau s) D1 / D0|`` is near 1; where it is smaller the phase is D0's plus the
principal argument of ``1 + z``, where larger ``-w tau`` plus D1's plus that of ``1 + 1/z``
(each sampled at its polynomial's roots); beyond the last frequency where ``|D1/D0|`` can
reach 0.9 the remaining phase is that of D0, known from its roots. Known roots (the tuned pair ``+-jw`` of an
absorber) are divided out first, so that the contour may pass close to them.
"""
from __future__ import annotations

import math

import numpy as np

from vibroelasto.errors import ConfigError

#: Most samples of the imaginary axis a root count may take (memory: a few arrays of
#: complex values of this length).
MAX_GRID_POINTS = 5_000_000


def _shift_poly(c: np.ndarray, shift: float) -> np.ndarray:
    """Coefficients of c(z + shift), by Horner's scheme on polynomials:
    ``((c0 (z + h) + c1) (z + h) + c2) ...``."""
    c = np.asarray(c, dtype=float)
    if shift == 0:
        return c
    out = c[:1].copy()
    for ck in c[1:]:
        out = np.convolve(out, [1.0, shift])
        out[-1] += ck
    return out


def _grid(r_all: np.ndarray, w_end: float, tau: float, w_start: float = 0.0) -> np.ndarray:
    """Samples of [w_start, w_end]: at least 600, at most 0.3 / tau apart (the delay's phase
    turns 0.3 rad between two), and 161 about every root near the line."""
    span = w_end - w_start
    base_h = span / 600
    if tau > 0:
        base_h = min(base_h, 0.3 / tau)
    n = int(math.ceil(span / base_h)) + 1 if span > 0 else 1
    if n > MAX_GRID_POINTS:
        raise ConfigError(
            f"the root count needs {n} samples of the imaginary axis over {w_start:.4g}-"
            f"{w_end:.4g} rad/s, where the delayed term is as large as the rest (|z| near 1, "
            f"a delay of {tau:.4g} s): more than the {MAX_GRID_POINTS} it is allowed; such a "
            "system is at the edge of neutral stability: a lower filter corner or another "
            "tuning")
    parts = [np.linspace(w_start, w_end, n)]
    for r in r_all:
        wi, sig = abs(r.imag), abs(r.real)
        if wi > w_end or wi < w_start:
            continue
        width = max(sig, 1e-9 * max(1.0, wi))
        if width * 40 < base_h * 4:  # a root near the line: resolve its phase swing
            parts.append(wi + width * np.linspace(-40, 40, 161))
    w = np.unique(np.concatenate(parts))
    return w[(w >= w_start) & (w <= w_end)]


def _phase_change(fn, w: np.ndarray) -> float:
    """The continuous phase change of ``fn`` over the sorted samples ``w``: a root close to
    the line swings the phase by nearly pi between two samples, which unwrapping cannot tell
    from -pi, so every step that turns more than 0.5 rad is subdivided (up to 8 times)."""
    vals = fn(w)
    for _ in range(8):
        dphi = np.angle(vals[1:] / vals[:-1])
        bad = np.flatnonzero(np.abs(dphi) > 0.5)
        if bad.size == 0:
            break
        new = (w[bad, None] + (w[bad + 1] - w[bad])[:, None]
               * np.linspace(0, 1, 18)[None, 1:-1]).ravel()
        w = np.concatenate([w, new])
        order = np.argsort(w, kind="stable")
        w = w[order]
        vals = np.concatenate([vals, fn(new)])[order]
    phase = np.unwrap(np.angle(vals))
    return float(phase[-1] - phase[0])


def count_rhp_roots(d0, d1, tau: float = 0.0, *, shift: float = 0.0, known_roots=()) -> float:
    """Number of roots of ``D0(s) + exp(-tau s) D1(s)`` with ``Re s > shift``.

    ``known_roots`` (each with ``Re < shift``, conjugates included) are divided out before the
    phase is measured and are not counted. Returns ``inf`` for a neutral quasi-polynomial with
    ``|lead D1| exp(-tau shift) >= |lead D0|`` (infinitely many roots right of the line), and
    where ``|D1 / D0| > 1`` over a band of the axis above D0's resonances and wider
    than two root spacings ``2 pi / tau`` whose edge would need more than MAX_GRID_POINTS
    samples (roots right of the line along the band, one per ``2 pi / tau``: unstable, too
    many to count).
    """
    d0 = np.trim_zeros(np.asarray(d0, dtype=float), "f")
    d1 = np.trim_zeros(np.asarray(d1, dtype=float), "f")
    if d1.size == 0:
        d1 = np.array([0.0])
    d0s = _shift_poly(d0, shift)
    d1s = _shift_poly(d1, shift) * math.exp(-tau * shift)
    n, m = d0s.size - 1, d1s.size - 1
    if m > n:
        return math.inf  # advanced type
    rho_inf = abs(d1s[0] / d0s[0]) if m == n else 0.0
    if rho_inf >= 1:
        return math.inf
    known = np.asarray(known_roots, dtype=complex) - shift
    r0 = np.roots(d0s)
    r1 = np.roots(d1s) if m > 0 else np.zeros(0, complex)
    rho_lim = 0.9 if m < n else 0.5 * (1 + rho_inf)
    # Where the delayed term z = exp(-tau s) D1 / D0 is near 1 in size, the phase of
    # Q = D0 (1 + z) turns with the delay and is sampled at 0.3 / tau. Elsewhere it needs
    # no such sampling: where |z| < rho_lim, arg(1 + z) is its principal value (1 + z
    # never winds round 0), so only D0's phase is sampled (at its roots); where
    # |z| > 1 / rho_lim, Q = exp(-tau s) D1 (1 + 1 / z): the delay's phase is -w tau exactly,
    # D1's is sampled at its roots and arg(1 + 1 / z) is principal. (A low-pass at kilohertz
    # keeps |z| large far up the axis: sampled at 0.3 / tau all the way, the grid had 90
    # million points.)
    rho_hi = 1.0 / rho_lim
    rmax = max([abs(r.imag) for r in np.concatenate([r0, known])] + [0.0])
    wl = np.geomspace(1e-3, 1e8, 3000)
    rho = np.abs(np.polyval(d1s, 1j * wl) / np.polyval(d0s, 1j * wl))
    big = np.flatnonzero(rho >= rho_lim)
    w_last = wl[min(big[-1] + 1, wl.size - 1)] * 1.2 if big.size else 1.0
    w_end = max(w_last, 1.2 * rmax + 1.0)
    roots_all = np.concatenate([r0, r1, known, np.roots(np.polyadd(d0s, d1s))])

    def known_factor(jv):
        return np.prod(jv[:, None] - known[None, :], axis=1) if known.size else 1.0

    def z_of(wv):
        jv = 1j * np.asarray(wv, float)
        return np.exp(-tau * jv) * np.polyval(d1s, jv) / np.polyval(d0s, jv)

    def ratio(wv):  # Q / known factor on the line
        jv = 1j * wv
        qv = np.polyval(d0s, jv) + np.exp(-tau * jv) * np.polyval(d1s, jv)
        return qv / known_factor(jv)

    def d0_ratio(wv):
        return np.polyval(d0s, 1j * wv) / known_factor(1j * wv)

    def d1_ratio(wv):
        return np.polyval(d1s, 1j * wv) / known_factor(1j * wv)

    # regions of the axis, from the log grid's |z|: 0 low, 1 near 1, 2 high; a region near 1
    # takes a log-grid point either side, and [0, 1e-3] is sampled densely with the first
    kind = np.where(rho < rho_lim, 0, np.where(rho > rho_hi, 2, 1))
    near = kind == 1
    near[:-1] |= kind[1:] == 1
    near[1:] |= kind[:-1] == 1
    kind = np.where(near, 1, kind)
    kind[0] = 1
    edges = np.flatnonzero(np.diff(kind)) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [kind.size]])
    regions = []
    for i0, i1 in zip(starts, stops):
        a = 0.0 if i0 == 0 else float(wl[i0 - 1])
        b = float(wl[i1 - 1]) if i1 < kind.size else w_end
        if b <= a or a >= w_end:
            continue
        regions.append((kind[i0], a, min(b, w_end) if i1 < kind.size else w_end))
    if any(k == 2 and (b - max(a, 1.2 * rmax)) * tau >= 4 * np.pi for k, a, b in regions):
        # |z| > 1 over a band above every resonance of D0 (where D1 / D0 varies slowly)
        # and wider than two root spacings 2 pi / tau: roots near
        # Re s = ln|z| / tau > 0 along it, one per 2 pi / tau: unstable, and too many to
        # count (their number is the band's width over 2 pi / tau; counting them one by one
        # sampled the edge of the band at 0.3 / tau: millions of samples, seconds and
        # gigabytes per count, for a tuning far below the range)
        return math.inf
    measured = 0.0
    for k, a, b in regions:
        if k == 1:
            measured += _phase_change(ratio, _grid(roots_all, b, tau, a))
        elif k == 0:
            za, zb = z_of([a, b])
            measured += (_phase_change(d0_ratio, _grid(roots_all, b, 0.0, a))
                         + float(np.angle(1 + zb) - np.angle(1 + za)))
        else:
            za, zb = z_of([a, b])
            measured += (_phase_change(d1_ratio, _grid(roots_all, b, 0.0, a)) - tau * (b - a)
                         + float(np.angle(1 + 1 / zb) - np.angle(1 + 1 / za)))
    jwe = 1j * w_end
    tail_d0 = np.sum(np.pi / 2 - np.angle(jwe - r0))
    tail_k = np.sum(np.pi / 2 - np.angle(jwe - known)) if known.size else 0.0
    r_end = 1 + np.exp(-tau * jwe) * np.polyval(d1s, jwe) / np.polyval(d0s, jwe)
    # Whole-axis phase of the known factor, each root left of the line: pi/2 + atan2(Im, |Re|).
    k_total = np.sum(np.pi / 2 + np.arctan2(known.imag, np.abs(known.real))) if known.size else 0.0
    total = measured + tail_d0 - tail_k - np.angle(r_end) + k_total
    z = n / 2 - total / np.pi
    return float(round(z))


def quasi_roots(d0, d1, tau: float, *, re_min: float, im_max: float, n_im: int = 120,
                n_re: int = 12, tol: float = 1e-10) -> np.ndarray:
    """Roots of ``D0 + exp(-tau s) D1`` with ``Re s > re_min`` and ``0 <= Im s <= im_max``, by
    Newton's method from a grid of starting points (and from the roots of D0); duplicates merged.

    A root may be missed; callers confirm with :func:`count_rhp_roots`.
    """
    d0 = np.asarray(d0, float)
    d1 = np.asarray(d1, float)
    dd0, dd1 = np.polyder(d0), np.polyder(d1) if d1.size > 1 else np.array([0.0])
    re = np.linspace(re_min, max(5.0, -0.1 * re_min), n_re)
    im = np.linspace(0.0, im_max, n_im)
    starts = (re[:, None] + 1j * im[None, :]).ravel()
    starts = np.concatenate([starts, np.roots(d0), np.roots(np.polyadd(d0, d1))])
    s = starts.astype(complex)
    with np.errstate(all="ignore"):  # diverging starts become NaN and are dropped
        s = _newton(d0, d1, dd0, dd1, tau, s, re_min)
        e = np.exp(-tau * s)
        f = np.abs(np.polyval(d0, s) + e * np.polyval(d1, s))
        scale = (np.abs(np.polyval(np.abs(d0), np.abs(s)))
                 + np.abs(e) * np.abs(np.polyval(np.abs(d1), np.abs(s))))
        ok = np.isfinite(s) & (f <= tol * np.maximum(scale, 1e-300)) & (s.real > re_min)
    s = s[ok]
    s = np.where(s.imag < 0, s.conj(), s)
    s = s[s.imag <= im_max * 1.05]
    out = []
    for r in s[np.argsort(-s.real)]:
        if all(abs(r - o) > 1e-6 * max(1.0, abs(r)) for o in out):
            out.append(r)
    return np.array(out, dtype=complex)


def _newton(d0, d1, dd0, dd1, tau, s, re_min):
    for _ in range(80):
        e = np.exp(-tau * s)
        f = np.polyval(d0, s) + e * np.polyval(d1, s)
        fp = np.polyval(dd0, s) + e * (np.polyval(dd1, s) - tau * np.polyval(d1, s))
        step = f / np.where(fp == 0, 1.0, fp)
        step = np.where(np.abs(step) > 50, 50 * step / np.abs(step), step)
        s = s - step
        s = np.where(np.isfinite(s), s, np.nan)
        s = np.where(s.real < 2 * re_min - 100, np.nan, s)
    return s
