"""Records and configuration by one rule (issue 25, item 5): a probe record is a dataset of
shape (n_frames,) in every reader, a mapped variable must exist, a range message shows the
digits that put a value beyond its limit, a flag that does nothing alone is refused,
`config` validates reader options as `run` does, and a refused run leaves no folder."""
from __future__ import annotations

import os

import numpy as np
import pytest

from vibroelasto import testing as fx
from vibroelasto.cli import main
from vibroelasto.errors import PhysicalRangeError, SchemaError
from vibroelasto.io.readers import read_rf

from . import hostile

N = hostile.RF.shape[0]          # 4 frames


@pytest.mark.parametrize("shape", [(N, 1), (1, N)])
def test_a_native_record_of_two_axes_is_refused_as_npz_refuses_it(tmp_path, shape):
    path = hostile.native(tmp_path / "s.h5", lambda f: f.create_dataset(
        "probe_acceleration_m_s2", data=np.zeros(shape)))
    with pytest.raises(SchemaError, match=rf"probe_acceleration_m_s2 has shape "
                                          rf"\({shape[0]}, {shape[1]}\), expected a vector"):
        read_rf(path)


def test_a_mapped_record_that_is_not_in_the_file_is_an_error(tmp_path):
    path = fx.write_npz_fixture(tmp_path / "s.npz", hostile.RF, fx.EXAMPLE_METADATA)
    with pytest.raises(SchemaError, match=r"variables.probe_acceleration_m_s2='nothere': "
                                          r"the file has no variable 'nothere'"):
        read_rf(path, variables={"probe_acceleration_m_s2": "nothere"})
    assert main(["info", str(path), "--option",
                 "variables.probe_acceleration_m_s2=nothere"]) == 1


def test_a_range_message_shows_the_digits_beyond_the_limit(tmp_path):
    # 2000.0001 m/s^2 is beyond the +-2000 limit by 1e-4: ":g" would print it as 2000
    acc = np.zeros(N)
    acc[1] = 2000.0001
    path = hostile.native(tmp_path / "s.h5", lambda f: f.create_dataset(
        "probe_acceleration_m_s2", data=acc))
    with pytest.raises(PhysicalRangeError, match=r"probe_acceleration_m_s2\[1\]=2000\.0001 "
                                                 r"m/s\^2 must be within \+-2000 m/s\^2"):
        read_rf(path)


def test_accelerometer_noise_without_the_record_is_refused(tmp_path, capsys):
    out = tmp_path / "x.h5"
    assert main(["simulate", "--out", str(out), "--accelerometer-noise", "0.1"]) == 2
    assert "does nothing without an accelerometer record: add probe_acceleration=True " \
           "(--probe-acceleration)" in capsys.readouterr().err
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("table, fragment", [
    ("{center_frequency_hz = nan}", "option center_frequency_hz=nan (reader option) must be "
                                    "finite"),
    ("{bogus = 1}", "unknown reader option 'bogus' for any format"),
])
def test_config_validates_reader_options_as_run_does(tmp_path, capsys, table, fragment):
    assert main(["config", "--set", f"ingest.reader={table}"]) == 2
    assert fragment in capsys.readouterr().err
    path = fx.write_npz_fixture(tmp_path / "s.npz", hostile.RF, fx.EXAMPLE_METADATA)
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--set",
                 f"ingest.reader={table}"]) == 2
    assert fragment in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["s.npz"]


def test_a_refused_run_leaves_no_output_folder(tmp_path, capsys):
    np.savez(tmp_path / "s.npz", rf=np.zeros((4, 8, 64), "f4"))     # no metadata at all
    assert main(["run", str(tmp_path / "s.npz"), "--out", str(tmp_path / "a" / "b")]) == 1
    assert "metadata fields are missing" in capsys.readouterr().err
    assert main(["run", str(tmp_path / "nothere.h5"), "--out", str(tmp_path / "c")]) == 1
    assert sorted(os.listdir(tmp_path)) == ["s.npz"]
