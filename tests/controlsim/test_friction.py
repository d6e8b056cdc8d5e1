"""Coulomb friction (continuous model f = Ff clip(M (va - vp)/Ff, -1, 1), M = 100 N s/m, thesis
Fig 4.11) against closed forms: the free Coulomb oscillator, the describing function of eq 4.1
and the stuck absorber."""
import math
from dataclasses import replace

import numpy as np
import pytest

from vibroelasto.controlsim import named_parameters, probe_motion
from vibroelasto.controlsim.analysis import coulomb_equivalent_damping, frequency_response
from vibroelasto.controlsim.excitation import tone

CH3 = named_parameters("thesis-ch3")
DT = 1e-4


def _with_friction(params, friction_n, damping=0.0):
    return replace(params, absorber=replace(params.absorber, damping_n_s_per_m=damping,
                                            coulomb_friction_n=friction_n))


def _fundamental(x, dt, f, t0, t1):
    """Amplitude of the component at f, least squares over [t0, t1) (whole periods here)."""
    t = np.arange(x.size) * dt
    s = (t >= t0) & (t < t1)
    w = 2 * np.pi * f
    b = np.stack([np.cos(w * t[s]), np.sin(w * t[s])], axis=1)
    c, *_ = np.linalg.lstsq(b, x[s], rcond=None)
    return math.hypot(*c)


def test_free_coulomb_oscillator_loses_4_ff_over_ka_per_cycle():
    # Absorber alone (probe held fixed), ba = 0, released from 2 mm. Closed form of the ideal
    # Coulomb oscillator: each cycle's peak is 4 Ff / ka lower (linear decay), at the period of
    # sqrt(ka/ma). The continuous model departs from ideal Coulomb only while |v| < Ff/M =
    # 5e-4 m/s, i.e. within ~1e-5 s of each turning point (v ~ a t, a ~ 6 m/s^2): a 1e-4
    # relative change of the loss, far inside the 1 % asserted.
    ff = 0.05
    p = _with_friction(CH3, ff)
    m = probe_motion(np.zeros(8000), DT, absorber="passive", params=p, primary="fixed",
                     initial_absorber_displacement_m=2e-3)
    x = m.absorber_displacement_m
    pk = np.flatnonzero((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]))[:5] + 1
    drop = np.diff(x[pk])
    assert drop == pytest.approx(np.full(drop.size, -4 * ff / 637.0), rel=1e-2)
    period = 2 * math.pi * math.sqrt(0.2 / 637.0)
    # Peak times on the sample grid: within one sample of the closed-form period.
    assert np.diff(pk * DT) == pytest.approx(np.full(drop.size, period), abs=1.5 * DT)
    assert not m.probe_displacement_m.any()


def test_forced_absorber_amplitude_follows_the_equivalent_viscous_damping():
    # Absorber alone, ba = 0, force F0 sin(w t) on its mass, w = 12 Hz (above its 8.98 Hz
    # resonance). Describing function (eq 4.1): friction -> c_eq = 4 Ff / (pi w X), so
    # X^2 (ka - ma w^2)^2 + (c_eq w X)^2 = F0^2 gives the closed form
    # X = sqrt(F0^2 - (4 Ff / pi)^2) / |ka - ma w^2| (Den Hartog). The describing function
    # keeps the fundamental of the square-wave friction only; its 3rd harmonic (1/3 of
    # 4 Ff / pi) moves the mass by (4 Ff / 3 pi) / |ka - 9 ma w^2| = 0.7 % of X here, and the
    # first-harmonic balance errs by a few times that: 3 %. The predicted friction effect
    # (X0 / X - 1 = 8.2 %) is well outside that tolerance, so the test sees the friction.
    f, f0, ff = 12.0, 1.0, 0.3
    w = 2 * math.pi * f
    p = _with_friction(CH3, ff)
    ex = tone(f, amplitude_n=f0, duration_s=3.0, dt_s=DT)
    m = probe_motion(ex.force_n, DT, absorber="passive", params=p, primary="fixed")
    x_sim = _fundamental(m.absorber_displacement_m, DT, f, 2.0, 3.0)
    k_dyn = abs(637.0 - 0.2 * w * w)
    x_df = math.sqrt(f0 ** 2 - (4 * ff / math.pi) ** 2) / k_dyn
    assert x_sim == pytest.approx(x_df, rel=0.03)
    assert f0 / k_dyn / x_sim - 1 > 0.05          # friction did lower the amplitude
    # The same prediction through the package's c_eq and the linear steady state (fixed point).
    c_eq = coulomb_equivalent_damping(ff, f, x_df)
    assert f0 / math.hypot(k_dyn, c_eq * w) == pytest.approx(x_df, rel=1e-12)


def test_large_friction_sticks_the_absorber_to_the_probe():
    # Combined system, Tables 3.2/3.3 with ba = 0, 1 N at 12 Hz. Locked, probe and absorber
    # move as one mass: Xp = 1 / |kp - (mp + ma) w^2 + j bp w| = 0.1496 mm, and the force the
    # housing must pass to the absorber, ma w^2 Xp = 0.17 N, stays below Ff = 0.3 N: it sticks.
    # While |M v_rel| < Ff the continuous model is exactly a viscous damper M = 100 N s/m, so
    # the run must equal the linear passive absorber with ba = M (closed-form steady state).
    f, ff = 12.0, 0.3
    w = 2 * math.pi * f
    p = _with_friction(CH3, ff)
    ex = tone(f, duration_s=8.0, dt_s=DT)
    m = probe_motion(ex.force_n, DT, absorber="passive", params=p)
    assert np.max(np.abs(m.friction_force_n)) < ff            # never slipped
    xp = _fundamental(m.probe_displacement_m, DT, f, 6.0, 8.0)
    xr = _fundamental(m.absorber_displacement_m - m.probe_displacement_m, DT, f, 6.0, 8.0)
    lin = frequency_response(_with_friction(CH3, 0.0, damping=100.0), [f], absorber="passive")
    # The locked system's 1.8 Hz mode decays as e^{-bp t / 2(mp + ma)} (e^{-5} at 6 s) and is
    # mostly rejected by the 12 Hz projection: 3e-3.
    assert xp == pytest.approx(abs(lin.probe_m_per_n[0]), rel=3e-3)
    assert xr == pytest.approx(abs(lin.absorber_m_per_n[0] - lin.probe_m_per_n[0]), rel=3e-3)
    assert xp == pytest.approx(1 / abs(140.0 - 1.2 * w * w + 2j * w), rel=3e-3)
    # Relative motion ~0: under 5 % of the frictionless absorber's (0.55 mm/N here).
    free = frequency_response(_with_friction(CH3, 0.0), [f], absorber="passive")
    assert xr < 0.05 * abs(free.absorber_m_per_n[0] - free.probe_m_per_n[0])


def test_small_friction_slips():
    # Ff = 0.01 N is far below the 0.17 N the locked absorber would need: it slides, the
    # friction saturates at Ff, and the motion is close to the frictionless one (c_eq from
    # eq 4.1 at the 0.55 mm relative amplitude is 0.038 N s/m, a 0.3 % change of |xa - xp|).
    f, ff = 12.0, 0.01
    p = _with_friction(CH3, ff)
    ex = tone(f, duration_s=3.0, dt_s=DT)
    m = probe_motion(ex.force_n, DT, absorber="passive", params=p)
    assert np.max(np.abs(m.friction_force_n)) == pytest.approx(ff, rel=1e-12)
    free = frequency_response(_with_friction(CH3, 0.0), [f], absorber="passive")
    xr = _fundamental(m.absorber_displacement_m - m.probe_displacement_m, DT, f, 2.0, 3.0)
    # 5 %: the undamped hand mode's transient (decay 1 1/s, e^{-2} at 2 s) is not removed by
    # the projection entirely; the point is the order of magnitude against the stuck case.
    assert xr == pytest.approx(abs(free.absorber_m_per_n[0] - free.probe_m_per_n[0]), rel=0.05)
