"""Truth-free quality figures of a tracking run (tracking/quality.py)."""
import numpy as np
import pytest

from vibroelasto.tracking.quality import QualityTally, false_peak_mask

Q = 92e-6          # a quarter wavelength at 4.2 MHz (c / f0 / 4)


def _smooth(n_frames=5, n_lines=3, n_windows=20):
    # a displacement that grows with depth and time, 1 um per window and frame: far below
    # a quarter wavelength over five windows
    k, _, j = np.meshgrid(np.arange(n_frames), np.arange(n_lines), np.arange(n_windows),
                          indexing="ij")
    return 1e-6 * k * j, np.zeros((n_frames, n_lines, n_windows), bool)


def test_peak_hops_are_counted_and_flagged_ones_are_not():
    d, o = _smooth()
    assert not false_peak_mask(d, o, Q).any()
    # construction: three estimates hop by one RF period (half a wavelength, 2 Q), one at
    # each end of a line (its median then has three neighbours), one in the middle
    d[2, 0, 10] += 2 * Q
    d[3, 1, 0] -= 2 * Q
    d[4, 2, 19] += 2 * Q
    # a hop that the tracker flagged is not a false peak, and two adjacent hops still are
    # (the median of five is not moved by two)
    d[1, 1, 5] += 2 * Q
    o[1, 1, 5] = True
    d[2, 2, 7:9] += 2 * Q
    m = false_peak_mask(d, o, Q)
    assert set(zip(*np.nonzero(m))) == {(2, 0, 10), (3, 1, 0), (4, 2, 19), (2, 2, 7),
                                        (2, 2, 8)}


def test_the_tally_over_blocks_equals_the_whole_run():
    d, o = _smooth(n_frames=9)
    d[4, 0, 3] += 2 * Q
    o[6, 1, :4] = True
    corr = np.full(d.shape, 0.9)
    corr[0] = 1.0                       # frame 0, the reference: not an estimate
    whole = QualityTally(Q)
    whole.update(0, d, corr, o)
    parts = QualityTally(Q)
    for first in range(0, 9, 4):
        parts.update(first, d[first:first + 4], corr[first:first + 4], o[first:first + 4])
    assert whole.figures() == parts.figures()
    f = whole.figures()
    n = 8 * 3 * 20                      # frames 1..8
    assert f["flagged_fraction"] == pytest.approx(4 / n)
    assert f["false_peak_fraction"] == pytest.approx(1 / (n - 4))
    assert f["unflagged_mean_correlation"] == pytest.approx(0.9)


def test_the_lateral_shift_of_a_sliding_probe_is_found():
    # construction: speckle whose lines slide sideways by a known, fractional number of
    # line pitches per frame (band-limited interpolation across lines), no axial motion
    from scipy.ndimage import gaussian_filter, shift as nd_shift

    from vibroelasto.io.container import RFScan
    from vibroelasto.tracking.lateral import lateral_shift

    rng = np.random.default_rng(3)
    n_lines, n_samples, fs, f0 = 96, 1024, 40e6, 5e6
    t = np.arange(-24, 25) / fs
    pulse = np.exp(-0.5 * (t * f0 * 1.1) ** 2) * np.cos(2 * np.pi * f0 * t)
    field = gaussian_filter(rng.standard_normal((n_lines * 2, n_samples)), (1.2, 0))
    base = np.apply_along_axis(lambda r: np.convolve(r, pulse, mode="same"), 1, field)
    slide = np.array([0.0, 0.4, 0.9, 1.5, 2.2, 3.0])          # line pitches from frame 0
    frames = np.stack([nd_shift(base, (s, 0), order=3, mode="wrap")[n_lines // 2:][:n_lines]
                       for s in slide]).astype(np.float32)
    pitch = 3e-4
    scan = RFScan(rf=frames, sampling_frequency_hz=fs, center_frequency_hz=f0,
                  speed_of_sound_m_s=1540.0, frame_rate_hz=20.0, line_pitch_m=pitch)
    shift, peaks, stride = lateral_shift(scan)
    assert stride == 1 and peaks.min() > 0.5
    # the image moves towards larger line index by the slide: each frame pair's step
    # within 0.1 line pitch (measured: at most 0.08), the sum of five within 0.2
    np.testing.assert_allclose(np.diff(shift) / pitch, np.diff(slide), atol=0.1)
    np.testing.assert_allclose(shift / pitch, slide, atol=0.2)


def test_forward_backward_consistency_and_warped_correlation_of_a_known_motion():
    # construction: speckle moved by exactly 1.3 samples per frame (tests/tracking/
    # speckle.py, no noise): tracked forward and back the windows agree to the sub-sample
    # estimator's bias (f + b = 0 up to 0.01 sample = 0.2 um), none beyond a quarter
    # wavelength, and frame k + 1 warped back by the estimates matches frame k (the cubic
    # spline's error at 8 samples per RF period keeps it above 0.99)
    from tests.tracking.speckle import C_M_S, FS_HZ, shifted_pair
    from vibroelasto.io.container import RFScan
    from vibroelasto.tracking import TrackingParams
    from vibroelasto.tracking.quality import consistency

    a, b = shifted_pair((6, 1024), 1.3, np.random.default_rng(41))
    _, c = shifted_pair((6, 1024), 2.6, np.random.default_rng(41))
    rf = np.stack([a, b, c]).astype(np.float32)
    scan = RFScan(rf=rf, sampling_frequency_hz=FS_HZ, center_frequency_hz=5e6,
                  speed_of_sound_m_s=C_M_S, frame_rate_hz=100.0, line_pitch_m=3e-4)
    q = consistency(scan, TrackingParams(), quarter_wavelength_m=C_M_S / 5e6 / 4)
    dz = C_M_S / (2 * FS_HZ)
    assert q["consistency_pairs"] == 2
    assert q["forward_backward_rms_m"] < 0.01 * dz
    assert q["forward_backward_inconsistent_fraction"] == 0.0
    assert q["warped_correlation_mean"] > 0.99
