"""`vibroelasto info` and `convert` on every input format; exit codes."""
import json
import subprocess
import sys

import numpy as np
import pytest

from vibroelasto import cli
from vibroelasto import testing as fx
from vibroelasto.io import read_rf

from .conftest import listing

WRITERS = {
    "uff": lambda p, rf, m: fx.write_uff_fixture(p / "scan.uff", rf, m),
    "ultrasonix": lambda p, rf, m: fx.write_ultrasonix_fixture(p / "scan.rf", rf, m),
    "ultrasonix-tagged": lambda p, rf, m: fx.write_ultrasonix_fixture(p / "old.rf", rf, m,
                                                                     tagged=True),
    "mat": lambda p, rf, m: fx.write_mat_v5_fixture(p / "scan.mat", rf, m),
    "mat-v7.3": lambda p, rf, m: fx.write_mat_v73_fixture(p / "scan73.mat", rf, m),
    "npz": lambda p, rf, m: fx.write_npz_fixture(p / "scan.npz", rf, m),
}
REQUIRED_KEYS = ("n_frames", "n_lines", "n_samples", "sampling_frequency_hz",
                 "center_frequency_hz", "speed_of_sound_m_s", "frame_rate_hz", "line_pitch_m",
                 "format")


def _json(capsys, argv):
    assert cli.main(argv) == 0
    out, err = capsys.readouterr()
    assert err == ""
    return json.loads(out)


@pytest.mark.parametrize("kind", WRITERS)
def test_info_json_every_format(tmp_path, rf, meta, kind, capsys):
    path = WRITERS[kind](tmp_path, rf, meta)
    s = _json(capsys, ["info", str(path), "--json"])
    assert all(k in s for k in REQUIRED_KEYS)
    assert (s["n_frames"], s["n_lines"], s["n_samples"]) == rf.shape
    assert s["format"] == kind.split("-")[0]
    # the fixture wrote EXAMPLE_METADATA; UFF stores it in float32 (rel 1e-7)
    for k in ("sampling_frequency_hz", "center_frequency_hz", "speed_of_sound_m_s",
              "frame_rate_hz", "line_pitch_m"):
        assert s[k] == pytest.approx(meta[k], rel=1e-6), k
    if kind.startswith("ultrasonix"):
        assert "speed_of_sound_m_s=1540" in s["defaults_used"]


@pytest.mark.parametrize("kind", WRITERS)
def test_convert_every_format(tmp_path, rf, meta, kind, capsys):
    path = WRITERS[kind](tmp_path, rf, meta)
    out = tmp_path / "out" / "rf.h5"
    s = _json(capsys, ["convert", str(path), str(out), "--json"])
    assert s["output"] == str(out)
    assert listing(out.parent) == ["rf.h5"]
    with read_rf(out) as native:
        assert native.format == "native"
        np.testing.assert_array_equal(native.frames(), rf)
        assert native.metadata() == pytest.approx(meta, rel=1e-6)


def test_reader_flags(tmp_path, rf, meta, capsys):
    path = fx.write_ultrasonix_fixture(tmp_path / "scan.rf", rf, meta)
    s = _json(capsys, ["info", str(path), "--json", "--speed-of-sound", "1500",
                       "-O", "line_pitch_m=2e-4"])
    assert s["speed_of_sound_m_s"] == 1500.0 and s["line_pitch_m"] == 2e-4
    assert s["defaults_used"] == ["start_depth_m=0"]
    side = tmp_path / "elsewhere.toml"
    side.write_text("start_depth_m = 0.001\n")
    s = _json(capsys, ["info", str(path), "--json", "--sidecar", str(side)])
    assert s["start_depth_m"] == 0.001


def test_table_option_on_the_command_line(tmp_path, rf, meta, capsys):
    path = tmp_path / "scan.npz"
    np.savez(path, data=rf, fs=40.0, **{k: v for k, v in meta.items()
                                         if k != "sampling_frequency_hz"})
    s = _json(capsys, ["info", str(path), "--json", "--rf-variable", "data",
                       "-O", "variables.sampling_frequency_hz=fs",
                       "-O", "scale.sampling_frequency_hz=1e6"])
    assert s["sampling_frequency_hz"] == 40e6


@pytest.mark.parametrize("argv,match", [
    (["info", "{path}", "-O", "nonsense"], "must be KEY=VALUE"),
    (["info", "{path}", "-O", "bogus=1"], "unknown reader option 'bogus'"),
    (["info", "{path}", "-O", "upsample=2"], "'upsample'.*applies to uff"),
    (["convert", "{path}", "{path}"], "is the input"),
])
def test_usage_errors_exit_2(tmp_path, rf, meta, capsys, argv, match):
    path = fx.write_ultrasonix_fixture(tmp_path / "scan.rf", rf, meta)
    argv = [a.format(path=path) for a in argv]
    assert cli.main(argv) == 2
    _, err = capsys.readouterr()
    assert len(err.strip().splitlines()) == 1
    assert "configuration error" in err
    import re

    assert re.search(match, err)
    assert listing(tmp_path) == ["scan.rf"]


def test_argparse_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["info"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        cli.main(["info", "x.h5", "--speed-of-sound", "fast"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        cli.main(["convert", "--help"])
    assert e.value.code == 0
    assert "--sidecar" in capsys.readouterr().out


@pytest.mark.slow                 # over a second
def test_real_process(tmp_path, rf, meta):
    path = fx.write_npz_fixture(tmp_path / "scan.npz", rf, meta)
    ok = subprocess.run([sys.executable, "-m", "vibroelasto", "info", str(path)],
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and "npz RF, 4 frames x 8 lines x 256 samples" in ok.stdout
    (tmp_path / "bad.h5").write_bytes(b"not hdf5 at all")
    bad = subprocess.run([sys.executable, "-m", "vibroelasto", "convert",
                          str(tmp_path / "bad.h5"), str(tmp_path / "o.h5")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and "Traceback" not in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    assert listing(tmp_path) == ["bad.h5", "scan.npz"]
