"""Batch inputs: files, folders, globs; scan folder names; what run says of an input."""
import json
from pathlib import Path

import pytest

from vibroelasto.errors import ConfigError
from vibroelasto.pipeline.batch import expand_inputs, scan_names


def _touch(p: Path) -> Path:
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(b"")
    return p


def test_folders_globs_and_files(tmp_path):
    a = _touch(tmp_path / "d" / "a.h5")
    b = _touch(tmp_path / "d" / "sub" / "b.rf")
    _touch(tmp_path / "d" / "notes.txt")              # no RF suffix: not taken from a folder
    _touch(tmp_path / "d" / ".hidden" / "c.h5")       # hidden: skipped
    m = _touch(tmp_path / "e" / "m.mat")
    n = _touch(tmp_path / "e" / "n.npz")
    txt = _touch(tmp_path / "e" / "x.txt")
    got = expand_inputs([tmp_path / "d", str(tmp_path / "e" / "*.mat"), n, a, txt])
    # order given, each file once; an explicit file joins whatever its suffix
    assert got == [a, b, m, n, txt]


def test_output_folder_is_excluded(tmp_path):
    a = _touch(tmp_path / "a.h5")
    _touch(tmp_path / "out" / "a" / "rf.h5")
    assert expand_inputs([tmp_path], exclude=[tmp_path / "out"]) == [a]


def test_missing_explicit_file_is_kept_for_the_batch_to_report(tmp_path):
    assert expand_inputs([tmp_path / "gone.h5"]) == [tmp_path / "gone.h5"]


def test_empty_inputs_are_usage_errors(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="no input files found"):
        expand_inputs([tmp_path / "empty"])
    with pytest.raises(ConfigError, match="matches no file"):
        expand_inputs([str(tmp_path / "*.uff")])


def test_scan_names_are_unique():
    paths = [Path("/x/scan.h5"), Path("/y/scan.h5"), Path("/y/other.mat")]
    names = scan_names(paths)
    assert len(set(names)) == 3 and names[2] == "other"
    assert all(n.startswith("scan-") for n in names[:2])


def test_run_prints_the_readers_geometry_warnings_as_track_does(tmp_path, capsys):
    # 256 lines x the default 0.3 mm pitch = 76.8 mm, wider than any linear probe (60 mm):
    # the reader's warning (io.container.geometry_notes), on stderr, on every run (the
    # second one skips ingest and reads the warning rf.h5 recorded)
    from vibroelasto import testing as fx
    from vibroelasto.cli import main

    rf = fx.example_rf(n_frames=2, n_lines=256, n_samples=640)     # 12.3 mm deep
    path = fx.write_ultrasonix_fixture(tmp_path / "x.rf", rf, fx.EXAMPLE_METADATA, probe=9,
                                       line_density=256)
    warning = (f"{path}: warning: lateral extent 76.8 mm (256 lines) from the default line "
               "pitch 0.3 mm is wider than any linear probe (60 mm): give --line-pitch-mm")
    argv = ["run", str(path), "--out", str(tmp_path / "D"), "--set", "image.dpi=20"]
    for _ in range(2):
        assert main(argv) == 0
        assert warning in capsys.readouterr().err.splitlines()
    assert main([*argv, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["warnings"] == [warning.split("warning: ")[1]]
