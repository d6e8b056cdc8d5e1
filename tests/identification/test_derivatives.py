import numpy as np
import pytest

from tests.identification._chain import band_noise, chain_matrices, simulate_chain, thesis_chain
from tests.identification._filterpy_reference import rts_filterpy
from vibroelasto.identification import ConsistentFilter, KalmanSmoother, ThesisFilter
from vibroelasto.identification._kalman import rts_vectorised
from vibroelasto.identification.derivatives import kinematic_model

FS = 500.0
T = np.arange(1500) / FS


def test_consistent_filter_is_gaussian_and_its_exact_derivatives():
    w = 2 * np.pi * 10.0
    kin = ConsistentFilter(cutoff_hz=30.0)(np.sin(w * T), 1 / FS)
    sl = slice(kin.trim, -kin.trim)
    # closed form: a Gaussian low-pass of gain exp(-(w sigma)^2 / 2), sigma from the -3 dB rule
    sigma = np.sqrt(np.log(2)) / (2 * np.pi * 30.0)
    g = np.exp(-(w * sigma) ** 2 / 2)
    np.testing.assert_allclose(kin.x[sl], g * np.sin(w * T[sl]), atol=1e-9)
    np.testing.assert_allclose(kin.v[sl], g * w * np.cos(w * T[sl]), atol=1e-9 * w)
    np.testing.assert_allclose(kin.a[sl], -g * w * w * np.sin(w * T[sl]), atol=1e-9 * w * w)


def test_consistent_filter_keeps_the_chain_equation_exact():
    # construction: the interior rows of M a + B v + K x = u have u = 0; one linear filter
    # on x, v and a keeps them at zero (to the simulation's hold error, ~1e-7 of a tension)
    m, b, k = thesis_chain()
    rng = np.random.default_rng(0)
    sub = 10
    x = simulate_chain(m, b, k, band_noise(2000 * sub, 1 / FS / sub, 15.0, rng), 1 / FS / sub,
                       every=sub)[200:]
    M, B, K = chain_matrices(m, b, k)
    kin = ConsistentFilter(cutoff_hz=30.0)(x, 1 / FS)
    sl = slice(kin.trim, -kin.trim)
    res = (kin.a[sl] @ M + kin.v[sl] @ B + kin.x[sl] @ K)[:, 1:-1]
    tension = np.abs(k[:-1] * np.diff(kin.x[sl], axis=1)).max()
    assert np.abs(res).max() < 1e-6 * tension


def test_thesis_filter_has_the_gain_of_its_lowpass():
    # closed form: |s (a/(s+a))^2| at s = i w is w a^2 / (w^2 + a^2); Tustin warps the
    # frequency by (w T)^2 / 12 = 1e-3 at 15 Hz, so 1 % covers it
    w, a = 2 * np.pi * 15.0, 2 * np.pi * 15.0
    kin = ThesisFilter(cutoff_hz=15.0)(np.sin(w * T), 1 / FS)
    amp = np.abs(kin.v[kin.trim:]).max()
    assert amp == pytest.approx(w * a * a / (w * w + a * a), rel=0.01)
    np.testing.assert_array_equal(kin.x, np.sin(w * T))       # x is not filtered


def test_vectorised_rts_equals_filterpy():
    rng = np.random.default_rng(4)
    z = np.cumsum(rng.standard_normal((300, 5)), axis=0) * 1e-6
    model = kinematic_model(1 / FS, 30.0)
    for ours, ref in zip(rts_vectorised(z, *model), rts_filterpy(z, *model)):
        # independent implementation (filterpy), same model: equal to rounding
        np.testing.assert_allclose(ours, ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())


def test_kalman_smoother_bandwidth():
    # the steady-state (Wiener) smoother is H = S / (S + N) = 1 / (1 + (w/w_c)^6):
    # gain 1/2 at cutoff_hz (5 %: the discrete model approximates the continuous one)
    kin = KalmanSmoother(cutoff_hz=20.0)(np.sin(2 * np.pi * 20.0 * T), 1 / FS)
    amp = np.abs(kin.x[300:-300]).max()
    assert amp == pytest.approx(0.5, rel=0.05)


def test_derivative_errors():
    with pytest.raises(ValueError, match="at least 3 samples"):
        KalmanSmoother()(np.zeros(2), 1 / FS)
    with pytest.raises(ValueError, match="eighth of the frame rate"):
        ConsistentFilter(cutoff_hz=60.0)(np.zeros(100), 1 / 200.0)
    with pytest.raises(ValueError, match="Nyquist"):
        ThesisFilter(cutoff_hz=150.0)(np.zeros(100), 1 / 200.0)
