"""Whole frames of a frame-chunked HDF5 dataset, read chunk by chunk with the checksum ours.

A native ``rf.h5`` stores ``/rf`` one frame per chunk, each chunk followed by its Fletcher-32
checksum (the HDF5 ``fletcher32`` filter, no compression). Reading through h5py's slicing
runs that through HDF5's filter pipeline, which verifies the checksum and copies each chunk
twice more; :class:`FrameChunks` instead reads each chunk's stored bytes straight into the
block it returns (``H5Dread_chunk``) and verifies the checksum itself with
:func:`fletcher32`, which computes exactly what HDF5's ``H5_checksum_fletcher32`` does. A
damaged chunk is an ``OSError`` naming the frame, as h5py's own read would raise one
(:class:`~vibroelasto.io.container.FrameSource` turns it into a ``CorruptFileError``).

Any other layout (other chunk shapes, compression, shuffle, a non-native byte order) is read
through h5py's slicing unchanged.

:class:`ChunkWriter` is the same for writing products chunked along frames: whole chunks go
in as their bytes with the checksum computed here (``H5Dwrite_chunk``); HDF5's own filter
then verifies it on every ordinary read.
"""
from __future__ import annotations

import h5py
import numpy as np

#: Bytes of the checksum HDF5's fletcher32 filter appends to every chunk.
CHECKSUM_BYTES = 4
def fletcher32(buf) -> int:
    """HDF5's Fletcher-32 checksum of a byte buffer (``H5_checksum_fletcher32``), exactly.

    Parameters
    ----------
    buf : (n,) uint8 array (or anything that views as contiguous bytes)

    Returns
    -------
    int
        The 32-bit checksum ``(sum2 << 16) | sum1``; HDF5's fletcher32 filter stores it
        little-endian as the last 4 bytes of a chunk.
    """
    from vibroelasto.io._fletcher import fletcher32_bytes

    data = np.ascontiguousarray(buf).reshape(-1).view(np.uint8)
    return int(fletcher32_bytes(data))


def _filters(ds: h5py.Dataset) -> list:
    """The dataset's filter pipeline, as HDF5 filter codes."""
    plist = ds.id.get_create_plist()
    return [plist.get_filter(i)[0] for i in range(plist.get_nfilters())]


#: The pipelines whose chunks are the raw frame bytes, with or without a checksum trailer.
_RAW_PIPELINES = ([], [h5py.h5z.FILTER_FLETCHER32])


def fast_path_reason(ds: h5py.Dataset) -> str | None:
    """Why ``ds`` cannot be read chunk by chunk (``None`` where it can)."""
    if ds.chunks is None or ds.ndim < 1:
        return "not chunked"
    if tuple(ds.chunks) != (1,) + tuple(ds.shape[1:]):
        return f"chunks {ds.chunks} are not one frame {(1,) + tuple(ds.shape[1:])}"
    dt = ds.dtype
    if dt.kind not in "iuf" or not dt.isnative:
        return f"dtype {dt.str} is not a native-byte-order number"
    filters = _filters(ds)
    if filters not in _RAW_PIPELINES:
        return f"filters {filters} other than fletcher32"
    if int(np.prod(ds.shape[1:], dtype=np.int64)) == 0:
        return "empty frames"
    return None


class FrameChunks:
    """Frames of an HDF5 dataset, for :class:`~vibroelasto.io.container.FrameSource`.

    Reading ``[a:b]`` of a dataset chunked one frame per chunk, uncompressed, with or
    without the fletcher32 filter, reads the chunks' stored bytes in order into one buffer
    and checks every chunk's checksum before the next chunk overwrites it; any other
    dataset (or key) is read through h5py's slicing.

    Parameters
    ----------
    ds : h5py.Dataset
        ``(n_frames, ...)``; it stays open and owned by the caller.
    """

    def __init__(self, ds: h5py.Dataset):
        self._ds = ds
        self.shape = tuple(int(n) for n in ds.shape)
        self.dtype = np.dtype(ds.dtype)
        #: ``None`` when frames are read chunk by chunk, else why they are not.
        self.plain_reason = fast_path_reason(ds)
        self._checksum = ds.fletcher32
        self._frame_bytes = int(np.prod(self.shape[1:], dtype=np.int64)) * self.dtype.itemsize

    @property
    def fast(self) -> bool:
        return self.plain_reason is None

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, key):
        if self.fast and isinstance(key, slice) and key.step in (None, 1):
            start, stop, _ = key.indices(self.shape[0])
            return self._read(start, max(start, stop))
        return self._ds[key]

    def _read(self, start: int, stop: int) -> np.ndarray:
        n, frame = stop - start, self._frame_bytes
        trailer = CHECKSUM_BYTES if self._checksum else 0
        if trailer:
            from vibroelasto.io._fletcher import stored_checksum_matches
        buf = np.empty(n * frame + trailer, dtype=np.uint8)
        dsid, rest = self._ds.id, (0,) * (len(self.shape) - 1)
        for k in range(n):
            i, at = start + k, k * frame
            try:
                # chunk i lands on its frame's place; its checksum on frame i+1's first bytes
                mask, got = dsid.read_direct_chunk((i,) + rest, out=buf[at:at + frame + trailer])
            except (RuntimeError, ValueError):
                self._read_missing(i, buf[at:at + frame], trailer)
                continue
            if trailer and not mask & 1:    # bit 0 set: the checksum was skipped for it
                if got.nbytes != frame + trailer:
                    raise OSError(f"frame {i}: its chunk holds {got.nbytes} bytes, expected "
                                  f"{frame + trailer} (one frame and its checksum)")
                if not stored_checksum_matches(buf, at, frame):
                    raise OSError(f"frame {i}: data error detected by the Fletcher-32 "
                                  "checksum of its chunk")
            elif got.nbytes != frame:
                raise OSError(f"frame {i}: its chunk holds {got.nbytes} bytes, expected {frame}")
        return buf[:n * frame].view(self.dtype).reshape((n,) + self.shape[1:])

    def _read_missing(self, i: int, dest: np.ndarray, trailer: int) -> None:
        """Frame ``i`` whose chunk could not be read directly: never written (HDF5 would
        give the fill value, which is not data), else damaged; either way an error."""
        info = self._ds.id.get_chunk_info_by_coord((i,) + (0,) * (len(self.shape) - 1))
        if info.byte_offset is None:
            raise OSError(f"frame {i}: its chunk was never written (the file is incomplete; "
                          "the fill value is not data)")
        raise OSError(f"frame {i}: its chunk of {info.size} bytes cannot be read "
                      f"(expected {self._frame_bytes + trailer})")


class ChunkWriter:
    """Write whole chunks of a dataset chunked along its first axis as their stored bytes
    (``H5Dwrite_chunk``), the Fletcher-32 checksum computed here, skipping HDF5's filter
    pipeline and its copies.

    Only a dataset chunked ``(c,) + shape[1:]``, uncompressed, with or without the
    fletcher32 filter, of a native-byte-order number or bool qualifies; :meth:`write`
    writes a block of a whole number of chunks (``k c`` frames starting at a multiple of
    ``c``) and returns False (writing nothing) for any other block or dataset, which the
    caller then writes through h5py's slicing.

    Parameters
    ----------
    ds : h5py.Dataset
        Open for writing; it stays owned by the caller.
    """

    def __init__(self, ds: h5py.Dataset):
        self._ds = ds
        self.dtype = np.dtype(ds.dtype)
        self._rest = (0,) * (ds.ndim - 1)
        self._c = None
        dt = self.dtype
        if (ds.chunks is not None and ds.ndim >= 1
                and tuple(ds.chunks[1:]) == tuple(ds.shape[1:])
                and dt.kind in "iufb" and dt.isnative):
            filters = _filters(ds)
            if filters in _RAW_PIPELINES:
                self._c = int(ds.chunks[0])
                self._checksum = bool(filters)

    def write(self, first: int, block) -> bool:
        """Write ``block`` (frames ``first : first + len(block)``) chunk by chunk; False
        if it is not a whole number of chunks of a qualifying dataset (nothing written)."""
        c = self._c
        block = np.asarray(block)
        n = len(block)
        if (c is None or first % c or n == 0 or n % c
                or block.shape[1:] != self._ds.shape[1:] or first + n > self._ds.shape[0]):
            return False
        for k in range(0, n, c):
            self._write_chunk(first + k, block[k:k + c])
        return True

    def _write_chunk(self, first: int, block: np.ndarray) -> None:
        raw = np.ascontiguousarray(block, dtype=self.dtype).reshape(-1).view(np.uint8)
        if self._checksum:
            from vibroelasto.io._fletcher import fletcher32_bytes

            buf = np.empty(raw.size + CHECKSUM_BYTES, np.uint8)
            buf[:raw.size] = raw
            # stored little-endian, as HDF5's fletcher32 filter does (UINT32ENCODE)
            checksum = np.uint32(fletcher32_bytes(raw)).astype("<u4")
            buf[raw.size:] = np.frombuffer(checksum.tobytes(), np.uint8)
        else:
            buf = raw
        self._ds.id.write_direct_chunk((first,) + self._rest, buf, 0)
