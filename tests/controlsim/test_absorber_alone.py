"""The absorber alone with the probe held fixed (primary="fixed"; thesis 4.1.2.1, 4.1.3.1,
Figs 4.2, 4.4, 4.5): free vibration, and the tuning transient decaying at the rate of the
analysed dominant extra root."""
import math

import numpy as np
import pytest

from vibroelasto.controlsim import dr_dominant_root, named_parameters, pi_dominant_root, probe_motion
from vibroelasto.controlsim.analysis import transient_decay_rate
from vibroelasto.errors import ConfigError

CH3 = named_parameters("thesis-ch3")
IDEAL = CH3.without_actuator().without_filters()     # the thesis's Figs 4.2, 4.4, 4.5 (g in kg)
DT = 1e-4
X0 = 1e-3


def _free(params, absorber, f, n, dt=DT, **kw):
    return probe_motion(np.zeros(n), dt, absorber=absorber, params=params, primary="fixed",
                        tune_frequency_hz=f, initial_absorber_displacement_m=X0, **kw)


def test_passive_trio_free_vibration_is_the_damped_oscillator():
    # Fig 4.2a. Closed form: x0 e^{-zeta wn t} (cos wd t + zeta wn / wd sin wd t) with
    # ma 0.2 kg, ka 637 N/m, ba 3.6 N s/m (coil open). RK4 at 1e-4 s: error ~ (wn h)^4 ~ 1e-9.
    m = _free(CH3, "passive", None, 5000)
    t = m.time_s
    wn, zeta = math.sqrt(637 / 0.2), 3.6 / (2 * math.sqrt(637 * 0.2))
    wd = wn * math.sqrt(1 - zeta ** 2)
    ref = X0 * np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))
    assert np.max(np.abs(m.absorber_displacement_m - ref)) < 1e-6 * X0
    assert not m.probe_displacement_m.any()


def test_pi_transient_decays_at_the_extra_real_root():
    # Eq 3.15-3.16 (no filters, Table 3.1 coil): besides +-jw the PI absorber has one real root
    # -a, a = R ka / (ma L w^2) = 49.0 1/s at 100 Hz (settling 4/a = 0.082 s). The transient
    # left after removing the steady tone is then exactly C e^{-a t}; the fitted slope of
    # log|residual| over 0.02-0.2 s (e^{-1} .. e^{-10}) differs from -a only by the RK4 error
    # at 1e-5 s ((w h)^4 ~ 1e-9) and the steady fit: 1e-3 asserted against the eigenvalue,
    # 1 % against the closed form a (which drops terms of order (R/L)^-1 w and ba/ma / a).
    p = CH3.without_filters()
    f = 100.0
    m = _free(p, "pi", f, 40000, dt=1e-5)
    rate = transient_decay_rate(m.absorber_displacement_m, 1e-5, f, start_s=0.02, stop_s=0.2,
                                steady_from_s=0.32, oscillating=False)
    root = pi_dominant_root(p, f)
    assert root.root.imag == 0.0
    assert rate == pytest.approx(root.real_1_per_s, rel=1e-3)
    a = 6.5 * 637 / (0.2 * 1.07e-3 * (2 * math.pi * f) ** 2)
    assert -rate == pytest.approx(a, rel=0.01)
    assert 4 / -rate == pytest.approx(root.settling_time_s, rel=1e-3)


def test_dr_transient_decays_at_the_dominant_root():
    # Tables 3.1-3.4 (coil, 80 Hz low-pass), DR tuned to 8 Hz: rightmost extra root
    # -2.79 + 175.3j 1/s (settling 1.43 s), the next -8.01 + 341.6j. Over 0.5-3 s the next
    # root's share of the residual falls from e^{-2.6} to e^{-27}·C, so the envelope slope
    # (fitted through the maxima of |residual|) is the dominant real part to 2 %.
    f = 8.0
    m = _free(CH3, "dr", f, 60000)
    rate = transient_decay_rate(m.absorber_displacement_m, DT, f, start_s=0.5, stop_s=3.0,
                                steady_from_s=5.0)
    root = dr_dominant_root(CH3, f)
    assert root.confirmed
    assert rate == pytest.approx(root.real_1_per_s, rel=0.02)


def test_dr_retuning_15_to_7_5_hz_settles_at_the_analysed_rate():
    # Fig 4.5b: ideal actuator, no filter, the DR retuned from 15 to 7.5 Hz at 2 s. The new
    # tuning's rightmost extra root is -6.34 + 125.3j 1/s (the next -9.61 + 246.1j): the
    # residual after 2 s decays at -6.34 1/s (2 %, as above); settling 4/6.34 = 0.63 s.
    n = 40000
    f = np.where(np.arange(n) * DT < 2.0, 15.0, 7.5)
    m = probe_motion(np.zeros(n), DT, absorber="dr", params=IDEAL, primary="fixed",
                     instantaneous_frequency_hz=f, initial_absorber_displacement_m=X0)
    x = m.absorber_displacement_m[20000:]
    rate = transient_decay_rate(x, DT, 7.5, start_s=0.2, stop_s=1.0, steady_from_s=1.6)
    assert rate == pytest.approx(dr_dominant_root(IDEAL, 7.5).real_1_per_s, rel=0.02)
    # The PI (Fig 4.5a) has no extra root with an ideal actuator and no filter: the
    # characteristic (ma - Kp) s^2 + (ba - Ki) s + ka is the tuned pair itself, so it settles
    # at once: after the switch only the 7.5 Hz tone remains (steady fit residual ~ 0).
    mp = probe_motion(np.zeros(n), DT, absorber="pi", params=IDEAL, primary="fixed",
                      instantaneous_frequency_hz=f, initial_absorber_displacement_m=X0)
    xp = mp.absorber_displacement_m[20000:]
    t = np.arange(xp.size) * DT
    w = 2 * math.pi * 7.5
    b = np.stack([np.cos(w * t), np.sin(w * t)], axis=1)
    c, *_ = np.linalg.lstsq(b, xp, rcond=None)
    assert np.max(np.abs(xp - b @ c)) < 1e-5 * np.max(np.abs(xp))


def test_dr_above_and_below_its_range_grows():
    # Fig 4.2c: the gain 5 % above the tuned value pushes the pair into the right half-plane;
    # Fig 4.2d: 6.5 Hz is below the absorber-alone minimum (7.01 Hz, the branch 1/2 crossing,
    # docs/theory.md section 7), where branch-2 roots near +-j 2 pi 15 are unstable.
    tuned = _free(IDEAL, "dr", 10.0, 5000)
    a = np.abs(tuned.absorber_displacement_m)
    # Tuned: the pair is marginal, the last 0.1 s has the amplitude of 0.3-0.4 s (1 %).
    assert a[4000:].max() == pytest.approx(a[3000:4000].max(), rel=0.01)
    high = _free(IDEAL, "dr", 10.0, 10000, dr_gain_factor=1.05)
    # Rightmost root of A0(s) - 1.05 g s^2 e^{-tau s} (tau, g tuned to 10 Hz): +0.5225 + 63.01j
    # 1/s, the next -63.6 + 406j (gone by 0.3 s). Growth fitted through the peaks of |xa| over
    # 0.3-1 s: 1 % (peak sampling and RK4 errors are ~1e-4).
    from vibroelasto.controlsim.models import dr_characteristic, polynomials
    from vibroelasto.controlsim.roots import quasi_roots
    from vibroelasto.controlsim.tuning import tune_dr

    t10 = tune_dr(IDEAL, 10.0)
    d0, d1 = dr_characteristic(polynomials(IDEAL), 1.05 * t10.gain, combined=False)
    sigma = quasi_roots(d0, d1, t10.delay_s, re_min=-100.0, im_max=1000.0)[0].real
    assert sigma > 0
    r = np.abs(high.absorber_displacement_m)
    pk = np.flatnonzero((r[1:-1] > r[:-2]) & (r[1:-1] >= r[2:])) + 1
    pk = pk[pk * DT > 0.3]
    assert np.polyfit(pk * DT, np.log(r[pk]), 1)[0] == pytest.approx(sigma, rel=0.01)
    # Without a low-pass the DR is of neutral type; at 6.5 Hz its gain (0.2021 kg) exceeds ma = 0.2 kg, so
    # |g/ma| > 1 and the chain of roots lies right of the axis: infinitely many.
    with pytest.raises(ConfigError, match=r"DR absorber alone tuned to 6.5 Hz has infinitely "
                                          r"many right-half-plane root\(s\)"):
        _free(IDEAL, "dr", 6.5, 5000)
    low = _free(IDEAL, "dr", 6.5, 10000, check_stability=False)
    y = np.abs(low.absorber_displacement_m)
    assert y[9000:].max() > 5 * y[1000:2000].max()     # grows (e^{5.06 t} at the rightmost root)


def test_fixed_primary_bad_input():
    with pytest.raises(ConfigError, match="primary='held' must be one of free, fixed"):
        probe_motion(np.zeros(10), DT, absorber="passive", primary="held")
    with pytest.raises(ConfigError, match="primary='fixed' needs an absorber"):
        probe_motion(np.zeros(10), DT, primary="fixed")
