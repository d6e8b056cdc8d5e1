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
