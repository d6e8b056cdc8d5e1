"""Stability of the tuned absorber and of the combined system; operational frequency ranges;
dominant extra roots (tuning speed); D-subdivision curves for the stability charts.

A tuning frequency is *operational* when, with the controller tuned to it (DR branch ``branch``
with a delay >= 0, or PI), the characteristic equation has no root with real part above
``ROOT_SHIFT`` (argument principle for the DR quasi-polynomial, eigenvalues for PI). For the
absorber alone the tuned pair ``+-j w`` is on the imaginary axis by construction and is not
counted. The range is found on a grid of tuning frequencies; each edge is refined by bisection.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from vibroelasto._util.limits import check_ceiling
from vibroelasto.errors import ConfigError

from .models import dr_characteristic, pi_characteristic, polynomials
from .params import SystemParams
from .roots import count_rhp_roots, quasi_roots
from .tuning import _pi_basis, dr_phase, tune_pi

#: Roots with real part below this (1/s) count as stable: a time constant over 1000 s is treated as
#: the marginal tuned pair, which the count must not confuse with a crossing.
ROOT_SHIFT = 1e-3


@dataclass(frozen=True)
class OperationalRange:
    controller: str
    absorber_only: bool
    min_hz: float | None            # lowest stable tuning frequency (None: no stable interval)
    max_hz: float | None
    stable_intervals_hz: tuple       # ((lo, hi), ...), each confirmed by a root count
    from_hz: float
    to_hz: float
    branch: int
    pi_method: str

    def contains(self, f_hz: float) -> bool:
        return any(lo <= f_hz <= hi for lo, hi in self.stable_intervals_hz)

    def as_dict(self) -> dict:
        return {"controller": self.controller, "absorber_only": self.absorber_only,
                "min_hz": self.min_hz, "max_hz": self.max_hz,
                "stable_intervals_hz": [list(iv) for iv in self.stable_intervals_hz],
                "scanned_hz": [self.from_hz, self.to_hz],
                **({"branch": self.branch} if self.controller == "dr" else
                   {"pi_method": self.pi_method})}


def _dr_gain_delay(polys, w, branch):
    jw = 1j * w
    q = np.polyval(polys.a, jw) / (polys.kf * jw * jw * np.polyval(polys.lp_num, jw)
                                   / np.polyval(polys.lp_den, jw))
    return np.abs(q), (dr_phase(polys, w) + 2 * np.pi * (branch - 1)) / w


def rhp_count(params: SystemParams, controller: str, frequency_hz: float, *,
              absorber_only: bool = False, branch: int = 1, pi_method: str = "exact",
              shift: float = ROOT_SHIFT) -> float:
    """Roots right of ``Re s = shift`` with the controller tuned to ``frequency_hz`` (inf:
    infinitely many; nan: the DR delay would be negative)."""
    polys = polynomials(params)
    w = 2 * np.pi * float(frequency_hz)
    if controller == "dr":
        gain, delay = (float(v[0]) for v in _dr_gain_delay(polys, np.array([w]), branch))
        if delay < 0:
            return math.nan
        d0, d1 = dr_characteristic(polys, gain, combined=not absorber_only)
        # The tuned pair sits on the axis, left of a positive shift: divide it out.
        known = (1j * w, -1j * w) if absorber_only and shift > 0 else ()
        return count_rhp_roots(d0, d1, delay, shift=shift, known_roots=known)
    if controller == "pi":
        t = tune_pi(params, float(frequency_hz), method=pi_method)
        # "approximate": the thesis's analysis, approximate filters in the tuning and in the model.
        roots = np.roots(pi_characteristic(polys, t.kp, t.ki, combined=not absorber_only,
                                           approximate=pi_method == "approximate"))
        if absorber_only:
            roots = _drop_pair(roots, w)
        return float(np.sum(roots.real > shift))
    raise ConfigError(f"{controller=} must be 'dr' or 'pi'")


def _drop_pair(roots, w):
    """Remove the two roots nearest +-jw (the tuned pair)."""
    keep = np.ones(roots.size, bool)
    for target in (1j * w, -1j * w):
        d = np.where(keep, np.abs(roots - target), np.inf)
        keep[int(np.argmin(d))] = False
    return roots[keep]


def _stable(params, controller, f, absorber_only, branch, pi_method):
    c = rhp_count(params, controller, f, absorber_only=absorber_only, branch=branch,
                  pi_method=pi_method)
    return c == 0


def check_scan(from_hz: float, to_hz: float, grid_hz: float) -> None:
    """Refuse a frequency scan that is not ``0 < from_hz < to_hz`` within the frequency
    ceiling, or whose grid is not > 0 or has more points than the points ceiling."""
    if not (math.isfinite(from_hz) and math.isfinite(to_hz) and 0 < from_hz < to_hz):
        raise ConfigError(f"the scan from_hz={from_hz} to to_hz={to_hz} must satisfy "
                          "0 < from_hz < to_hz")
    if not (math.isfinite(grid_hz) and grid_hz > 0):
        raise ConfigError(f"{grid_hz=} must be > 0")
    check_ceiling("to_hz", to_hz, "controlsim_frequency_hz", fix="a frequency in Hz")
    check_ceiling("(to_hz - from_hz) / grid_hz (scan points)", (to_hz - from_hz) / grid_hz,
                  "controlsim_grid_points", fix="a coarser --grid-hz or a narrower scan")


@functools.lru_cache(maxsize=64)
def operational_range(params: SystemParams, controller: str, *, absorber_only: bool = False,
                      from_hz: float = 0.5, to_hz: float = 100.0, grid_hz: float = 0.25,
                      branch: int = 1, pi_method: str = "exact",
                      tol_hz: float = 1e-4) -> OperationalRange:
    """Stable intervals of tuning frequency in ``[from_hz, to_hz]`` (Hz), the operational
    range of an active absorber (thesis 2.4, 3.2.3; docs/controlsim.md).

    The tuning frequencies are scanned every ``grid_hz``; an interval narrower than that may be
    missed. Each interval edge is refined to ``tol_hz`` by bisection on the root count.

    Parameters
    ----------
    params : SystemParams
        The probe, its absorber, actuator and filters (:func:`named_parameters`).
    controller : "dr" or "pi"
        The delayed resonator or the PI controller.
    absorber_only : bool
        The absorber alone, the primary held fixed (else the combined system).
    from_hz, to_hz, grid_hz : float
        The tuning frequencies scanned, in Hz.
    branch : int
        DR: the delay branch (1: the shortest delay).
    pi_method : "exact" or "approximate"
        PI: the exact filters, or the thesis's first-order approximations (eqs 3.8-3.13).
    tol_hz : float
        The edges' resolution, in Hz.

    Returns
    -------
    OperationalRange
        ``min_hz``, ``max_hz`` and the ``stable_intervals_hz``, each confirmed by a count of
        right-half-plane roots.

    Examples
    --------
    The DR absorber of thesis Tables 3.1-3.4 (the thesis reports 7.7-24 Hz):

    >>> from vibroelasto.controlsim import named_parameters, operational_range
    >>> r = operational_range(named_parameters("thesis-ch3"), "dr", to_hz=40.0)
    >>> f"{r.min_hz:.2f}-{r.max_hz:.2f} Hz"
    '7.67-23.90 Hz'
    """
    if controller not in ("dr", "pi"):
        raise ConfigError(f"{controller=} must be 'dr' or 'pi'")
    check_scan(from_hz, to_hz, grid_hz)
    check_ceiling("branch", branch, "controlsim_branch")
    n = max(2, int(math.ceil((to_hz - from_hz) / grid_hz)) + 1)
    fs = np.linspace(from_hz, to_hz, n)
    ok = np.array([_stable(params, controller, f, absorber_only, branch, pi_method) for f in fs])

    def edge(a, b):  # ok(a) != ok(b): bisect to the switch
        sa = _stable(params, controller, a, absorber_only, branch, pi_method)
        while b - a > tol_hz:
            m = 0.5 * (a + b)
            if _stable(params, controller, m, absorber_only, branch, pi_method) == sa:
                a = m
            else:
                b = m
        return a if sa else b  # the stable side

    intervals = []
    i = 0
    while i < n:
        if not ok[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and ok[j + 1]:
            j += 1
        lo = fs[0] if i == 0 else edge(fs[i - 1], fs[i])
        hi = fs[-1] if j == n - 1 else edge(fs[j], fs[j + 1])
        intervals.append((float(round(lo, 6)), float(round(hi, 6))))
        i = j + 1
    return OperationalRange(controller=controller, absorber_only=absorber_only,
                            min_hz=intervals[0][0] if intervals else None,
                            max_hz=intervals[-1][1] if intervals else None,
                            stable_intervals_hz=tuple(intervals), from_hz=float(from_hz),
                            to_hz=float(to_hz), branch=branch, pi_method=pi_method)


def check_in_range(params: SystemParams, controller: str, f_lo: float, f_hi: float, *,
                   branch: int = 1, pi_method: str = "exact") -> None:
    """Raise ConfigError unless [f_lo, f_hi] lies in one stable interval of the combined system.

    One frequency is checked by its own root count, a span by a scan of the span alone; the
    whole operational range is scanned only to name the stable intervals in the refusal."""
    if f_lo == f_hi:
        if _stable(params, controller, f_lo, False, branch, pi_method):
            return
    else:
        span = operational_range(params, controller, from_hz=f_lo, to_hz=f_hi, branch=branch,
                                 pi_method=pi_method)
        if span.stable_intervals_hz == ((float(round(f_lo, 6)), float(round(f_hi, 6))),):
            return
    rng = operational_range(params, controller, from_hz=min(0.5, f_lo * 0.5),
                            to_hz=max(100.0, f_hi * 1.2), branch=branch, pi_method=pi_method)
    where = ", ".join(f"{lo:.4g}-{hi:.4g} Hz" for lo, hi in rng.stable_intervals_hz) or "none"
    span = f"{f_lo:g} Hz" if f_lo == f_hi else f"{f_lo:g}-{f_hi:g} Hz"
    raise ConfigError(f"tuning frequency {span} is outside the stable range of the combined "
                      f"system with the {controller.upper()} absorber (stable: {where}); choose "
                      "a frequency inside it or change the parameters")


@dataclass(frozen=True)
class DominantRoot:
    """The rightmost root other than the tuned pair: its real part sets the tuning speed."""

    root: complex                   # 1/s
    settling_time_s: float          # 4 / |Re root|
    confirmed: bool                 # no root was missed right of it (argument principle / all eigenvalues)

    @property
    def real_1_per_s(self) -> float:
        return float(self.root.real)


def dr_dominant_root(params: SystemParams, frequency_hz: float, *, branch: int = 1,
                     absorber_only: bool = True) -> DominantRoot:
    """Rightmost extra root of the DR characteristic equation tuned to ``frequency_hz``."""
    polys = polynomials(params)
    w = 2 * np.pi * frequency_hz
    gain, delay = (float(v[0]) for v in _dr_gain_delay(polys, np.array([w]), branch))
    if delay < 0:
        raise ConfigError(f"DR tuning at {frequency_hz} Hz needs a negative delay on branch {branch}")
    d0, d1 = dr_characteristic(polys, gain, combined=not absorber_only)
    im_max = max(20 * w, 60 / max(delay, 1e-6))
    roots = quasi_roots(d0, d1, delay, re_min=-300.0, im_max=im_max)
    if absorber_only:
        roots = roots[np.abs(roots - 1j * w) > 1e-6 * w]
    if roots.size == 0:
        raise ConfigError(f"no extra DR root found right of -300 1/s at {frequency_hz} Hz")
    r = roots[0]
    eps = max(1e-3, 0.02 * abs(r.real))
    pair = 2 if absorber_only else 0
    n_r = 1 if abs(r.imag) < 1e-9 * max(1, abs(r)) else 2
    right = count_rhp_roots(d0, d1, delay, shift=r.real + eps)
    left = count_rhp_roots(d0, d1, delay, shift=r.real - eps)
    confirmed = (right == pair) and (left >= pair + n_r)
    return DominantRoot(root=complex(r), settling_time_s=4.0 / abs(r.real), confirmed=confirmed)


def pi_dominant_root(params: SystemParams, frequency_hz: float, *, method: str = "exact",
                     absorber_only: bool = True) -> DominantRoot:
    """Rightmost closed-loop eigenvalue of the PI absorber other than the tuned pair."""
    polys = polynomials(params)
    t = tune_pi(params, frequency_hz, method=method)
    roots = np.roots(pi_characteristic(polys, t.kp, t.ki, combined=not absorber_only))
    if absorber_only:
        roots = _drop_pair(roots, 2 * np.pi * frequency_hz)
    if roots.size == 0:
        raise ConfigError(f"the PI absorber tuned to {frequency_hz:g} Hz has no root besides "
                          "the tuned pair (ideal actuator, no filters): it tunes at once")
    r = roots[np.argmax(roots.real)]
    return DominantRoot(root=complex(r), settling_time_s=4.0 / abs(r.real), confirmed=True)


def dr_dsubdivision(params: SystemParams, frequency_hz, *, combined: bool, branches=(1, 2)):
    """D-subdivision curves of the DR: for each crossing frequency, the (delay, gain) at which a
    root sits at +-j 2 pi f. Absorber: its tuning curve; combined: where the combined system has
    an imaginary root. Returns {branch: (delay_s, gain)}; entries with a negative delay are NaN."""
    polys = polynomials(params)
    f = np.asarray(frequency_hz, float)
    w = 2 * np.pi * f
    jw = 1j * w
    fl = np.polyval(polys.lp_num, jw) / np.polyval(polys.lp_den, jw)
    if combined:
        q = np.polyval(polys.n, jw) / (polys.kf * jw * jw * fl * np.polyval(polys.p, jw))
        phi = np.unwrap(-np.angle(q))
        phi += 2 * np.pi * np.round((np.pi - phi[0]) / (2 * np.pi))
    else:
        q = np.polyval(polys.a, jw) / (polys.kf * jw * jw * fl)
        phi = dr_phase(polys, w)
    out = {}
    for b in branches:
        tau = (phi + 2 * np.pi * (b - 1)) / w
        out[b] = (np.where(tau >= 0, tau, np.nan), np.where(tau >= 0, np.abs(q), np.nan))
    return out


def pi_dsubdivision(params: SystemParams, frequency_hz, *, combined: bool):
    """(Kp, Ki) at which a root sits at +-j 2 pi f: the absorber's tuning curve, or the combined
    system's stability boundary (the 2x2 solve with N/(Kf P) in place of A/Kf)."""
    polys = polynomials(params)
    w = 2 * np.pi * np.asarray(frequency_hz, float)
    b1, b2, rhs = _pi_basis(polys, w)
    if combined:
        jw = 1j * w
        rhs = np.polyval(polys.n, jw) / (polys.kf * np.polyval(polys.p, jw))
    det = b1.real * b2.imag - b2.real * b1.imag
    kp = (rhs.real * b2.imag - b2.real * rhs.imag) / det
    ki = (b1.real * rhs.imag - rhs.real * b1.imag) / det
    return kp, ki
