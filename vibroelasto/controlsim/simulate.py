"""Time-domain simulation of the probe (primary) with its absorber, and the interface the data
simulator calls (:func:`probe_motion`).

Sign convention: the force on the probe and every displacement share one axis, positive into
the tissue (away from the probe face, deeper). The simulation starts from rest (optionally with
an initial absorber displacement). The force is constant between its samples; outputs are the
states at the sample instants ``k dt``.

``primary="fixed"`` holds the probe still (xp = 0): the absorber alone, its mass-spring-damper
"trio" with the actuator and controller (thesis 4.1.2.1 and 4.1.3.1, Figs 4.2, 4.4, 4.5); the
force then acts on the absorber mass.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vibroelasto._util.limits import check_ceiling
from vibroelasto._util.validate import (check_all_finite, check_option, check_positive,
                                        check_range)
from vibroelasto.errors import ConfigError

import vibroelasto.controlsim._kernel as _kernel
from .params import SystemParams, named_parameters
from .tuning import tune_dr, tune_pi

ABSORBERS = ("none", "passive", "dr", "pi")
PRIMARY = ("free", "fixed")
_MODES = {"none": _kernel.MODE_NONE, "passive": _kernel.MODE_PASSIVE, "dr": _kernel.MODE_DR,
          "pi": _kernel.MODE_PI}

#: Largest RK4 sub-step, in s. Halving it changes a 10 s DR run by far less than 0.1 % (tested);
#: with the Table 3.1 coil (pole at R/L = 6075 1/s) RK4 stays stable up to about 4.5e-4 s.
DEFAULT_MAX_STEP_S = 1e-4
#: The largest factor on the tuned DR gain (a detuning study; thesis Fig 4.2c uses 1.05).
MAX_DR_GAIN_FACTOR = 10.0


@dataclass(frozen=True)
class ProbeMotion:
    """Motion of the probe and its absorber at the force's sample instants.

    All arrays are ``(n,)``; displacements in m, positive into the tissue.
    """

    time_s: np.ndarray
    probe_displacement_m: np.ndarray
    absorber_displacement_m: np.ndarray   # zeros for absorber="none"
    control_voltage_v: np.ndarray         # coil voltage ec; zeros without an actuator or control
    current_a: np.ndarray                 # coil current; zeros without an actuator
    control_force_n: np.ndarray           # force of the actuator on the absorber (Kf I or ec)
    friction_force_n: np.ndarray          # Coulomb friction on the absorber (continuous model)
    force_n: np.ndarray                   # the force on the probe that was applied
    absorber: str
    step_s: float                         # RK4 sub-step used
    primary: str = "free"                 # "fixed": the probe held still, force on the absorber


def _controller_arrays(absorber, params, n, tune_frequency_hz, instantaneous_frequency_hz,
                       branch, pi_method):
    zeros = np.zeros(n)
    if absorber in ("none", "passive"):
        return zeros, zeros, zeros, zeros
    if instantaneous_frequency_hz is not None:
        f = np.asarray(instantaneous_frequency_hz, dtype=float)
        if f.shape != (n,):
            raise ConfigError(f"instantaneous_frequency_hz has shape {f.shape}; it must have the "
                              f"force's shape ({n},)")
    elif tune_frequency_hz is not None:
        f = np.full(n, float(tune_frequency_hz))
    else:
        raise ConfigError(f"absorber={absorber!r} needs tune_frequency_hz or "
                          "instantaneous_frequency_hz (the frequency to tune the controller to)")
    if n == 0:
        return zeros, zeros, zeros, zeros
    # Tune once per distinct frequency (a record often holds a few values only).
    uniq, inv = np.unique(f, return_inverse=True)
    if absorber == "dr":
        t = tune_dr(params, uniq, branch=branch)
        return (np.atleast_1d(t.gain)[inv], np.atleast_1d(t.delay_s)[inv], zeros, zeros)
    t = tune_pi(params, uniq, method=pi_method)
    return zeros, zeros, np.atleast_1d(t.kp)[inv], np.atleast_1d(t.ki)[inv]


def probe_motion(force_on_probe_n, dt_s, *, absorber: str = "none",
                 params: SystemParams | None = None, tune_frequency_hz=None,
                 instantaneous_frequency_hz=None, tuning_params: SystemParams | None = None, max_step_s: float = DEFAULT_MAX_STEP_S,
                 branch: int = 1, pi_method: str = "exact",
                 check_stability: bool = True, primary: str = "free",
                 initial_absorber_displacement_m: float = 0.0,
                 initial_absorber_velocity_m_per_s: float = 0.0,
                 dr_gain_factor: float = 1.0) -> ProbeMotion:
    """Probe displacement driven by a force record on the probe.

    Parameters
    ----------
    force_on_probe_n : array_like, (n,)
        Force on the probe in N, positive into the tissue, constant over each sample.
    dt_s : float
        Sample interval in s.
    absorber : {"none", "passive", "dr", "pi"}
        ``"none"``: the primary alone, ``P(s) = mp s^2 + bp s + kp``. ``"passive"``: the absorber
        mass on its spring and damper, coil open. ``"dr"``: delayed resonator (branch ``branch``).
        ``"pi"``: PI on the filtered acceleration (``pi_method`` "exact" or "approximate").
    params : SystemParams, optional
        None: the Tables 3.1-3.4 set (``named_parameters("thesis-ch3")``).
    tune_frequency_hz : float, optional
        Frequency the DR/PI controller is tuned to, in Hz.
    instantaneous_frequency_hz : array_like, (n,), optional
        Retune the controller to this frequency at every sample (overrides tune_frequency_hz).
    tuning_params : SystemParams, optional
        The parameters the controller is designed with (default ``params``): a mismatch between
        the model and the device, e.g. a hand other than the nominal one.
    max_step_s : float
        Largest integration sub-step in s; each sample is split into ``ceil(dt/max_step)``
        equal RK4 sub-steps.
    check_stability : bool
        For "dr"/"pi", raise if a tuning frequency lies outside the combined system's
        operational range (computed once per parameter set and cached); with
        ``primary="fixed"``, if the absorber alone has a right-half-plane root at a tuning
        frequency (the nominal tuning, before ``dr_gain_factor``).
    primary : {"free", "fixed"}
        ``"fixed"``: the probe is held still (xp = 0) and ``force_on_probe_n`` acts on the
        absorber mass: the absorber alone, as in thesis Figs 4.2, 4.4 and 4.5. Not with
        ``absorber="none"``.
    initial_absorber_displacement_m, initial_absorber_velocity_m_per_s : float
        Absorber state at t = 0 (m, m/s), e.g. for a free-vibration run; the filters, the
        integrator and the DR history start at 0 (the controller is switched on at t = 0).
    dr_gain_factor : float
        Multiplies the tuned DR gain (thesis Fig 4.2c: 1.05, a gain 5 % too high).

    Returns
    -------
    ProbeMotion
    """
    check_option("absorber", absorber, ABSORBERS)
    check_option("primary", primary, PRIMARY)
    if primary == "fixed" and absorber == "none":
        raise ConfigError("primary='fixed' needs an absorber (passive, dr or pi): with the probe "
                          "held still and no absorber nothing moves")
    x0 = np.zeros(7)
    x0[2] = float(initial_absorber_displacement_m)
    x0[3] = float(initial_absorber_velocity_m_per_s)
    check_all_finite("initial absorber state", x0)
    check_ceiling("initial_absorber_displacement_m", x0[2], "motion_m",
                  fix="a displacement in metres")
    if absorber == "none" and (x0[2] or x0[3]):
        raise ConfigError("an initial absorber displacement/velocity needs an absorber")
    g_fac = check_range("dr_gain_factor", dr_gain_factor, 0.0, MAX_DR_GAIN_FACTOR,
                        lo_open=True, fix="a factor on the tuned gain (Fig 4.2c: 1.05)")
    params = named_parameters("thesis-ch3") if params is None else params
    if not isinstance(params, SystemParams):
        raise TypeError(f"params must be a SystemParams, not {type(params).__name__}")
    dt = check_positive("dt_s", dt_s)
    h_max = check_positive("max_step_s", max_step_s)
    force = np.ascontiguousarray(np.asarray(force_on_probe_n, dtype=float))
    if force.ndim != 1:
        raise ConfigError(f"force_on_probe_n must be 1-D (n,), not of shape {force.shape}")
    check_all_finite("force_on_probe_n", force)
    n = force.size
    design = params if tuning_params is None else tuning_params
    if not isinstance(design, SystemParams):
        raise TypeError(f"tuning_params must be a SystemParams, not {type(design).__name__}")
    gain, delay, kp, ki = _controller_arrays(absorber, design, n, tune_frequency_hz,
                                             instantaneous_frequency_hz, branch, pi_method)
    gain = gain * g_fac
    if check_stability and absorber in ("dr", "pi") and n and primary == "fixed":
        _check_absorber_alone(params, absorber, instantaneous_frequency_hz, tune_frequency_hz,
                              branch, pi_method)
    elif check_stability and absorber in ("dr", "pi") and n and tuning_params is None:
        from .stability import check_in_range

        f = (np.asarray(instantaneous_frequency_hz, float) if instantaneous_frequency_hz
             is not None else np.array([float(tune_frequency_hz)]))
        check_in_range(params, absorber, float(f.min()), float(f.max()), branch=branch,
                       pi_method=pi_method)
    pars, flags = _pack(params, absorber)
    # RK4 is stable and accurate for h |lambda| <= 1; the fastest mode (a kilohertz
    # low-pass, the coil's R / L) can need a sub-step shorter than max_step_s
    rate = _fastest_rate(pars, _MODES[absorber], flags, kp, ki, primary == "fixed")
    h_max = min(h_max, 1.0 / rate) if rate > 0 else h_max
    m_sub = max(1, int(math.ceil(dt / h_max - 1e-9)))
    check_ceiling("integration steps (samples x sub-steps)", n * m_sub, "controlsim_steps",
                  fix=f"a shorter run: the fastest mode of the model, {rate:.4g} 1/s, needs "
                      f"sub-steps of {dt / m_sub:.3g} s")
    h = dt / m_sub
    out = np.zeros((n, 6))
    _kernel.run(force, m_sub, h, pars, _MODES[absorber], *flags, gain, delay, kp, ki, out, x0,
                primary == "fixed")
    t = np.arange(n) * dt
    has_act = flags[0]
    ec = out[:, 2] if (has_act and absorber in ("dr", "pi")) else np.zeros(n)
    return ProbeMotion(time_s=t, probe_displacement_m=out[:, 0],
                       absorber_displacement_m=out[:, 1], control_voltage_v=ec,
                       current_a=out[:, 3] if has_act else np.zeros(n),
                       control_force_n=out[:, 5], friction_force_n=out[:, 4], force_n=force,
                       absorber=absorber, step_s=h, primary=primary)


def _fastest_rate(pars, mode, flags, kp, ki, fixed) -> float:
    """The largest |eigenvalue| (1/s) of the state equations linearised at rest, with the
    largest PI gains of the run (the DR's delayed feedback is an input to them): the
    kernel's own derivative, differenced along each state."""
    has_act, has_lp, has_hp = flags
    kp_ = float(kp[np.argmax(np.abs(kp))]) if kp.size else 0.0
    ki_ = float(ki[np.argmax(np.abs(ki))]) if ki.size else 0.0
    deriv = _kernel._deriv.py_func   # the Python function: nothing to compile
    jac = np.zeros((7, 7))
    for c in range(7):
        x, dx = np.zeros(7), np.zeros(7)
        x[c] = 1e-9   # the equations are linear in the state near rest (friction: its slope)
        deriv(x, 0.0, 0.0, kp_, ki_, pars, mode, has_act, has_lp, has_hp, dx, fixed)
        jac[:, c] = dx / 1e-9
    return float(np.max(np.abs(np.linalg.eigvals(jac))))


def _check_absorber_alone(params, absorber, inst_f, tune_f, branch, pi_method):
    from .stability import rhp_count

    f = np.unique(np.asarray(inst_f, float)) if inst_f is not None else [float(tune_f)]
    for fi in f:
        c = rhp_count(params, absorber, float(fi), absorber_only=True, branch=branch,
                      pi_method=pi_method)
        if c != 0:
            what = "infinitely many" if math.isinf(c) else f"{c:g}"
            raise ConfigError(
                f"the {absorber.upper()} absorber alone tuned to {fi:g} Hz has {what} "
                "right-half-plane root(s) (unstable); tune inside its range "
                "(operational_range(..., absorber_only=True)) or pass check_stability=False "
                "to simulate the instability")


def _pack(params: SystemParams, absorber: str):
    ab, pr, act, fl = params.absorber, params.primary, params.actuator, params.filters
    pars = np.zeros(14)
    k = _kernel
    pars[k.MP], pars[k.BP], pars[k.KP] = pr.mass_kg, pr.damping_n_s_per_m, pr.stiffness_n_per_m
    pars[k.MA], pars[k.BA], pars[k.KA] = ab.mass_kg, ab.damping_n_s_per_m, ab.stiffness_n_per_m
    pars[k.FF], pars[k.FM] = ab.coulomb_friction_n, ab.friction_slope_n_s_per_m
    has_act = act is not None and absorber != "none"
    if act is not None:
        pars[k.R], pars[k.L] = act.resistance_ohm, act.inductance_h
        pars[k.KF], pars[k.KB] = act.force_constant_n_per_a, act.back_emf_v_s_per_m
    has_lp = fl.lowpass_hz is not None and absorber in ("dr", "pi")
    has_hp = fl.highpass_hz is not None and absorber == "pi"
    pars[k.WLP] = fl.lowpass_rad_s or 0.0
    pars[k.WHP] = fl.highpass_rad_s or 0.0
    return pars, (bool(has_act), bool(has_lp), bool(has_hp))
