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
    assert "is the input" in capsys.readouterr().err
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
