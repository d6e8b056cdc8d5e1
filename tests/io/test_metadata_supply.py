"""Metadata a user supplies in one go: every missing field named at once with its flag,
the sidecar template of `info`, the reader flags on `run`/`batch`, lengths in mm."""
import warnings

import numpy as np
import pytest

from vibroelasto import cli
from vibroelasto import testing as fx
from vibroelasto.errors import SchemaError
from vibroelasto.io import read_rf
from vibroelasto.io.sidecar import FIELD_FLAGS

from .test_metaimage import REAL


def _npz_lacking(path, *names):
    """An .npz of example RF holding every metadata scalar but ``names``."""
    rf = fx.example_rf(n_frames=3, n_lines=4, n_samples=128)
    arrays = {"rf": rf, **{k: np.float64(v) for k, v in fx.EXAMPLE_METADATA.items()
                           if k not in names}}
    np.savez(path, **arrays)
    return path


LACKING = ("sampling_frequency_hz", "center_frequency_hz", "frame_rate_hz")


def test_every_missing_field_is_named_at_once_with_its_flag(tmp_path):
    path = _npz_lacking(tmp_path / "scan.npz", *LACKING)
    with pytest.raises(SchemaError) as info:
        read_rf(path)
    text = str(info.value)
    assert text.count(" is missing (") == 3 and "3 metadata fields are missing" in text
    for name in LACKING:     # each with the flag of FIELD_FLAGS that supplies it
        flag, metavar, _ = FIELD_FLAGS[name]
        assert f"{name} is missing (no scalar variable {name!r} in the file; give {flag} " \
               f"{metavar})" in text
    assert "--sidecar-template" in text and "\n" not in text


def test_info_lists_all_missing_fields_in_one_line(tmp_path, capsys):
    path = _npz_lacking(tmp_path / "scan.npz", *LACKING)
    assert cli.main(["info", str(path)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert all(flag in err for flag in ("--sampling-frequency HZ", "--center-frequency HZ",
                                        "--frame-rate HZ"))
    # the three flags given together: the file reads
    assert cli.main(["info", str(path), "--sampling-frequency", "40e6", "--center-frequency",
                     "5e6", "--frame-rate", "100"]) == 0


def test_sidecar_template_fills_the_known_and_comments_the_missing(tmp_path, capsys):
    path = _npz_lacking(tmp_path / "scan.npz", "center_frequency_hz", "frame_rate_hz",
                        "line_pitch_m")
    out = tmp_path / "filled.toml"
    assert cli.main(["info", str(path), "--sidecar-template", str(out)]) == 0
    said = capsys.readouterr().out
    assert "2 fields to fill in (center_frequency_hz, frame_rate_hz)" in said
    text = out.read_text()
    # known: filled with the file's value (EXAMPLE_METADATA's, by construction)
    assert "sampling_frequency_hz = 40000000.0" in text
    assert "speed_of_sound_m_s = 1540.0" in text
    # missing: commented placeholders; a default: commented with its value
    assert "# center_frequency_hz =   # MISSING" in text
    assert "# frame_rate_hz =   # MISSING" in text
    assert "# line_pitch_m = 0.0003" in text
    # filled in as the comments say, it is the sidecar the reader takes
    filled = text.replace("# center_frequency_hz =  ", "center_frequency_hz = 5e6") \
                 .replace("# frame_rate_hz =  ", "frame_rate_hz = 100.0")
    out.write_text(filled)
    with read_rf(path, sidecar=out) as scan:
        assert (scan.center_frequency_hz, scan.frame_rate_hz) == (5e6, 100.0)
        assert scan.sampling_frequency_hz == 40e6


def test_sidecar_template_refuses_the_input_and_its_sidecar(tmp_path, capsys):
    path = _npz_lacking(tmp_path / "scan.npz", "frame_rate_hz")
    assert cli.main(["info", str(path), "--sidecar-template", str(path)]) == 2
    assert "is the input" in capsys.readouterr().err
    side = tmp_path / "scan.toml"
    side.write_text("frame_rate_hz = 50.0\n")
    assert cli.main(["info", str(path), "--sidecar-template", str(side)]) == 2
    assert f"is the sidecar read beside the input {path}" in capsys.readouterr().err
    assert side.read_text() == "frame_rate_hz = 50.0\n"


def test_lengths_on_the_command_line_are_mm(tmp_path, capsys):
    import json

    path = fx.write_npz_fixture(tmp_path / "scan.npz", fx.example_rf(), fx.EXAMPLE_METADATA)
    assert cli.main(["info", str(path), "--json", "--line-pitch-mm", "0.2",
                     "--start-depth-mm", "3"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["line_pitch_m"] == pytest.approx(2e-4) and s["start_depth_m"] == pytest.approx(3e-3)
    # the metre flag of earlier versions: the same value, and one note
    with warnings.catch_warnings():    # (the suite makes warnings errors; the command's
        warnings.simplefilter("default")   # boundary shows this one as a note line)
        assert cli.main(["info", str(path), "--json", "--line-pitch", "0.0002"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["line_pitch_m"] == pytest.approx(2e-4)
    assert err.splitlines() == ["note: --line-pitch 0.0002 (metres) is read as --line-pitch-mm "
                                "0.2; --line-pitch goes in a later release (lengths on the "
                                "command line are in mm, flags named -mm)"]
    assert cli.main(["info", str(path), "--line-pitch", "2e-4", "--line-pitch-mm", "0.2"]) == 2


@pytest.mark.parametrize("command", ["run", "batch"])
def test_run_and_batch_take_the_reader_flags(tmp_path, capsys, command):
    # the frame rate given by flag reaches the reader: only the centre frequency is missing
    path = _npz_lacking(tmp_path / "scan.npz", "center_frequency_hz", "frame_rate_hz")
    argv = [command, str(path), "--out", str(tmp_path / "out"), "--frame-rate", "100",
            "--format", "npz", "--no-progress"]
    if command == "batch":
        argv += ["--executor", "serial"]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert "center_frequency_hz is missing" in err and "frame_rate_hz is missing" not in err


# -- vendor headers ------------------------------------------------------------------------
def _mat_with_header(path, header, **variables):
    import scipy.io

    rf = fx.example_rf(n_frames=3, n_lines=4, n_samples=128)
    scipy.io.savemat(path, {"rf": np.transpose(rf, (2, 1, 0)), "FileHeader": header,
                            **variables})
    return path


def test_mat_fileheader_struct_is_read_without_naming_it(tmp_path):
    # a Siemens-style export: the settings in a FileHeader struct, the sampling rate in MHz
    path = _mat_with_header(tmp_path / "siemens.mat",
                            {"SamplingRate": 40.0, "CenterFrequency": 5e6, "FrameRate": 25.0,
                             "SoundSpeed": 1540.0, "LinePitch": 0.2, "Patient": "anon"})
    with read_rf(path) as scan:
        assert scan.sampling_frequency_hz == 40e6          # 40 read as MHz (below 10 kHz)
        assert scan.center_frequency_hz == 5e6 and scan.frame_rate_hz == 25.0
        assert scan.line_pitch_m == pytest.approx(0.2e-3)   # 0.2 read as mm (above 1 cm)
        assert scan.speed_of_sound_m_s == 1540.0
        assert "speed_of_sound_m_s=1540" not in scan.defaults_used
        assert "sampling_frequency_hz=4e+07 from FileHeader.SamplingRate = 40 (read as MHz)" \
            in scan.notes


def test_mat_variables_and_options_win_over_the_header(tmp_path):
    path = _mat_with_header(tmp_path / "both.mat", {"SamplingRate": 40e6, "FrameRate": 25.0},
                            sampling_frequency_hz=20e6, center_frequency_hz=2e6)
    with read_rf(path, frame_rate_hz=50.0) as scan:
        assert (scan.sampling_frequency_hz, scan.frame_rate_hz) == (20e6, 50.0)
        assert not any("FileHeader" in n for n in scan.notes)


def test_mat_header_lacking_a_field_still_lists_it(tmp_path):
    path = _mat_with_header(tmp_path / "part.mat", {"SamplingRate": 40e6})
    with pytest.raises(SchemaError, match="2 metadata fields are missing: center_frequency_hz"
                                          ".*frame_rate_hz is missing"):
        read_rf(path)


def test_ultrasonix_line_pitch_from_probe_and_line_density(tmp_path):
    rf = fx.example_rf(n_frames=2, n_lines=256, n_samples=64)
    path = fx.write_ultrasonix_fixture(tmp_path / "l14.rf", rf, fx.EXAMPLE_METADATA,
                                       probe=2, line_density=256)   # (no pitch in .rf)
    with read_rf(path) as scan:
        # L14-5/38: 128 elements 0.3 mm apart = 38.4 mm, over 256 lines: 0.15 mm
        assert scan.line_pitch_m == pytest.approx(128 * 0.3e-3 / 256)
        assert "line_pitch_m=0.0003" not in scan.defaults_used
        assert not any(n.startswith("geometry=lateral") for n in scan.notes)


def test_ultrasonix_unknown_probe_names_the_impossible_aperture(tmp_path, capsys):
    rf = fx.example_rf(n_frames=2, n_lines=256, n_samples=64)
    path = fx.write_ultrasonix_fixture(tmp_path / "x.rf", rf, fx.EXAMPLE_METADATA, probe=9,
                                       line_density=256)
    assert cli.main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    # 256 lines x the default 0.3 mm = 76.8 mm, beyond the widest linear probe (60 mm)
    assert ("warning: lateral extent 76.8 mm (256 lines) from the default line pitch 0.3 mm "
            "is wider than any linear probe (60 mm): give --line-pitch-mm") in out
    assert "probe=9 (a probe code whose geometry this reader does not know" in out
    # given the pitch, no warning
    assert cli.main(["info", str(path), "--line-pitch-mm", "0.15"]) == 0
    assert "lateral extent" not in capsys.readouterr().out


def test_short_axial_extent_from_the_default_speed_of_sound_is_named(tmp_path):
    # 64 samples at 40 MHz with c = 1540 m/s: 64 * 1540 / (2 * 40e6) = 1.23 mm
    path = _npz_lacking(tmp_path / "short.npz", "speed_of_sound_m_s")
    with read_rf(path) as scan:
        notes = [n for n in scan.notes if n.startswith("geometry=axial extent")]
    depth_mm = 128 * 1540 / (2 * 40e6) * 1e3
    assert notes == [f"geometry=axial extent {depth_mm:.2g} mm (128 samples at 40 MHz with the "
                     "default speed of sound 1540 m/s) is shorter than any scan (10 mm): check "
                     "--sampling-frequency (Hz) and give --speed-of-sound"]


# -- MetaImage -----------------------------------------------------------------------------
def test_placeholder_spacing_is_named_as_the_cause(tmp_path):
    rf = fx.example_rf(n_frames=2, n_lines=4, n_samples=64).astype(np.float32)
    path = fx.write_metaimage_fixture(tmp_path / "f.mhd", rf, spacing_mm=(1, 1))
    with pytest.raises(SchemaError, match=r"sampling_frequency_hz is missing \(ElementSpacing "
                                          r"= 1 1 1 in the header is a placeholder"):
        read_rf(path, center_frequency_hz=4.2e6, frame_rate_hz=23.0)
    with read_rf(path, center_frequency_hz=4.2e6, frame_rate_hz=23.0,
                 sampling_frequency_hz=38.5e6, line_pitch_m=2e-4) as scan:
        assert scan.sampling_frequency_hz == 38.5e6 and scan.line_pitch_m == 2e-4


def test_folder_with_a_sequence_header_and_its_frames_is_refused(tmp_path, capsys):
    rf = fx.example_rf(n_frames=2, n_lines=4, n_samples=64).astype(np.float32)
    for k in range(2):
        fx.write_metaimage_fixture(tmp_path / f"frame{k + 1}.mhd", rf[k:k + 1])
    fx.write_metaimage_fixture(tmp_path / "sequence.mhd", rf, data="list")
    assert cli.main(["info", str(tmp_path), "--center-frequency", "5e6",
                     "--frame-rate", "10"]) == 1
    err = capsys.readouterr().err
    assert "holds both sequence.mhd (a header listing 2 frame files)" in err
    assert f"pass one or the other, {tmp_path / 'sequence.mhd'} alone or the frames" in err
    assert f"'{tmp_path / 'frame*.mhd'}'" in err
    # each of the two, passed alone, reads
    assert cli.main(["info", str(tmp_path / "sequence.mhd"), "--center-frequency", "5e6",
                     "--frame-rate", "10"]) == 0
    assert cli.main(["info", str(tmp_path / "frame*.mhd"), "--center-frequency", "5e6",
                     "--frame-rate", "10"]) == 0


#: The recorded forearm sequences (../shared/real/deepuse_forearm/README.md: Delaunay, Hu and
#: Vercauteren, Phys. Med. Biol. 66 (2021), MIT licence): 304 holds six single-frame headers
#: with the placeholder spacing 1 1 1 beside a sequence.mhd that lists their data.
FOREARM = REAL / "deepuse_forearm"


@pytest.mark.skipif(not (FOREARM / "304").is_dir(), reason=f"{FOREARM} is absent")
def test_forearm_frames_glob_and_folder(capsys):
    frames = FOREARM / "304" / "igtlTestImage*.mhd"
    flags = ["--center-frequency", "4.2e6", "--frame-rate", "23"]
    assert cli.main(["info", str(frames), *flags]) == 1
    err = capsys.readouterr().err
    assert "sampling_frequency_hz is missing (ElementSpacing = 1 1 1 in the header is a " \
           "placeholder, not the sample spacing; give --sampling-frequency HZ)" in err
    assert "Nyquist" not in err
    # the values of the sequence header (0.2 mm, 0.02 mm at 1540 m/s: 38.5 MHz)
    assert cli.main(["info", str(frames), *flags, "--sampling-frequency", "38.5e6",
                     "--line-pitch-mm", "0.2", "--json"]) == 0
    assert '"n_frames": 6' in capsys.readouterr().out
    assert cli.main(["info", str(FOREARM / "304"), *flags]) == 1
    assert "pass one or the other" in capsys.readouterr().err
