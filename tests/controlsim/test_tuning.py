"""DR and PI tuning (docs/theory.md section 7; thesis eqs 2.8-2.9, 2.16, 2.20-2.21,
3.8-3.13)."""
import math
from dataclasses import replace

import numpy as np
import pytest

from vibroelasto.controlsim import dr_max_frequency_hz, named_parameters, tune_dr, tune_pi
from vibroelasto.controlsim.models import polynomials
from vibroelasto.errors import ConfigError

CH3 = named_parameters("thesis-ch3")
BARE = CH3.without_actuator().without_filters()   # Table 3.2 absorber, ideal actuator, no filter


def test_dr_at_10_hz_without_actuator_matches_eqs_2_8_2_9():
    t = tune_dr(BARE, 10.0)
    ma, ka, ba = 0.2, 637.0, 3.6
    w = 2 * math.pi * 10
    # Closed form (eqs 2.8-2.9): same formula, so agreement to rounding.
    assert t.gain == pytest.approx(math.sqrt((ba * w) ** 2 + (ma * w * w - ka) ** 2) / w ** 2,
                                   rel=1e-12)
    assert t.delay_s == pytest.approx(math.atan2(ba * w, ma * w * w - ka) / w, rel=1e-12)
    # docs/theory.md section 7 table (independent re-derivation 0.01556 s, 0.0691 kg; thesis
    # 0.0157, 0.069): to the printed digits.
    assert t.delay_s == pytest.approx(0.01556, abs=5e-6)
    assert t.gain == pytest.approx(0.0691, abs=5e-5)


def test_dr_branches_differ_by_one_period():
    t1, t2 = tune_dr(BARE, 10.0), tune_dr(BARE, 10.0, branch=2)
    assert t2.delay_s - t1.delay_s == pytest.approx(0.1, rel=1e-12)   # 2 pi / w
    assert t2.gain == t1.gain


def test_dr_tuning_places_a_root_on_the_axis_with_actuator_and_filter():
    t = tune_dr(CH3, 12.0)
    p = polynomials(CH3)
    s = 2j * math.pi * 12.0
    f = np.polyval(p.lp_num, s) / np.polyval(p.lp_den, s)
    residual = np.polyval(p.a, s) - p.kf * t.gain * s * s * f * np.exp(-t.delay_s * s)
    assert abs(residual) < 1e-10 * abs(np.polyval(p.a, s))   # float rounding


@pytest.mark.parametrize("zeta, printed", [(0.16, 80.76), (0.0, 61.26)])
def test_dr_highest_frequency_eq_2_16(zeta, printed):
    ab = CH3.absorber
    ba = 2 * zeta * math.sqrt(ab.stiffness_n_per_m * ab.mass_kg) if zeta != 0.16 else 3.6
    p = replace(CH3, absorber=replace(ab, damping_n_s_per_m=ba)).without_filters()
    act = p.actuator
    w_max = math.sqrt((act.resistance_ohm * ba + act.inductance_h * ab.stiffness_n_per_m
                       + act.force_constant_n_per_a * act.back_emf_v_s_per_m)
                      / (act.inductance_h * ab.mass_kg))
    f_max = dr_max_frequency_hz(p)
    assert f_max == pytest.approx(w_max / (2 * math.pi), rel=1e-9)   # eq 2.16, root-finder tolerance
    assert f_max == pytest.approx(printed, abs=0.005)     # docs/theory.md section 7 table


def test_negative_delay_is_refused_with_the_limit():
    with pytest.raises(ConfigError, match=r"needs a negative delay on branch 1.*23\.9 Hz"):
        tune_dr(CH3, 30.0)


def test_bad_frequency_and_branch():
    with pytest.raises(ConfigError, match=r"frequency_hz=-1.0 must be a finite frequency > 0"):
        tune_dr(CH3, -1.0)
    with pytest.raises(ConfigError, match="branch=0 must be an integer >= 1"):
        tune_dr(CH3, 10.0, branch=0)
    with pytest.raises(ConfigError, match="method='newton' must be"):
        tune_pi(CH3, 10.0, method="newton")


def test_pi_without_actuator_or_filters_eqs_2_20_2_21():
    f = np.array([5.0, 10.0, 20.0])
    w = 2 * np.pi * f
    for method in ("exact", "approximate"):
        t = tune_pi(BARE, f, method=method)
        np.testing.assert_allclose(t.kp, 0.2 - 637.0 / w ** 2, rtol=1e-12)   # Kp = ma - ka/w^2
        np.testing.assert_allclose(t.ki, 3.6, rtol=1e-12)                     # Ki = ba


def test_pi_exact_solves_the_complex_equation_and_approximate_is_close():
    p = polynomials(CH3)
    f = 10.0
    s = 2j * math.pi * f
    t = tune_pi(CH3, f)
    lhs = (t.kp * s * s * np.polyval(p.lp_num, s) / np.polyval(p.lp_den, s)
           + t.ki * s * s / (s + p.hp_wc))
    assert abs(lhs - np.polyval(p.a, s) / p.kf) < 1e-12 * abs(np.polyval(p.a, s))
    ta = tune_pi(CH3, f, method="approximate")
    # First-order filter approximations at w/wlp = 1/8 and whp/w = 1/20: gains within 2 %.
    assert ta.kp == pytest.approx(t.kp, rel=0.02)
    assert ta.ki == pytest.approx(t.ki, rel=0.02)
