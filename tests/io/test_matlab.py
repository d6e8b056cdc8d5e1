"""MATLAB .mat v5 (scipy.io.savemat) and v7.3 (h5py-built), options and sidecars."""
import os
import struct

import h5py
import numpy as np
import pytest
import scipy.io

from vibroelasto.errors import ConfigError, InputError, SchemaError
from vibroelasto.io import detect_format, read_rf
from vibroelasto.testing import mat73_header, write_mat_v5_fixture, write_mat_v73_fixture


def _mat_meta(meta):
    return {k: float(v) for k, v in meta.items()}


@pytest.mark.parametrize("compress", [False, True])
def test_v5_savemat_defaults(tmp_path, ramp, meta, compress):
    # MATLAB users keep one A-line per column: rf is [n_samples x n_lines x n_frames]
    path = tmp_path / "scan.mat"
    scipy.io.savemat(path, {"rf": np.transpose(ramp, (2, 1, 0)), **_mat_meta(meta)},
                     do_compression=compress)
    assert detect_format(path) == "mat"
    with read_rf(path) as s:
        assert s.shape == ramp.shape
        np.testing.assert_array_equal(s.frames(), ramp)
        assert s.metadata() == meta
        assert s.defaults_used == ()
        assert s.format == "mat"


def test_v5_names_axis_order_and_scale_from_a_sidecar(tmp_path, ramp, meta):
    path = tmp_path / "scan.mat"
    scipy.io.savemat(path, {"RF": ramp.astype(np.float64),       # frames x lines x samples
                            "fs_MHz": 40.0, "f0_MHz": 5.0, "fps": 30.0,
                            "acq": {"pitch_mm": 0.25}})
    (tmp_path / "scan.toml").write_text(
        'rf_variable = "RF"\naxis_order = "frames,lines,samples"\n'
        "speed_of_sound_m_s = 1500\n"
        '[variables]\nsampling_frequency_hz = "fs_MHz"\ncenter_frequency_hz = "f0_MHz"\n'
        'frame_rate_hz = "fps"\nline_pitch_m = "acq.pitch_mm"\n'
        "[scale]\nsampling_frequency_hz = 1e6\ncenter_frequency_hz = 1e6\n"
        "line_pitch_m = 1e-3\n")
    with read_rf(path) as s:
        np.testing.assert_array_equal(s.frames(), ramp)
        assert s.sampling_frequency_hz == 40e6 and s.center_frequency_hz == 5e6
        assert s.frame_rate_hz == 30.0 and s.speed_of_sound_m_s == 1500.0
        assert s.line_pitch_m == pytest.approx(2.5e-4, rel=1e-15)
        assert s.defaults_used == ("start_depth_m=0",)
    # options given to read_rf win over the sidecar
    with read_rf(path, speed_of_sound_m_s=1560.0) as s:
        assert s.speed_of_sound_m_s == 1560.0


def test_v73_built_with_h5py(tmp_path, ramp, meta):
    # MATLAB v7.3 = HDF5 after a 512-byte user block holding the text header;
    # MATLAB size [n_samples x n_lines x n_frames] is h5py shape (n_frames, n_lines, n_samples)
    path = tmp_path / "scan.mat"
    with h5py.File(path, "w", userblock_size=512) as f:
        f["rf"] = ramp.astype(np.float64)
        f["rf"].attrs["MATLAB_class"] = np.bytes_("double")
        for k, v in meta.items():
            f[k] = np.array([[v]])
            f[k].attrs["MATLAB_class"] = np.bytes_("double")
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 "
                 b"2024 HDF5 schema 1.00 .".ljust(116) + b" " * 8 + b"\x00\x02IM")
    assert detect_format(path) == "mat"
    with read_rf(path) as s:
        assert s.shape == ramp.shape
        assert not s.rf.in_memory                       # frames stay in the file
        np.testing.assert_array_equal(s.frames(1, 3), ramp[1:3])
        assert s.metadata() == meta


def test_v73_axis_order_option(tmp_path, ramp, meta):
    # MATLAB size [n_frames x n_lines x n_samples] -> h5py (n_samples, n_lines, n_frames)
    path = tmp_path / "scan.mat"
    with h5py.File(path, "w", userblock_size=512) as f:
        f["data"] = np.transpose(ramp, (2, 1, 0))
        for k, v in meta.items():
            f[k] = np.array([[v]])
    with open(path, "r+b") as fh:
        fh.write(mat73_header())
    with read_rf(path, rf_variable="data", axis_order="frames lines samples") as s:
        np.testing.assert_array_equal(s.frames(), ramp)


def test_fixture_writers(tmp_path, rf, meta):
    for writer in (write_mat_v5_fixture, write_mat_v73_fixture):
        path = writer(tmp_path / f"{writer.__name__}.mat", rf, meta)
        with read_rf(path) as s:
            np.testing.assert_array_equal(s.frames(), rf)
            assert s.metadata() == meta


def test_missing_metadata_names_the_variable(tmp_path, ramp, meta):
    path = tmp_path / "scan.mat"
    del meta["frame_rate_hz"]
    scipy.io.savemat(path, {"rf": np.transpose(ramp, (2, 1, 0)), **_mat_meta(meta)})
    with pytest.raises(SchemaError, match="frame_rate_hz is missing \\(no scalar variable "
                                          "'frame_rate_hz' in the file; give --frame-rate "
                                          "HZ\\).*--option NAME=VALUE"):
        read_rf(path)


def test_missing_rf_lists_variables(tmp_path, meta):
    path = tmp_path / "scan.mat"
    scipy.io.savemat(path, {"RFdata": np.zeros((4, 3, 2)), **_mat_meta(meta)})
    with pytest.raises(SchemaError, match="no variable 'rf'.*'RFdata'"):
        read_rf(path)


def test_logical_rf_in_v73_is_refused(tmp_path, meta):
    path = tmp_path / "scan.mat"
    with h5py.File(path, "w") as f:
        f["rf"] = np.ones((3, 2, 8), dtype=np.uint8)
        f["rf"].attrs["MATLAB_class"] = np.bytes_("logical")
    with pytest.raises(SchemaError, match="MATLAB class logical"):
        read_rf(path)


def test_unknown_option_and_sidecar_key(tmp_path, rf, meta):
    path = write_mat_v5_fixture(tmp_path / "scan.mat", rf, meta)
    with pytest.raises(ConfigError, match="unknown reader option 'rf_var'"):
        read_rf(path, rf_var="x")
    (tmp_path / "scan.toml").write_text('speed_of_sound = 1540\n')
    with pytest.raises(ConfigError, match="unknown reader option 'speed_of_sound'.*sidecar"):
        read_rf(path)
    (tmp_path / "scan.toml").write_text('[variables]\nfs = "x"\n')
    with pytest.raises(ConfigError, match="unknown field 'fs' in option variables"):
        read_rf(path)
    (tmp_path / "scan.toml").write_text('speed_of_sound_m_s = = 1\n')
    with pytest.raises(ConfigError, match="not valid TOML"):
        read_rf(path)


def test_links_out_of_the_folder_are_refused(tmp_path, rf, meta):
    outside, inside = tmp_path / "outside", tmp_path / "data"
    outside.mkdir()
    inside.mkdir()
    real = write_mat_v5_fixture(outside / "scan.mat", rf, meta)
    os.symlink(real, inside / "scan.mat")
    with pytest.raises(InputError, match="link to .*outside its folder"):
        read_rf(inside / "scan.mat")
    # a sidecar found beside the input must not lead out either
    own = write_mat_v5_fixture(inside / "own.mat", rf, meta)
    (outside / "own.toml").write_text("speed_of_sound_m_s = 1500\n")
    os.symlink(outside / "own.toml", inside / "own.toml")
    with pytest.raises(InputError, match="sidecar is a link"):
        read_rf(own)
    # a link within the folder is fine
    os.unlink(inside / "own.toml")
    os.symlink(own, inside / "alias.mat")
    with read_rf(inside / "alias.mat") as s:
        np.testing.assert_array_equal(s.frames(), rf)


def test_truncated_v5(tmp_path, rf, meta):
    path = write_mat_v5_fixture(tmp_path / "scan.mat", rf, meta)
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError, match="truncated|damaged"):
        with read_rf(path) as s:
            s.frames()


# -- a big-endian v5 file, built byte by byte -----------------------------------------------
# scipy.io.savemat writes little-endian only. The layout (MATLAB "MAT-File Format", level 5):
# a 128-byte header (116 bytes of text, 8 of subsystem offset, version 0x0100 and the
# endian indicator, "MI" when the file is big-endian), then one miMATRIX element per
# variable: array flags, dimensions, name, real part, each a tag (type, bytes) padded to 8.
MI_INT8, MI_INT16, MI_INT32, MI_UINT32, MI_DOUBLE, MI_MATRIX = 1, 3, 5, 6, 9, 14
MX_DOUBLE, MX_INT16 = 6, 10


def _element(mdtype: int, data: bytes) -> bytes:
    return struct.pack(">II", mdtype, len(data)) + data + b"\0" * (-len(data) % 8)


def _be_matrix(name: str, array: np.ndarray) -> bytes:
    mi, mx, fmt = {np.dtype(np.int16): (MI_INT16, MX_INT16, ">i2"),
                   np.dtype(np.float64): (MI_DOUBLE, MX_DOUBLE, ">f8")}[array.dtype]
    dims = array.shape if array.ndim >= 2 else (1, array.size)
    body = (_element(MI_UINT32, struct.pack(">II", mx, 0))
            + _element(MI_INT32, struct.pack(f">{len(dims)}i", *dims))
            + _element(MI_INT8, name.encode("ascii"))
            + _element(mi, np.asarray(array, dtype=fmt).tobytes(order="F")))
    return _element(MI_MATRIX, body)


def write_big_endian_v5(path, variables: dict):
    text = b"MATLAB 5.0 MAT-file, big-endian, built by a test".ljust(116, b" ")
    head = text + b"\0" * 8 + struct.pack(">H", 0x0100) + b"MI"
    path.write_bytes(head + b"".join(_be_matrix(k, np.asarray(v)) for k, v in
                                     variables.items()))
    return path


def test_a_big_endian_v5_file_reads_as_written(tmp_path, ramp, meta):
    # MATLAB order [n_samples x n_lines x n_frames] as in test_v5_savemat_defaults; the
    # ramp's values tell each sample's position, so a byte-swapped or mis-ordered read fails
    rf = np.transpose(ramp, (2, 1, 0))
    path = write_big_endian_v5(tmp_path / "be.mat", {
        "rf": rf, **{k: np.array([[v]], dtype=np.float64) for k, v in _mat_meta(meta).items()}})
    assert path.read_bytes()[126:128] == b"MI"
    # an independent reader of the same bytes (scipy's own) sees the construction
    np.testing.assert_array_equal(scipy.io.loadmat(path)["rf"], rf)
    with read_rf(path) as s:
        assert s.shape == ramp.shape
        np.testing.assert_array_equal(s.frames(), ramp)
        assert s.metadata() == meta


def test_a_big_endian_v5_tag_past_the_end_is_truncation(tmp_path, ramp, meta):
    path = write_big_endian_v5(tmp_path / "be.mat", {"rf": np.transpose(ramp, (2, 1, 0))})
    raw = path.read_bytes()
    path.write_bytes(raw[:-64])          # the last 64 bytes of the only element cut off
    with pytest.raises(InputError, match=r"data element 0 \(at byte 128\) declares "
                                         r"[\d,]+ bytes but the file ends .* truncated"):
        read_rf(path)
