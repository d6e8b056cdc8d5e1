"""The bad inputs of issue 2: each raises its typed error with a message naming the
problem; through the CLI it exits 1 with one line on stderr and leaves no file behind."""
import h5py
import numpy as np
import pytest

from vibroelasto import cli
from vibroelasto.errors import (CorruptFileError, InputError, PhysicalRangeError, SchemaError,
                                UnsupportedFormatError)
from vibroelasto.io import RFScan, read_rf, write_native
from vibroelasto.testing import EXAMPLE_METADATA, example_rf, write_uff_fixture

from .conftest import listing

META = EXAMPLE_METADATA
RF = example_rf(4, 8, 64, seed=3)


def _native(path, rf=RF, drop=None, **attrs):
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "vibroelasto.rf"
        f.attrs["format_version"] = 1
        for k, v in {**META, **attrs}.items():
            if k != drop:
                f.attrs[k] = v
        f["rf"] = rf
    return path


def _good(path):
    return write_native(path, RFScan(rf=RF, **META))


def truncated_half(p):
    raw = _good(p / "scan.h5").read_bytes()
    (p / "scan.h5").write_bytes(raw[: len(raw) // 2])
    return p / "scan.h5", CorruptFileError, r"truncated file"


def truncated_one_byte(p):
    raw = _good(p / "scan.h5").read_bytes()
    (p / "scan.h5").write_bytes(raw[:-1])
    return p / "scan.h5", CorruptFileError, r"truncated file: eof = \d+.*stored_eof"


def random_bytes_h5(p):
    (p / "scan.h5").write_bytes(np.random.default_rng(5).bytes(4096))
    return p / "scan.h5", CorruptFileError, r"named \.h5 but is not an HDF5 file"


def rf_size_fits_neither(p):
    import struct

    hdr = struct.pack("<19i", 16, 3, 4, 16, 16, *([0] * 8), 0, 5_000_000, 40_000_000, 30,
                      128, 0)
    (p / "scan.rf").write_bytes(hdr + b"\0" * (3 * 4 * 16 * 2 + 6))
    return p / "scan.rf", CorruptFileError, r"implies 460 bytes \(untagged.*or 472 bytes"


def missing_attribute(p):
    return (_native(p / "scan.h5", drop="frame_rate_hz"), SchemaError,
            r"root attribute 'frame_rate_hz' is missing")


def nan_in_first_frame(p):
    x = RF.astype(np.float32)
    x[0, 3, 10] = np.nan
    return _native(p / "scan.h5", x), PhysicalRangeError, r"rf holds 1 non-finite .*\(0, 3, 10\)"


def zero_frames(p):
    return (_native(p / "scan.h5", np.zeros((0, 8, 64), np.int16)), SchemaError,
            r"0 frame\(s\); at least 2")


def one_frame(p):
    return _native(p / "scan.h5", RF[:1]), SchemaError, r"1 frame\(s\); at least 2"


def wrong_dtype(p):
    return (_native(p / "scan.h5", RF.astype(np.int32)), SchemaError,
            r"/rf has dtype int32, expected int16 or float32")


def wrong_dtype_npz(p):
    np.savez(p / "scan.npz", rf=np.ones((3, 2, 8), dtype=bool), **META)
    return p / "scan.npz", SchemaError, r"dtype bool, expected real integers or floats"


def uff_data_not_matching_scan(p):
    path = write_uff_fixture(p / "scan.uff", RF, META)
    with h5py.File(path, "a") as f:
        del f["b_data/scan/z_axis"]
        f["b_data/scan/z_axis"] = np.arange(63, dtype=np.float32)[None] * 1.925e-5
    return path, SchemaError, r"512 pixels but its linear_scan has 8 x_axis x 63 z_axis"


def unknown_suffix(p):
    (p / "scan.xyz").write_bytes(b"hello")
    return p / "scan.xyz", UnsupportedFormatError, r"unsupported file type '\.xyz'"


def speed_of_sound_out_of_range(p):
    return (_native(p / "scan.h5", speed_of_sound_m_s=15.0), PhysicalRangeError,
            r"speed_of_sound_m_s=15.0 must be in \[1000, 2000\] m/s")


def flipped_chunk(p):
    path = _good(p / "scan.h5")
    with h5py.File(path) as f:
        c = f["rf"].id.get_chunk_info(0)
    raw = bytearray(path.read_bytes())
    raw[c.byte_offset + 8] ^= 0xFF
    path.write_bytes(bytes(raw))
    return path, CorruptFileError, r"frames 0:1 cannot be read.*damaged"


CASES = [truncated_half, truncated_one_byte, random_bytes_h5, rf_size_fits_neither,
         missing_attribute, nan_in_first_frame, zero_frames, one_frame, wrong_dtype,
         wrong_dtype_npz, uff_data_not_matching_scan, unknown_suffix,
         speed_of_sound_out_of_range, flipped_chunk]


def _make(tmp_path, case):
    inp = tmp_path / "in"
    inp.mkdir()
    path, exc, match = case(inp)
    return path, exc, match


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.__name__)
def test_typed_error(tmp_path, case):
    path, exc, match = _make(tmp_path, case)
    with pytest.raises(exc, match=match) as info:
        with read_rf(path) as s:
            s.frames(0, 1)     # the spot check `info` makes
    assert isinstance(info.value, InputError)
    assert str(path) in str(info.value)          # the message names the file


def _one_line_error(err, command):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"vibroelasto {command}: error: ")
    assert "Traceback" not in err


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.__name__)
def test_cli_exit_1_and_nothing_left(tmp_path, case, capsys):
    path, _, match = _make(tmp_path, case)
    before = listing(path.parent)
    assert cli.main(["info", "--verify", str(path)]) == 1   # --verify: the samples too
    out, err = capsys.readouterr()
    _one_line_error(err, "info")
    assert out == ""
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    assert cli.main(["convert", str(path), str(out_dir / "rf.h5")]) == 1
    _, err = capsys.readouterr()
    _one_line_error(err, "convert")
    assert listing(out_dir) == []                 # no output, no temporary file
    assert listing(path.parent) == before         # nothing added beside the input


def test_nan_in_a_middle_frame(tmp_path, capsys):
    x = RF.astype(np.float32)
    x[2, 1, 5] = np.inf
    path = _native(tmp_path / "scan.h5", x)
    assert cli.main(["info", str(path)]) == 0          # headers only: no sample is read
    capsys.readouterr()
    assert cli.main(["info", "--verify", str(path)]) == 1
    _, err = capsys.readouterr()
    _one_line_error(err, "info")
    assert "(2, 1, 5)" in err
    assert cli.main(["convert", str(path), str(tmp_path / "rf.h5")]) == 1
    capsys.readouterr()
    assert listing(tmp_path) == ["scan.h5"]
