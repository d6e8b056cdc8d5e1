"""Tracking a moving medium: guided search, modes, adaptive range, outliers, streaming."""
import numpy as np
import pytest

from tests.tracking.conftest import DZ_M, vibrating_scan
from tests.tracking.speckle import GEOMETRY, C_M_S, FS_HZ, WarpedSpeckle, band_noise, shifted_pair
from vibroelasto.io.container import RFScan
from vibroelasto.tracking import TrackingParams, outlier_fraction, track, track_scan
from vibroelasto.tracking.params import EDGE_SAMPLES

W = 64
QUARTER_WAVELENGTH = FS_HZ / (2 * 5e6)   # lambda / 4 = c / (4 f0) = fs / (2 f0) samples


def _errors(scan, disp):
    """Error (samples) of every estimate whose window's tissue stays in the line."""
    zc = disp.depth_m / DZ_M
    truth = scan.truth_samples(zc)[:disp.n_frames]           # (n_frames, n_windows)
    z0 = zc - (W - 1) / 2
    inside = ((z0 + truth) >= 0).all(0) & ((z0 + truth + W) <= scan.n_samples).all(0)
    err = disp.displacement_m / DZ_M - truth[:, None, :]
    return err[1:, :, inside], inside


@pytest.mark.parametrize("guided", [True, False])
def test_vibrating_probe_quarter_wavelength_errors_below_0_1_percent(vibrating, guided):
    # issue 5: probe vibrating 1 mm at 15 Hz, 500 frames/s (about 50 samples); windows
    # whose error exceeds a quarter wavelength stay below 0.1 % with guided search.
    # The same figure holds for the full search on this scan (20 dB SNR).
    p = TrackingParams(window_m=W * DZ_M, guided=guided)
    d = track(vibrating.rf, **GEOMETRY, params=p,
              frame_rate_hz=vibrating.frame_rate_hz)
    err, inside = _errors(vibrating, d)
    assert inside.sum() >= 40                              # nearly every window counts
    assert np.abs(d.displacement_m).max() > 45 * DZ_M      # the motion is large
    bad = np.abs(err) > QUARTER_WAVELENGTH
    assert bad.mean() < 1e-3
    assert np.isfinite(d.displacement_m).all()


def test_a_window_decorrelated_in_its_own_line_is_recovered_from_the_lines_beside_it():
    # construction: 7 lines of independent speckle, each moved by exactly 1.5 samples; in
    # the post frame of line 3 the samples of window j are 0.4 x the moved speckle +
    # sqrt(1 - 0.4^2) x independent speckle, so that window's own correlation at the true
    # lag is about 0.4 (below min_correlation 0.5: flagged by the first pass). Summed over
    # lines 2-4 (the re-search's second stage) the correlation is about (1 + 0.4 + 1) / 3
    # = 0.8 with its highest lobe at the neighbours' lag: the window is re-estimated,
    # unflagged, at the true 1.5 samples. Within 0.25 sample: the independent speckle
    # mixed into line 3 moves the summed peak by about a tenth of a sample; a false peak,
    # which this guards against, is a whole RF period (8 samples) away
    n, j = 1024, 6
    rng = np.random.default_rng(31)
    a, b = shifted_pair((7, n), 1.5, rng)
    s = EDGE_SAMPLES + W * j + 1
    b[3, s:s + W] = 0.4 * b[3, s:s + W] + np.sqrt(1 - 0.16) * band_noise((1, n), rng)[0, s:s + W]
    d = track(np.stack([a, b]).astype(np.float32), **GEOMETRY,
              params=TrackingParams(window_m=W * DZ_M, overlap=0.0, replace_outliers=False))
    assert not d.outlier.any()
    assert abs(d.displacement_m[1, 3, j] / DZ_M - 1.5) < 0.25
    # its own correlation alone is below the threshold: it was the re-search that took it
    a0 = a[3, s:s + W] - a[3, s:s + W].mean()
    b0 = b[3, s + 1:s + 1 + W] - b[3, s + 1:s + 1 + W].mean()   # lag 1 of the true 1.5
    assert np.dot(a0, b0) / np.sqrt(np.dot(a0, a0) * np.dot(b0, b0)) < 0.5


def test_frame_zero_is_zero_and_correlation_one(vibrating):
    d = track(vibrating.rf[:5], **GEOMETRY,
              params=TrackingParams(window_m=W * DZ_M), frame_rate_hz=500.0)
    assert np.all(d.displacement_m[0] == 0) and np.all(d.correlation[0] == 1)
    assert not d.outlier[0].any()
    assert d.displacement_m.dtype == np.float32 and d.displacement_m.shape == (5, 12, 46)
    assert d.time_s == pytest.approx(np.arange(5) / 500.0)
    # window centres: start_depth + (start + (W - 1) / 2) c / (2 fs)
    assert d.depth_m[0] == pytest.approx((EDGE_SAMPLES + 31.5) * DZ_M)
    assert np.diff(d.depth_m) == pytest.approx(np.full(45, 32 * DZ_M))


def test_reference_mode_and_accumulate_agree_with_truth_on_small_motion(vibrating):
    # the first 5 frames: up to 0.5 mm at the bottom, strain below 1.5 %. Jitter at
    # 20 dB for 64 samples is about 0.06 sample per estimate (Walker-Trahey with rho = 1);
    # accumulation adds the jitter of each increment (sqrt(4) x), reference mode does not
    rf = vibrating.rf[:5]
    kw = dict(**GEOMETRY)
    acc = track(rf, params=TrackingParams(window_m=W * DZ_M), **kw)
    ref = track(rf, params=TrackingParams(window_m=W * DZ_M, mode="reference"), **kw)
    err_a, _ = _errors(vibrating, acc)
    err_r, _ = _errors(vibrating, ref)
    assert np.sqrt((err_r ** 2).mean()) < 0.25
    assert np.sqrt((err_a ** 2).mean()) < 0.25
    assert np.abs(err_r).max() < QUARTER_WAVELENGTH and np.abs(err_a).max() < QUARTER_WAVELENGTH


def test_search_range_adapts_to_motion_larger_than_it():
    # construction: a rigid shift of 40 samples with a full search of +-8 samples: the
    # range doubles until the peak is inside it (max_search 64 samples)
    rng = np.random.default_rng(7)
    a, b = shifted_pair((4, 1024), 40.3, rng)
    p = TrackingParams(window_m=W * DZ_M, search_m=8 * DZ_M, max_search_m=64 * DZ_M)
    d = track(np.stack([a, b]).astype(np.float32), **GEOMETRY, params=p)
    inner = d.displacement_m[1, :, 2:-2] / DZ_M
    assert np.allclose(inner, 40.3, atol=0.05)
    # a fixed range that cannot reach the peak: most estimates are flagged instead
    # (a peak of unrelated speckle on the range edge or below 0.5 correlation)
    p = TrackingParams(window_m=W * DZ_M, search_m=8 * DZ_M, max_search_m=8 * DZ_M)
    d = track(np.stack([a, b]).astype(np.float32), **GEOMETRY, params=p)
    assert d.outlier[1, :, 2:-2].mean() > 0.5


def test_guided_search_recovers_after_a_decorrelated_patch():
    # construction: a 200-sample stretch of the post frame is replaced by unrelated
    # speckle; windows below it must still find the 2.6-sample shift (recovery by full
    # search), and the bad windows must be flagged
    rng = np.random.default_rng(8)
    a, b = shifted_pair((6, 1024), 2.6, rng)
    b[:, 300:500] = rng.standard_normal((6, 200))
    d = track(np.stack([a, b]).astype(np.float32), **GEOMETRY,
              params=TrackingParams(window_m=W * DZ_M))
    starts = EDGE_SAMPLES + 32 * np.arange(d.n_windows)
    below = starts > 500 + 16
    assert np.allclose(d.displacement_m[1][:, below & (starts + W < 1000)] / DZ_M, 2.6,
                       atol=0.05)
    hit = (starts + W > 330) & (starts < 470)
    assert d.outlier[1][:, hit].mean() > 0.5


def test_outliers_replaced_only_on_request_and_still_flagged():
    rng = np.random.default_rng(9)
    a, b = shifted_pair((4, 1024), 1.5, rng)
    b[:, 400:470] = rng.standard_normal((4, 70)) * 3
    rf = np.stack([a, b]).astype(np.float32)
    kw = dict(**GEOMETRY)
    raw = track(rf, params=TrackingParams(window_m=W * DZ_M, replace_outliers=False), **kw)
    rep = track(rf, params=TrackingParams(window_m=W * DZ_M, replace_outliers=True), **kw)
    assert raw.replaced is None
    assert np.array_equal(rep.outlier, raw.outlier) and raw.outlier[1].any()
    assert np.array_equal(rep.replaced, rep.outlier)
    good = ~raw.outlier
    assert np.array_equal(rep.displacement_m[good], raw.displacement_m[good])
    # replaced values are interpolated from unflagged neighbours: the imposed 1.5 samples,
    # within 0.2 sample (a neighbour that overlaps the patch partly is itself off by ~0.15)
    assert np.allclose(rep.displacement_m[1][raw.outlier[1]] / DZ_M, 1.5, atol=0.2)
    assert 0 < outlier_fraction(raw.outlier) < 0.2


def test_track_scan_streams_and_matches_track(vibrating):
    rf = vibrating.rf[:40]
    scan = RFScan(rf=rf, sampling_frequency_hz=FS_HZ, center_frequency_hz=5e6,
                  speed_of_sound_m_s=C_M_S, frame_rate_hz=500.0, line_pitch_m=3e-4,
                  probe_displacement_m=np.zeros(40))
    p = TrackingParams(window_m=W * DZ_M, chunk_frames=7)
    streamed = track_scan(scan, p, progress=False)
    direct = track(rf, **GEOMETRY, params=p, frame_rate_hz=500.0)
    assert np.array_equal(streamed.displacement_m, direct.displacement_m)
    assert np.array_equal(streamed.correlation, direct.correlation)
    assert streamed.lateral_m == pytest.approx(scan.lateral_positions_m)
    assert streamed.probe_displacement_m.shape == (40,)
    assert streamed.frame_rate_hz == 500.0


@pytest.mark.parametrize("mode", ["accumulate", "reference"])
def test_int16_frames_track_exactly_as_their_float32_copy(vibrating, mode):
    # int16 blocks go to the kernel as they are and are converted line by line there;
    # int16 -> float32 is exact, so the result must be identical to tracking the float32
    # copy (which the kernel reads as it is), block boundaries included
    rf16 = np.clip(np.rint(vibrating.rf[:30] * (8000 / np.abs(vibrating.rf[:30]).max())),
                   -32768, 32767).astype(np.int16)
    p = TrackingParams(window_m=W * DZ_M, chunk_frames=7, mode=mode)
    kw = dict(**GEOMETRY, params=p, frame_rate_hz=500.0)
    a = track(rf16, **kw)
    b = track(rf16.astype(np.float32), **kw)
    assert np.array_equal(a.displacement_m, b.displacement_m)
    assert np.array_equal(a.correlation, b.correlation)
    assert np.array_equal(a.outlier, b.outlier)
    assert np.abs(a.displacement_m).max() > 10 * DZ_M       # the frames do move


def test_windows_stay_inside_the_samples_the_scanner_filled():
    # construction: speckle moved by 1.5 samples whose lines end in zeros from sample 700
    # on (a scanner's padding beyond the depth it acquired): every window lies inside the
    # data (its end at most sample 700), none is flagged, every estimate is the 1.5
    # samples (0.05: the sub-sample estimator's bias on noise-free speckle)
    n, stop = 1024, 700
    a, b = shifted_pair((4, n), 1.5, np.random.default_rng(32))
    a[:, stop:] = 0.0
    b[:, stop:] = 0.0
    d = track(np.stack([a, b]).astype(np.float32), **GEOMETRY,
              params=TrackingParams(window_m=W * DZ_M, overlap=0.0, replace_outliers=False))
    ends = d.depth_m / DZ_M + (W - 1) / 2 + 1
    assert ends.max() <= stop and d.n_windows == (stop - 2 * EDGE_SAMPLES - W) // W + 1
    assert not d.outlier.any()
    # the last window ends within a window of the data's end, and moves 1.5 samples only
    # where its post-frame samples exist: the windows ending more than 1.5 samples before
    assert np.allclose(d.displacement_m[1][:, ends <= stop - 2] / DZ_M, 1.5, atol=0.05)


def test_half_percent_compression_of_independent_speckle_within_one_micrometre():
    # issue 13's "no loss on simulated data": a 0.5 % compression (material at depth z0
    # moves to 0.995 z0, up to 10 samples = 190 um at the bottom of 2048 samples) of
    # speckle from tests/tracking/speckle.py (not the project's simulator), 30 dB SNR,
    # tracked with the defaults: RMS error against u(z0) = -0.005 z0 within 1.0 um
    rng = np.random.default_rng(33)
    sp = WarpedSpeckle(16, 2048, rng)
    a = sp.frame(0.0 * sp.fine_z, rng, snr_db=30.0)
    b = sp.frame(-0.005 * sp.fine_z, rng, snr_db=30.0)
    d = track(np.stack([a, b]).astype(np.float32), **GEOMETRY)
    truth_m = -0.005 * d.depth_m
    err_um = (d.displacement_m[1] - truth_m[None, :]) * 1e6
    assert np.sqrt(np.mean(err_um ** 2)) < 1.0
    assert d.outlier.mean() < 0.01


@pytest.mark.parametrize("n_frames", [2, 4])
def test_five_percent_compression_per_frame_pair_is_tracked_by_companding(n_frames):
    # issue 13's large freehand compression: each frame compresses the medium by a further
    # 5 % (material at z0 at 0.95^k z0 in frame k; 100 samples at the bottom per pair) of
    # independent speckle (tests/tracking/speckle.py), 30 dB. Without companding (measured
    # on this construction before it) 63 % of the windows are flagged and 28 % of the
    # unflagged are false peaks: the echoes of a 78-sample window stretch by 4 samples
    # across it. Issue 13's bar at about 5 % strain: at most 10 % flagged and 1 % false
    # peaks; every unflagged estimate within a quarter wavelength (1 RF period is 8 samples)
    rng = np.random.default_rng(34)
    sp = WarpedSpeckle(16, 2048, rng, margin=200)
    rf = np.stack([sp.frame((0.95 ** k - 1.0) * sp.fine_z, rng, snr_db=30.0)
                   for k in range(n_frames)]).astype(np.float32)
    d = track(rf, **GEOMETRY, params=TrackingParams(replace_outliers=False))
    truth = (0.95 ** np.arange(n_frames) - 1.0)[:, None] * d.depth_m[None, :]
    err = np.abs(d.displacement_m - truth[:, None, :]) / DZ_M
    # windows whose tissue is still on the line (the deepest leave it as it compresses)
    keep = (1.0 - d.depth_m / d.depth_m.max()) >= 0.0
    out = d.outlier[1:][:, :, keep]
    assert out.mean() <= 0.10
    assert (err[1:][:, :, keep][~out] > QUARTER_WAVELENGTH).mean() <= 0.01
