"""The reference of relative stiffness: one element (thesis) or a robust region.

The three-layer chain of test_tf.py (12 masses, k = 250 N/m in the soft layers, 750 N/m
in the stiff one, white-noise force to 15 Hz, 200 frames/s, 20 s, 0.3 um tracking noise),
seen on 4 lines with independent noise. On line 2 the shallowest node's motion carries a
step error of 0.3 mm from mid-record on (a tracking window that slips by about one
wavelength of a 5 MHz pulse, as a window at the probe face does when its tissue leaves the
RF line), the failure that gave the demo its stripe.
"""
import json

import h5py
import numpy as np
import pytest

from tests.identification._chain import three_layer_motion
from tests.identification._params import chain_params, per_window_flags
from vibroelasto import cli
from vibroelasto.errors import ConfigError
from vibroelasto.identification import identify_array
from vibroelasto.tracking.product import write_displacement
from vibroelasto.tracking import Displacements, TrackingParams

FS, N, SUB, NODES, LINES, BAD = 200.0, 4000, 10, 12, 4, 2
STEP_M = 0.3e-3


@pytest.fixture(scope="module")
def lines():
    rng = np.random.default_rng(11)
    x, k, _, _ = three_layer_motion(rng, frame_rate_hz=FS, n_frames=N, substeps=SUB)
    rel = x[:, None, :] + 0.3e-6 * rng.standard_normal((N, LINES, NODES))
    rel[N // 2:, BAD, 0] += STEP_M                          # the slipped window
    outlier = np.zeros(rel.shape, dtype=bool)
    # the tracker's flags on the slipped window: 10 % of the frames after the step
    outlier[N // 2:N // 2 + N // 10, BAD, 0] = True
    # construction: element e of the chain has stiffness k_e; elements 0-3 are all 250 N/m,
    # so k_e / k_0 and k_e / (median of elements 0-2 or 1-3) are the same truth
    return rel, outlier, k[:NODES - 1] / k[0]


def _id(rel, outlier=None, **kw):
    return identify_array(rel, frame_rate_hz=FS, depth_m=np.arange(NODES) * 8e-3,
                          params=chain_params(method="tf", **kw), outlier=outlier)


def test_region_reference_survives_a_bad_shallowest_node(lines):
    rel, _, truth = lines
    thesis = _id(rel, reference="element").relative_stiffness
    robust = _id(rel).relative_stiffness                     # default: region of 3
    good = [i for i in range(LINES) if i != BAD]
    # the lines with a clean node 0: both references give the truth (issue: 5 %)
    for k in (thesis, robust):
        np.testing.assert_allclose(k[:, good], truth[:, None].repeat(len(good), 1), rtol=0.05)
    # the corrupted line, elements 1 onwards (element 0 itself is the corrupted one):
    # the region's median ignores the bad element, the thesis's unit is that element
    np.testing.assert_allclose(robust[1:, BAD], truth[1:], rtol=0.05)
    err_thesis = np.abs(thesis[1:, BAD] / truth[1:] - 1)
    assert err_thesis.min() > 0.05                           # the whole line rescaled


def test_tracker_flags_move_the_region_below_the_flagged_node(lines):
    rel, outlier, truth = lines
    res = _id(rel, outlier)
    refs = [np.nonzero(col)[0].tolist() for col in res.reference_elements.T]   # per line
    # construction: node 0 of line BAD is flagged in 10 % > 5 % of its frames, so its
    # element 0 is not reliable; every other line's shallowest three are
    assert refs[BAD] == [1, 2, 3]
    assert all(refs[i] == [0, 1, 2] for i in range(LINES) if i != BAD)
    np.testing.assert_allclose(res.relative_stiffness[1:, BAD], truth[1:], rtol=0.05)
    assert "median of the compliances of its reference region" in res.normalisation
    # a threshold above the flagged fraction keeps element 0 in the region (and the
    # median still protects the line)
    loose = _id(rel, outlier, max_reference_outlier=0.2)
    assert np.nonzero(loose.reference_elements[:, BAD])[0].tolist() == [0, 1, 2]
    np.testing.assert_allclose(loose.relative_stiffness[1:, BAD], truth[1:], rtol=0.05)
    thesis = _id(rel, outlier, reference="element")
    assert "element 0" in thesis.normalisation
    assert thesis.reference_elements is None


def test_every_element_flagged_falls_back_to_the_shallowest(lines):
    rel, _, _ = lines
    res = _id(rel, np.ones(rel.shape, dtype=bool), n_reference=2)
    assert [np.nonzero(c)[0].tolist() for c in res.reference_elements.T] == [[0, 1]] * LINES
    assert res.reference_unreliable_lines == LINES
    assert f"on {LINES} of {LINES} lines no element near the probe" in res.notes[0]


def test_reference_options_are_checked():
    with pytest.raises(ConfigError, match="reference='node' must be one of region, element"):
        chain_params(reference="node")
    with pytest.raises(ConfigError, match="n_reference=0 must be >= 1"):
        chain_params(n_reference=0)
    with pytest.raises(ValueError, match="max_reference_outlier"):
        chain_params(max_reference_outlier=1.5)


def test_identify_command_records_the_reference(tmp_path, lines):
    rel, outlier, truth = lines
    x = rel.astype(np.float32)
    disp = Displacements(displacement_m=x, correlation=np.ones_like(x), outlier=outlier,
                         depth_m=np.arange(NODES) * 8e-3, time_s=np.arange(N) / FS,
                         lateral_m=np.arange(LINES) * 3e-4, frame_rate_hz=FS,
                         params=TrackingParams())
    write_displacement(tmp_path / "d.h5", disp)
    for ref in ("region", "element"):
        out = tmp_path / f"{ref}.h5"
        assert cli.main(["identify", str(tmp_path / "d.h5"), *per_window_flags(),
                         "--reference", ref, "--out", str(out)]) == 0
        with h5py.File(out) as f:
            assert json.loads(f.attrs["params"])["tf"]["reference"] == ref
            k = f["relative_stiffness"][...]
            if ref == "region":
                assert "reference region" in f.attrs["normalisation"]
                assert np.nonzero(f["reference_elements"][:, BAD])[0].tolist() == [1, 2, 3]
            else:
                assert "element 0" in f.attrs["normalisation"]
                assert "reference_elements" not in f
        # the file's flags reach the stage: region within 5 % on the bad line, element not
        err = np.abs(k[1:, BAD] / truth[1:] - 1)
        assert (err.max() < 0.05) if ref == "region" else (err.min() > 0.05)
