"""The stage functions: streaming gives what the whole-array stage functions give."""
import numpy as np
import pytest

from vibroelasto.identification import CompensationParams, compensate
from vibroelasto.pipeline import stages
from vibroelasto.tracking import Displacements, TrackingParams
from vibroelasto.tracking.product import read_displacement, write_displacement


@pytest.mark.parametrize("mode", ["external", "reference-node", "rigid-boundary"])
def test_streamed_compensation_equals_the_whole_array_one(tmp_path, mode):
    # 40 frames in blocks of 16: two whole blocks and a partial one, each compensated
    # alone (the external record sliced per block); the oracle is compensate() on the
    # whole motion at once
    rng = np.random.default_rng(5)
    # motion of micrometres (a product beyond 5 cm is refused as damaged when read back)
    x = (1e-5 * rng.normal(size=(40, 3, 5))).astype(np.float32)
    disp = Displacements(displacement_m=x, correlation=np.ones_like(x),
                         outlier=np.zeros(x.shape, bool), depth_m=np.arange(5.0) * 1e-3,
                         time_s=np.arange(40) / 100.0, lateral_m=np.arange(3.0) * 3e-4,
                         frame_rate_hz=100.0, params=TrackingParams(),
                         probe_displacement_m=1e-5 * rng.normal(size=40))
    write_displacement(tmp_path / "d.h5", disp)
    params = CompensationParams(mode=mode)
    stages.compensate(tmp_path / "d.h5", tmp_path / "c.h5", params, provenance={})
    got, want = read_displacement(tmp_path / "c.h5"), compensate(disp, params)
    np.testing.assert_array_equal(got.displacement_m, want.displacement_m)
    np.testing.assert_array_equal(got.probe_displacement_m, want.probe_displacement_m)
    assert (got.motion_reference, got.motion_reference_node) == \
        (want.motion_reference, want.motion_reference_node)


def test_the_track_stage_writes_the_lateral_displacement_and_compensate_keeps_it(tmp_path):
    # construction: speckle slid 0.25 pitch per frame over 5 frames (0 to 1 pitch), tracked
    # in blocks of 2 frames (blocks meet inside the slide); the oracle is the whole-array
    # tracker's lateral displacement (tracking.track), which the streamed stage must equal
    from tests.tracking.speckle import C_M_S, FS_HZ, GEOMETRY, ScattererPhantom, slide
    from vibroelasto.io import RFScan, read_native, write_native
    from vibroelasto.tracking import track

    rng = np.random.default_rng(3)
    ph = ScattererPhantom(12, 768, rng)
    rf = np.stack([ph.frame(slide(0.25 * k * ph.pitch_m), rng=rng, snr_db=30)
                   for k in range(5)]).astype(np.float32)
    meta = {"sampling_frequency_hz": FS_HZ, "center_frequency_hz": 5e6,
            "speed_of_sound_m_s": C_M_S, "frame_rate_hz": 100.0,
            "line_pitch_m": ph.pitch_m, "start_depth_m": 0.0}
    write_native(tmp_path / "rf.h5", RFScan(rf=rf, source="", format="array", **meta))
    params = TrackingParams(lateral=True, chunk_frames=2)
    with read_native(tmp_path / "rf.h5") as scan:
        stages.track(scan, tmp_path / "d.h5", params, provenance={}, progress=False)
    got = read_displacement(tmp_path / "d.h5").lateral_displacement_m
    want = track(rf, **GEOMETRY, params=params, line_pitch_m=ph.pitch_m,
                 frame_rate_hz=100.0).lateral_displacement_m
    np.testing.assert_array_equal(got, want)
    # and it is the slide: the last frame 1 pitch across, the interior lines within 0.1
    assert abs(float(np.median(got[4, 2:-2])) / ph.pitch_m - 1.0) < 0.1
    stages.compensate(tmp_path / "d.h5", tmp_path / "c.h5",
                      CompensationParams(mode="rigid-boundary"), provenance={})
    np.testing.assert_array_equal(read_displacement(tmp_path / "c.h5").lateral_displacement_m,
                                  got)
