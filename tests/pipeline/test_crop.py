"""Cropping at ingest: `--depth-range-mm A B` and `--lines I J` (ingest.depth_range_m,
ingest.lines) on convert, track, run and batch; the cropped scan is what the products hold."""
import h5py
import numpy as np
import pytest

from vibroelasto import cli
from vibroelasto import testing as fx
from vibroelasto.errors import ConfigError
from vibroelasto.io import read_rf
from vibroelasto.pipeline.config import load_config

#: EXAMPLE_METADATA: 40 MHz, 1540 m/s: one sample every 1540 / (2 * 40e6) = 19.25 um.
DZ_M = 1540.0 / (2 * 40e6)


@pytest.fixture
def scan_file(tmp_path):
    rf = fx.example_rf(n_frames=3, n_lines=8, n_samples=512)     # 0 to 9.8 mm deep
    return fx.write_npz_fixture(tmp_path / "scan.npz", rf, fx.EXAMPLE_METADATA), rf


def test_convert_crops_depth_and_lines(tmp_path, scan_file, capsys):
    path, rf = scan_file
    out = tmp_path / "rf.h5"
    assert cli.main(["convert", str(path), str(out), "--depth-range-mm", "2", "6",
                     "--lines", "2", "6", "--no-progress"]) == 0
    assert "cropped to depth" in capsys.readouterr().out
    # samples whose depth lies in [2, 6] mm: ceil(2e-3 / DZ) to floor(6e-3 / DZ)
    s0, s1 = int(np.ceil(2e-3 / DZ_M)), int(np.floor(6e-3 / DZ_M)) + 1
    with read_rf(out) as scan:
        assert scan.shape == (3, 4, s1 - s0)
        np.testing.assert_array_equal(scan.frames(), rf[:, 2:6, s0:s1])
        assert scan.start_depth_m == pytest.approx(s0 * DZ_M)
        # the lines keep their positions: centred 0.3 mm apart over the 8 of the input
        np.testing.assert_allclose(scan.lateral_positions_m, (np.arange(2, 6) - 3.5) * 3e-4)
    with h5py.File(out) as f:
        assert f.attrs["crop"] == (f"depth {s0 * DZ_M * 1e3:.4g}-{(s1 - 1) * DZ_M * 1e3:.4g} "
                                   f"mm (samples {s0}:{s1} of 512), lines 2:6 of 8")


@pytest.mark.parametrize("argv, valid", [
    (["--depth-range-mm", "5", "20"], f"within 0-{511 * DZ_M * 1e3:.4g} mm"),   # sample 511
    (["--lines", "4", "9"], "0 <= I < J <= 8"),
])
@pytest.mark.parametrize("command", ["convert", "track", "run"])
def test_a_crop_outside_the_data_exits_2_naming_the_range(tmp_path, scan_file, capsys,
                                                          command, argv, valid):
    path, _ = scan_file
    out = tmp_path / ("o.h5" if command != "run" else "out")
    call = {"convert": ["convert", str(path), str(out)],
            "track": ["track", str(path), "--out", str(out)],
            "run": ["run", str(path), "--out", str(out)]}[command]
    assert cli.main([*call, *argv, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert valid in err and len(err.strip().splitlines()) == 1
    assert not out.exists() or (out.is_dir() and not (out / "rf.h5").exists())


def test_track_tracks_the_cropped_lines(tmp_path, scan_file):
    path, _ = scan_file
    out = tmp_path / "d.h5"
    assert cli.main(["track", str(path), "--out", str(out), "--lines", "1", "4",
                     "--depth-range-mm", "1", "8", "--no-progress", "--json"]) == 0
    with h5py.File(out) as f:
        lateral, depth, crop = f["lateral_m"][:], f["depth_m"][:], f.attrs["crop"]
    # the crop recorded as rf.h5 records it: samples whose depth lies in [1, 8] mm
    s0, s1 = int(np.ceil(1e-3 / DZ_M)), int(np.floor(8e-3 / DZ_M)) + 1
    assert crop == (f"depth {s0 * DZ_M * 1e3:.4g}-{(s1 - 1) * DZ_M * 1e3:.4g} "
                    f"mm (samples {s0}:{s1} of 512), lines 1:4 of 8")
    # lines 1 to 3 at their places in the 8 (centred, 0.3 mm apart); windows within 1-8 mm
    np.testing.assert_allclose(lateral, (np.arange(1, 4) - 3.5) * 3e-4)
    assert 1e-3 <= depth.min() and depth.max() <= 8e-3


def test_crop_settings_are_checked():
    c = load_config(overrides={"ingest.depth_range_m": [1e-3, 5e-3], "ingest.lines": [0, 4]})
    assert c.ingest.depth_range_m == (1e-3, 5e-3) and c.ingest.lines == (0, 4)
    with pytest.raises(ConfigError, match=r"lines=\[4, 2\] must have I < J"):
        load_config(overrides={"ingest.lines": [4, 2]})
    with pytest.raises(ConfigError, match="depth_range_m=.* must go from a depth >= 0"):
        load_config(overrides={"ingest.depth_range_m": [5e-3, 1e-3]})
    with pytest.raises(ConfigError, match="must be two depths"):
        load_config(overrides={"ingest.depth_range_m": [1e-3]})
