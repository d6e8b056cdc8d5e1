"""NumPy .npz: np.savez files, memory mapping, compressed archives, no unpickling."""
import pickle

import numpy as np
import pytest

from vibroelasto.errors import CorruptFileError, SchemaError
from vibroelasto.io import detect_format, read_rf
from vibroelasto.testing import write_npz_fixture


@pytest.mark.parametrize("compressed", [False, True])
def test_savez_defaults(tmp_path, ramp, meta, compressed):
    path = tmp_path / "scan.npz"
    save = np.savez_compressed if compressed else np.savez
    probe = np.linspace(0, 2e-4, ramp.shape[0])
    save(path, rf=ramp, probe_displacement_m=probe, **meta)
    assert detect_format(path) == "npz"
    with read_rf(path) as s:
        assert s.shape == ramp.shape                  # (n_frames, n_lines, n_samples)
        np.testing.assert_array_equal(s.frames(), ramp)
        np.testing.assert_array_equal(s.frames(1, 2), ramp[1:2])
        assert s.metadata() == meta
        np.testing.assert_array_equal(s.probe_displacement_m, probe)
        assert s.format == "npz"


def test_stored_archive_is_memory_mapped(tmp_path, ramp, meta):
    path = tmp_path / "scan.npz"
    np.savez(path, rf=np.asfortranarray(ramp), **meta)     # Fortran order too
    with read_rf(path) as s:
        assert isinstance(s.rf._data.data.array(), np.memmap)
        block = s.frames()
        np.testing.assert_array_equal(block, ramp)
        block[0, 0, 0] = 7                                   # a copy, writable


def test_axis_order_and_names(tmp_path, ramp, meta):
    path = tmp_path / "scan.npz"
    np.savez(path, echo=np.transpose(ramp, (2, 1, 0)), fs=40.0,
             **{k: v for k, v in meta.items() if k != "sampling_frequency_hz"})
    with read_rf(path, rf_variable="echo", axis_order="samples,lines,frames",
                 variables={"sampling_frequency_hz": "fs"},
                 scale={"sampling_frequency_hz": 1e6}) as s:
        np.testing.assert_array_equal(s.frames(), ramp)
        assert s.sampling_frequency_hz == 40e6


def test_fixture_writer(tmp_path, rf, meta):
    for compressed in (False, True):
        path = write_npz_fixture(tmp_path / f"s{compressed}.npz", rf, meta,
                                 compressed=compressed)
        with read_rf(path) as s:
            np.testing.assert_array_equal(s.frames(), rf)
            assert s.metadata() == meta


class _Bomb:
    """Unpickling this would create a file (the attack allow_pickle=False prevents)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_object_arrays_are_never_unpickled(tmp_path, meta):
    marker = tmp_path / "pwned"
    bomb = np.empty((2, 2, 2), dtype=object)
    bomb[...] = _Bomb(marker)
    path = tmp_path / "evil.npz"
    np.savez(path, rf=bomb, **meta)
    assert pickle.dumps(_Bomb(marker))          # the payload is a real pickle
    with pytest.raises(SchemaError, match="holds Python objects.*allow_pickle=False"):
        with read_rf(path) as s:
            s.frames()
    assert not marker.exists()


def test_complex_rf_is_a_wrong_dtype(tmp_path, meta):
    path = tmp_path / "iq.npz"
    np.savez(path, rf=np.ones((3, 2, 8), dtype=np.complex64), **meta)
    with pytest.raises(SchemaError, match="dtype complex64, expected real"):
        read_rf(path)


def test_two_axis_rf(tmp_path, meta):
    path = tmp_path / "flat.npz"
    np.savez(path, rf=np.ones((2, 8)), **meta)
    with pytest.raises(SchemaError, match=r"shape \(2, 8\), expected 3 axes"):
        read_rf(path)


def test_truncated_archive(tmp_path, rf, meta):
    path = write_npz_fixture(tmp_path / "s.npz", rf, meta)
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CorruptFileError, match="npz"):
        read_rf(path)


def test_damaged_compressed_member(tmp_path, rf, meta):
    import zipfile

    path = write_npz_fixture(tmp_path / "s.npz", rf, meta, compressed=True)
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("rf.npy")
    raw = bytearray(path.read_bytes())
    at = info.header_offset + 30 + len(info.filename) + info.compress_size // 2
    raw[at] ^= 0xFF
    path.write_bytes(bytes(raw))
    with read_rf(path) as s:                     # the header is intact: opens
        with pytest.raises(CorruptFileError, match="array 'rf' cannot be read"):
            s.frames(0, 1)
