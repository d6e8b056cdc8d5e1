"""The time stepper: classical Runge-Kutta (RK4) at a fixed sub-step, compiled with numba.

State ``[xp, vp, xa, va, I, y, q]``: probe and absorber displacement and velocity, coil current,
low-pass-filtered absorber acceleration ``y' = wlp (xa'' - y)``, and the PI integrator
``q' = xa'' - whp q`` (``q = integral(HP[xa''])``; with no high-pass the integral is ``va``).

The force is constant over each input sample. The DR's delayed measurement comes from a history
buffer of the measured acceleration stored at every sub-step start, read by linear interpolation
at ``t - tau`` (a delay shorter than the stage offset reads the newest stored value).
"""
from __future__ import annotations

import numpy as np
from numba import njit

MODE_NONE, MODE_PASSIVE, MODE_DR, MODE_PI = 0, 1, 2, 3

# pars indices
MP, BP, KP, MA, BA, KA, FF, FM, R, L, KF, KB, WLP, WHP = range(14)


@njit(cache=True)
def _friction(rel_v, ff, fm):
    # Continuous Coulomb model (thesis Fig 4.11b): f = Ff clip(M v / Ff, -1, 1).
    if ff <= 0.0:
        return 0.0
    u = fm * rel_v / ff
    if u > 1.0:
        u = 1.0
    elif u < -1.0:
        u = -1.0
    return ff * u


@njit(cache=True)
def _deriv(x, fe, ec, kp_, ki_, pars, mode, has_act, has_lp, has_hp, dx, fixed=False):
    """Fill dx with the state derivative; return (absorber acceleration, ec, friction).

    ``fixed``: the primary is held fixed (xp = vp = 0) and ``fe`` acts on the absorber mass."""
    xp, vp, xa, va, cur, y, q = x[0], x[1], x[2], x[3], x[4], x[5], x[6]
    dx[0] = vp
    dx[2] = 0.0
    dx[3] = 0.0
    dx[4] = 0.0
    dx[5] = 0.0
    dx[6] = 0.0
    if mode == MODE_NONE:
        dx[1] = (fe - pars[KP] * xp - pars[BP] * vp) / pars[MP]
        return 0.0, 0.0, 0.0
    rel_x = xa - xp
    rel_v = va - vp
    fric = _friction(rel_v, pars[FF], pars[FM])
    spring = pars[KA] * rel_x + pars[BA] * rel_v + fric  # force of the housing on the absorber, sign -
    if fixed:
        spring -= fe  # the external force acts on the absorber mass instead of the probe
    integ = q if has_hp else va
    if mode == MODE_PI:
        if has_lp:
            ec = kp_ * y + ki_ * integ
        elif has_act:
            # The measured acceleration depends on the current (a state), not on ec.
            aa0 = (pars[KF] * cur - spring) / pars[MA]
            ec = kp_ * aa0 + ki_ * integ
        else:
            # Ideal actuator, unfiltered: ma xa'' = Kp xa'' + Ki integ - spring.
            aa0 = (ki_ * integ - spring) / (pars[MA] - kp_)
            ec = kp_ * aa0 + ki_ * integ
    elif mode == MODE_PASSIVE:
        ec = 0.0
    if has_act:
        f_act = pars[KF] * cur if mode != MODE_PASSIVE else 0.0
        # L I' + R I + Kb (xa' - xp') = ec; passive: the coil is open (I = 0).
        dx[4] = (ec - pars[R] * cur - pars[KB] * rel_v) / pars[L] if mode != MODE_PASSIVE else 0.0
    else:
        f_act = ec
    aa = (f_act - spring) / pars[MA]
    if fixed:
        dx[0] = 0.0
        dx[1] = 0.0
    else:
        dx[1] = (fe - pars[KP] * xp - pars[BP] * vp + spring - f_act) / pars[MP]
    dx[2] = va
    dx[3] = aa
    if has_lp:
        dx[5] = pars[WLP] * (aa - y)
    if has_hp:
        dx[6] = aa - pars[WHP] * q
    return aa, ec, fric


@njit(cache=True)
def _delayed(hist, pos, i_now):
    """History value at fractional sub-step index pos (0 before the start; clamp to i_now)."""
    if pos <= 0.0:
        # Before the start the system is at rest: 0, joined linearly to the first sample.
        return hist[0] * (1.0 + pos) if pos > -1.0 else 0.0
    if pos >= i_now:
        return hist[i_now]
    i0 = int(pos)
    fr = pos - i0
    return hist[i0] * (1.0 - fr) + hist[i0 + 1] * fr


@njit(cache=True)
def run(force, m_sub, h, pars, mode, has_act, has_lp, has_hp, gain, delay, kp_arr, ki_arr,
        out, x0=None, fixed=False):
    """Integrate from the state x0 (rest but for the absorber's initial displacement/velocity;
    the DR history before t = 0 is 0); out[k] = (xp, xa, ec, current, friction, actuator
    force) at sample k. ``fixed``: the primary held fixed, the force on the absorber."""
    n = force.shape[0]
    x = np.zeros(7)
    if x0 is not None:
        # element by element: a slice assignment compiles numpy's broadcasting with its
        # error message (2 of the kernel's 4 s of compilation)
        for c in range(7):
            x[c] = x0[c]
    xs = np.zeros(7)
    k1 = np.zeros(7)
    k2 = np.zeros(7)
    k3 = np.zeros(7)
    k4 = np.zeros(7)
    n_hist = n * m_sub + 1 if mode == MODE_DR else 1
    hist = np.zeros(n_hist)
    i = 0
    for k in range(n):
        fe = force[k]
        g = gain[k]
        tau_steps = delay[k] / h
        kpk = kp_arr[k]
        kik = ki_arr[k]
        for j in range(m_sub):
            ec0 = 0.0
            if mode == MODE_DR:
                if has_lp:
                    hist[i] = x[5]
                    ec0 = g * _delayed(hist, i - tau_steps, i)
                elif i > 0:
                    # The unfiltered acceleration at this instant needs ec first: read stored values.
                    ec0 = g * _delayed(hist, i - tau_steps, i - 1)
            aa, ec_used, fric = _deriv(x, fe, ec0, kpk, kik, pars, mode, has_act, has_lp, has_hp, k1, fixed)
            if mode == MODE_DR and not has_lp:
                hist[i] = aa
            if j == 0:
                out[k, 0] = x[0]
                out[k, 1] = x[2]
                out[k, 2] = ec_used
                out[k, 3] = x[4] if has_act else ec_used
                out[k, 4] = fric
                out[k, 5] = pars[KF] * x[4] if has_act else ec_used
            ech = g * _delayed(hist, i + 0.5 - tau_steps, i) if mode == MODE_DR else 0.0
            for c in range(7):
                xs[c] = x[c] + 0.5 * h * k1[c]
            _deriv(xs, fe, ech, kpk, kik, pars, mode, has_act, has_lp, has_hp, k2, fixed)
            for c in range(7):
                xs[c] = x[c] + 0.5 * h * k2[c]
            _deriv(xs, fe, ech, kpk, kik, pars, mode, has_act, has_lp, has_hp, k3, fixed)
            ec1 = g * _delayed(hist, i + 1.0 - tau_steps, i) if mode == MODE_DR else 0.0
            for c in range(7):
                xs[c] = x[c] + h * k3[c]
            _deriv(xs, fe, ec1, kpk, kik, pars, mode, has_act, has_lp, has_hp, k4, fixed)
            for c in range(7):
                x[c] += h / 6.0 * (k1[c] + 2.0 * k2[c] + 2.0 * k3[c] + k4[c])
            i += 1
    return x
