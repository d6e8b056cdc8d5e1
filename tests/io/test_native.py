"""Native rf.h5: round trip, atomic writes, permissions, checksums, lazy open."""
import os

import h5py
import numpy as np
import pytest

from vibroelasto import __version__
from vibroelasto.errors import CorruptFileError, SchemaError
from vibroelasto.io import NativeRFWriter, RFScan, read_native, read_rf, write_native
from vibroelasto.io.chunks import FrameChunks
from vibroelasto.io.container import FrameSource
from vibroelasto.io.hdf5 import provenance_attrs

from .conftest import listing


def _scan(rf, meta, **kw):
    return RFScan(rf=rf, **meta, **kw)


def test_round_trip_keeps_samples_metadata_and_records(tmp_path, rf, meta):
    probe = np.linspace(0, 1e-4, rf.shape[0])          # construction
    lateral = np.arange(rf.shape[1]) * 2e-4
    meta = {**meta, "start_depth_m": 2e-3}
    path = write_native(tmp_path / "rf.h5", _scan(rf, meta, probe_displacement_m=probe,
                                                    lateral_m=lateral, source="x.rf"))
    with read_native(path) as s:
        assert s.format == "native"
        assert s.rf.dtype == np.int16                  # int16 input stays int16
        np.testing.assert_array_equal(s.frames(), rf)  # exact: integers
        assert s.metadata() == pytest.approx(meta, rel=0, abs=0)
        np.testing.assert_array_equal(s.probe_displacement_m, probe)
        np.testing.assert_array_equal(s.lateral_m, lateral)
    with h5py.File(path) as f:
        assert f.attrs["created_by"] == f"vibroelasto {__version__}"
        assert f.attrs["source"] == "x.rf"
        assert f["rf"].fletcher32 and f["rf"].chunks == (1,) + rf.shape[1:]


def test_float_input_is_written_float32(tmp_path, rf, meta):
    x = rf.astype(np.float64) / 7.0
    path = write_native(tmp_path / "rf.h5", _scan(x, meta))
    with read_rf(path) as s:
        assert s.rf.dtype == np.float32
        # float32 keeps 24 bits: relative error <= 2**-24 (origin: IEEE 754 single)
        np.testing.assert_allclose(s.frames(), x, rtol=2.0 ** -24, atol=0)


def test_failure_mid_write_leaves_nothing(tmp_path, rf, meta):
    with pytest.raises(RuntimeError, match="disk on fire"):
        with NativeRFWriter(tmp_path / "rf.h5", n_frames=4, n_lines=8, n_samples=256,
                            dtype="int16", metadata=meta) as w:
            w.write_frames(0, rf[:2])
            raise RuntimeError("disk on fire")
    assert listing(tmp_path) == []


def test_missing_frames_leave_nothing(tmp_path, rf, meta):
    with pytest.raises(ValueError, match="2 of 4 frames were never written"):
        with NativeRFWriter(tmp_path / "rf.h5", n_frames=4, n_lines=8, n_samples=256,
                            dtype="int16", metadata=meta) as w:
            w.write_frames(0, rf[:2])
    assert listing(tmp_path) == []


def test_nan_met_while_converting_leaves_nothing(tmp_path, rf, meta):
    x = rf.astype(np.float32)
    x[3, 2, 7] = np.nan
    with pytest.raises(Exception, match="non-finite"):
        write_native(tmp_path / "rf.h5", _scan(x, meta), chunk_frames=1)
    assert listing(tmp_path) == []


def test_ordinary_permissions(tmp_path, rf, meta):
    path = write_native(tmp_path / "rf.h5", _scan(rf, meta))
    mask = os.umask(0)
    os.umask(mask)
    # 0666 less the umask (not mkstemp's 0600), origin: atomic_path's contract
    assert os.stat(path).st_mode & 0o777 == 0o666 & ~mask


def test_checksum_catches_a_flipped_chunk(tmp_path, rf, meta):
    path = write_native(tmp_path / "rf.h5", _scan(rf, meta))
    with h5py.File(path) as f:
        chunk = f["rf"].id.get_chunk_info(2)        # frame 2's chunk
    raw = bytearray(path.read_bytes())
    at = chunk.byte_offset + chunk.size // 2
    raw[at:at + 4] = bytes(b ^ 0xFF for b in raw[at:at + 4])
    path.write_bytes(bytes(raw))
    with read_rf(path) as s:
        np.testing.assert_array_equal(s.frames(0, 2), rf[:2])   # other chunks intact
        with pytest.raises(CorruptFileError, match=r"frames 2:3 cannot be read.*damaged"):
            s.frames(2, 3)


def test_open_reads_no_frames(tmp_path, rf, meta, monkeypatch):
    path = write_native(tmp_path / "rf.h5", _scan(rf, meta))
    reads = []
    real_read = FrameSource.read
    monkeypatch.setattr(FrameSource, "read", lambda self, a, b: reads.append((a, b))
                        or real_read(self, a, b))
    real_getitem = h5py.Dataset.__getitem__

    def spy(self, key, *a, **k):
        if self.name == "/rf":
            reads.append(key)
        return real_getitem(self, key, *a, **k)

    monkeypatch.setattr(h5py.Dataset, "__getitem__", spy)
    real_chunks = FrameChunks.__getitem__   # /rf frames are read chunk by chunk through it
    monkeypatch.setattr(FrameChunks, "__getitem__", lambda self, key: reads.append(key)
                        or real_chunks(self, key))
    with read_rf(path) as s:
        assert reads == []                # opening and the metadata read nothing
        assert s.shape == rf.shape
        s.frames(1, 2)
        assert len(reads) == 2            # one FrameSource read, one dataset read


def test_truth_round_trip(tmp_path, rf, meta):
    n_f, n_l, _ = rf.shape
    from vibroelasto.io.container import Truth

    t = Truth(node_depth_m=np.array([1e-3, 2e-3, 3e-3]),
              node_displacement_m=np.arange(n_f * n_l * 3, dtype=np.float32).reshape(n_f, n_l, 3),
              probe_displacement_m=np.zeros(n_f), mass_kg=np.ones((n_l, 2)),
              damping_n_s_per_m=np.ones((n_l, 2)), stiffness_n_per_m=np.ones((n_l, 2)),
              relative_modulus=np.ones((4, n_l)), relative_modulus_depth_m=np.arange(4.0))
    path = write_native(tmp_path / "rf.h5", _scan(rf, meta, truth=t))
    with read_rf(path) as s:
        np.testing.assert_array_equal(s.truth.node_displacement_m.read(0, n_f),
                                      t.node_displacement_m)
        np.testing.assert_array_equal(s.truth.node_depth_m, t.node_depth_m)


def test_metadata_option_overrides_file(tmp_path, rf, meta):
    path = write_native(tmp_path / "rf.h5", _scan(rf, meta))
    with read_rf(path, speed_of_sound_m_s=1500.0) as s:
        assert s.speed_of_sound_m_s == 1500.0


def test_external_link_is_refused(tmp_path, rf, meta):
    other = tmp_path / "elsewhere.h5"
    with h5py.File(other, "w") as f:
        f["rf"] = rf
    path = tmp_path / "rf.h5"
    with h5py.File(path, "w") as f:
        f.attrs.update({"format": "vibroelasto.rf", "format_version": 1, **meta})
        f["rf"] = h5py.ExternalLink(str(other), "/rf")
    with pytest.raises(Exception, match="external link"):
        read_rf(path)


def test_provenance_attrs():
    a = provenance_attrs("in.rf", stage="ingest")
    assert a["source"] == "in.rf" and a["stage"] == "ingest"
    assert a["created_utc"].endswith("+00:00")


def test_wrong_format_attr(tmp_path, rf, meta):
    path = tmp_path / "rf.h5"
    with h5py.File(path, "w") as f:
        f.attrs.update({"format": "something.else", "format_version": 1, **meta})
        f["rf"] = rf
    with pytest.raises(SchemaError, match="format='something.else'"):
        read_native(path)
