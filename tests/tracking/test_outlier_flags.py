"""Outlier flags mark the estimates that failed, and only those: a corrupted window is
flagged where it is corrupted, not in its neighbours, nor in later frames."""
import numpy as np
import pytest

from tests.tracking.conftest import DZ_M
from tests.tracking.speckle import GEOMETRY, band_noise
from vibroelasto.tracking import TrackingParams, track
from vibroelasto.tracking.params import EDGE_SAMPLES

W = 64


def _shifted(spec, n, shift_samples):
    """The speckle of ``spec`` delayed by ``shift_samples`` (exact spectral phase ramp)."""
    f = np.fft.rfftfreq(n)
    return np.fft.irfft(spec * np.exp(-2j * np.pi * f * shift_samples), n=n, axis=-1)


def _medium(n_lines, n, seed):
    return np.fft.rfft(band_noise((n_lines, n), np.random.default_rng(seed)), axis=-1)


@pytest.mark.parametrize("replace", [False, True])
def test_two_failed_windows_do_not_flag_their_good_neighbours(replace):
    # construction: windows without overlap (starts EDGE_SAMPLES + 64 i); the medium moves
    # 1.5 samples, but in the pre frame the stretch of windows j and j + 1 holds the
    # medium 12 samples higher up: those two windows measure 13.5, a break of continuity
    # of 12 samples (jump is 50 um = 2.6 samples). Their neighbours j - 1 and j + 2 read
    # only clean samples and measure 1.5 like the rest; with the two failed estimates in
    # the median of their neighbours (1.5, 1.5, 13.5, 13.5 -> 7.5) they used to be
    # flagged too
    n, j = 1024, 6
    spec = _medium(6, n, 21)
    a, b = _shifted(spec, n, 0.0), _shifted(spec, n, 1.5)
    s = EDGE_SAMPLES + W * j
    a[:, s:s + 2 * W] = _shifted(spec, n, -12.0)[:, s:s + 2 * W]
    d = track(np.stack([a, b]).astype(np.float32), **GEOMETRY,
              params=TrackingParams(window_m=W * DZ_M, overlap=0.0,
                                    replace_outliers=replace))
    expected = np.zeros(d.n_windows, bool)
    expected[[j, j + 1]] = True
    assert np.array_equal(d.outlier[1], np.broadcast_to(expected, d.outlier[1].shape))
    # the neighbours' estimates are the imposed 1.5 samples (noise-free construction;
    # 0.05 sample covers the sub-sample estimator's bias)
    good = ~expected
    assert np.allclose(d.displacement_m[1][:, good] / DZ_M, 1.5, atol=0.05)


def test_one_corrupted_window_is_flagged_where_it_is_corrupted_and_not_later():
    # construction: the medium moves 0.8 samples per frame (frame k: 0.8 k); in frame 4 the
    # stretch of windows j, j + 1 (where they sit in that frame) holds the medium 12
    # samples further. Frame 4 enters two
    # frame pairs (3 -> 4 and 4 -> 5), so those windows fail in frames 4 and 5 (increments
    # of +12.8 and -11.2 against 0.8 beside them); replaced, their accumulated displacement
    # stays on the truth, so from frame 6 on nothing is flagged (no cascade) and every
    # window follows 0.8 k
    n, j, step, n_frames = 1024, 6, 0.8, 12
    spec = _medium(4, n, 22)
    rf = np.stack([_shifted(spec, n, step * k) for k in range(n_frames)])
    s = EDGE_SAMPLES + W * j
    # where the windows sit in frame 4 (start + rint(3.2))
    p = s + 3
    rf[4, :, p:p + 2 * W] = _shifted(spec, n, step * 4 + 12.0)[:, p:p + 2 * W]
    d = track(rf.astype(np.float32), **GEOMETRY,
              params=TrackingParams(window_m=W * DZ_M, overlap=0.0, replace_outliers=True))
    hit = np.zeros(d.n_windows, bool)
    hit[[j, j + 1]] = True
    for k in (4, 5):
        assert np.array_equal(d.outlier[k], np.broadcast_to(hit, d.outlier[k].shape)), k
    assert not d.outlier[:4].any() and not d.outlier[6:].any()
    # never silent: every replaced estimate is flagged in its frame, and only those
    assert np.array_equal(d.replaced, d.outlier)
    # against the same record uncorrupted (tracked the same way, nothing flagged): the
    # same up to frame 3 (the same frames); from frame 4 the two replaced increments (the
    # neighbours' interpolation, noise-free) differ from what the windows measure on the
    # clean record by the spread of the sub-sample estimator's bias, < 0.1 sample each;
    # after that nothing accumulates: the later increments are the clean record's (0.02
    # sample for a window placed one sample apart by the rounding of its position)
    clean = np.stack([_shifted(spec, n, step * k) for k in range(n_frames)])
    dc = track(clean.astype(np.float32), **GEOMETRY,
               params=TrackingParams(window_m=W * DZ_M, overlap=0.0, replace_outliers=True))
    assert not dc.outlier.any()
    diff = (d.displacement_m - dc.displacement_m) / DZ_M
    assert np.array_equal(diff[:4], np.zeros_like(diff[:4]))
    assert np.abs(diff[4:]).max() < 0.2
    assert np.abs(diff[6:] - diff[5]).max() < 0.02
