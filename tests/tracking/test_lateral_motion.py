"""Lateral displacement (tracking.lateral_motion) on speckle slid by known fractions of the
line pitch, and its optional dataset in displacement.h5."""
import h5py
import numpy as np
import pytest

from tests.tracking.speckle import GEOMETRY, ScattererPhantom, compression, slide
from vibroelasto.tracking import TrackingParams, track
from vibroelasto.tracking.product import read_displacement, write_displacement


@pytest.fixture(scope="module")
def phantom():
    rng = np.random.default_rng(3)
    ph = ScattererPhantom(16, 1024, rng)
    return ph, ph.frame(rng=rng, snr_db=30), rng


@pytest.mark.parametrize("pitches", [0.1, 0.25, 0.5, 1.0])
def test_a_lateral_slide_is_found_to_a_fraction_of_the_pitch(phantom, pitches):
    # construction: every scatterer slid by pitches x 0.2 mm (beam 0.3 mm), 30 dB. Measured
    # per window (16 lines x 25 windows, the two lines at each side excluded): mean error
    # within 0.013 pitch, RMS 0.036-0.071 pitch; the bars leave room for other draws
    ph, pre, rng = phantom
    post = ph.frame(slide(pitches * ph.pitch_m), rng=rng, snr_db=30)
    rf = np.stack([pre, post]).astype(np.float32)
    d = track(rf, **GEOMETRY, params=TrackingParams(lateral=True), line_pitch_m=ph.pitch_m)
    assert d.lateral_displacement_m.shape == d.displacement_m.shape
    assert not d.lateral_displacement_m[0].any()             # frame 0: from itself
    e = d.lateral_displacement_m[1, 2:-2] / ph.pitch_m - pitches
    assert abs(float(e.mean())) < 0.03
    assert float(np.sqrt(np.mean(e ** 2))) < 0.12
    # the axial tracker sees no axial motion (construction): within 0.1 sample
    assert np.abs(np.median(d.displacement_m[1])) < 0.1 * 1540 / 80e6


def test_no_lateral_motion_under_axial_compression(phantom):
    # construction: 2 % compression, no lateral motion; the lateral estimate of the
    # interior lines stays within 0.1 pitch in the median
    ph, pre, rng = phantom
    post = ph.frame(compression(0.02), rng=rng, snr_db=30)
    rf = np.stack([pre, post]).astype(np.float32)
    d = track(rf, **GEOMETRY, params=TrackingParams(lateral=True), line_pitch_m=ph.pitch_m)
    assert abs(float(np.median(d.lateral_displacement_m[1, 2:-2]))) < 0.1 * ph.pitch_m


def test_lateral_off_by_default_and_needs_a_pitch(phantom):
    ph, pre, _ = phantom
    rf = np.stack([pre, pre]).astype(np.float32)
    assert track(rf, **GEOMETRY).lateral_displacement_m is None
    with pytest.raises(ValueError, match="line_pitch_m"):
        track(rf, **GEOMETRY, params=TrackingParams(lateral=True))


def test_the_lateral_dataset_round_trips_and_is_optional(tmp_path, phantom):
    ph, pre, rng = phantom
    post = ph.frame(slide(0.5 * ph.pitch_m), rng=rng, snr_db=30)
    rf = np.stack([pre, post]).astype(np.float32)
    d = track(rf, **GEOMETRY, params=TrackingParams(lateral=True),
              lateral_m=ph.line_positions_m())
    path = write_displacement(tmp_path / "d.h5", d)
    back = read_displacement(path)
    assert np.array_equal(back.lateral_displacement_m, d.lateral_displacement_m)
    assert back.params.lateral is True
    with h5py.File(path, "r") as f:
        assert f["lateral_displacement_m"].attrs["units"] == "m"
    plain = write_displacement(tmp_path / "plain.h5", track(rf, **GEOMETRY))
    assert read_displacement(plain).lateral_displacement_m is None
