"""displacement.h5 and the ``vibroelasto track`` command."""
import json

import h5py
import numpy as np
import pytest

from tests.tracking.conftest import DZ_M
from tests.tracking.speckle import GEOMETRY, C_M_S, FS_HZ
from vibroelasto.cli import main
from vibroelasto.errors import CorruptFileError, SchemaError
from vibroelasto.tracking.product import (DisplacementFile, read_displacement,
                                          write_displacement)
from vibroelasto.io.native import NativeRFWriter
from vibroelasto.tracking import TrackingParams, track
from vibroelasto.tracking.params import EDGE_SAMPLES

META = dict(sampling_frequency_hz=FS_HZ, center_frequency_hz=5e6, speed_of_sound_m_s=C_M_S,
            frame_rate_hz=500.0, line_pitch_m=3e-4, start_depth_m=0.002)
# the accelerometer record of the RF file: a 20 Hz vibration of 0.5 m/s^2 (construction)
ACC_M_S2 = 0.5 * np.sin(2 * np.pi * 20.0 * np.arange(30) / 500.0)


@pytest.fixture(scope="module")
def rf_file(tmp_path_factory, vibrating):
    path = tmp_path_factory.mktemp("rf") / "scan.h5"
    rf = vibrating.rf[:30]
    scale = 8000 / np.abs(rf).max()
    with NativeRFWriter(path, n_frames=30, n_lines=12, n_samples=vibrating.n_samples,
                        dtype="int16", metadata=META) as w:
        w.write_frames(0, rf * scale)
        w.write_array("probe_displacement_m", np.linspace(0, 1e-3, 30))
        w.write_array("probe_acceleration_m_s2", ACC_M_S2)
    return path


def test_write_read_round_trip(tmp_path, vibrating):
    p = TrackingParams(window_m=64 * DZ_M, replace_outliers=True, subsample="cosine")
    d = track(vibrating.rf[:6], **GEOMETRY, params=p, frame_rate_hz=500.0,
              probe_displacement_m=np.arange(6.0), probe_acceleration_m_s2=-np.arange(6.0))
    out = write_displacement(tmp_path / "displacement.h5", d)
    back = read_displacement(out)
    for name in ("displacement_m", "correlation", "outlier", "depth_m", "time_s", "lateral_m",
                 "probe_displacement_m", "probe_acceleration_m_s2", "replaced"):
        assert np.array_equal(getattr(back, name), getattr(d, name)), name
    assert back.params == p and back.frame_rate_hz == 500.0
    with h5py.File(out) as f:
        assert f["displacement_m"].dtype == np.float32 and f["displacement_m"].fletcher32
        assert f.attrs["format"] == "vibroelasto.displacement"
        assert f.attrs["created_by"].startswith("vibroelasto ")
        assert f.attrs["tracking_window_m"] == pytest.approx(64 * DZ_M)


def test_reader_rejects_other_and_damaged_files(tmp_path):
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "vibroelasto.rf"
    with pytest.raises(SchemaError, match="expected 'vibroelasto.displacement'"):
        read_displacement(other)
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all" * 10)
    with pytest.raises(CorruptFileError, match="cannot be opened"):
        read_displacement(junk)


def test_track_command_writes_the_product(tmp_path, rf_file, capsys):
    out = tmp_path / "d.h5"
    rc = main(["track", str(rf_file), "--out", str(out), "--window-mm", str(64 * DZ_M * 1e3),
               "--json", "--no-progress"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["n_frames"] == 30 and s["window_samples"] == 64 and s["step_samples"] == 32
    d = read_displacement(out)
    assert d.displacement_m.shape == (30, 12, 46)
    assert d.depth_m[0] == pytest.approx(0.002 + (EDGE_SAMPLES + 31.5) * DZ_M)
    assert d.probe_displacement_m == pytest.approx(np.linspace(0, 1e-3, 30))
    np.testing.assert_array_equal(d.probe_acceleration_m_s2, ACC_M_S2)   # copied, float64
    assert d.source == str(rf_file)
    assert 0 <= s["outlier_fraction"] < 0.05


def test_track_command_options_and_usage_errors(tmp_path, rf_file, capsys):
    out = tmp_path / "d.h5"
    rc = main(["track", str(rf_file), "--out", str(out), "--no-guided", "--subsample",
               "parabolic", "--mode", "reference", "--no-progress"])
    assert rc == 0
    d = read_displacement(out)
    assert not d.params.guided and d.params.subsample == "parabolic"
    assert d.params.mode == "reference"
    assert "frame pairs/s" in capsys.readouterr().out
    assert main(["track", str(rf_file), "--out", str(tmp_path / "x.h5"), "--overlap",
                 "1.5"]) == 2
    assert "overlap=1.5 must be in [0, 1)" in capsys.readouterr().err
    assert main(["track", str(rf_file), "--out", str(tmp_path / "x.h5"), "--search-mm",
                 "0"]) == 2
    assert main(["track", str(rf_file), "--out", str(tmp_path / "x.h5"), "--window-mm",
                 "40"]) == 2
    assert "longer than the line" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()
    assert main(["track", str(tmp_path / "missing.h5"), "--out", str(out)]) == 1


def test_probe_records_through_the_writer_of_an_open_product(tmp_path, vibrating):
    d = track(vibrating.rf[:6], **GEOMETRY, frame_rate_hz=500.0,
              params=TrackingParams(window_m=64 * DZ_M),
              probe_acceleration_m_s2=np.linspace(-1, 1, 6))
    src_path = write_displacement(tmp_path / "d.h5", d)
    with DisplacementFile(src_path) as src:
        np.testing.assert_array_equal(src.probe_acceleration_m_s2, np.linspace(-1, 1, 6))
        assert src.probe_displacement_m is None
        # another product on the same grid: records only where given
        with src.writer(tmp_path / "a.h5", probe_acceleration_m_s2=np.full(6, 0.25)) as w:
            for first, disp, corr, out, rep in src.iter_blocks(w.chunk_frames):
                w.write_block(first, disp, corr, out, rep)
        with src.writer(tmp_path / "none.h5") as w:
            for first, disp, corr, out, rep in src.iter_blocks(w.chunk_frames):
                w.write_block(first, disp, corr, out, rep)
        with pytest.raises(ValueError, match=r"probe_acceleration_m_s2 has shape \(5,\), "
                                             r"expected \(6,\)"):
            src.writer(tmp_path / "bad.h5", probe_acceleration_m_s2=np.zeros(5))
    np.testing.assert_array_equal(read_displacement(tmp_path / "a.h5").probe_acceleration_m_s2,
                                  np.full(6, 0.25))
    assert read_displacement(tmp_path / "none.h5").probe_acceleration_m_s2 is None
    assert not (tmp_path / "bad.h5").exists()
    with h5py.File(src_path, "a") as f:
        del f["probe_acceleration_m_s2"]
        f["probe_acceleration_m_s2"] = np.zeros(4)
    with pytest.raises(SchemaError, match=r"/probe_acceleration_m_s2 has shape \(4,\), "
                                          r"expected \(6,\)"):
        read_displacement(src_path)


def test_track_writes_the_quality_figures(tmp_path, rf_file, capsys):
    out = tmp_path / "d.h5"
    assert main(["track", str(rf_file), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "false peaks" in printed
    with h5py.File(out) as f:
        flags = f["outlier"][1:]
        assert f.attrs["quality_flagged_fraction"] == pytest.approx(flags.mean())
        assert 0 <= f.attrs["quality_false_peak_fraction"] <= 1
        # c / f0 / 4 of the scan
        with h5py.File(rf_file) as s:
            q = s.attrs["speed_of_sound_m_s"] / s.attrs["center_frequency_hz"] / 4
        assert f.attrs["quality_false_peak_threshold_m"] == pytest.approx(q)
