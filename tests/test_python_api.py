"""The Python API as a notebook uses it: the top-level functions, one-line reprs, frame
indexing, ``.plot()`` returning matplotlib Axes, options as keywords, the same numbers as
the commands."""
import dataclasses
import subprocess
import sys

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

import vibroelasto as ve                                     # noqa: E402
from vibroelasto.errors import ConfigError                   # noqa: E402


@pytest.fixture(scope="module")
def scan_file(tmp_path_factory):
    # a small chain scan: 8 lines, 2 s at 100 frames/s (the TF band needs two 1 s Welch
    # segments), the three-layer phantom, with an accelerometer record
    path = tmp_path_factory.mktemp("api") / "scan.h5"
    ve.simulate(path, n_lines=8, duration_s=2.0, frame_rate_hz=100.0, seed=2,
                probe_acceleration=True).close()
    return path


@pytest.fixture(scope="module")
def session(scan_file):
    """The issue's notebook: read without a ``with`` block, track, compensate, identify."""
    scan = ve.read_rf(scan_file)
    d = ve.track(scan)
    r = ve.identify(ve.compensate(d))
    yield scan, d, r
    scan.close()


def test_the_notebook_session_gives_objects_with_short_reprs(session):
    scan, d, r = session
    for obj in (scan, d, r):
        text = repr(obj)
        assert len(text) < 200 and "\n" not in text, text
    assert repr(r).startswith("<IdentificationResult tf | ")
    assert f"{r.n_elements} elements x 8 lines" in repr(r)
    assert repr(scan).startswith("<RFScan 200 frames x 8 lines x ")
    assert r.converged is True and r.n_iterations == 0 and r.message


def test_frames_are_indexed_like_a_sequence(session):
    scan, _, _ = session
    np.testing.assert_array_equal(scan[3], scan.frames(3, 4)[0])
    np.testing.assert_array_equal(scan[-1], scan.frames(scan.n_frames - 1)[0])
    np.testing.assert_array_equal(scan.rf[5], scan.frames(5, 6)[0])     # the source too
    pair = scan[0:2]
    assert (pair.n_frames, pair.n_lines, pair.sampling_frequency_hz) == \
        (2, scan.n_lines, scan.sampling_frequency_hz)
    np.testing.assert_array_equal(pair.frames(), scan.frames(0, 2))
    later = scan[10:20]
    np.testing.assert_array_equal(later.frames(), scan.frames(10, 20))
    np.testing.assert_array_equal(later.probe_acceleration_m_s2,
                                  scan.probe_acceleration_m_s2[10:20])
    np.testing.assert_array_equal(later.truth.probe_displacement_m,
                                  scan.truth.probe_displacement_m[10:20])
    np.testing.assert_array_equal(later.truth.node_displacement_m.read(0, 10),
                                  scan.truth.node_displacement_m.read(10, 20))
    with pytest.raises(IndexError, match="without a step"):
        scan[0:10:2]
    with pytest.raises(IndexError, match="outside the 200 frames"):
        scan[200]
    with pytest.raises(TypeError, match="frame number or a slice"):
        scan["a"]


def test_a_pair_tracks_as_the_first_two_frames_of_the_scan(session):
    scan, d, _ = session
    # construction: tracking frames 0-1 alone is the first step of tracking the scan
    pair = ve.track(scan[0:2])
    np.testing.assert_array_equal(pair.displacement_m, d.displacement_m[:2])


def test_plots_return_axes_in_mm_at_true_aspect(session):
    import matplotlib.pyplot as plt

    scan, d, r = session
    try:
        for ax in (scan.plot(), d.plot(), r.plot(), d.plot(quantity="displacement"),
                   r.plot(quantity="coherence")):
            assert isinstance(ax, matplotlib.axes.Axes)
            assert ax.get_xlabel() == "lateral position (mm)"
            assert ax.get_ylabel() == "depth (mm)"
            top, bottom = ax.get_ylim()
            assert top > bottom                                   # depth grows downwards
            assert ax.get_aspect() == 1.0                         # 1 mm = 1 mm
        ax = r.plot()
        z = r.element_depth_m * 1e3
        assert ax.get_ylim()[0] > z.max() and ax.get_ylim()[1] < z.min()
        # a colour bar, in the quantity's units
        assert "relative stiffness" in ax.figure.axes[-1].get_ylabel()
        # on an axes of the user's (a subplot): drawn there
        fig, axes = plt.subplots(1, 2)
        assert scan.plot(ax=axes[0]) is axes[0] and r.plot(ax=axes[1]) is axes[1]
        with pytest.raises(ConfigError, match="quantity='masses' must be one of .*did you mean 'mass'"):
            r.plot(quantity="masses")
        with pytest.raises(ValueError, match="has none"):
            r.plot(quantity="mass")
    finally:
        plt.close("all")


def test_an_option_of_another_method_is_refused_naming_it(session):
    _, d, _ = session
    with pytest.raises(ConfigError, match="probe is an option of the MSD methods .* not of "
                                          "method='tf'"):
        ve.identify(ve.compensate(d), method="tf", probe="external")
    with pytest.raises(ConfigError, match="element_m is an option of the MSD methods .* and method 'fem', not of method='tf'"):
        ve.identify(d, method="tf", element_m=1e-3)
    with pytest.raises(ConfigError, match="'bandhz' is not an option of method='tf' .*did "
                                          "you mean 'band_hz'"):
        ve.identify(d, method="tf", bandhz=(1, 2))
    # the default, method 'auto', names the methods it may pick
    with pytest.raises(ConfigError, match="'bandhz' is not an option of method='auto' "
                                          r"\(of tf or fem.*did you mean 'band_hz'"):
        ve.identify(d, bandhz=(1, 2))
    with pytest.raises(ConfigError, match="is not an option of tracking"):
        ve.track(None, window=1e-3)


def test_options_as_keywords_give_the_params_object(session):
    _, d, r = session
    from vibroelasto.identification import IdentificationParams, TFParams

    c = ve.compensate(d)
    a = ve.identify(c, method="tf", band_hz=(5.0, 8.0))
    b = ve.identify(c, IdentificationParams(method="tf", tf=TFParams(band_hz=(5.0, 8.0))))
    np.testing.assert_array_equal(a.relative_stiffness, b.relative_stiffness)
    assert a.params == b.params and a.params.tf.band_hz == (5.0, 8.0)
    # the default picks tf for this scan's few lines, and says so
    assert d.displacement_m.shape[1] < 16
    assert r.params == IdentificationParams(method="tf")
    assert r.notes[0].startswith("method 'auto' chose tf")


def test_msd_takes_the_tracked_motion_a_compensated_one_came_from(session):
    # the rule of `vibroelasto run`: the MSD methods identify the motion relative to the
    # probe (displacement.h5), not the reference-node compensated motion
    _, d, _ = session
    direct = ve.identify(d, method="msd-ls", max_iter=5)
    via = ve.identify(ve.compensate(d), method="msd-ls", max_iter=5)
    np.testing.assert_array_equal(direct.stiffness, via.stiffness)
    assert "identified the tracked motion" in via.notes[0]
    bare = dataclasses.replace(ve.compensate(d), tracked=None)   # as read from a file
    with pytest.raises(ConfigError, match="relative to node 0 of each line"):
        ve.identify(bare, method="msd-ls")


@pytest.mark.slow                 # over a second
def test_the_library_and_the_command_give_the_same_result(session, scan_file, tmp_path):
    from vibroelasto.identification.product import read_results

    _, _, r = session
    out = tmp_path / "run"
    subprocess.run([sys.executable, "-m", "vibroelasto", "run", str(scan_file), "--out",
                    str(out), "--set", "image.dpi=30"], check=True, capture_output=True)
    cli = read_results(out / "results.h5")
    np.testing.assert_array_equal(cli.relative_stiffness, r.relative_stiffness)
    assert cli.params == r.params and cli.converged == r.converged


def test_tracking_quality_is_measured_by_the_library_as_by_the_command(session, scan_file,
                                                                       tmp_path):
    from vibroelasto.tracking.product import read_displacement

    _, d, _ = session
    assert main_track(scan_file, tmp_path / "d.h5") == 0
    cli = read_displacement(tmp_path / "d.h5")
    assert cli.quality == d.quality
    assert d.quality.flagged_fraction is not None and d.quality.consistency_pairs > 0
    np.testing.assert_array_equal(cli.lateral_shift_m, d.lateral_shift_m)


def main_track(path, out):
    from vibroelasto import cli

    return cli.main(["track", str(path), "--out", str(out)])


def test_import_is_light():
    # `import vibroelasto` loads no stage, no numba, no matplotlib: the top-level functions
    # are imported when first used
    code = ("import sys, vibroelasto; heavy = [m for m in ('numba', 'matplotlib', 'scipy', "
            "'h5py', 'vibroelasto.io', 'vibroelasto.tracking') if m in sys.modules]; "
            "print(heavy); vibroelasto.identify; print('vibroelasto.identification' in "
            "sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True).stdout.split("\n")
    assert out[0] == "[]" and out[1] == "True"


def test_the_old_name_of_the_motion_reference_node_is_read_with_a_warning(session):
    _, d, _ = session
    c = ve.compensate(d)
    with pytest.warns(FutureWarning, match="now motion_reference_node"):
        assert c.reference_node == c.motion_reference_node == 0
