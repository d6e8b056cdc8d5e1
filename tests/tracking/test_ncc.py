"""NCC and the sub-sample estimators on shifts imposed by construction."""
import numpy as np
import pytest

from tests.tracking.conftest import DZ_M
from tests.tracking.speckle import GEOMETRY, BANDWIDTH, F0_HZ, FS_HZ, shifted_pair
from vibroelasto.tracking import TrackingParams, track
from vibroelasto.tracking.params import EDGE_SAMPLES

W = 64                       # samples per window in these tests
N = 1024


def _track_pair(a, b, **kw):
    p = TrackingParams(window_m=W * DZ_M, **{"search_m": 16 * DZ_M, **kw})
    return track(np.stack([a, b]).astype(np.float32), **GEOMETRY, params=p)


def test_integer_lag_and_correlation_match_a_direct_numpy_ncc():
    # oracle: the zero-mean NCC of docs/theory.md section 1 written out with numpy
    rng = np.random.default_rng(5)
    a, b = shifted_pair((3, N), 3.0, rng, snr_db=15)
    r = _track_pair(a, b, subsample="none", guided=False)
    g = TrackingParams(window_m=W * DZ_M)
    for li in range(3):
        for j in (3, 10, 20):
            s = EDGE_SAMPLES + j * 32
            x = a[li, s:s + W] - a[li, s:s + W].mean()
            rho = []
            for lag in range(-16, 17):
                y = b[li, s + lag:s + lag + W]
                y = y - y.mean()
                rho.append(x @ y / np.sqrt((x @ x) * (y @ y)))
            assert r.displacement_m[1, li, j] / DZ_M == pytest.approx(np.argmax(rho) - 16)
            assert r.correlation[1, li, j] == pytest.approx(max(rho), abs=1e-5)
    assert g.subsample == "sinc"


@pytest.mark.parametrize("estimator, limit", [("sinc", 0.005), ("cosine", 0.005)])
def test_bias_sweep_below_limit_at_every_fractional_shift(estimator, limit):
    # construction: b(t) = a(t - d) exactly (spectral phase ramp), d from 0 to 1 sample;
    # 5 MHz centre, 60 % bandwidth, 40 MHz sampling; issue 5 asks |mean error| < 0.005
    rng = np.random.default_rng(1)
    biases = []
    for d in np.linspace(0, 1, 11):
        a, b = shifted_pair((24, N), d, rng)
        r = _track_pair(a, b, subsample=estimator)
        biases.append((r.displacement_m[1] / DZ_M - d).mean())
    assert np.max(np.abs(biases)) < limit


def test_parabolic_is_biased_towards_integers_and_sinc_is_not():
    # docs/theory.md section 1: parabolic bias up to about 0.01 sample at 60 % bandwidth, pulling
    # estimates towards the nearest integer (negative below 0.5, positive above)
    rng = np.random.default_rng(2)
    a, b = shifted_pair((48, N), 0.3, rng)
    par = (_track_pair(a, b, subsample="parabolic").displacement_m[1] / DZ_M - 0.3).mean()
    snc = (_track_pair(a, b, subsample="sinc").displacement_m[1] / DZ_M - 0.3).mean()
    assert -0.02 < par < -0.005
    assert abs(snc) < 0.1 * abs(par)


def _walker_trahey_samples(rho, snr):
    # docs/theory.md section 1 (Walker & Trahey 1995), in samples of 1 / fs
    t = W / FS_HZ
    var = 3 / (2 * F0_HZ ** 3 * np.pi ** 2 * t * (BANDWIDTH ** 3 + 12 * BANDWIDTH)) * (
        (1 / rho ** 2) * (1 + 1 / snr ** 2) ** 2 - 1)
    return np.sqrt(var) * FS_HZ


@pytest.mark.parametrize("snr_db, factor", [(30, 1.3), (10, 1.5)])
def test_jitter_within_factor_of_walker_trahey_bound(snr_db, factor):
    # issue 5: RMS error within 1.3 x (30 dB) and 1.5 x (10 dB) of the bound with the
    # measured correlation; false peaks (beyond half an RF period, fs / (2 f0) samples)
    # are not jitter and are bounded apart
    rng = np.random.default_rng(3)
    d = rng.uniform(0, 1, 96)
    a, b = shifted_pair((96, 2048), d, rng, snr_db=snr_db)
    r = _track_pair(a, b, guided=False)
    err = r.displacement_m[1] / DZ_M - d[:, None]
    false = np.abs(err) > FS_HZ / (2 * F0_HZ)
    rms = np.sqrt((err[~false] ** 2).mean())
    bound = _walker_trahey_samples(float(r.correlation[1].mean()), 10 ** (snr_db / 20))
    assert rms < factor * bound
    assert false.mean() < 0.01
    # with the echo correlation of the construction (1) the bound is tighter; the
    # estimator still comes within 1.3 x of it
    assert rms < 1.3 * _walker_trahey_samples(1.0, 10 ** (snr_db / 20))


def test_zero_variance_windows_are_flagged_with_correlation_zero_never_nan():
    rng = np.random.default_rng(4)
    a, b = shifted_pair((2, N), 0.4, rng)
    a[0, 300:500] = 7.0                     # constant stretch covers windows 9..13
    b[0, 300:500] = 7.0
    a[1] = 0.0                              # a whole silent line
    b[1] = 0.0
    r = _track_pair(a, b)
    for arr in (r.displacement_m, r.correlation):
        assert np.isfinite(arr).all()
    st = EDGE_SAMPLES + 32 * np.arange(r.n_windows)
    const = [j for j in range(r.n_windows) if 300 <= st[j] and st[j] + W <= 500]
    assert const and np.all(r.correlation[1, 0, const] == 0)
    assert np.all(r.outlier[1, 0, const])
    assert np.all(r.correlation[1, 1] == 0) and np.all(r.outlier[1, 1])
    ok = [j for j in range(r.n_windows) if st[j] + W + 16 < 300]
    assert np.allclose(r.displacement_m[1, 0, ok] / DZ_M, 0.4, atol=0.05)


@pytest.mark.parametrize("kw, match", [
    ({"window_m": 2000 * DZ_M}, "longer than the line"),
    ({"overlap": 1.0}, r"overlap=1.0 must be in \[0, 1\)"),
    ({"overlap": -0.1}, r"must be in \[0, 1\)"),
    ({"search_m": 0.0}, "search range"),
    ({"search_m": 0.2 * DZ_M}, "search range would be zero"),
    ({"subsample": "quadratic"}, "subsample='quadratic' must be one of"),
    ({"mode": "lagrange"}, "mode='lagrange' must be one of"),
])
def test_bad_parameters_are_clear_errors(kw, match):
    rf = np.random.default_rng(0).standard_normal((2, 2, N)).astype(np.float32)
    with pytest.raises(ValueError, match=match):
        p = TrackingParams(**{"window_m": W * DZ_M, **kw})
        track(rf, **GEOMETRY, params=p)


def test_one_frame_and_nan_rf_are_rejected():
    rf = np.zeros((1, 2, N), np.float32)
    with pytest.raises(ValueError, match="at least 2 frames"):
        track(rf, **GEOMETRY)
    rf = np.zeros((2, 2, N), np.float32)
    rf[1, 0, 5] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        track(rf, **GEOMETRY)
