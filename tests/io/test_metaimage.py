"""MetaImage (.mhd/.mha) and frame sequences: fixtures written here, the recorded forearm
scans of /work/shared/real/deepuse_forearm (Delaunay, Hu and Vercauteren, Phys. Med. Biol.
66 (2021), MIT licence), and the bad inputs."""
import json
import os
from pathlib import Path

import numpy as np
import pytest

from vibroelasto.errors import CorruptFileError, InputError, SchemaError
from vibroelasto.io import detect_format, read_rf
from vibroelasto.io.metaimage import frame_timing, read_header
from vibroelasto.testing import write_metaimage_fixture

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "real"
FOREARM = REAL / "deepuse_forearm"
FS = 40e6          # the fixtures' sampling frequency: c / (2 dz) with dz = 0.01925 mm
DZ_MM = 1540.0 / (2 * FS) * 1e3
CF = {"center_frequency_hz": 5e6}


def forearm():
    if not FOREARM.is_dir():
        pytest.skip(f"the recorded scans are not here: {FOREARM} is absent")
    return FOREARM


def _write(tmp_path, ramp, name="scan.mhd", **kw):
    kw.setdefault("spacing_mm", (0.3, DZ_MM))
    kw.setdefault("timestamps_s", 10.0 + np.arange(ramp.shape[0]) / 50.0)
    return write_metaimage_fixture(tmp_path / name, ramp, **kw)


@pytest.mark.parametrize("data", ["single", "pattern", "list", "local"])
@pytest.mark.parametrize("dtype", ["<f4", "<i2"])
def test_layouts_round_trip(tmp_path, ramp, data, dtype):
    name = "scan.mha" if data == "local" else "scan.mhd"
    path = _write(tmp_path, ramp, name, data=data, dtype=dtype)
    assert detect_format(path) == "metaimage"
    with read_rf(path, **CF) as scan:
        # origin: construction, the ramp's values tell frame, line and sample
        np.testing.assert_array_equal(scan.frames(), ramp)
        assert scan.format == "metaimage"
        assert scan.line_pitch_m == pytest.approx(3e-4, rel=1e-12)
        assert scan.sampling_frequency_hz == pytest.approx(FS, rel=1e-12)  # c / (2 dz)
        assert scan.frame_rate_hz == pytest.approx(50.0, rel=1e-9)        # 20 ms apart
        assert "speed_of_sound_m_s=1540" in scan.defaults_used


@pytest.mark.parametrize("met", ["<f8", "<u2", "u1", "i1", "<i4", "<u4", ">f4", ">i2"])
def test_types_and_msb(tmp_path, met):
    ramp = (np.arange(3 * 4 * 20).reshape(3, 4, 20) % 100).astype(np.int16)
    path = _write(tmp_path, ramp, dtype=met)
    assert ("ElementByteOrderMSB = True" in path.read_text()) == met.startswith(">")
    with read_rf(path, **CF) as scan:
        assert scan.rf.dtype == np.dtype(met).newbyteorder("=")
        np.testing.assert_array_equal(scan.frames(), ramp)


@pytest.mark.parametrize("data", ["single", "local", "list"])
def test_compressed(tmp_path, ramp, data):
    path = _write(tmp_path, ramp, "scan.mha" if data == "local" else "scan.mhd",
                  data=data, compressed=True)
    with read_rf(path, **CF) as scan:
        np.testing.assert_array_equal(scan.frames(), ramp)


def test_header_size_skip_and_at_end(tmp_path, ramp):
    path = _write(tmp_path, ramp, header_size=16)
    with read_rf(path, **CF) as scan:
        np.testing.assert_array_equal(scan.frames(), ramp)
    text = path.read_text().replace("HeaderSize = 16", "HeaderSize = -1")
    path.write_text(text)
    with read_rf(path, **CF) as scan:   # -1: the data are the file's last bytes
        np.testing.assert_array_equal(scan.frames(), ramp)


def test_orientation_flips_to_mf(tmp_path, ramp):
    path = _write(tmp_path, ramp, orientation="UNA")
    with read_rf(path, **CF) as scan:
        np.testing.assert_array_equal(scan.frames(), ramp[:, ::-1, ::-1])
        assert any(n.startswith("orientation=UNA (reversed lines and samples") for n in
                   scan.notes)
    path = _write(tmp_path, ramp, orientation="MFA")
    with read_rf(path, **CF) as scan:
        np.testing.assert_array_equal(scan.frames(), ramp)
        assert "orientation=MFA" in scan.notes


def test_non_uniform_timing_is_a_note(tmp_path, ramp):
    path = _write(tmp_path, ramp, timestamps_s=[0.0, 0.02, 0.07])
    with read_rf(path, **CF) as scan:
        # intervals 20 and 50 ms: median 35 ms (origin: the timestamps written)
        assert scan.frame_rate_hz == pytest.approx(1 / 0.035, rel=1e-9)
        assert any(n.startswith("frame_timing=non-uniform") for n in scan.notes)


def test_missing_metadata_options_and_defaults(tmp_path, ramp):
    path = _write(tmp_path, ramp, timestamps_s=None)
    with pytest.raises(SchemaError, match="frame_rate_hz is missing.*Timestamp"):
        read_rf(path, **CF)
    with pytest.raises(SchemaError, match="center_frequency_hz is missing.*MetaImage"):
        read_rf(path, frame_rate_hz=30)
    (tmp_path / "scan.toml").write_text("center_frequency_hz = 5e6\nframe_rate_hz = 30\n"
                                        "speed_of_sound_m_s = 1500\n")
    with read_rf(path) as scan:
        assert scan.frame_rate_hz == 30
        # fs = c / (2 dz) with the sidecar's c
        assert scan.sampling_frequency_hz == pytest.approx(1500 / (2 * DZ_MM * 1e-3))
        assert scan.defaults_used == ("start_depth_m=0",)


def test_truncated_raw(tmp_path, ramp):
    path = _write(tmp_path, ramp)
    raw = tmp_path / "scan.raw"
    raw.write_bytes(raw.read_bytes()[:-10])
    with pytest.raises(CorruptFileError, match=r"scan\.raw.*frames 0-2 .*truncated"):
        read_rf(path, **CF)


def test_missing_list_file(tmp_path, ramp):
    path = _write(tmp_path, ramp, data="list")
    os.remove(tmp_path / "scan_02.raw")
    with pytest.raises(CorruptFileError, match=r"scan_02\.raw \(frame 1\).*does not exist"):
        read_rf(path, **CF)


@pytest.mark.parametrize("name", ["../outside.raw", "/tmp/outside.raw"])
def test_data_file_outside_the_folder(tmp_path, ramp, name):
    path = _write(tmp_path, ramp)
    path.write_text(path.read_text().replace("ElementDataFile = scan.raw",
                                             f"ElementDataFile = {name}"))
    with pytest.raises(InputError, match="outside the header's folder"):
        read_rf(path, **CF)


def test_data_file_link_out_of_the_folder(tmp_path, ramp):
    inner = tmp_path / "in"
    inner.mkdir()
    path = _write(inner, ramp)
    (inner / "scan.raw").rename(tmp_path / "elsewhere.raw")
    (inner / "scan.raw").symlink_to(tmp_path / "elsewhere.raw")
    with pytest.raises(InputError, match="link .*outside its folder"):
        read_rf(path, **CF)


def test_bad_headers(tmp_path, ramp):
    path = _write(tmp_path, ramp)
    text = path.read_text()
    path.write_text(text.replace("MET_FLOAT", "MET_FLOAT16"))
    with pytest.raises(SchemaError, match="ElementType = 'MET_FLOAT16'"):
        read_rf(path, **CF)
    path.write_text(text.replace("ElementDataFile = scan.raw\n", ""))
    with pytest.raises(SchemaError, match="no ElementDataFile"):
        read_rf(path, **CF)
    path.write_text(text.replace("ElementDataFile = scan.raw", "ElementDataFile ="))
    with pytest.raises(SchemaError, match="ElementDataFile is empty"):
        read_rf(path, **CF)
    path.write_text(text.replace("ElementDataFile", "HeaderSize = abc\nElementDataFile"))
    with pytest.raises(SchemaError, match="HeaderSize = 'abc' must be integers"):
        read_rf(path, **CF)
    path.write_text(text.replace("ElementSpacing = 0.3", "ElementSpacing = nan"))
    with pytest.raises(SchemaError, match="ElementSpacing = .* both finite and > 0"):
        read_rf(path, **CF)
    path.write_bytes(b"\x00\x01binary")
    with pytest.raises(CorruptFileError, match="is not a MetaImage text header"):
        read_rf(path, **CF)


# -- frame sequences ----------------------------------------------------------------------
def _frames(tmp_path, ramp, n=3):
    for k in range(n):   # one frame per file, names whose digits sort as numbers
        write_metaimage_fixture(tmp_path / f"f{k * 5}.mhd", ramp[k % len(ramp)][None],
                                spacing_mm=(0.3, DZ_MM))


def test_sequence_folder_glob_and_list(tmp_path, ramp):
    _frames(tmp_path, ramp)     # f0, f5, f10: natural order, not f0, f10, f5
    for spec in (tmp_path, str(tmp_path / "f*.mhd"),
                 [tmp_path / "f0.mhd", tmp_path / "f5.mhd", tmp_path / "f10.mhd"]):
        with read_rf(spec, frame_rate_hz=20, **CF) as scan:
            np.testing.assert_array_equal(scan.frames(), ramp)
            assert [Path(f).name for f, _ in scan.sequence] == ["f0.mhd", "f5.mhd", "f10.mhd"]
            assert "sequence=3 files, 1 frame each" in scan.notes


def test_sequence_of_multi_frame_files_and_timestamps(tmp_path, ramp):
    for k in range(2):
        _write(tmp_path, ramp, f"part{k + 1}.mhd", timestamps_s=k * 0.06 + np.arange(3) * 0.02)
    with read_rf(str(tmp_path / "part*.mhd"), **CF) as scan:
        np.testing.assert_array_equal(scan.frames(), np.concatenate([ramp, ramp]))
        assert scan.frame_rate_hz == pytest.approx(50.0)   # joined timestamps, 20 ms apart
        assert "sequence=2 files, 3 frames each" in scan.notes
    # single-frame files, one timestamp each: only the joined timestamps give a rate
    single = tmp_path / "single"
    single.mkdir()
    for k in range(3):
        path = _write(single, ramp[k:k + 1], f"s{k}.mhd", timestamps_s=[k * 0.04])
        if k:                               # frames 1 and 2 marked invalid, each its file's 0
            path.write_text(path.read_text().replace(
                "ElementDataFile", "Seq_Frame0000_ImageStatus = INVALID\nElementDataFile"))
    with read_rf(single, **CF) as scan:
        assert scan.frame_rate_hz == pytest.approx(25.0)   # 40 ms apart
        # the frame-status note counts the sequence's frames, not each file's
        assert "frame_status=1:INVALID, 2:INVALID" in scan.notes


def test_sequence_shapes_differ(tmp_path, ramp):
    _frames(tmp_path, ramp, 2)
    write_metaimage_fixture(tmp_path / "f7.mhd", ramp[:1, :4], spacing_mm=(0.3, DZ_MM))
    with pytest.raises(SchemaError, match=r"f7\.mhd: frame 2 .*4 lines x 64 samples.*f0\.mhd "
                                          r"has 5 x 64"):
        read_rf(tmp_path, frame_rate_hz=20, **CF)


def test_sequence_metadata_differ(tmp_path, ramp):
    _frames(tmp_path, ramp, 2)
    write_metaimage_fixture(tmp_path / "f7.mhd", ramp[:1], spacing_mm=(0.2, DZ_MM))
    with pytest.raises(SchemaError, match=r"f7\.mhd: frame 2 .*line_pitch_m=0\.0002 differs"):
        read_rf(tmp_path, frame_rate_hz=20, **CF)
    with read_rf(tmp_path, frame_rate_hz=20, line_pitch_m=3e-4, **CF) as scan:  # overridden
        assert scan.n_frames == 3


def test_sequence_empty(tmp_path):
    with pytest.raises(InputError, match="holds no RF file"):
        read_rf(tmp_path)
    with pytest.raises(InputError, match="matches no file"):
        read_rf(str(tmp_path / "*.mhd"))


# -- the recorded forearm scans -----------------------------------------------------------
def test_forearm_sequence_as_its_readme_states():
    root = forearm()
    with read_rf(root / "299" / "sequence.mhd", center_frequency_hz=4.2e6,
                 frame_rate_hz=23) as scan:
        assert scan.shape == (6, 128, 2000)           # README: 6 frames x 128 x 2000
        assert scan.line_pitch_m == pytest.approx(0.2e-3, rel=1e-12)   # 0.2 mm
        assert scan.axial_step_m == pytest.approx(0.02e-3, rel=1e-12)  # 0.02 mm
        assert scan.sampling_frequency_hz == pytest.approx(38.5e6, rel=1e-12)  # 1540/(2*0.02mm)
        expected = np.fromfile(root / "299" / "igtlTestImage1.raw", "<f4").reshape(2000, 128).T
        np.testing.assert_array_equal(scan.frames(0, 1)[0], expected)
        assert scan.frames(0, 1).max() == 1.0   # README: "its largest sample is 1.0"


def test_forearm_single_frame_headers_as_a_sequence():
    root = forearm() / "304"
    opts = dict(center_frequency_hz=4.2e6, frame_rate_hz=23)
    with read_rf(str(root / "igtlTestImage*.mhd"), sampling_frequency_hz=38.5e6,
                 line_pitch_m=2e-4, **opts) as seq, read_rf(root / "sequence.mhd", **opts) as one:
        assert len(seq.sequence) == 6
        np.testing.assert_array_equal(seq.frames(), one.frames())


def test_forearm_upstream_headers():
    for path in sorted((forearm() / "upstream_headers").glob("*.mhd")):
        hdr = read_header(path)
        assert (hdr.n_frames, hdr.n_lines, hdr.n_samples) == (6, 128, 2000)
        assert hdr.spacing_mm[:2] == (0.2, 0.02) and hdr.orientation == "MFA"
        intervals = np.diff(hdr.timestamps_s)
        assert np.all((intervals > 0.042) & (intervals < 0.044))
        rate, note = frame_timing(hdr.timestamps_s)
        assert 1 / 0.044 < rate < 1 / 0.042 and note is None   # README: 42-44 ms
        with pytest.raises(CorruptFileError, match=r"\.raw \(frames 0-5\).*does not exist"):
            read_rf(path, center_frequency_hz=4.2e6)


def test_cli_info_on_a_sequence(tmp_path, ramp, capsys):
    from vibroelasto import cli

    _frames(tmp_path, ramp)
    argv = ["info", str(tmp_path / "f*.mhd"), "--center-frequency", "5e6", "--frame-rate",
            "20", "--json"]
    assert cli.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_frames"] == 3 and [s["n_frames"] for s in out["sequence"]] == [1, 1, 1]
    assert "sequence=3 files, 1 frame each" in out["notes"]
    write_metaimage_fixture(tmp_path / "f7.mhd", ramp[:1, :4], spacing_mm=(0.3, DZ_MM))
    assert cli.main(argv[:6]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "f7.mhd: frame 2" in err[0]


def test_sequence_of_single_frame_files_of_other_formats(tmp_path, ramp):
    # most labs keep one file per frame: one frame is a whole file in a sequence (the
    # joined scan needs two), in any format; alone such a file is still refused
    meta = dict(sampling_frequency_hz=40e6, center_frequency_hz=5e6, frame_rate_hz=20.0,
                speed_of_sound_m_s=1540.0, line_pitch_m=3e-4)
    for k in range(3):
        np.savez(tmp_path / f"frame{k}.npz", rf=ramp[k:k + 1], **meta)
    with read_rf(str(tmp_path / "frame*.npz")) as scan:
        np.testing.assert_array_equal(scan.frames(), ramp)
    with pytest.raises(SchemaError, match="1 frame.*at least 2"):
        read_rf(tmp_path / "frame0.npz")
