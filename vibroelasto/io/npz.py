"""NumPy ``.npz`` archives, loaded with ``allow_pickle=False``.

By default the RF is the array ``rf`` of shape ``(n_frames, n_lines, n_samples)`` (like
the native file) and the metadata are 0-d (or 1-element) arrays named like the native
attributes. Reader options or a TOML sidecar rename them (``rf_variable``,
``variables``), reorder the axes (``axis_order``, in NumPy's ``shape`` order) and rescale
values (``scale``). An array stored uncompressed (``np.savez``) is memory-mapped from the
archive, so opening costs nothing; a compressed one (``np.savez_compressed``) is
decompressed into memory at the first read. Object arrays are refused (never unpickled).
"""
from __future__ import annotations

import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np

from vibroelasto.errors import CorruptFileError, SchemaError
from vibroelasto.io.container import PROBE_RECORD_FIELDS, FrameSource, RFScan
from vibroelasto.io.matlab import AxisView
from vibroelasto.io.sidecar import ReaderOptions, metadata_from_variables, variable_name

DEFAULT_RF_VARIABLE = "rf"
DEFAULT_AXIS_ORDER = ("frames", "lines", "samples")
_LOCAL_HEADER = struct.Struct("<4s5H3I2H")   # ZIP local file header, 30 bytes


class _Member:
    """One ``.npy`` member of an archive: its header, and its data on demand."""

    def __init__(self, path: Path, zf: zipfile.ZipFile, info: zipfile.ZipInfo):
        self.path, self.zf, self.info = path, zf, info
        self.name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
        with zf.open(info) as fp:
            version = np.lib.format.read_magic(fp)
            read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                    else np.lib.format.read_array_header_2_0)
            self.shape, self.fortran_order, self.dtype = read(fp)
            self.header_size = fp.tell()
        self._array = None

    def __getitem__(self, index):
        return self.array()[index]

    def array(self):
        """The member as an array: memory-mapped when stored, else read into memory."""
        if self.dtype.hasobject:
            raise SchemaError(f"array {self.name!r} holds Python objects; .npz files are "
                              "read with allow_pickle=False: save numeric arrays only",
                              path=self.path)
        if self._array is None:
            if self.info.compress_type == zipfile.ZIP_STORED and not self.info.flag_bits & 1:
                self._array = self._memmap()
            else:
                try:
                    with self.zf.open(self.info) as fp:
                        self._array = np.lib.format.read_array(fp, allow_pickle=False)
                except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as exc:
                    raise CorruptFileError(f"array {self.name!r} cannot be read ({exc}); the "
                                           "archive is damaged", path=self.path) from None
        return self._array

    def _memmap(self):
        with open(self.path, "rb") as fh:
            fh.seek(self.info.header_offset)
            fields = _LOCAL_HEADER.unpack(fh.read(_LOCAL_HEADER.size))
        if fields[0] != b"PK\x03\x04":
            raise CorruptFileError(f"the ZIP entry of {self.name!r} is damaged", path=self.path)
        name_len, extra_len = fields[-2], fields[-1]
        offset = self.info.header_offset + _LOCAL_HEADER.size + name_len + extra_len
        if not self.shape or 0 in self.shape:
            with self.zf.open(self.info) as fp:
                return np.lib.format.read_array(fp, allow_pickle=False)
        return np.memmap(self.path, dtype=self.dtype, mode="r", shape=self.shape,
                         offset=offset + self.header_size,
                         order="F" if self.fortran_order else "C")


def _open(path: Path):
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise CorruptFileError(f"cannot be opened as a .npz (ZIP) archive ({exc}); the file "
                               "is truncated or damaged", path=path) from None
    try:
        members = {}
        for info in zf.infolist():
            if info.is_dir():
                continue
            m = _Member(path, zf, info)
            members[m.name] = m
    except (ValueError, zipfile.BadZipFile, OSError, EOFError, struct.error) as exc:
        zf.close()
        raise CorruptFileError(f"holds a member that is not a valid .npy array ({exc}); the "
                               "archive is damaged or not written by numpy.savez",
                               path=path) from None
    return zf, members


def _scalar(members, name, path):
    m = members.get(name)
    if m is None:
        return None
    a = np.asarray(m.array())
    if a.size != 1 or a.dtype.kind not in "iuf":
        raise SchemaError(f"array {name!r} has shape {a.shape} and dtype {a.dtype}, expected a "
                          "real scalar", path=path)
    return float(a.ravel()[0])


def _vector(members, name, path):
    m = members.get(name)
    if m is None:
        return None
    a = np.asarray(m.array())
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
            raise SchemaError(f"no array {rf_name!r} (the RF) in the archive; it holds "
                              f"{sorted(members) or 'nothing'}: name the RF with the reader "
                              "option rf_variable=NAME or in a sidecar", path=path)
        m = members[rf_name]
        if len(m.shape) != 3:
            raise SchemaError(f"array {rf_name!r} has shape {m.shape}, expected 3 axes "
                              f"({', '.join('n_' + a for a in order)})", path=path)
        if m.dtype.hasobject:
            m.array()   # raises: object arrays are never unpickled
        lateral = _vector(members, variable_name(opts, "lateral_m"), path)
        records = {name: _vector(members, variable_name(opts, name), path)
                   for name in PROBE_RECORD_FIELDS}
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
