"""Time-domain simulation: the probe_motion interface, steady states, step halving."""
import math

import numpy as np
import pytest

from vibroelasto.controlsim import ProbeMotion, named_parameters, probe_motion
from vibroelasto.controlsim.analysis import amplitude_at, frequency_response
from vibroelasto.controlsim.excitation import frequency_step, tone
from vibroelasto.errors import ConfigError, PhysicalRangeError

CH3 = named_parameters("thesis-ch3")
CH4 = named_parameters("thesis-ch4")
DT = 1e-4


def _tone(f, duration=10.0, dt=DT):
    return tone(f, duration_s=duration, dt_s=dt).force_n


def test_interface_shapes_rest_start_and_sign():
    force = np.ones(20000)                          # 1 N step into the tissue, 2 s
    m = probe_motion(force, DT)                     # absorber "none", Tables 3.1-3.4
    assert isinstance(m, ProbeMotion)
    for a in (m.time_s, m.probe_displacement_m, m.absorber_displacement_m, m.control_voltage_v):
        assert a.shape == (20000,)
    assert m.time_s[1] == DT and m.probe_displacement_m[0] == 0.0      # from rest, at k dt
    assert not m.absorber_displacement_m.any() and not m.control_voltage_v.any()
    # Static deflection of the primary alone under +1 N: +1/kp (positive = deeper), after the
    # 1.9 Hz hand mode has decayed (e^{-bp t / 2 mp} = e^{-2} at 2 s, so compare a long run).
    m = probe_motion(np.ones(200000), 1e-3)
    assert m.probe_displacement_m[-1] == pytest.approx(1 / 140.0, rel=1e-6)


@pytest.mark.parametrize("absorber", ["none", "passive"])
def test_steady_state_amplitude_matches_frequency_response(absorber):
    f = 8.77
    m = probe_motion(_tone(f, 12.0), DT, absorber=absorber, params=CH3)
    fr = frequency_response(CH3, [f], absorber=absorber)
    # Transient e^{-t} or faster has decayed to < 1e-5 by 12 s; the peak of a sampled sine at
    # 10 kHz is within (pi f dt)^2/2 = 4e-6 of its amplitude.
    assert amplitude_at(m.probe_displacement_m, DT, 12.0, f) == \
        pytest.approx(abs(fr.probe_m_per_n[0]), rel=2e-4)


@pytest.mark.parametrize("absorber, params", [("dr", CH3), ("pi", CH3), ("dr", CH4), ("pi", CH4)])
def test_tuned_controller_absorbs_and_absorber_moves_fe_over_ma_w2(absorber, params):
    f = 10.0 if params is CH3 else 8.0
    m = probe_motion(_tone(f), DT, absorber=absorber, params=params, tune_frequency_hz=f)
    none = probe_motion(_tone(f), DT, absorber="none", params=params)
    xp = amplitude_at(m.probe_displacement_m, DT, 10.0, f)
    x0 = amplitude_at(none.probe_displacement_m, DT, 10.0, f)
    # 100 % absorption in steady state (docs/theory.md section 7); after 10 s the slowest
    # transient (DR at 8 Hz on Tables 4.1-4.2) has decayed below 1 % of the bare probe's motion.
    assert xp < 0.01 * x0
    # Steady state: the absorber acts as a spring ma w^2, Xa = Fe / (ma w^2) (3.2.1).
    xa = amplitude_at(m.absorber_displacement_m, DT, 10.0, f)
    assert xa == pytest.approx(1.0 / (params.absorber.mass_kg * (2 * math.pi * f) ** 2), rel=0.01)


def test_halving_the_step_changes_a_10_s_dr_run_by_less_than_0_1_percent():
    # Delay 0.01845 s is not a multiple of either step: the history is interpolated.
    force = frequency_step(10.0, 12.0, step_time_s=5.0, dt_s=DT)
    kw = dict(absorber="dr", params=CH3, instantaneous_frequency_hz=force.frequency_hz)
    a = probe_motion(force.force_n, DT, **kw)
    b = probe_motion(force.force_n, DT, max_step_s=DT / 2, **kw)
    for x, y in ((a.probe_displacement_m, b.probe_displacement_m),
                 (a.absorber_displacement_m, b.absorber_displacement_m)):
        assert np.max(np.abs(x - y)) < 1e-3 * np.max(np.abs(y))


def test_retuning_follows_the_instantaneous_frequency():
    ex = frequency_step(10.0, 14.0, step_time_s=4.0, duration_s=10.0, dt_s=DT)
    m = probe_motion(ex.force_n, DT, absorber="pi", params=CH3,
                     instantaneous_frequency_hz=ex.frequency_hz)
    fixed = probe_motion(ex.force_n, DT, absorber="pi", params=CH3, tune_frequency_hz=10.0)
    # After the step, the retuned PI absorbs; the one left at 10 Hz does not (a passive-like
    # detuned absorber at 14 Hz).
    assert amplitude_at(m.probe_displacement_m, DT, 10.0, 14.0) < \
        0.05 * amplitude_at(fixed.probe_displacement_m, DT, 10.0, 14.0)


def test_pi_unfiltered_ideal_actuator_matches_frequency_response():
    # Exercises the algebraic loop (ma - Kp) xa'' = ...; detuned so that the probe moves.
    p = CH3.without_actuator().without_filters()
    f, ft = 9.0, 10.0
    m = probe_motion(_tone(f, 15.0), DT, absorber="pi", params=p, tune_frequency_hz=ft)
    fr = frequency_response(p, [f], absorber="pi", tune_frequency_hz=ft)
    assert amplitude_at(m.probe_displacement_m, DT, 15.0, f) == \
        pytest.approx(abs(fr.probe_m_per_n[0]), rel=5e-3)


def test_bad_input():
    f = np.zeros(100)
    with pytest.raises(ConfigError, match="absorber='active' must be one of"):
        probe_motion(f, DT, absorber="active")
    with pytest.raises(ConfigError, match="needs tune_frequency_hz or instantaneous_frequency_hz"):
        probe_motion(f, DT, absorber="dr")
    with pytest.raises(ConfigError, match=r"outside the stable range .* DR absorber \(stable: "
                                          r"7\.66\d-23\.9 Hz\)"):
        probe_motion(f, DT, absorber="dr", tune_frequency_hz=5.0)
    with pytest.raises(ConfigError, match=r"dt_s=-0.001 must be > 0"):   # a parameter
        probe_motion(f, -1e-3)
    with pytest.raises(ConfigError, match=r"must be 1-D"):
        probe_motion(np.zeros((3, 4)), DT)
    with pytest.raises(PhysicalRangeError, match="non-finite"):
        probe_motion(np.array([0.0, np.nan]), DT)
    with pytest.raises(ConfigError, match=r"shape \(3,\); it must have the force's shape \(100,\)"):
        probe_motion(f, DT, absorber="pi", instantaneous_frequency_hz=[10.0, 10.0, 10.0])
