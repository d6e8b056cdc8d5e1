"""Ultrasonix .rf: files packed by hand with struct, both layouts, defaults, sizes."""
import struct

import numpy as np
import pytest

from vibroelasto.errors import CorruptFileError, SchemaError
from vibroelasto.io import detect_format, read_rf
from vibroelasto.testing import write_ultrasonix_fixture


def _pack(path, rf, *, tagged=False, sf=40_000_000, txf=5_000_000, dr=30, type_=16,
          ss=16, frames=None, extra_bytes=b""):
    """An .rf file from its documented layout: 19 little-endian int32, then int16 frames
    (w lines x h samples, each line's samples contiguous), tagged or not."""
    n_f, w, h = rf.shape
    header = struct.pack("<19i", type_, n_f if frames is None else frames, w, h, ss,
                         0, 0, w, 0, w, h, 0, h, 7, txf, sf, dr, 128, 0)
    body = b""
    for k in range(n_f):
        if tagged:
            body += struct.pack("<i", k + 100)
        for line in range(w):
            body += struct.pack(f"<{h}h", *rf[k, line].tolist())
    path.write_bytes(header + body + extra_bytes)
    return path


@pytest.mark.parametrize("tagged", [False, True])
def test_hand_packed_file(tmp_path, ramp, tagged):
    path = _pack(tmp_path / "scan.rf", ramp, tagged=tagged)
    assert detect_format(path) == "ultrasonix"
    with read_rf(path) as s:
        assert s.shape == ramp.shape
        np.testing.assert_array_equal(s.frames(), ramp)   # values tell their position
        assert s.rf.dtype == np.int16
        assert s.sampling_frequency_hz == 40e6            # header sf, Hz
        assert s.center_frequency_hz == 5e6               # header txf, Hz
        assert s.frame_rate_hz == 30.0                    # header dr, frames/s
        # the header lacks these; the documented defaults are used and reported
        assert s.speed_of_sound_m_s == 1540.0 and s.line_pitch_m == 3e-4
        assert set(s.defaults_used) == {"speed_of_sound_m_s=1540", "line_pitch_m=0.0003",
                                        "start_depth_m=0"}
        assert not s.rf.in_memory                          # memory-mapped


def test_options_replace_defaults(tmp_path, ramp):
    path = _pack(tmp_path / "scan.rf", ramp)
    with read_rf(path, speed_of_sound_m_s=1480.0, line_pitch_m=2e-4) as s:
        assert s.speed_of_sound_m_s == 1480.0 and s.line_pitch_m == 2e-4
        assert s.defaults_used == ("start_depth_m=0",)


def test_fixture_writer_matches_hand_packing(tmp_path, rf, meta):
    for tagged in (False, True):
        a = _pack(tmp_path / f"a{tagged}.rf", rf, tagged=tagged, sf=40_000_000,
                  txf=5_000_000, dr=100)
        b = write_ultrasonix_fixture(tmp_path / f"b{tagged}.rf", rf, meta, tagged=tagged)
        with read_rf(a) as sa, read_rf(b) as sb:
            np.testing.assert_array_equal(sa.frames(), sb.frames())
            assert sa.metadata() == sb.metadata()


def test_size_fitting_neither_layout(tmp_path, ramp):
    path = _pack(tmp_path / "odd.rf", ramp, extra_bytes=b"\0\0")
    n = 76 + 3 * 5 * 64 * 2   # construction: header + frames * w * h * 2 bytes
    with pytest.raises(CorruptFileError, match=rf"is {n + 2} bytes .* implies {n} bytes "
                                               rf"\(untagged frames\) or {n + 12} bytes"):
        read_rf(path)


def test_truncated_header(tmp_path):
    path = tmp_path / "short.rf"
    path.write_bytes(b"\x10\0\0\0" * 5)
    with pytest.raises(CorruptFileError, match="shorter than the 76-byte"):
        read_rf(path)


@pytest.mark.parametrize("field,kw,match", [
    ("type", {"type_": 2}, "type=2 is not RF"),
    ("ss", {"ss": 8}, "ss=8 bits per sample"),
    ("frames", {"frames": 1}, "frames=1; at least 2"),
])
def test_header_checks(tmp_path, ramp, field, kw, match):
    path = _pack(tmp_path / f"{field}.rf", ramp[:1] if field == "frames" else ramp, **kw)
    with pytest.raises(SchemaError, match=match):
        read_rf(path)


def test_zero_frame_rate_must_be_supplied(tmp_path, ramp):
    path = _pack(tmp_path / "scan.rf", ramp, dr=0)
    with pytest.raises(SchemaError, match=r"frame_rate_hz is missing \(header dr=0; give --frame-rate HZ\)"):
        read_rf(path)
    with read_rf(path, frame_rate_hz=12.5) as s:
        assert s.frame_rate_hz == 12.5


def test_txf_above_nyquist_is_caught(tmp_path, ramp):
    # txf given in the wrong unit or corrupt: must stay below sf / 2
    path = _pack(tmp_path / "scan.rf", ramp, txf=30_000_000)
    with pytest.raises(Exception, match="below the Nyquist"):
        read_rf(path)
    with read_rf(path, center_frequency_hz=6e6) as s:
        assert s.center_frequency_hz == 6e6


def test_scale_for_a_header_in_khz(tmp_path, ramp):
    path = _pack(tmp_path / "scan.rf", ramp, txf=5000)          # txf stored in kHz
    with read_rf(path, scale={"center_frequency_hz": 1e3}) as s:
        assert s.center_frequency_hz == 5e6
