"""Builders of hostile input files for tests/reliability/test_readers_hostile.py.

Every file is written here, byte by byte where a library would refuse to write it (a ZIP
member inflating to 4 GB, a MAT-file element of 2.6 GB), never committed as a binary.
"""
from __future__ import annotations

import struct
import zlib

import h5py
import numpy as np

from vibroelasto.testing import EXAMPLE_METADATA, example_rf

META = EXAMPLE_METADATA
RF = example_rf(4, 8, 64, seed=3)           # (4, 8, 64) int16, seeded


def native(path, build=None, *, rf=RF, **attrs):
    """A native rf.h5 with its root attributes; ``build(f)`` adds (or replaces) objects,
    ``/rf`` is ``rf`` unless ``build`` writes its own."""
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "vibroelasto.rf"
        f.attrs["format_version"] = 1
        for k, v in {**META, **attrs}.items():
            f.attrs[k] = v
        if build is not None:
            build(f)
        if "rf" not in f and f.get("rf", getlink=True) is None:
            f.create_dataset("rf", data=rf, chunks=(1,) + rf.shape[1:])
    return path


# -- CRC-32 of long runs of zero bytes, without running over them ---------------------------
def _gf2_times(mat, vec):
    out, i = 0, 0
    while vec:
        if vec & 1:
            out ^= mat[i]
        vec >>= 1
        i += 1
    return out


def _gf2_square(mat):
    return [_gf2_times(mat, m) for m in mat]


def crc32_zero_extend(crc: int, n_bytes: int) -> int:
    """``zlib.crc32(b"\\0" * n_bytes, crc)`` in O(log n): zero bytes move the (un-inverted)
    CRC register by a fixed linear map over GF(2), raised to the power n by squaring (the
    construction of zlib's crc32_combine)."""
    one_bit = [0xEDB88320] + [1 << i for i in range(31)]   # the register, one zero bit on
    op = one_bit
    for _ in range(3):                                     # 8 bits: one zero byte
        op = _gf2_square(op)
    reg = crc ^ 0xFFFFFFFF
    while n_bytes:
        if n_bytes & 1:
            reg = _gf2_times(op, reg)
        op = _gf2_square(op)
        n_bytes >>= 1
    return reg ^ 0xFFFFFFFF


# -- a raw deflate stream of a prefix and a long run of zeros, built in O(output) -----------
_ZERO_SEGMENT = 1 << 20


def deflate_prefix_and_zeros(prefix: bytes, n_zeros: int, *, wbits: int) -> bytes:
    """Deflate ``prefix + b"\\0" * n_zeros``: after a full flush the compressor forgets what
    came before, so every 1 MiB run of zeros compresses to the same bytes, repeated."""
    assert n_zeros % _ZERO_SEGMENT == 0
    c = zlib.compressobj(9, zlib.DEFLATED, wbits)
    head = c.compress(prefix) + c.flush(zlib.Z_FULL_FLUSH)
    zeros = bytes(_ZERO_SEGMENT)
    seg1 = c.compress(zeros) + c.flush(zlib.Z_FULL_FLUSH)
    seg2 = c.compress(zeros) + c.flush(zlib.Z_FULL_FLUSH)
    assert seg1 == seg2                       # the construction holds
    n = n_zeros // _ZERO_SEGMENT
    stream = head + seg1 * (n - 1) + seg2 + c.flush(zlib.Z_FINISH)
    if wbits > 0:        # a zlib stream ends with the Adler-32 of all it inflates to:
        adler = zlib.adler32(prefix)     # zeros leave its sum a, and add n a to its sum b
        a, b = adler & 0xFFFF, adler >> 16
        b = (b + n_zeros * a) % 65521
        stream = stream[:-4] + struct.pack(">I", (b << 16) | a)
    return stream


# -- ZIP (.npz) -----------------------------------------------------------------------------
def _dos_time():
    return 0, (1980 - 1980) << 9 | 1 << 5 | 1


def zip_archive(entries) -> bytes:
    """A ZIP archive of ``(name, method, flags, crc, compressed_bytes, file_size)``
    entries, written field by field (no ZIP64: sizes below 4 GiB)."""
    out, central = bytearray(), bytearray()
    t, d = _dos_time()
    for name, method, flags, crc, data, size in entries:
        nm = name.encode()
        offset = len(out)
        out += struct.pack("<4s5H3I2H", b"PK\x03\x04", 20, flags, method, t, d, crc,
                           len(data), size, len(nm), 0) + nm + data
        central += struct.pack("<4s6H3I5H2I", b"PK\x01\x02", 20, 20, flags, method, t, d,
                               crc, len(data), size, len(nm), 0, 0, 0, 0, 0, offset) + nm
    start = len(out)
    out += central
    out += struct.pack("<4s4H2IH", b"PK\x05\x06", 0, 0, len(entries), len(entries),
                       len(central), start, 0)
    return bytes(out)


def npy_bytes(array) -> bytes:
    """The .npy file of ``array`` (header and data)."""
    import io

    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asarray(array), allow_pickle=False)
    return buf.getvalue()


def npy_header(shape, dtype) -> bytes:
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False,
              "shape": tuple(shape)})
    return buf.getvalue()


def stored(name, data: bytes, *, flags=0, method=0):
    return (name, method, flags, zlib.crc32(data), data, len(data))


def metadata_members():
    return [stored(f"{k}.npy", npy_bytes(np.float64(v))) for k, v in META.items()]


def npz_bomb(path, shape=(1000, 1024, 1024), dtype="<f4"):
    """A .npz whose ``rf.npy`` declares ``shape`` (4.2 GB of float32 zeros by default) and
    truly inflates to it, from a few MB of deflate; CRC and sizes are right."""
    header = npy_header(shape, dtype)
    n = int(np.prod(shape)) * np.dtype(dtype).itemsize
    data = deflate_prefix_and_zeros(header, n, wbits=-15)
    crc = crc32_zero_extend(zlib.crc32(header), n)
    entries = [("rf.npy", 8, 0, crc, data, len(header) + n)] + metadata_members()
    path.write_bytes(zip_archive(entries))
    return path


# -- MAT v5 ---------------------------------------------------------------------------------
MI_INT8, MI_INT32, MI_UINT32, MI_DOUBLE, MI_MATRIX, MI_COMPRESSED = 1, 5, 6, 9, 14, 15
MX_CELL_CLASS, MX_STRUCT_CLASS, MX_DOUBLE_CLASS = 1, 2, 6


def _pad8(b: bytes) -> bytes:
    return b + b"\0" * (-len(b) % 8)


def mat5_matrix_head(name: str, dims, n_data_bytes: int, *, element_bytes=None) -> bytes:
    """An miMATRIX element of class double up to (and with) its real part's tag; the data
    bytes follow. The element's tag declares its whole size (or ``element_bytes``)."""
    flags = struct.pack("<2I", MI_UINT32, 8) + struct.pack("<2I", MX_DOUBLE_CLASS, 0)
    dim = struct.pack("<2I", MI_INT32, 4 * len(dims)) + _pad8(struct.pack(f"<{len(dims)}i",
                                                                          *dims))
    nm = name.encode()
    name_el = struct.pack("<2I", MI_INT8, len(nm)) + _pad8(nm)
    real_tag = struct.pack("<2I", MI_DOUBLE, n_data_bytes)
    body = flags + dim + name_el + real_tag
    size = len(body) + n_data_bytes if element_bytes is None else element_bytes
    return struct.pack("<2I", MI_MATRIX, size) + body


def mat5_bomb(path, dims=(2048, 128, 1240), *, lie: bool = False):
    """A MAT v5 file: the metadata as plain scalars (scipy), then ``rf`` of MATLAB size
    ``dims``, double zeros (2.6 GB by default), as one compressed element of a few MB.

    With ``lie``, ``rf`` is declared 8 x 4 x 2 (its element sized to match) while its
    real part's tag still claims, and the stream still inflates to, the 2.6 GB."""
    import scipy.io

    scipy.io.savemat(path, {k: np.float64(v) for k, v in META.items()}, do_compression=False)
    n = int(np.prod(dims)) * 8
    if lie:
        small = (8, 4, 2)
        honest = mat5_matrix_head("rf", small, 512)
        head = mat5_matrix_head("rf", small, n, element_bytes=len(honest) - 8 + 512)
    else:
        head = mat5_matrix_head("rf", dims, n)
    data = deflate_prefix_and_zeros(head, n, wbits=15)
    with open(path, "ab") as fh:
        fh.write(struct.pack("<2I", MI_COMPRESSED, len(data)) + data)
    return path


def _subelement(mi_type: int, data: bytes) -> bytes:
    return struct.pack("<2I", mi_type, len(data)) + _pad8(data)


def mat5_matrix(mx_class: int, dims, name: str, body: bytes) -> bytes:
    """An miMATRIX element: array flags of ``mx_class``, dimensions, name, then ``body``
    (the real part, a cell's elements, a struct's field names and fields), its tag
    declaring exactly what follows."""
    content = (_subelement(MI_UINT32, struct.pack("<2I", mx_class, 0))
               + _subelement(MI_INT32, struct.pack(f"<{len(dims)}i", *dims))
               + _subelement(MI_INT8, name.encode()) + body)
    return struct.pack("<2I", MI_MATRIX, len(content)) + content


def mat5_append_compressed(path, element: bytes):
    """Append ``element`` to the MAT v5 file ``path`` as one compressed data element."""
    data = zlib.compress(element)
    with open(path, "ab") as fh:
        fh.write(struct.pack("<2I", MI_COMPRESSED, len(data)) + data)
    return path


def mat5_nested(path, kind: str):
    """A MAT v5 file (metadata as plain scalars) whose ``rf``, one compressed element of a
    few hundred bytes, hides what scipy would allocate or cannot read inside a cell or a
    struct: a double array whose real part's tag claims 2.6 GB (``cell-lie``,
    ``struct-lie``), or a compressed element inside the cell (``nested-compressed``)."""
    import scipy.io

    scipy.io.savemat(path, {k: np.float64(v) for k, v in META.items()}, do_compression=False)
    claim = 2048 * 128 * 1240 * 8
    liar = mat5_matrix(MX_DOUBLE_CLASS, (2048, 128, 1240), "",
                       struct.pack("<2I", MI_DOUBLE, claim) + bytes(64))
    if kind == "cell-lie":
        element = mat5_matrix(MX_CELL_CLASS, (1, 1), "rf", liar)
    elif kind == "struct-lie":    # one field, 'data': its name length as a small element
        names = struct.pack("<I", 4 << 16 | MI_INT32) + struct.pack("<i", 8)
        names += _subelement(MI_INT8, b"data\0\0\0\0")
        element = mat5_matrix(MX_STRUCT_CLASS, (1, 1), "rf", names + liar)
    elif kind == "nested-compressed":
        inner = zlib.compress(mat5_matrix(MX_DOUBLE_CLASS, (64, 8, 4), "",
                                          _subelement(MI_DOUBLE, bytes(64 * 8 * 4 * 8))))
        element = mat5_matrix(MX_CELL_CLASS, (1, 1), "rf",
                              struct.pack("<2I", MI_COMPRESSED, len(inner)) + _pad8(inner))
    else:
        raise ValueError(kind)
    return mat5_append_compressed(path, element)
