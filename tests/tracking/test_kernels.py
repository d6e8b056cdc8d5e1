"""The NCC scan kernel (lags in register blocks of 8, 4 and 1) against a direct numpy
NCC, over lag ranges that exercise every block size and the end of the line."""
import numpy as np
import pytest

from vibroelasto.tracking import _kernels as K

W = 64
N = 512


def _numpy_ncc(pre, post, s, lags):
    # oracle: zero-mean NCC of docs/theory.md section 1, float64 throughout
    x = pre[s:s + W].astype(np.float64)
    x = x - x.mean()
    out = []
    for lag in lags:
        y = post[s + lag:s + lag + W].astype(np.float64)
        y = y - y.mean()
        ey = y @ y
        out.append(x @ y / np.sqrt((x @ x) * ey) if ey > 0 else 0.0)
    return np.array(out)


@pytest.mark.parametrize("s, lo, hi", [
    (200, -16, 16),                  # 33 lags: four blocks of 8 and a single lag
    (200, -3, 3),                    # 7 lags: one block of 8, the 8th dropped
    (200, -2, 2), (200, 0, 0),       # a block of 4 (one dropped), one lag
    (200, -5, 6),                    # 12 lags: 8 + 4
    (N - W - 7, -3, 7),              # hi = the last lag on the line: no block runs past it
    (N - W - 1, -9, 1),
    (0, 0, 20),                      # lo = the first lag on the line
])
def test_scan_matches_a_direct_numpy_ncc(s, lo, hi):
    rng = np.random.default_rng(11)
    pre = rng.standard_normal(N).astype(np.float32)
    post = (np.roll(pre, 2) + 0.3 * rng.standard_normal(N)).astype(np.float32)
    a0 = np.empty(W, np.float32)
    ea, _ = K._prepare(pre, s, W, a0)
    buf = np.full(64, np.nan)
    K._scan(a0, ea, post, s, W, lo, hi, buf, np.empty(4 * 64))
    nl = hi - lo + 1
    # float32 products summed in float32: |error| <= W eps32 sum|x y| / sqrt(Ex Ey)
    # <= 64 x 6e-8 ~ 4e-6 (Cauchy-Schwarz); the normalisation is float64
    np.testing.assert_allclose(buf[:nl], _numpy_ncc(pre, post, s, range(lo, hi + 1)),
                               rtol=0, atol=1e-5)
    # the normalisation runs over whole blocks of LAG_BLOCK lags: the lags padding the
    # last block are empty (0), and nothing is written past them
    nb = -(-nl // K.LAG_BLOCK) * K.LAG_BLOCK
    assert np.all(buf[nl:nb] == 0.0)
    assert np.isnan(buf[nb:]).all()


def test_scan_gives_zero_for_constant_post_windows():
    # a constant post-frame stretch has no variance: rho 0 by construction, never NaN
    rng = np.random.default_rng(12)
    pre = rng.standard_normal(N).astype(np.float32)
    post = pre.copy()
    post[300:] = 2.5
    a0 = np.empty(W, np.float32)
    ea, _ = K._prepare(pre, 320, W, a0)
    buf = np.empty(64)
    K._scan(a0, ea, post, 320, W, -3, 12, buf, np.empty(4 * 64))
    assert np.all(buf[:16] == 0.0)


def test_scan_ratio_beyond_float32_range_stays_exact():
    # post = 1e20 x pre: rho is scale-free, so 1 at lag 0 (energy ratio 1e40, done in
    # float64); the oracle is the numpy NCC
    rng = np.random.default_rng(13)
    pre = rng.standard_normal(N).astype(np.float32)
    post = (pre * np.float32(1e20)).astype(np.float32)
    a0 = np.empty(W, np.float32)
    ea, _ = K._prepare(pre, 200, W, a0)
    buf = np.empty(64)
    K._scan(a0, ea, post, 200, W, -3, 3, buf, np.empty(4 * 64))
    np.testing.assert_allclose(buf[:7], _numpy_ncc(pre, post, 200, range(-3, 4)), rtol=0,
                               atol=1e-5)
    assert buf[3] == pytest.approx(1.0, abs=1e-5)


def test_lines_handed_out_dynamically_give_the_same_result_on_any_thread_count(vibrating):
    # lines are independent and taken from a shared counter by whichever thread is free:
    # the product must not depend on the thread count (construction: same input)
    import numba

    from tests.tracking.conftest import DZ_M
    from tests.tracking.speckle import GEOMETRY
    from vibroelasto.tracking import TrackingParams, track

    p = TrackingParams(window_m=W * DZ_M, chunk_frames=7)
    rf = vibrating.rf[:30]
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = track(rf, **GEOMETRY, params=p)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        many = track(rf, **GEOMETRY, params=p)
    finally:
        numba.set_num_threads(old)
    assert np.array_equal(one.displacement_m, many.displacement_m)
    assert np.array_equal(one.correlation, many.correlation)
    assert np.array_equal(one.outlier, many.outlier)
