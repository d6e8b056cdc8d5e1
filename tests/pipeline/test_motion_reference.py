"""The displacement image says what its motion is relative to: the image (its title), its
caption in the report and ``summary.json`` name the reference, from constructed
displacement products whose motion is known."""
import json

import matplotlib.pyplot as plt
import numpy as np
import pytest

from vibroelasto.cli import main
from vibroelasto.io.container import RFScan
from vibroelasto.io.native import write_native
from vibroelasto.testing import EXAMPLE_METADATA, example_rf
from vibroelasto.tracking import Displacements, TrackingParams
from vibroelasto.tracking.product import read_displacement, write_displacement

N_FRAMES, N_LINES, N_WINDOWS = 3, 8, 20
DEPTH_M = 1e-3 + 0.5e-3 * np.arange(N_WINDOWS)      # window centres 1.0 to 10.5 mm
#: Motion per frame of every window, relative to the probe, by construction: the tissue
#: moves towards the probe (negative) as one block, 150 um a frame.
STEP_M = -150e-6
#: The reference window of the compensated product and its depth (DEPTH_M[4], 3.0 mm).
NODE = 4


def _product(path, displacement_m, **reference):
    x = np.asarray(displacement_m, dtype=np.float32)
    disp = Displacements(displacement_m=x, correlation=np.ones_like(x),
                         outlier=np.zeros(x.shape, bool), depth_m=DEPTH_M,
                         time_s=np.arange(N_FRAMES) / EXAMPLE_METADATA["frame_rate_hz"],
                         lateral_m=(np.arange(N_LINES) - 3.5) * 3e-4,
                         frame_rate_hz=EXAMPLE_METADATA["frame_rate_hz"],
                         params=TrackingParams(), **reference)
    return write_displacement(path, disp)


def _uniform():
    """Frame k: k STEP_M at every window of every line (frame 0 all zeros)."""
    return np.arange(N_FRAMES)[:, None, None] * STEP_M * np.ones((1, N_LINES, N_WINDOWS))


def _about_node():
    """The compensated motion of a uniform compression: frame k, window j:
    k STEP_M (z_j - z_r) / 1 cm, zero at the reference window r = NODE by construction."""
    z = (DEPTH_M - DEPTH_M[NODE]) / 1e-2
    return np.arange(N_FRAMES)[:, None, None] * STEP_M * np.ones((1, N_LINES, 1)) * z


@pytest.fixture
def folder(tmp_path):
    scan = RFScan(rf=example_rf(N_FRAMES, N_LINES, 1024), source="", format="array",
                  **EXAMPLE_METADATA)
    write_native(tmp_path / "rf.h5", scan)
    return tmp_path


def _image(product, out, capsys):
    assert main(["image", str(product), "--out", str(out), "--strain-frames", "0", "2",
                 "--set", "image.dpi=40"]) == 0
    capsys.readouterr()
    return json.loads((out / "summary.json").read_text())["figures"], \
        (out / "report.html").read_text()


def test_uniform_motion_relative_to_the_probe_is_a_flat_image_so_captioned(folder, capsys):
    product = _product(folder / "displacement.h5", _uniform())
    fig, report = _image(product, folder / "out", capsys)
    # construction: frame 2 less frame 0 is 2 STEP_M = -300 um at every window; the
    # statistics of the image equal to float32 resolution (1e-7 relative)
    d = fig["displacement"]
    assert fig["motion_reference"] == d["motion_reference"] == "probe"
    assert (d["from_frame"], d["to_frame"]) == (0, 2)
    assert d["relative_to"] == "relative to the probe"
    assert d["reference_window"] is None and d["reference_depth_m"] is None
    for key in ("median", "p5", "p95"):
        assert d[key] == pytest.approx(2 * STEP_M, rel=1e-6), key
    assert ("Axial displacement (um) from frame 0 to frame 2, relative to the probe; "
            "+ = away from the probe.") in report
    # the image drawn: flat at -300 um, its title naming the reference
    ax = read_displacement(product).plot(frame=2, reference=0, quantity="displacement")
    image = np.asarray(ax.images[0].get_array())
    assert np.ptp(image) == 0 and image[0, 0] == pytest.approx(2 * STEP_M * 1e6, rel=1e-6)
    assert " ".join(ax.get_title().split()) == (
        "axial displacement relative to the probe, from frame 0 to frame 2 "
        "(t = 0 to 0.02 s)")
    plt.close("all")


@pytest.mark.parametrize("reference, words", [
    ({"motion_reference": "node", "motion_reference_node": NODE},
     "relative to the window at 3.0 mm"),
    ({"motion_reference": "inertial"}, "relative to a reference fixed in space")])
def test_compensated_motion_is_captioned_with_its_reference(folder, capsys, reference, words):
    product = _product(folder / "compensated.h5", _about_node(), **reference)
    fig, report = _image(product, folder / "out", capsys)
    d = fig["displacement"]
    assert fig["motion_reference"] == d["motion_reference"] == reference["motion_reference"]
    assert d["relative_to"] == words
    if reference["motion_reference"] == "node":
        # the window's depth in frame 0: DEPTH_M[4] = 3 mm, by construction
        assert d["reference_window"] == NODE
        assert d["reference_depth_m"] == pytest.approx(3e-3, abs=1e-12)
    else:
        assert d["reference_window"] is None and d["reference_depth_m"] is None
    assert f"Axial displacement (um) from frame 0 to frame 2, {words}; " in report
    # construction: 2 STEP_M (z - z_4) / 1 cm, from +60 um at 1 mm to -225 um at 10.5 mm
    # (the 5th and 95th percentiles of 20 values linearly spread: numpy's, independently)
    want = np.percentile(2 * STEP_M * (DEPTH_M - DEPTH_M[NODE]) / 1e-2, [5, 50, 95])
    assert [d["p5"], d["median"], d["p95"]] == pytest.approx(want, rel=1e-5)
    ax = read_displacement(product).plot(frame=2, quantity="displacement")
    assert words in " ".join(ax.get_title().split())
    assert np.asarray(ax.images[0].get_array())[NODE] == pytest.approx(0, abs=1e-9)
    plt.close("all")
