"""NumPy ``.npz`` archives, loaded with ``allow_pickle=False``.

By default the RF is the array ``rf`` of shape ``(n_frames, n_lines, n_samples)`` (like
the native file) and the metadata are 0-d (or 1-element) arrays named like the native
attributes. Reader options or a TOML sidecar rename them (``rf_variable``,
``variables``), reorder the axes (``axis_order``, in NumPy's ``shape`` order) and rescale
values (``scale``). An array stored uncompressed (``np.savez``) is memory-mapped from the
archive once its CRC-32 is verified (one sequential read); a compressed one
(``np.savez_compressed``) is decompressed into memory at the first read (zipfile checks
its CRC-32), refused beyond the array ceiling (:mod:`vibroelasto.io.limits`) before that.
Every member's ``.npy`` header must declare exactly the bytes the member holds. Encrypted
members and compression methods zipfile cannot inflate are refused. Object arrays are
refused (never unpickled).
"""
from __future__ import annotations

import os
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np

from vibroelasto.errors import CorruptFileError, InputError, SchemaError, UnsupportedFormatError
from vibroelasto.io.container import PROBE_RECORD_FIELDS, FrameSource, RFScan
from vibroelasto.io.guard import SWAPPED, check_regular_file, file_identity
from vibroelasto.io.limits import check_array_bytes
from vibroelasto.io.matlab import AxisView
from vibroelasto.io.sidecar import (ReaderOptions, check_mapped, metadata_from_variables,
                                    missing_rf, variable_name)

DEFAULT_RF_VARIABLE = "rf"
DEFAULT_AXIS_ORDER = ("frames", "lines", "samples")
_LOCAL_HEADER = struct.Struct("<4s5H3I2H")   # ZIP local file header, 30 bytes


#: ZIP compression methods zipfile inflates (np.savez stores, np.savez_compressed deflates).
COMPRESSIONS = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflated",
                zipfile.ZIP_BZIP2: "bzip2", zipfile.ZIP_LZMA: "lzma"}
_CRC_BLOCK = 16 << 20


class _Member:
    """One ``.npy`` member of an archive: its header, checked against the member's size,
    and its data on demand (a stored member's CRC-32 verified before its first use)."""

    def __init__(self, path: Path, zf: zipfile.ZipFile, info: zipfile.ZipInfo):
        self.path, self.zf, self.info = path, zf, info
        self.name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
        if info.flag_bits & 0x1:
            raise UnsupportedFormatError(f"member {info.filename!r} is encrypted; .npz "
                                         "archives are read unencrypted (np.savez)", path=path)
        if info.compress_type not in COMPRESSIONS:
            raise UnsupportedFormatError(
                f"member {info.filename!r} uses ZIP compression method {info.compress_type}, "
                f"not one of {', '.join(COMPRESSIONS.values())}; save it with np.savez or "
                "np.savez_compressed", path=path)
        with zf.open(info) as fp:
            version = np.lib.format.read_magic(fp)
            read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                    else np.lib.format.read_array_header_2_0)
            self.shape, self.fortran_order, self.dtype = read(fp)
            self.header_size = fp.tell()
        # what the header declares must be what the member holds (ZIP's stated size)
        self.nbytes = int(np.prod(self.shape, dtype=np.float64)) * self.dtype.itemsize
        if not self.dtype.hasobject and self.header_size + self.nbytes != info.file_size:
            raise CorruptFileError(
                f"array {self.name!r}: its .npy header declares shape {self.shape} of "
                f"{self.dtype} = {self.nbytes:,} bytes, but the member holds "
                f"{info.file_size - self.header_size:,} bytes of data; the header lies or the "
                "archive is damaged", path=path)
        self._array = None
        self._crc_checked = False

    @property
    def stored(self) -> bool:
        return self.info.compress_type == zipfile.ZIP_STORED

    def __getitem__(self, index):
        return self.array()[index]

    def array(self):
        """The member as an array: memory-mapped when stored (its CRC-32 verified first),
        else inflated into memory, refused beyond the array ceiling before inflating."""
        if self.dtype.hasobject:
            raise SchemaError(f"array {self.name!r} holds Python objects; .npz files are "
                              "read with allow_pickle=False: save numeric arrays only",
                              path=self.path)
        if self._array is None:
            if self.stored:
                self.verify_crc()
                self._array = self._memmap()
            else:
                check_array_bytes(self.nbytes, f"array {self.name!r} (compressed, shape "
                                  f"{self.shape} {self.dtype})", path=self.path)
                try:
                    with self.zf.open(self.info) as fp:
                        self._array = np.lib.format.read_array(fp, allow_pickle=False)
                except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as exc:
                    raise CorruptFileError(f"array {self.name!r} cannot be read ({exc}); the "
                                           "archive is damaged", path=self.path) from None
        return self._array

    def load(self, what: str):
        """The whole member read into memory (a scalar, a record), within the ceiling."""
        check_array_bytes(self.nbytes, f"array {self.name!r} ({what})", path=self.path)
        return np.asarray(self.array())

    def verify_crc(self) -> None:
        """Check a stored member's bytes against its ZIP CRC-32 (a flipped bit anywhere in
        it is caught), reading it once in blocks; zipfile does the same for compressed
        members as they are inflated."""
        if self._crc_checked:
            return
        offset = self._data_offset()
        crc, left = 0, self.info.compress_size
        # through the archive's own descriptor, opened and checked once (never by path)
        while left > 0:
            block = os.pread(self.zf.fp.fileno(), min(_CRC_BLOCK, left), offset)
            if not block:
                raise CorruptFileError(f"array {self.name!r} is truncated ({left:,} bytes "
                                       "missing)", path=self.path)
            offset += len(block)
            crc = zlib.crc32(block, crc)
            left -= len(block)
        if crc != self.info.CRC:
            raise CorruptFileError(f"array {self.name!r} fails its ZIP CRC-32 check (stored "
                                   f"{self.info.CRC:08x}, computed {crc:08x}): the archive is "
                                   "damaged; copy it again from its source", path=self.path)
        self._crc_checked = True

    def _data_offset(self) -> int:
        """Where the member's bytes start in the file (after its local header)."""
        raw = os.pread(self.zf.fp.fileno(), _LOCAL_HEADER.size, self.info.header_offset)
        if len(raw) < _LOCAL_HEADER.size or raw[:4] != b"PK\x03\x04":
            raise CorruptFileError(f"the ZIP entry of {self.name!r} is damaged", path=self.path)
        fields = _LOCAL_HEADER.unpack(raw)
        name_len, extra_len = fields[-2], fields[-1]
        return self.info.header_offset + _LOCAL_HEADER.size + name_len + extra_len

    def _memmap(self):
        if not self.shape or 0 in self.shape:
            with self.zf.open(self.info) as fp:
                return np.lib.format.read_array(fp, allow_pickle=False)
        return np.memmap(self.zf.fp, dtype=self.dtype, mode="r", shape=self.shape,
                         offset=self._data_offset() + self.header_size,
                         order="F" if self.fortran_order else "C")


def _open(path: Path):
    st = os.stat(check_regular_file(path))
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise CorruptFileError(f"cannot be opened as a .npz (ZIP) archive ({exc}); the file "
                               "is truncated or damaged", path=path) from None
    # the archive is held open and every member read through its descriptor: it must be
    # the file checked above, not a link or another file put in its place since
    if file_identity(os.fstat(zf.fp.fileno())) != file_identity(st):
        zf.close()
        raise CorruptFileError(f"the input {SWAPPED}", path=path)
    try:
        members = {}
        for info in zf.infolist():
            if info.is_dir():
                continue
            m = _Member(path, zf, info)
            members[m.name] = m
    except InputError:
        zf.close()
        raise
    except (ValueError, zipfile.BadZipFile, OSError, EOFError, struct.error, zlib.error,
            RuntimeError, NotImplementedError) as exc:
        zf.close()
        raise CorruptFileError(f"holds a member that is not a valid .npy array ({exc}); the "
                               "archive is damaged or not written by numpy.savez",
                               path=path) from None
    except BaseException:
        zf.close()
        raise
    return zf, members


def _scalar(members, name, path):
    m = members.get(name)
    if m is None:
        return None
    a = m.load("a scalar")
    if a.size != 1 or a.dtype.kind not in "iuf":
        raise SchemaError(f"array {name!r} has shape {a.shape} and dtype {a.dtype}, expected a "
                          "real scalar", path=path)
    return float(a.ravel()[0])


def _vector(members, name, path):
    m = members.get(name)
    if m is None:
        return None
    a = m.load("a vector")
    if a.dtype.kind not in "iuf" or a.ndim != 1:
        raise SchemaError(f"array {name!r} has shape {a.shape} and dtype {a.dtype}, expected a "
                          "real vector", path=path)
    return a.astype(float)


def read_npz(path, opts: ReaderOptions = ReaderOptions()) -> RFScan:
    """Open a ``.npz`` archive as an :class:`RFScan`; nothing is unpickled."""
    path = Path(path)
    zf, members = _open(path)
    try:
        rf_name = opts.rf_variable or DEFAULT_RF_VARIABLE
        order = opts.axis_order or DEFAULT_AXIS_ORDER
        if rf_name not in members:
            raise missing_rf(rf_name, members, where="archive", path=path)
        m = members[rf_name]
        if len(m.shape) != 3:
            raise SchemaError(f"array {rf_name!r} has shape {m.shape}, expected 3 axes "
                              f"({', '.join('n_' + a for a in order)})", path=path)
        if m.dtype.hasobject:
            m.array()   # raises: object arrays are never unpickled
        if m.stored:
            m.verify_crc()      # before any work, as the other formats check their data
        else:                   # inflated whole at the first read: refused now if too big
            check_array_bytes(m.nbytes, f"array {rf_name!r} (compressed, shape {m.shape} "
                              f"{m.dtype}, inflated whole at the first read)", path=path)
        def array(name):
            return check_mapped(opts, name, _vector(members, variable_name(opts, name), path),
                                path=path)

        lateral = array("lateral_m")
        records = {name: array(name) for name in PROBE_RECORD_FIELDS}
        meta, used = metadata_from_variables(opts, lambda n: _scalar(members, n, path),
                                             where=path, lateral_m=lateral)
        order = list(order)
        view = AxisView(m, tuple(order.index(a) for a in ("frames", "lines", "samples")))
        return RFScan(rf=FrameSource(view, close=zf.close, where=path), lateral_m=lateral,
                      **records, source=str(path), format="npz",
                      defaults_used=used, **meta)
    except BaseException:
        zf.close()
        raise
