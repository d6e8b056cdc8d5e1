"""Format detection (content before suffix) and lazy opening across every reader."""
import h5py
import numpy as np
import pytest

from vibroelasto.errors import ConfigError, CorruptFileError, SchemaError, UnsupportedFormatError
from vibroelasto.io import RFScan, detect_format, read_rf, write_native
from vibroelasto import testing as fx
from vibroelasto.io.container import FrameSource

WRITERS = {
    "native": lambda p, rf, m: write_native(p / "a.h5", RFScan(rf=rf, **m)),
    "uff": lambda p, rf, m: fx.write_uff_fixture(p / "a.uff", rf, m),
    "uff-iq": lambda p, rf, m: fx.write_uff_fixture(p / "iq.h5", rf, m, iq=True),
    "ultrasonix": lambda p, rf, m: fx.write_ultrasonix_fixture(p / "a.rf", rf, m),
    "mat": lambda p, rf, m: fx.write_mat_v5_fixture(p / "a.mat", rf, m),
    "mat-v7.3": lambda p, rf, m: fx.write_mat_v73_fixture(p / "b.mat", rf, m),
    "npz": lambda p, rf, m: fx.write_npz_fixture(p / "a.npz", rf, m),
}


@pytest.mark.parametrize("kind", WRITERS)
def test_open_reads_no_frames(tmp_path, rf, meta, kind, monkeypatch):
    path = WRITERS[kind](tmp_path, rf, meta)
    reads = []
    real = FrameSource.read
    monkeypatch.setattr(FrameSource, "read",
                        lambda self, a, b: reads.append((a, b)) or real(self, a, b))
    with read_rf(path) as s:
        assert s.format == kind.split("-")[0]
        assert reads == []                      # opening read no frame
        s.frames(2, 3)
        assert reads == [(2, 3)]                # and a read asks only for its frames


@pytest.mark.parametrize("kind,expect", [("uff", "uff"), ("mat-v7.3", "mat"), ("npz", "npz"),
                                         ("mat", "mat"), ("native", "native")])
def test_content_wins_over_suffix(tmp_path, rf, meta, kind, expect):
    path = WRITERS[kind](tmp_path, rf, meta)
    renamed = path.rename(tmp_path / "misnamed.dat")
    assert detect_format(renamed) == expect


def test_hdf5_named_npz_is_read_by_content(tmp_path, rf, meta):
    path = WRITERS["native"](tmp_path, rf, meta).rename(tmp_path / "scan.npz")
    with read_rf(path) as s:
        np.testing.assert_array_equal(s.frames(), rf)


def test_v73_without_user_block_named_mat(tmp_path, rf, meta):
    path = tmp_path / "plain.mat"
    with h5py.File(path, "w") as f:
        f["rf"] = rf
        for k, v in meta.items():
            f[k] = np.array([[v]])
    assert detect_format(path) == "mat"
    with read_rf(path) as s:
        np.testing.assert_array_equal(s.frames(), rf)


def test_plain_hdf5_gets_a_clear_message(tmp_path, rf):
    path = tmp_path / "data.h5"
    with h5py.File(path, "w") as f:
        f["something"] = rf
    with pytest.raises(SchemaError, match="without the root attribute format"):
        read_rf(path)


def test_uff_channel_data_named_h5(tmp_path):
    path = tmp_path / "channels.h5"
    with h5py.File(path, "w") as f:
        g = f.create_group("channel_data")
        g.attrs["class"] = np.bytes_("uff.channel_data")
    assert detect_format(path) == "uff"
    with pytest.raises(SchemaError, match="takes beamformed data"):
        read_rf(path)


@pytest.mark.parametrize("suffix,match", [(".mat", "not a MAT-file"), (".npz", "not a .npz"),
                                          (".uff", "not an HDF5")])
def test_garbage_with_known_suffix(tmp_path, suffix, match):
    path = tmp_path / f"junk{suffix}"
    path.write_bytes(b"\x00\x01garbage" * 10)
    with pytest.raises(CorruptFileError, match=match):
        read_rf(path)


def test_format_override_and_unknown(tmp_path, rf, meta):
    path = WRITERS["npz"](tmp_path, rf, meta)
    with pytest.raises(UnsupportedFormatError, match="no reader for format 'tiff'"):
        read_rf(path, format="tiff")
    with pytest.raises(ConfigError, match="'rf_variable'"):
        read_rf(WRITERS["native"](tmp_path, rf, meta), rf_variable="rf")


def test_missing_file(tmp_path):
    with pytest.raises(CorruptFileError, match="no such file"):
        read_rf(tmp_path / "nothing.h5")
