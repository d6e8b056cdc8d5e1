"""The identify stage, compensation, results.h5 and the ``identify`` command."""

import h5py
import numpy as np
import pytest

from tests.identification._chain import thesis_chain, thesis_motion
from tests.identification._params import chain_params, per_window_flags
from vibroelasto import cli
from vibroelasto.errors import ConfigError, InputError, PhysicalRangeError, SchemaError
from vibroelasto.identification import (CompensationParams, compensate,
                                        compensate_array, identify, identify_array)
from vibroelasto.tracking.product import write_displacement
from vibroelasto.identification.product import read_results, write_results
from vibroelasto.tracking import Displacements, TrackingParams

FS = 500.0


@pytest.fixture(scope="module")
def motion():
    rel, probe, truth, dt = thesis_motion(probe_amplitude_m=1e-3)
    return rel, probe, truth


def _disp(rel, probe=None, lines=2):
    x = np.repeat(rel[:, None, :], lines, axis=1).astype(np.float32)
    n = x.shape[0]
    return Displacements(displacement_m=x, correlation=np.ones_like(x),
                         outlier=np.zeros(x.shape, bool), depth_m=np.arange(x.shape[2]) * 8e-3,
                         time_s=np.arange(n) / FS, lateral_m=np.arange(lines) * 3e-4,
                         frame_rate_hz=FS, params=TrackingParams(), probe_displacement_m=probe)


def test_identify_msd_vp_external_probe_on_displacements(motion):
    rel, probe, truth = motion
    res = identify(_disp(rel, probe), chain_params(method="msd-vp", probe="external"))
    # one axis order: (n_elements, n_lines) for every per-element array
    assert res.mass.shape == res.damping.shape == res.stiffness.shape == (5, 2)
    assert np.isnan(res.mass[0]).all()                         # node 0's mass: not identified
    # float32 storage of 1 mm motion rounds at 6e-11 m, far below the 0.3 um noise
    np.testing.assert_allclose(res.stiffness[:, 0], truth["stiffness"], rtol=0.02)
    np.testing.assert_allclose(res.damping[:, 0], truth["damping"], rtol=0.10)
    np.testing.assert_allclose(res.mass[1:, 0], truth["mass"], rtol=0.25)
    np.testing.assert_array_equal(res.relative_stiffness, res.stiffness)
    assert res.converged and res.line_converged.all() and res.probe_model == "external"
    # the probe acceleration returned is the record's, filtered like the tissue: the
    # band-pass (2 Hz to the cutoff it chose)'s gain at 15 Hz is exp(-ln2 (15/fc)^2 / 2) -
    # exp(-ln2 (15/2)^2 / 2) (BandpassFilter docstring)
    w = 2 * np.pi * 15.0
    fc = res.cutoff_hz
    gain = np.exp(-np.log(2) * (15 / fc) ** 2 / 2) - np.exp(-np.log(2) * 7.5 ** 2 / 2)
    mid = res.probe_acceleration[500:1500, 0]                  # (n_frames, n_lines)
    assert np.abs(mid).max() == pytest.approx(1e-3 * w * w * gain, rel=0.01)


def test_identify_msd_ls_with_band_limited_probe(motion):
    rel, _, truth = motion
    res = identify_array(rel[:, None, :], frame_rate_hz=FS, depth_m=np.arange(6) * 8e-3,
                         params=chain_params(method="msd-ls", probe_band_hz=(14, 16)))
    np.testing.assert_allclose(res.stiffness[:, 0], truth["stiffness"], rtol=0.02)
    assert res.history["delta_m"].shape == (1, 50)
    assert res.converged and res.line_converged[0]


def test_rigid_boundary_gives_the_probe_motion():
    # construction: a seventh node fixed in space (the chain's boundary) moves by -probe
    # relative to the probe; with it the deepest element and mass 5 are identifiable too
    rel, probe, _, _ = thesis_motion(probe_amplitude_m=1e-3)
    m, b, k = thesis_chain()
    x = np.concatenate([rel, -probe[:, None]], axis=1)[:, None, :]
    res = identify_array(x, frame_rate_hz=FS, depth_m=np.arange(7) * 8e-3,
                         params=chain_params(method="msd-vp", probe="rigid-boundary"))
    np.testing.assert_allclose(res.stiffness[:, 0], k / k[0], rtol=0.02)
    np.testing.assert_allclose(res.damping[:, 0], b / k[0], rtol=0.10)
    np.testing.assert_allclose(res.mass[1:, 0], m[1:] / k[0], rtol=0.25)


def test_compensation_modes(motion):
    rel, probe, _ = motion
    d = _disp(rel, probe)
    ref = compensate(d, CompensationParams(mode="reference-node"))
    assert np.all(ref.displacement_m[:, :, 0] == 0)
    assert (ref.motion_reference, ref.motion_reference_node) == ("node", 0)
    assert ref.tracked is d                                   # the motion it came from
    ext = compensate(d, CompensationParams(mode="external"))
    assert ext.motion_reference == "inertial"                # the new reference is fixed
    for c in (ref, ext):                                      # the record still describes
        np.testing.assert_array_equal(c.probe_displacement_m, probe)  # the probe
    with pytest.raises(SchemaError, match="already compensated"):
        compensate(ref)
    # construction: relative = absolute - probe, so + probe gives the absolute motion back,
    # and a node fixed in space (absolute 0) gives it too
    absolute = compensate_array(rel[:, None, :], CompensationParams(mode="external"),
                                probe_displacement_m=probe)
    np.testing.assert_allclose(absolute[:, 0, :], rel + probe[:, None])
    fixed = np.concatenate([rel, -probe[:, None]], axis=1)[:, None, :]
    np.testing.assert_allclose(compensate_array(fixed, CompensationParams("rigid-boundary")),
                               fixed + probe[:, None, None], atol=1e-15)
    with pytest.raises(SchemaError, match="probe displacement record"):
        compensate(_disp(rel), CompensationParams(mode="external"))
    with pytest.raises(ConfigError, match="mode="):
        CompensationParams(mode="bone")


def test_bad_input_errors(motion):
    rel, _, _ = motion
    depth = np.arange(6) * 8e-3
    run = lambda x, **kw: identify_array(x, frame_rate_hz=kw.pop("fs", FS),  # noqa: E731
                                         depth_m=kw.pop("depth", depth),
                                         params=chain_params(**kw))
    bad = rel[:, None, :].copy()
    bad[10, 0, 3] = np.nan
    with pytest.raises(PhysicalRangeError, match="displacement_m holds 1 non-finite"):
        run(bad)
    with pytest.raises(InputError, match="1 element"):
        run(rel[:, None, :2], depth=depth[:2])
    with pytest.raises(InputError, match="too few frames"):
        run(rel[:8, None, :], method="msd-vp", derivative="kalman")
    # the band-pass's 2 Hz high-pass spoils 4 sigma = 0.265 s at each end (133 frames at
    # 500 frames/s): a record must be longer than four of those
    with pytest.raises(InputError, match="spoils 133 frames .* record more than 1.06 s"):
        run(rel[:500, None, :], method="msd-ls")
    with pytest.raises(InputError, match="the most it allows at 30 frames/s"):
        run(rel[:, None, :], method="msd-ls", fs=30.0, cutoff_hz=20.0)
    with pytest.raises(InputError, match="Nyquist"):
        run(rel[:, None, :], method="msd-ls", probe_band_hz=(10, 300))
    with pytest.raises(InputError, match="at least 4"):
        run(rel[:, None, :3], depth=depth[:3], method="msd-vp")
    with pytest.raises(ConfigError, match="method="):
        chain_params(method="fem-3d")


def test_results_round_trip(tmp_path, motion):
    rel, _, _ = motion
    res = identify_array(rel[:, None, :], frame_rate_hz=FS, depth_m=np.arange(6) * 8e-3,
                         params=chain_params(method="msd-ls", max_iter=3))
    path = write_results(tmp_path / "r.h5", res)
    back = read_results(path)
    for name in ("relative_stiffness", "coherence", "mass", "damping", "stiffness",
                 "probe_acceleration", "line_converged", "line_iterations", "band_hz",
                 "node_depth_m"):
        np.testing.assert_array_equal(getattr(back, name), getattr(res, name))
    np.testing.assert_array_equal(back.history["delta_m"], res.history["delta_m"])
    for name in ("converged", "n_iterations", "message", "notes", "probe", "node_stride",
                 "motion_reference", "cutoff_hz", "instruments", "params", "method",
                 "normalisation"):
        assert getattr(back, name) == getattr(res, name), name
    assert not back.converged and not back.line_converged[0]   # 3 iterations: reported
    assert back.message == "1 of 1 lines did not converge within 3 iterations (history): " \
        "lines 0"
    with h5py.File(path) as f:
        assert f["relative_stiffness"].fletcher32 and f["mass"].chunks
        assert f["mass"].attrs["axes"] == "element, line"
        assert "k_1 = 1" in f.attrs["normalisation"]
        assert f.attrs["created_by"].startswith("vibroelasto")
    assert [p.name for p in tmp_path.iterdir()] == ["r.h5"]    # no temporary left


def test_identify_command(tmp_path, motion, capsys):
    rel, probe, truth = motion
    write_displacement(tmp_path / "d.h5", _disp(rel, probe))
    out = tmp_path / "r.h5"
    # --probe auto (default) uses the file's probe record
    assert cli.main(["identify", str(tmp_path / "d.h5"), *per_window_flags("msd-vp"),
                     "--method", "msd-vp", "--out",
                     str(out), "--json"]) == 0
    assert '"lines_converged": 2' in capsys.readouterr().out
    back = read_results(out)
    assert back.probe.model == "external"
    np.testing.assert_allclose(back.stiffness[:, 1], truth["stiffness"], rtol=0.02)
    np.testing.assert_allclose(back.damping[:, 1], truth["damping"], rtol=0.10)
    np.testing.assert_allclose(back.mass[1:, 1], truth["mass"], rtol=0.25)
    assert cli.main(["identify", str(tmp_path / "d.h5"), *per_window_flags(),
                     "--out", str(tmp_path / "t.h5")]) == 0
    assert read_results(tmp_path / "t.h5").transfer_magnitude is not None
    write_displacement(tmp_path / "n.h5", _disp(rel))        # no probe record
    assert cli.main(["identify", str(tmp_path / "n.h5"), *per_window_flags("msd-ls"),
                     "--method", "msd-ls", "--probe",
                     "unknown", "--out", str(tmp_path / "n_r.h5")]) == 0
    assert "nearly degenerate" in capsys.readouterr().out
    # the default (--probe auto) finds the 15 Hz tone's band instead and says so
    assert cli.main(["identify", str(tmp_path / "n.h5"), *per_window_flags("msd-vp"),
                     "--method", "msd-vp", "--out",
                     str(tmp_path / "n_a.h5")]) == 0
    assert "band(s) found in the data" in capsys.readouterr().out
    auto = read_results(tmp_path / "n_a.h5")
    assert auto.probe.band_source == "detected"
    lo, hi = auto.probe.bands_hz[0]
    assert lo < 15.0 < hi                                      # construction: 15 Hz probe tone
    np.testing.assert_allclose(auto.stiffness[:, 0], truth["stiffness"], rtol=0.02)
    np.testing.assert_allclose(auto.damping[:, 0], truth["damping"], rtol=0.10)
    np.testing.assert_allclose(auto.mass[1:, 0], truth["mass"], rtol=0.25)
    # a flag of another method is refused, naming the flag (exit 2, before any work)
    assert cli.main(["identify", str(tmp_path / "n.h5"), "--probe", "external",
                     "--out", str(tmp_path / "p.h5")]) == 2
    err = capsys.readouterr().err
    assert "--probe: probe is an option of the MSD methods" in err and "method='auto' never picks" in err
    bad = rel.copy()
    bad[5, 2] = np.nan
    write_displacement(tmp_path / "bad.h5", _disp(bad))
    assert cli.main(["identify", str(tmp_path / "bad.h5"), *per_window_flags(),
                     "--out", str(tmp_path / "x.h5")]) == 1
    assert "non-finite" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()


def test_a_results_product_of_format_1_is_refused_with_the_command_that_rewrites_it(
        tmp_path, motion):
    rel, _, _ = motion
    res = identify_array(rel[:, None, :], frame_rate_hz=FS, depth_m=np.arange(6) * 8e-3,
                         params=chain_params())
    path = write_results(tmp_path / "r.h5", res)
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = 1        # as an earlier vibroelasto wrote it
    with pytest.raises(SchemaError, match=r"format_version=1 is not supported .*identify the "
                                          r"motion again \(`vibroelasto identify` or `run`\)"):
        read_results(path)


def test_a_result_is_described_in_one_line_and_keeps_its_parameters(motion):
    rel, _, _ = motion
    res = identify_array(rel[:, None, :], frame_rate_hz=FS, depth_m=np.arange(6) * 8e-3,
                         params=chain_params(method="msd-ls", max_iter=3))
    # construction: 6 windows 8 mm apart, every one a node: 5 elements centred at 4-36 mm
    assert repr(res) == "<IdentificationResult msd-ls | 5 elements x 1 lines | 4.0-36.0 mm " \
        "| NOT converged>"
    assert res.params.msd.max_iter == 3 and res.params.method == "msd-ls"
    assert res.probe_model == "unknown" and "band" in res.probe.reason
    assert res.element_m == pytest.approx(8e-3)
