"""Absorption figures: steady-state frequency response (no time stepping), residual amplitude
and absorption percentages of time-domain runs, and absorption against excitation amplitude
with Coulomb friction (thesis Fig 4.13).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from vibroelasto._util.limits import check_ceiling
from vibroelasto._util.validate import check_nonnegative, check_option
from vibroelasto.errors import ConfigError

from .excitation import Excitation, scenario, tone
from .models import dr_controller, pi_controller, polynomials, responses
from .params import SystemParams
from .simulate import ABSORBERS, probe_motion
from .tuning import tune_dr, tune_pi


@dataclass(frozen=True)
class FrequencyResponse:
    """Steady-state probe response to a unit sine force, per frequency."""

    frequency_hz: np.ndarray
    probe_m_per_n: np.ndarray         # complex xp/fe
    absorber_m_per_n: np.ndarray      # complex xa/fe
    control_per_n: np.ndarray         # complex ec/fe (V/N with actuator, N/N without)
    absorption_vs_none_pct: np.ndarray
    absorption_vs_passive_pct: np.ndarray


def frequency_response(params: SystemParams, frequency_hz, *, absorber: str = "dr",
                       tune_frequency_hz: float | None = None, branch: int = 1,
                       pi_method: str = "exact") -> FrequencyResponse:
    """Steady-state response at each excitation frequency (Hz).

    ``tune_frequency_hz=None`` retunes the controller to every excitation frequency (where the
    linear model absorbs 100 %); a number keeps one tuning for the whole sweep, which shows the
    absorber's bandwidth. Passive: coil open. Stability is not checked here (see
    :func:`~vibroelasto.controlsim.stability.operational_range`).
    """
    check_option("absorber", absorber, ABSORBERS)
    f = np.atleast_1d(np.asarray(frequency_hz, float))
    s = 2j * np.pi * f
    polys = polynomials(params)
    none = responses(polys, s, absorber=False)["xp"]
    passive = responses(polynomials(params.without_actuator()), s, 0.0)["xp"]
    if absorber == "none":
        r = responses(polys, s, absorber=False)
    elif absorber == "passive":
        r = responses(polynomials(params.without_actuator()), s, 0.0)
    else:
        ft = f if tune_frequency_hz is None else np.full(f.shape, float(tune_frequency_hz))
        if absorber == "dr":
            t = tune_dr(params, ft, branch=branch)
            h = dr_controller(polys, s, t.gain, t.delay_s)
        else:
            t = tune_pi(params, ft, method=pi_method)
            h = pi_controller(polys, s, t.kp, t.ki)
        r = responses(polys, s, h)
    xp = r["xp"]
    return FrequencyResponse(
        frequency_hz=f, probe_m_per_n=xp, absorber_m_per_n=r["xa"], control_per_n=r["ec"],
        absorption_vs_none_pct=100 * (1 - np.abs(xp) / np.abs(none)),
        absorption_vs_passive_pct=100 * (1 - np.abs(xp) / np.abs(passive)))


def amplitude_at(x: np.ndarray, dt_s: float, time_s: float, frequency_hz: float) -> float:
    """Peak |x| over the period ending at ``time_s`` (clamped to the record)."""
    n = x.size
    i1 = min(n, int(round(time_s / dt_s)) + 1)
    i0 = max(0, i1 - max(2, int(math.ceil(1.0 / (frequency_hz * dt_s)))))
    return float(np.max(np.abs(x[i0:i1])))


def coulomb_equivalent_damping(friction_n: float, frequency_hz: float, amplitude_m: float) -> float:
    """c_eq = 4 Ff / (pi w X), N s/m (thesis eq 4.1): the viscous damping that dissipates the
    same energy per cycle as Coulomb friction Ff at relative amplitude X."""
    return 4 * friction_n / (math.pi * 2 * math.pi * frequency_hz * amplitude_m)


@dataclass(frozen=True)
class AmplitudeSweep:
    amplitude_n: np.ndarray
    probe_none_m: np.ndarray         # steady-state probe amplitude without any absorber
    probe_without_m: np.ndarray      # the same device with the controller off (passive, coil open)
    probe_with_m: np.ndarray         # with the active absorber
    absorption_pct: np.ndarray       # against no absorber: 100 (1 - with / none)


def absorption_vs_amplitude(params: SystemParams, amplitudes_n, *, frequency_hz: float = 10.0,
                            controller: str = "pi", friction_n: float = 0.05,
                            duration_s: float = 4.0, dt_s: float = 2e-4) -> AmplitudeSweep:
    """Thesis Fig 4.13: a tone of each amplitude; the only absorber dissipation is Coulomb
    friction ``friction_n`` (ba = 0); the controller is tuned with the equivalent viscous damping
    of eq 4.1 at the relative amplitude ``X = Fe / (ma w^2)`` the tuned absorber would have.
    Reported against no absorber and against the same device with the controller off (passive,
    coil open; at small forces friction locks its absorber to the housing)."""
    amps = np.asarray(amplitudes_n, float)
    check_ceiling("friction_n", check_nonnegative("friction_n", friction_n),
                  "controlsim_force_n", fix="a force in N")
    plant = replace(params, absorber=replace(params.absorber, damping_n_s_per_m=0.0,
                                             coulomb_friction_n=float(friction_n)))
    w = 2 * math.pi * frequency_hz
    without, with_, none = [], [], []
    for a in amps:
        ex = tone(frequency_hz, amplitude_n=a, duration_s=duration_s, dt_s=dt_s)
        x_rel = a / (plant.absorber.mass_kg * w * w)
        c_eq = coulomb_equivalent_damping(friction_n, frequency_hz, x_rel)
        design = replace(plant, absorber=replace(plant.absorber, damping_n_s_per_m=c_eq,
                                                 coulomb_friction_n=0.0))
        on = probe_motion(ex.force_n, dt_s, absorber=controller, params=plant,
                          tuning_params=design, tune_frequency_hz=frequency_hz,
                          check_stability=False)
        off = probe_motion(ex.force_n, dt_s, absorber="passive", params=plant)
        bare = probe_motion(ex.force_n, dt_s, absorber="none", params=plant)
        none.append(amplitude_at(bare.probe_displacement_m, dt_s, duration_s, frequency_hz))
        with_.append(amplitude_at(on.probe_displacement_m, dt_s, duration_s, frequency_hz))
        without.append(amplitude_at(off.probe_displacement_m, dt_s, duration_s, frequency_hz))
    without, with_, none = np.array(without), np.array(with_), np.array(none)
    return AmplitudeSweep(amplitude_n=amps, probe_none_m=none, probe_without_m=without,
                          probe_with_m=with_, absorption_pct=100 * (1 - with_ / none))


@dataclass(frozen=True)
class ScenarioResult:
    name: str
    read_time_s: float
    excitation: Excitation
    motions: dict                    # absorber -> ProbeMotion
    amplitude_m: dict                # absorber -> probe amplitude at read_time_s


def run_scenario(name: str, params: SystemParams, *, absorbers=("passive", "dr", "pi"),
                 dt_s: float = 1e-4) -> ScenarioResult:
    """A Fig 4.10 scenario with each absorber; DR and PI follow the instantaneous frequency."""
    ex, t_read = scenario(name, dt_s=dt_s)
    motions, amps = {}, {}
    for ab in absorbers:
        m = probe_motion(ex.force_n, dt_s, absorber=ab, params=params,
                         instantaneous_frequency_hz=ex.frequency_hz if ab in ("dr", "pi") else None)
        motions[ab] = m
        amps[ab] = amplitude_at(m.probe_displacement_m, dt_s, t_read,
                                float(ex.frequency_hz[min(ex.frequency_hz.size - 1,
                                                          int(t_read / dt_s))]))
    return ScenarioResult(name=name, read_time_s=t_read, excitation=ex, motions=motions,
                          amplitude_m=amps)


def transient_decay_rate(x, dt_s: float, frequency_hz: float, *, start_s: float, stop_s: float,
                         steady_from_s: float, oscillating: bool = True) -> float:
    """Decay rate (1/s, negative when decaying) of the transient left after removing the steady
    sinusoid at ``frequency_hz``.

    The steady sinusoid is fitted by least squares to ``x[t >= steady_from_s]`` (where the
    transient has died out) and subtracted everywhere; its basis is cos, sin, t cos, t sin at
    ``frequency_hz``, so that a slow drift of the tuned pair's amplitude or phase (the RK4
    step's numerical damping of a marginal pair, about 5e-5 1/s for a DR run at 1e-4 s) is
    followed to first order. On
    ``[start_s, stop_s]`` the log of the residual's envelope is fitted by a straight line: for
    an oscillating transient (a complex dominant root) through the local maxima of its
    magnitude, which for a damped sinusoid ``e^{sigma t} cos(wd t + phi)`` lie exactly on
    ``e^{sigma t}`` times a constant; for a real root (``oscillating=False``) through every
    sample of ``log|r|``. The slope estimates the real part of the dominant root.
    """
    x = np.asarray(x, float)
    t = np.arange(x.size) * dt_s
    w = 2 * np.pi * frequency_hz
    c, sn = np.cos(w * t), np.sin(w * t)
    basis = np.stack([c, sn, t * c, t * sn], axis=1)
    late = t >= steady_from_s
    if late.sum() < 4:
        raise ConfigError(f"{steady_from_s=} leaves fewer than 4 samples to fit the steady state")
    coef, *_ = np.linalg.lstsq(basis[late], x[late], rcond=None)
    r = np.abs(x - basis @ coef)
    sel = np.flatnonzero((t >= start_s) & (t <= stop_s))
    if oscillating:
        rs = r[sel]
        pk = np.flatnonzero((rs[1:-1] > rs[:-2]) & (rs[1:-1] >= rs[2:])) + 1
        tt, yy = t[sel][pk], rs[pk]
    else:
        tt, yy = t[sel], r[sel]
    if tt.size < 3:
        raise ConfigError("the fit window holds fewer than 3 envelope points")
    return float(np.polyfit(tt, np.log(yy), 1)[0])
