"""Tuning the active absorber to resonate at a target frequency (docs/theory.md section 7).

Delayed resonator (DR), ``ec = g LP[xa''](t - tau)``: with ``Q(jw) = A(jw) / (Kf (jw)^2 F(jw))``,
``g = |Q|`` and ``tau_l = (phi(w) + 2 pi (l - 1)) / w`` where ``phi = -arg Q`` followed
continuously from low frequency (where it is pi). ``phi`` falls with frequency; where it reaches
0 the branch-1 delay would have to be negative, which is the DR's highest frequency
(``w_max = sqrt((R ba + L ka + Kf Kb) / (L ma))`` with actuator and no filter, eq 2.16).

PI, ``ec = Kp LP[xa''] + Ki integral(HP[xa''])``: the exact gains solve the 2x2 real system
``Kp (jw)^2 F(jw) + Ki (jw)^2/(jw + whp) = A(jw)/Kf``; the thesis's approximate gains (eqs
3.8-3.13) replace ``F ~ 1 - s/wlp`` and the high-pass ``~ 1 - whp/s``:
``-Kp w^2 - Ki whp = Re A/Kf`` and ``Kp w^3/wlp + Ki w = Im A/Kf``.

Units: with an actuator, g and Kp are in V s^2/m and Ki in V s/m; with an ideal force
actuator, g and Kp are in kg and Ki in kg/s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from vibroelasto._util.limits import check_ceiling
from vibroelasto.errors import ConfigError

from .models import Polynomials, polynomials
from .params import SystemParams


@dataclass(frozen=True)
class DRTuning:
    """Delayed-resonator gain and delay for a tuning frequency (arrays for many frequencies)."""

    frequency_hz: np.ndarray | float
    gain: np.ndarray | float        # V s^2/m with actuator, kg without
    delay_s: np.ndarray | float
    branch: int


@dataclass(frozen=True)
class PITuning:
    """PI gains for a tuning frequency (arrays for many frequencies)."""

    frequency_hz: np.ndarray | float
    kp: np.ndarray | float          # V s^2/m with actuator, kg without
    ki: np.ndarray | float          # V s/m with actuator, kg/s without
    method: str                     # "exact" or "approximate"


def _freqs(frequency_hz, name="frequency_hz") -> np.ndarray:
    f = np.asarray(frequency_hz, dtype=float)
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        bad = float(f[~(np.isfinite(f) & (f > 0))].ravel()[0])
        raise ConfigError(f"{name}={bad!r} must be a finite frequency > 0 Hz")
    if f.size:
        check_ceiling(name, float(f.max()), "controlsim_frequency_hz", fix="a frequency in Hz")
    return f


def _continuous_arg(coeffs: np.ndarray, w: np.ndarray) -> np.ndarray:
    """arg of the polynomial at jw, continuous in w >= 0 and 0 at w = 0 for a positive c(0).

    Sum of the angles of (jw - r) over the roots; for the passive absorber every root is in the
    left half-plane, where each principal angle is continuous.
    """
    roots = np.roots(coeffs)
    jw = 1j * np.asarray(w)[..., None]
    lead = np.angle(coeffs[0])
    if roots.size == 0:
        return np.full(np.shape(w), lead)
    return lead + np.angle(jw - roots).sum(axis=-1)


def dr_phase(polys: Polynomials, w) -> np.ndarray:
    """phi(w) = -arg Q(jw), continuous, pi at w -> 0 (radians)."""
    w = np.asarray(w, dtype=float)
    arg_a = _continuous_arg(polys.a, w) - _continuous_arg(polys.a, np.zeros(1))[0]
    arg_lp = np.arctan2(w, polys.lp_den[-1]) if polys.lp_den.size > 1 else 0.0
    return np.pi - arg_a - arg_lp


def dr_max_frequency_hz(params: SystemParams, *, branch: int = 1) -> float:
    """Highest tuning frequency with a delay >= 0 on ``branch`` (inf where none), in Hz."""
    polys = polynomials(params)
    target = -2 * np.pi * (branch - 1)
    w = np.geomspace(1e-2, 1e6, 4000)
    phi = dr_phase(polys, w) - target
    neg = np.flatnonzero(phi < 0)
    if neg.size == 0:
        return float("inf")
    i = neg[0]
    if i == 0:
        return 0.0
    wm = brentq(lambda x: dr_phase(polys, np.array([x]))[0] - target, w[i - 1], w[i],
                xtol=1e-12, rtol=1e-13)
    return float(wm / (2 * np.pi))


def tune_dr(params: SystemParams, frequency_hz, *, branch: int = 1) -> DRTuning:
    """Gain and delay that place two absorber roots at +-j 2 pi f (branch ``branch``):
    the delayed resonator tuned to ``frequency_hz`` (docs/theory.md section 7; thesis eqs
    2.8-2.9 without the actuator).

    Parameters
    ----------
    params : SystemParams
        The absorber, actuator and filters (:func:`named_parameters`).
    frequency_hz : float or array
        The tuning frequency, in Hz.
    branch : int
        The delay branch (1: the shortest delay that tunes it).

    Returns
    -------
    DRTuning
        ``gain`` (kg with the actuator's force sensitivity) and ``delay_s``.

    Raises
    ------
    ConfigError
        A frequency where the delay would have to be negative (above the branch's highest
        frequency), or a branch < 1.

    Examples
    --------
    The absorber of thesis Tables 3.1-3.4 with its voice coil and 80 Hz low-pass:

    >>> from vibroelasto.controlsim import named_parameters, tune_dr
    >>> t = tune_dr(named_parameters("thesis-ch3"), 10.0)
    >>> f"gain {t.gain:.3f}, delay {t.delay_s * 1e3:.2f} ms"
    'gain 0.163, delay 18.45 ms'
    """
    if int(branch) != branch or branch < 1:
        raise ConfigError(f"{branch=} must be an integer >= 1")
    check_ceiling("branch", branch, "controlsim_branch")
    f = _freqs(frequency_hz)
    polys = polynomials(params)
    w = 2 * np.pi * f
    jw = 1j * w
    q = np.polyval(polys.a, jw) / (polys.kf * jw * jw * np.polyval(polys.lp_num, jw)
                                   / np.polyval(polys.lp_den, jw))
    gain = np.abs(q)
    delay = (dr_phase(polys, w) + 2 * np.pi * (branch - 1)) / w
    if np.any(delay < 0):
        bad = float(np.ravel(f)[np.argmax(np.ravel(delay) < 0)])
        fmax = dr_max_frequency_hz(params, branch=branch)
        raise ConfigError(
            f"DR tuning at frequency_hz={bad:g} needs a negative delay on branch {branch}: the "
            f"delay falls to 0 at {fmax:.4g} Hz; choose a frequency below {fmax:.4g} Hz")
    return DRTuning(frequency_hz=_out(f), gain=_out(gain), delay_s=_out(delay), branch=branch)


def _pi_basis(polys: Polynomials, w):
    jw = 1j * w
    f = np.polyval(polys.lp_num, jw) / np.polyval(polys.lp_den, jw)
    b1 = jw * jw * f
    b2 = jw * jw / (jw + polys.hp_wc) if polys.hp_wc is not None else jw
    return b1, b2, np.polyval(polys.a, jw) / polys.kf


def tune_pi(params: SystemParams, frequency_hz, *, method: str = "exact") -> PITuning:
    """PI gains that place two absorber roots at +-j 2 pi f.

    ``method="exact"`` solves the 2x2 real system with the exact filters; ``"approximate"``
    uses the thesis's first-order filter approximations (eqs 3.8-3.13).
    """
    f = _freqs(frequency_hz)
    polys = polynomials(params)
    w = 2 * np.pi * f
    b1, b2, rhs = _pi_basis(polys, w)
    if method == "exact":
        # [Re b1  Re b2] [Kp]   [Re A/Kf]
        # [Im b1  Im b2] [Ki] = [Im A/Kf]
        det = b1.real * b2.imag - b2.real * b1.imag
        kp = (rhs.real * b2.imag - b2.real * rhs.imag) / det
        ki = (b1.real * rhs.imag - rhs.real * b1.imag) / det
    elif method == "approximate":
        wlp = polys.lp_den[-1] if polys.lp_den.size > 1 else np.inf
        whp = polys.hp_wc if polys.hp_wc is not None else 0.0
        # -Kp w^2 - Ki whp = Re A/Kf ;  Kp w^3/wlp + Ki w = Im A/Kf   (eqs 3.8-3.13)
        a11, a12, a21, a22 = -w ** 2, -whp * np.ones_like(w), w ** 3 / wlp, w
        det = a11 * a22 - a12 * a21
        kp = (rhs.real * a22 - a12 * rhs.imag) / det
        ki = (a11 * rhs.imag - rhs.real * a21) / det
    else:
        raise ConfigError(f"{method=} must be 'exact' or 'approximate'")
    return PITuning(frequency_hz=_out(f), kp=_out(kp), ki=_out(ki), method=method)


def _out(a):
    a = np.asarray(a, dtype=float)
    return float(a) if a.ndim == 0 else a
