"""Root counts, operational ranges and tuning speed (docs/theory.md section 7 table)."""
import math
from dataclasses import replace

import numpy as np
import pytest

from vibroelasto.controlsim import (dr_dominant_root, named_parameters, operational_range,
                                    pi_dominant_root, rhp_count, tune_dr)
from vibroelasto.controlsim.roots import count_rhp_roots

CH3 = named_parameters("thesis-ch3")
CH4 = named_parameters("thesis-ch4")
BARE = CH3.without_actuator().without_filters()

# Range edges are bisected to 1e-4 Hz; a root with real part under ROOT_SHIFT = 1e-3 1/s counts as
# on the axis, which moves an edge by a few 1e-3 Hz. The figures of docs/theory.md, section 7,
# are printed to 0.01 Hz, so edges are compared to +-0.006 Hz.
EDGE = 0.006


def test_count_matches_polynomial_roots_without_delay():
    rng = np.random.default_rng(3)
    for _ in range(20):
        d0 = rng.normal(size=6)
        d1 = np.concatenate([[0.0, 0.0], rng.normal(size=4)])
        expect = np.sum(np.roots(np.polyadd(d0, d1)).real > 0)
        assert count_rhp_roots(d0, d1, 0.0) == expect


def test_count_for_the_classic_delay_equation():
    # s + exp(-tau s) = 0 is stable for tau < pi/2 and has one unstable pair just above it.
    assert count_rhp_roots([1.0, 0.0], [1.0], 1.5) == 0
    assert count_rhp_roots([1.0, 0.0], [1.0], 1.7) == 2
    # 1 + 2 exp(-s) (neutral, |2| > 1): infinitely many roots on the right.
    assert math.isinf(count_rhp_roots([1.0], [2.0], 1.0))


def test_dr_minimum_without_actuator():
    r = operational_range(BARE, "dr", absorber_only=True, from_hz=3.0, to_hz=20.0, grid_hz=0.5)
    # docs/theory.md section 7: 7.01 Hz, g 0.152, tau 0.0584 (thesis 7 Hz, 0.15, 0.058).
    assert r.min_hz == pytest.approx(7.01, abs=EDGE)
    t = tune_dr(BARE, r.min_hz)
    assert t.gain == pytest.approx(0.152, abs=5e-4)
    assert t.delay_s == pytest.approx(0.0584, abs=5e-5)


@pytest.mark.parametrize("zeta, lo, hi", [(0.16, 7.80, 80.76), (0.0, 7.11, 61.26),
                                          (0.3, 9.46, None)])
def test_dr_absorber_range_with_actuator(zeta, lo, hi):
    ab = CH3.absorber
    ba = 3.6 if zeta == 0.16 else 2 * zeta * math.sqrt(ab.stiffness_n_per_m * ab.mass_kg)
    p = replace(CH3, absorber=replace(ab, damping_n_s_per_m=ba)).without_filters()
    r = operational_range(p, "dr", absorber_only=True, from_hz=3.0, to_hz=100.0, grid_hz=0.5)
    assert len(r.stable_intervals_hz) == 1
    # docs/theory.md section 7: 7.80 / 7.11 / 9.46 Hz
    assert r.min_hz == pytest.approx(lo, abs=EDGE)
    if hi is not None:
        assert r.max_hz == pytest.approx(hi, abs=EDGE)    # the tau = 0 point, eq 2.16


@pytest.mark.parametrize("params, lo, hi", [(CH3, 7.67, 23.90), (CH4, 3.98, 10.27)])
def test_dr_combined_range(params, lo, hi):
    r = operational_range(params, "dr", from_hz=1.0, to_hz=40.0)
    # docs/theory.md section 7, re-derivation: 7.67-23.90 Hz (Tables 3.1-3.4), 3.98-10.27 Hz
    # (Tables 4.1-4.2).
    assert r.stable_intervals_hz == ((pytest.approx(lo, abs=EDGE), pytest.approx(hi, abs=EDGE)),)


def test_pi_ranges_exact_and_approximate():
    # Tables 4.1-4.2: exact filters 0-11.75 Hz; the thesis's approximations 0-11.18 Hz (upper edge).
    r = operational_range(CH4, "pi", from_hz=0.5, to_hz=30.0)
    assert r.min_hz == 0.5 and r.stable_intervals_hz[0][1] == pytest.approx(11.75, abs=EDGE)
    ra = operational_range(CH4, "pi", from_hz=0.5, to_hz=30.0, pi_method="approximate")
    assert ra.max_hz == pytest.approx(11.18, abs=EDGE)
    # Tables 3.1-3.4: approximate analysis gives the thesis's 24.5 Hz limit (19.3 Hz with ba = 0);
    # with the exact filters no limit below 60 Hz.
    ra3 = operational_range(CH3, "pi", from_hz=0.5, to_hz=60.0, pi_method="approximate")
    assert ra3.max_hz == pytest.approx(24.5, abs=0.01)
    r3 = operational_range(CH3, "pi", from_hz=0.5, to_hz=60.0)
    assert r3.stable_intervals_hz == ((0.5, 60.0),)
    b0 = replace(CH3, absorber=replace(CH3.absorber, damping_n_s_per_m=0.0))
    rb = operational_range(b0, "pi", from_hz=10.0, to_hz=40.0, pi_method="approximate")
    assert rb.max_hz == pytest.approx(19.3, abs=0.1)


def test_rhp_count_outside_and_inside():
    assert rhp_count(CH3, "dr", 12.0) == 0
    assert rhp_count(CH3, "dr", 6.0) > 0
    assert math.isnan(rhp_count(CH3, "dr", 30.0))     # negative delay
    assert rhp_count(CH3, "pi", 12.0, absorber_only=True) == 0


@pytest.mark.parametrize("f, a_per_s", [(250.0, None), (500.0, None), (25.0, None)])
def test_pi_settling_time_eq_3_16(f, a_per_s):
    p = CH3.without_filters()
    ab, act = p.absorber, p.actuator
    w = 2 * math.pi * f
    # Product of the three roots of eq 3.15: a = R ka / (ma L w^2).
    a = act.resistance_ohm * ab.stiffness_n_per_m / (ab.mass_kg * act.inductance_h * w * w)
    d = pi_dominant_root(p, f)
    assert d.root.real == pytest.approx(-a, rel=1e-8)
    assert d.settling_time_s == pytest.approx(4 / a, rel=1e-8)
    # docs/theory.md section 7: 0.510 / 2.04 / 0.0051 s.
    assert d.settling_time_s == pytest.approx({250.0: 0.510, 500.0: 2.04, 25.0: 0.0051}[f],
                                              rel=0.01)


def test_dr_dominant_root_at_8_hz():
    d = dr_dominant_root(BARE, 8.0)
    # docs/theory.md section 7, re-derivation: sigma = -14.8 1/s (the thesis prints 3.46;
    # see docs/controlsim_reproduction.md). Confirmed by the argument principle.
    assert d.confirmed
    assert d.root.real == pytest.approx(-14.84, abs=0.01)
    assert d.settling_time_s == pytest.approx(4 / 14.84, rel=1e-3)


def test_a_wideband_accelerometer_lowpass_is_counted_without_an_axis_of_millions():
    # issue 15: with an ideal force actuator and a 10 kHz accelerometer low-pass, the
    # delayed term of the DR's characteristic quasi-polynomial stays comparable to the rest
    # far up the axis; sampling it at 0.3 / tau all the way took over 3 GB. Counted now
    # region by region (the delay's phase sampled only where |z| is near 1), checked
    # against the rightmost roots found independently by Newton's method (quasi_roots):
    # tuned to 10 Hz no root right of the line; tuned to 0.5 Hz (gain 64 kg, delay 1 s)
    # |D1 / D0| > 1 over decades: roots right of the line, too many to count (inf)
    import tracemalloc

    import numpy as np

    from vibroelasto.controlsim import rhp_count
    from vibroelasto.controlsim.models import dr_characteristic, polynomials
    from vibroelasto.controlsim.paramfile import parameters_from_dict
    from vibroelasto.controlsim.roots import quasi_roots
    from vibroelasto.controlsim.stability import _dr_gain_delay

    p = parameters_from_dict({"filters": {"lowpass_hz": 10000.0, "highpass_hz": 0.5}})
    polys = polynomials(p)
    tracemalloc.start()
    counts = {f: rhp_count(p, "dr", f) for f in (10.0, 0.5)}
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert counts == {10.0: 0.0, 0.5: np.inf}
    assert peak < 200e6
    for f, stable in ((10.0, True), (0.5, False)):
        g, tau = (float(v[0]) for v in _dr_gain_delay(polys, np.array([2 * np.pi * f]), 1))
        d0, d1 = dr_characteristic(polys, g, combined=True)
        r = quasi_roots(d0, d1, tau, re_min=-50.0, im_max=2000.0)
        assert (r.real.max() < 0) == stable, (f, r.real.max())
