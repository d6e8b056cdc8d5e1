"""Transfer polynomials of the absorber and the combined system (docs/theory.md section 7).

Polynomials are numpy coefficient arrays, highest power first (``np.polyval`` order).

Model (Laplace domain, zero initial conditions; displacements positive into the tissue)::

    mp xp'' + (bp+ba) xp' + (kp+ka) xp - ba xa' - ka xa = fe - Kf I
    ma xa'' + ba xa' + ka xa - ba xp' - ka xp           = Kf I
    L I' + R I + Kb (xa' - xp')                          = ec,    ec = H(s) xa

With ``A0 = ma s^2 + ba s + ka``, ``P = mp s^2 + bp s + kp``, ``Z = L s + R``:
``A = Z A0 + Kf Kb s``, ``G = Z (ba s + ka) + Kf Kb s``, ``N = P A + ma s^2 G`` and

    xp / fe = (A - Kf H) / (N - Kf P H),     xa / fe = G / (N - Kf P H).

Without actuator dynamics (an ideal force actuator) ``Z = 1``, ``Kf = 1``, ``Kb = 0``.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .params import SystemParams

S = np.array([1.0, 0.0])        # s
S2 = np.array([1.0, 0.0, 0.0])  # s^2


@dataclass(frozen=True)
class Polynomials:
    """The polynomials of one parameter set (highest power first)."""

    a0: np.ndarray      # ma s^2 + ba s + ka
    p: np.ndarray       # mp s^2 + bp s + kp
    z: np.ndarray       # L s + R, or [1]
    a: np.ndarray       # Z A0 + Kf Kb s: absorber with its actuator, primary held fixed
    g: np.ndarray       # Z (ba s + ka) + Kf Kb s: coupling of the primary into the absorber
    n: np.ndarray       # P A + ma s^2 G: combined system, passive absorber
    kf: float           # force constant (1 without actuator)
    kb: float           # back-emf constant (0 without actuator)
    lp_num: np.ndarray  # low-pass wlp / (s + wlp) numerator, or [1]
    lp_den: np.ndarray  # low-pass denominator, or [1]
    hp_wc: float | None  # high-pass corner in rad/s, or None (plain integrator)


@functools.lru_cache(maxsize=64)
def polynomials(params: SystemParams) -> Polynomials:
    """The polynomials of ``params`` (cached: a range scan asks for them at every tuning
    frequency; their arrays are read-only)."""
    ab, pr, act = params.absorber, params.primary, params.actuator
    a0 = np.array([ab.mass_kg, ab.damping_n_s_per_m, ab.stiffness_n_per_m])
    p = np.array([pr.mass_kg, pr.damping_n_s_per_m, pr.stiffness_n_per_m])
    ba_ka = np.array([ab.damping_n_s_per_m, ab.stiffness_n_per_m])
    if act is None:
        z, kf, kb = np.array([1.0]), 1.0, 0.0
    else:
        z = np.array([act.inductance_h, act.resistance_ohm])
        kf, kb = act.force_constant_n_per_a, act.back_emf_v_s_per_m
    kfkb = kf * kb
    a = np.polyadd(np.polymul(z, a0), kfkb * S)
    g = np.polyadd(np.polymul(z, ba_ka), kfkb * S)
    n = np.polyadd(np.polymul(p, a), ab.mass_kg * np.polymul(S2, g))
    wlp = params.filters.lowpass_rad_s
    lp_num, lp_den = (np.array([1.0]), np.array([1.0])) if wlp is None else \
        (np.array([wlp]), np.array([1.0, wlp]))
    arrays = dict(a0=a0, p=p, z=z, a=_trim(a), g=_trim(g), n=_trim(n), lp_num=lp_num,
                  lp_den=lp_den)
    for v in arrays.values():
        v.setflags(write=False)
    return Polynomials(kf=kf, kb=kb, hp_wc=params.filters.highpass_rad_s, **arrays)


def _trim(c: np.ndarray) -> np.ndarray:
    c = np.atleast_1d(np.asarray(c, dtype=float))
    nz = np.flatnonzero(c != 0)
    return c[nz[0]:] if nz.size else np.array([0.0])


def lowpass_response(polys: Polynomials, s) -> np.ndarray:
    """F(s) = wlp / (s + wlp), or 1 without a low-pass filter."""
    return np.polyval(polys.lp_num, s) / np.polyval(polys.lp_den, s)


def integrator_response(polys: Polynomials, s) -> np.ndarray:
    """The PI integral path on the acceleration: s^2/(s + whp), or s without a high-pass."""
    s = np.asarray(s)
    return s * s / (s + polys.hp_wc) if polys.hp_wc is not None else s


def dr_controller(polys: Polynomials, s, gain, delay_s) -> np.ndarray:
    """H(s) = g s^2 F(s) exp(-tau s): control input per unit absorber displacement."""
    s = np.asarray(s)
    return gain * s * s * lowpass_response(polys, s) * np.exp(-np.asarray(delay_s) * s)


def pi_controller(polys: Polynomials, s, kp, ki) -> np.ndarray:
    """H(s) = Kp s^2 F(s) + Ki s^2/(s + whp)."""
    s = np.asarray(s)
    return kp * s * s * lowpass_response(polys, s) + ki * integrator_response(polys, s)


def responses(polys: Polynomials, s, h=0.0, *, absorber: bool = True) -> dict:
    """Displacements, control input and current per unit force on the probe, at ``s``.

    ``h`` is the controller H(s) at the same points (0 for a passive absorber). With
    ``absorber=False`` the primary alone: xp/fe = 1/P.
    """
    s = np.asarray(s, dtype=complex)
    pv = np.polyval(polys.p, s)
    if not absorber:
        zero = np.zeros_like(s)
        return {"xp": 1 / pv, "xa": zero, "ec": zero, "current": zero}
    av, gv, nv = (np.polyval(c, s) for c in (polys.a, polys.g, polys.n))
    den = nv - polys.kf * pv * h
    xp = (av - polys.kf * h) / den
    xa = gv / den
    ec = h * xa
    # L I' + R I + Kb (xa' - xp') = ec; without actuator the "current" is the force ec itself.
    current = (ec - polys.kb * s * (xa - xp)) / np.polyval(polys.z, s) if polys.z.size > 1 else ec
    return {"xp": xp, "xa": xa, "ec": ec, "current": current}


def dr_characteristic(polys: Polynomials, gain: float, *, combined: bool):
    """(D0, D1) with the DR characteristic quasi-polynomial D0(s) + exp(-tau s) D1(s).

    Absorber: ``A (s + wlp) - Kf g wlp s^2``; combined: ``N (s + wlp) - Kf g wlp s^2 P``.
    """
    base = polys.n if combined else polys.a
    # products of trimmed coefficient arrays: np.convolve is np.polymul without its
    # poly1d round trips (a range scan asks for these at every tuning frequency)
    d0 = np.convolve(base, polys.lp_den)
    d1 = -polys.kf * gain * np.convolve(S2, polys.lp_num)
    if combined:
        d1 = np.convolve(d1, polys.p)
    return _trim(d0), _trim(d1)


def pi_characteristic(polys: Polynomials, kp: float, ki: float, *, combined: bool,
                      approximate: bool = False) -> np.ndarray:
    """The PI characteristic polynomial (the closed-loop poles are its roots).

    ``approximate=True`` is the thesis's model of eqs 3.8-3.13: ``F ~ 1 - s/wlp`` and
    ``s^2/(s + whp) ~ s - whp``, so ``base - Kf M [Kp s^2 (1 - s/wlp) + Ki (s - whp)]``.

    ``base F_den H_den - Kf M [Kp s^2 F_num H_den + Ki s^2 F_den]`` with ``base = A`` (absorber)
    or ``N`` (combined), ``M = 1`` or ``P``, ``H_den = s + whp`` (or, with no high-pass, the
    integral path is Ki s and ``H_den = 1``).
    """
    base = polys.n if combined else polys.a
    if approximate:
        wlp = polys.lp_den[-1] if polys.lp_den.size > 1 else None
        p_term = np.array([-1.0 / wlp, 1.0, 0.0, 0.0]) if wlp else S2
        i_term = np.array([1.0, -(polys.hp_wc or 0.0)])
        ctrl = np.polyadd(kp * p_term, ki * i_term)
        if combined:
            ctrl = np.polymul(ctrl, polys.p)
        return _trim(np.polysub(base, polys.kf * ctrl))
    if polys.hp_wc is not None:
        hden = np.array([1.0, polys.hp_wc])
        integ = np.polymul(S2, polys.lp_den)
    else:
        hden = np.array([1.0])
        integ = np.polymul(S, polys.lp_den)
    ctrl = np.polyadd(kp * np.polymul(np.polymul(S2, polys.lp_num), hden), ki * integ)
    if combined:
        ctrl = np.polymul(ctrl, polys.p)
    return _trim(np.polysub(np.polymul(np.polymul(base, polys.lp_den), hden), polys.kf * ctrl))
