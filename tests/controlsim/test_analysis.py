"""Absorption figures: passive absorber (Fig 4.1), frequency response, Fig 4.10 scenarios."""
import numpy as np
import pytest

from vibroelasto.controlsim import named_parameters
from vibroelasto.controlsim.analysis import (coulomb_equivalent_damping, frequency_response,
                                             run_scenario)

CH3 = named_parameters("thesis-ch3")
CH4 = named_parameters("thesis-ch4")


def test_passive_absorption_tables_3_2_3_3():
    fr = frequency_response(CH3, [8.77, 7.0, 11.0], absorber="passive")
    # docs/theory.md section 7, re-derivation against no absorber: 31.6 / 31.8 / -12.9 %
    # (thesis Fig 4.1: 32 / 26 / -14 %); printed to 0.1 %.
    np.testing.assert_allclose(fr.absorption_vs_none_pct, [31.6, 31.8, -12.9], atol=0.06)


def test_tuned_response_has_a_zero_and_detuned_does_not():
    f = np.array([8.0, 10.0, 12.0, 20.0])
    for absorber in ("dr", "pi"):
        tuned = frequency_response(CH3, f, absorber=absorber)
        # xp/fe = (A - Kf H)/(...) vanishes where H is tuned: to float rounding.
        assert np.all(np.abs(tuned.probe_m_per_n) < 1e-12)
        fixed = frequency_response(CH3, f, absorber=absorber, tune_frequency_hz=10.0)
        assert abs(fixed.probe_m_per_n[1]) < 1e-12 and np.all(abs(fixed.probe_m_per_n[[0, 3]]) > 1e-6)


def test_coulomb_equivalent_damping_eq_4_1():
    # c = 4 Ff / (pi w X): 0.1 N at 5 Hz and 1 mm -> 4 * 0.1 / (pi * 10 pi * 1e-3) = 4.053 N s/m.
    assert coulomb_equivalent_damping(0.1, 5.0, 1e-3) == pytest.approx(4 / (np.pi * 10 * np.pi * 1e-2),
                                                                      rel=1e-12)


def test_fig_4_10a_ordering():
    r = run_scenario("fig4.10a", CH4, dt_s=2e-4)
    a = r.amplitude_m
    # Table 4.3 (thesis): passive 3 mm >> DR 0.83 mm >> PI 0.07 mm at 7 s; the ordering and the
    # passive amplitude hold (ours: see docs/controlsim_reproduction.md).
    assert a["passive"] == pytest.approx(3.0e-3, rel=0.05)
    assert a["passive"] > 5 * a["dr"] > 5 * a["pi"]
