"""Right-half-plane roots of quasi-polynomials ``D0(s) + exp(-tau s) D1(s)`` and their rightmost roots.

Counting uses the argument principle along the line ``Re s = shift``: with ``z = s - shift``,
``Q(z) = D0(z + shift) + exp(-tau shift) exp(-tau z) D1(z + shift)``; for a retarded
(``deg D1 < deg D0``) or a stable neutral (equal degrees, ``|lead D1 / lead D0| exp(-tau shift) <
1``) quasi-polynomial with real coefficients and no root on the line, the phase change of
``Q(j w)`` over ``w`` in ``[0, inf)`` is ``pi (n/2 - Z)``, ``n = deg D0``, ``Z`` the number of roots
right of the line. The phase is unwrapped on a grid dense enough for the delay and for every
polynomial root near the line; beyond the last frequency where ``|D1/D0|`` can reach 0.9 the
remaining phase is that of D0, known from its roots. Known roots (the tuned pair ``+-jw`` of an
absorber) are divided out first, so that the contour may pass close to them.
"""
from __future__ import annotations

import math

import numpy as np


def _shift_poly(c: np.ndarray, shift: float) -> np.ndarray:
    """Coefficients of c(z + shift)."""
    if shift == 0:
        return np.asarray(c, dtype=float)
    return np.poly1d(c)(np.poly1d([1.0, shift])).coeffs.astype(float)


def _grid(r_all: np.ndarray, w_end: float, tau: float) -> np.ndarray:
    base_h = w_end / 600
    if tau > 0:
        base_h = min(base_h, 0.3 / tau)
    parts = [np.linspace(0.0, w_end, int(math.ceil(w_end / base_h)) + 1)]
    for r in r_all:
        wi, sig = abs(r.imag), abs(r.real)
        if wi > w_end:
            continue
        width = max(sig, 1e-9 * max(1.0, wi))
        if width * 40 < base_h * 4:  # a root near the line: resolve its phase swing
            parts.append(wi + width * np.linspace(-40, 40, 161))
    w = np.unique(np.concatenate(parts))
    return w[(w >= 0) & (w <= w_end)]


def count_rhp_roots(d0, d1, tau: float = 0.0, *, shift: float = 0.0, known_roots=()) -> float:
    """Number of roots of ``D0(s) + exp(-tau s) D1(s)`` with ``Re s > shift``.

    ``known_roots`` (each with ``Re < shift``, conjugates included) are divided out before the
    phase is measured and are not counted. Returns ``inf`` for a neutral quasi-polynomial with
    ``|lead D1| exp(-tau shift) >= |lead D0|`` (infinitely many roots right of the line).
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
    # Last frequency where |D1/D0| may reach rho_lim: scan a wide log grid.
    wl = np.geomspace(1e-3, 1e8, 3000)
    rho = np.abs(np.polyval(d1s, 1j * wl) / np.polyval(d0s, 1j * wl))
    big = np.flatnonzero(rho >= rho_lim)
    w_end = wl[min(big[-1] + 1, wl.size - 1)] * 1.2 if big.size else 1.0
    rmax = max([abs(r.imag) for r in np.concatenate([r0, known])] + [0.0])
    w_end = max(w_end, 1.2 * rmax + 1.0)
    w = _grid(np.concatenate([r0, r1, known, np.roots(np.polyadd(d0s, d1s))]), w_end, tau)
    def ratio(wv):  # Q / known factor on the line
        jv = 1j * wv
        qv = np.polyval(d0s, jv) + np.exp(-tau * jv) * np.polyval(d1s, jv)
        return qv / np.prod(jv[:, None] - known[None, :], axis=1) if known.size else qv

    vals = ratio(w)
    # Adaptive refinement: a root close to the line swings the phase by nearly pi between two
    # samples, which unwrapping cannot tell from -pi; subdivide every step that turns > 0.5 rad.
    for _ in range(8):
        dphi = np.angle(vals[1:] / vals[:-1])
        bad = np.flatnonzero(np.abs(dphi) > 0.5)
        if bad.size == 0:
            break
        new = (w[bad, None] + (w[bad + 1] - w[bad])[:, None] * np.linspace(0, 1, 18)[None, 1:-1]).ravel()
        w = np.concatenate([w, new])
        order = np.argsort(w, kind="stable")
        w = w[order]
        vals = np.concatenate([vals, ratio(new)])[order]
    phase = np.unwrap(np.angle(vals))
    measured = phase[-1] - phase[0]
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
