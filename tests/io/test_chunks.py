"""Frames read chunk by chunk (io/chunks.py): HDF5's Fletcher-32, the fast read, damage.

The independent oracle throughout is the HDF5 library: the checksums its fletcher32 filter
stored, and the frames h5py's ordinary slicing returns through HDF5's filter pipeline.
"""
import re

import h5py
import numpy as np
import pytest

from vibroelasto import cli
from vibroelasto.errors import CorruptFileError
from vibroelasto.io import NativeRFWriter, read_rf
from vibroelasto.io.chunks import ChunkWriter, FrameChunks, fletcher32
from vibroelasto.testing import EXAMPLE_METADATA, example_rf

RNG_SEED = 20240611


def _random(shape, dtype, rng):
    if np.dtype(dtype).kind == "f":
        return rng.standard_normal(shape).astype(dtype) * 1e3
    info = np.iinfo(dtype)
    return rng.integers(info.min, info.max, size=shape, endpoint=True, dtype=dtype)


def _stored_chunks(path, name="x"):
    """(data bytes, stored checksum) of every chunk, as HDF5 wrote them."""
    with h5py.File(path) as f:
        ds = f[name]
        out = []
        for i in range(ds.shape[0]):
            _, raw = ds.id.read_direct_chunk((i,) + (0,) * (ds.ndim - 1))
            out.append((np.frombuffer(raw[:-4], np.uint8),
                        int.from_bytes(raw[-4:], "little")))   # UINT32DECODE: little-endian
    return out


# (frame shape, dtype): chunk data sizes in bytes, words = bytes // 2, blocks of 360 words
CHECKSUM_CASES = [
    ((8, 360), "int16"),      # 5760 B = 2880 words = exactly 8 blocks
    ((7, 101), "int16"),      # 1414 B = 707 words: one full block and a short one
    ((5, 333), "float32"),    # 6660 B = 3330 words: 9 blocks and 90 words
    ((64, 1024), "int16"),    # 128 KiB: 364 blocks and 32 words
    ((3, 77), "uint8"),       # 231 B: odd, a trailing byte
    ((1,), "uint8"),          # 1 B: no whole word, only the trailing byte
    ((3,), "uint8"),          # 3 B: one word and a trailing byte
    ((721,), "uint8"),        # 721 B = 360 words (one full block) and a trailing byte
]


@pytest.mark.parametrize("frame, dtype", CHECKSUM_CASES, ids=lambda v: str(v))
def test_fletcher32_equals_the_checksum_hdf5_stored(tmp_path, frame, dtype):
    rng = np.random.default_rng(RNG_SEED)
    data = _random((3,) + frame, dtype, rng)
    data[2] = -1 if np.dtype(dtype).kind != "u" else np.iinfo(dtype).max   # all 0xff bytes:
    path = tmp_path / "c.h5"                                # the largest sums (wrap-around)
    with h5py.File(path, "w") as f:
        f.create_dataset("x", data=data, chunks=(1,) + frame, fletcher32=True)
    for k, (chunk, stored) in enumerate(_stored_chunks(path)):
        assert chunk.nbytes == data[k].nbytes
        assert fletcher32(chunk) == stored, k


def _native(path, rf):
    with NativeRFWriter(path, n_frames=rf.shape[0], n_lines=rf.shape[1],
                        n_samples=rf.shape[2], dtype=rf.dtype,
                        metadata=EXAMPLE_METADATA) as w:
        w.write_frames(0, rf)
    return path


@pytest.mark.parametrize("dtype", ["int16", "float32"])
def test_fast_read_equals_h5py_for_every_slice(tmp_path, dtype):
    rf = example_rf(7, 5, 96, seed=4).astype(dtype)
    if dtype == "float32":
        rf = rf / np.float32(3.0)            # values that are not integers
    path = _native(tmp_path / "rf.h5", rf)
    with h5py.File(path) as f:
        ds = f["rf"]
        frames = FrameChunks(ds)
        assert frames.fast and frames.plain_reason is None
        assert (frames.shape, frames.dtype, len(frames)) == (rf.shape, rf.dtype, 7)
        for a in range(8):
            for b in range(a, 8):
                got = frames[a:b]
                assert got.dtype == rf.dtype and got.shape == ds[a:b].shape
                np.testing.assert_array_equal(got, ds[a:b])   # oracle: HDF5's pipeline
        for key in (slice(None), slice(-3, None), slice(2, -1), slice(5, 2), slice(0, 99)):
            np.testing.assert_array_equal(frames[key], ds[key])
        np.testing.assert_array_equal(frames[3], ds[3])          # not a slice: h5py
        np.testing.assert_array_equal(frames[::2], ds[::2])


def test_read_rf_reads_frames_and_truth_without_h5py_slicing(tmp_path, monkeypatch):
    from vibroelasto.io import RFScan, write_native
    from vibroelasto.io.container import Truth

    rf = example_rf(4, 3, 64, seed=2)
    n_f, n_l, _ = rf.shape
    disp = np.arange(n_f * n_l * 5, dtype=np.float32).reshape(n_f, n_l, 5)   # construction
    t = Truth(node_depth_m=np.arange(5) * 1e-3, node_displacement_m=disp,
              probe_displacement_m=np.zeros(n_f), mass_kg=np.ones((n_l, 2)),
              damping_n_s_per_m=np.ones((n_l, 2)), stiffness_n_per_m=np.ones((n_l, 2)),
              relative_modulus=np.ones((2, n_l)), relative_modulus_depth_m=np.arange(2.0))
    path = write_native(tmp_path / "rf.h5", RFScan(rf=rf, truth=t, **EXAMPLE_METADATA))
    sliced = []
    real = h5py.Dataset.__getitem__
    monkeypatch.setattr(h5py.Dataset, "__getitem__",
                        lambda self, key: sliced.append(self.name) or real(self, key))
    with read_rf(path) as s:
        sliced.clear()                      # the small arrays were read at opening
        np.testing.assert_array_equal(s.frames(1, 4), rf[1:])
        np.testing.assert_array_equal(s.truth.node_displacement_m.read(0, n_f), disp)
    assert sliced == []                     # both went through the direct chunk reads


def _flip(path, frame, *, into_checksum=False):
    """Invert one byte of ``frame``'s chunk (its data, or its stored checksum) in place."""
    with h5py.File(path) as f:
        ds = f["rf"]
        info = ds.id.get_chunk_info_by_coord((frame, 0, 0))
    at = info.byte_offset + (info.size - 2 if into_checksum else 17)
    raw = bytearray(path.read_bytes())
    raw[at] ^= 0xFF
    path.write_bytes(bytes(raw))


@pytest.mark.parametrize("into_checksum", [False, True], ids=["data", "checksum"])
def test_a_flipped_byte_names_the_frame(tmp_path, into_checksum, capsys):
    rf = example_rf(6, 4, 80, seed=5)
    path = _native(tmp_path / "rf.h5", rf)
    _flip(path, 3, into_checksum=into_checksum)
    with h5py.File(path) as f:                         # HDF5 itself refuses that chunk
        with pytest.raises(OSError, match="filter returned failure during read"):
            f["rf"][3]
    with read_rf(path) as s:
        np.testing.assert_array_equal(s.frames(0, 3), rf[:3])    # the others are intact
        np.testing.assert_array_equal(s.frames(4, 6), rf[4:])
        with pytest.raises(CorruptFileError, match=r"frames 0:6 cannot be read \(frame 3: "
                           r"data error detected by the Fletcher-32 checksum.*copy it again "
                           r"from its source") as info:
            s.frames()
        assert str(path) in str(info.value)
    assert cli.main(["info", "--verify", str(path)]) == 1
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1
    assert err.startswith("vibroelasto info: error: ") and "frame 3:" in err


def test_checksum_of_hdf5_before_1_6_3_is_accepted(tmp_path):
    # H5Zfletcher32.c also accepts the checksum with the bytes of each 16-bit half swapped
    rf = example_rf(3, 2, 40, seed=6)
    path = _native(tmp_path / "rf.h5", rf)
    with h5py.File(path, "r+") as f:
        ds = f["rf"]
        _, raw = ds.id.read_direct_chunk((1, 0, 0))
        t = bytearray(raw[-4:])
        t[0], t[1], t[2], t[3] = t[1], t[0], t[3], t[2]
        assert bytes(t) != raw[-4:]             # example_rf's checksum is not symmetric
        ds.id.write_direct_chunk((1, 0, 0), raw[:-4] + bytes(t))
    with h5py.File(path) as f:
        np.testing.assert_array_equal(f["rf"][1], rf[1])         # HDF5 accepts it
        np.testing.assert_array_equal(FrameChunks(f["rf"])[0:3], rf)


def test_a_chunk_whose_checksum_was_skipped_has_no_trailer(tmp_path):
    # filter_mask bit 0: the fletcher32 filter (the first in the pipeline) was not applied
    rf = example_rf(3, 2, 40, seed=7)
    path = _native(tmp_path / "rf.h5", rf)
    with h5py.File(path, "r+") as f:
        f["rf"].id.write_direct_chunk((2, 0, 0), rf[2].tobytes(), filter_mask=1)
    with h5py.File(path) as f:
        assert f["rf"].id.get_chunk_info_by_coord((2, 0, 0)).size == rf[2].nbytes
        np.testing.assert_array_equal(FrameChunks(f["rf"])[1:3], f["rf"][1:3])
        np.testing.assert_array_equal(FrameChunks(f["rf"])[1:3], rf[1:3])


@pytest.mark.parametrize("layout, reason", [
    (dict(chunks=(1, 4, 50), compression="gzip"), r"filters \[1\]"),
    (dict(chunks=(1, 4, 50), shuffle=True, fletcher32=True), r"filters \[2, 3\]"),
    (dict(chunks=(2, 4, 50), fletcher32=True), r"not one frame"),
    (dict(chunks=(1, 2, 50), fletcher32=True), r"not one frame"),
    (dict(chunks=None), r"not chunked"),
    (dict(chunks=(1, 4, 50), fletcher32=True, dtype=">i2"), r"native"),
], ids=["gzip", "shuffle", "two-frames", "half-frame", "contiguous", "big-endian"])
def test_other_layouts_read_through_h5py(tmp_path, layout, reason):
    rf = example_rf(5, 4, 50, seed=8)
    path = tmp_path / "rf.h5"
    layout = dict(layout)
    dtype = layout.pop("dtype", rf.dtype)
    with h5py.File(path, "w") as f:
        f.create_dataset("rf", data=rf.astype(dtype), **layout)
        for k, v in EXAMPLE_METADATA.items():
            f.attrs[k] = v
        f.attrs["format"] = "vibroelasto.rf"
        f.attrs["format_version"] = 1
    with h5py.File(path) as f:
        frames = FrameChunks(f["rf"])
        assert not frames.fast
        assert frames.plain_reason is not None
        assert re.search(reason, frames.plain_reason), frames.plain_reason
        np.testing.assert_array_equal(frames[1:4], f["rf"][1:4])
    if dtype == rf.dtype:
        with read_rf(path) as s:                         # the native reader, same frames
            np.testing.assert_array_equal(s.frames(), rf)


@pytest.mark.parametrize("fletcher", [True, False], ids=["fletcher32", "no-filter"])
def test_a_chunk_never_written_is_an_error_not_the_fill_value(tmp_path, fletcher):
    rf = example_rf(4, 3, 30, seed=9)
    path = tmp_path / "x.h5"
    with h5py.File(path, "w") as f:
        ds = f.create_dataset("x", shape=rf.shape, dtype=rf.dtype, chunks=(1, 3, 30),
                              fletcher32=fletcher, fillvalue=-7)
        ds[0:2] = rf[0:2]
        ds[3] = rf[3]
    with h5py.File(path) as f:
        ds = f["x"]
        assert ds.id.get_chunk_info_by_coord((2, 0, 0)).byte_offset is None
        frames = FrameChunks(ds)
        assert frames.fast
        np.testing.assert_array_equal(frames[0:2], rf[0:2])     # written frames read
        np.testing.assert_array_equal(frames[3:4], rf[3:4])
        with pytest.raises(OSError, match="frame 2: its chunk was never written"):
            frames[1:4]                                          # frame 2 never written


@pytest.mark.parametrize("dtype", ["float32", "int16", "bool"])
@pytest.mark.parametrize("fletcher", [True, False])
def test_chunk_writer_bytes_read_back_through_hdf5s_filter(tmp_path, dtype, fletcher):
    # chunks written as their bytes with our checksum are read back by h5py through
    # HDF5's own filter pipeline, which verifies that checksum (a wrong one fails the read)
    rng = np.random.default_rng(RNG_SEED + 7)
    data = (rng.random((12, 5, 7)) > 0.5 if dtype == "bool"
            else _random((12, 5, 7), dtype, rng))
    path = tmp_path / "w.h5"
    with h5py.File(path, "w") as f:
        ds = f.create_dataset("x", shape=data.shape, dtype=dtype, chunks=(4, 5, 7),
                              fletcher32=fletcher)
        w = ChunkWriter(ds)
        assert w.write(0, data[:8])                 # two whole chunks
        assert not w.write(8, data[8:11])           # not a whole chunk: nothing written
        assert not w.write(6, data[6:10])           # not on a chunk boundary
        ds[8:12] = data[8:12]                       # the caller's fallback
    with h5py.File(path) as f:
        np.testing.assert_array_equal(f["x"][...], data)
    if fletcher:
        with h5py.File(path) as f:
            for i in (0, 4, 8):
                _, raw = f["x"].id.read_direct_chunk((i, 0, 0))
                assert fletcher32(np.frombuffer(raw[:-4], np.uint8)) == int.from_bytes(
                    raw[-4:], "little")


def test_chunk_writer_leaves_compressed_datasets_to_h5py(tmp_path):
    with h5py.File(tmp_path / "g.h5", "w") as f:
        ds = f.create_dataset("x", shape=(8, 4), dtype="float32", chunks=(4, 4),
                              compression="gzip")
        assert not ChunkWriter(ds).write(0, np.ones((4, 4), np.float32))
        assert not (f["x"][...] != 0).any()          # nothing was written
