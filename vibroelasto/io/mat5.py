"""A MATLAB v5 MAT-file seen with its compressed variables inflated, within what they declare.

A v5 file is a 128-byte header and one data element per variable: a tag ``(type, n_bytes)``
and its bytes. A compressed variable (``miCOMPRESSED``) is a zlib stream that inflates to
an ``miMATRIX`` element whose own tag states its size; nothing bounds what the stream
really inflates to, so a 2.5 MB file may hold a variable of 2.6 GB. :class:`Mat5View` is a
read-only, seekable file object over the file in which every compressed element appears as
the uncompressed ``miMATRIX`` element it declares: its tag (read by inflating the first 8
bytes only) gives each variable's size before anything else is inflated, and reading
inflates lazily, never past that size (a stream that inflates further is cut there; a
nested tag that claims more than is left then fails to read, as on a truncated file).
:func:`scipy.io.loadmat` reads the view as it reads a file, never inflating itself.
"""
from __future__ import annotations

import io
import os
import struct
import zlib
from dataclasses import dataclass

from vibroelasto.errors import CorruptFileError

HEADER_BYTES = 128
MI_MATRIX, MI_COMPRESSED = 14, 15
MX_CELL, MX_STRUCT, MX_OBJECT, MX_CHAR, MX_SPARSE = 1, 2, 3, 4, 5
#: The deepest nesting of cells and structs read (MATLAB's own files nest a few levels).
MAX_DEPTH = 32
_TAG = 8
_READ_BLOCK = 1 << 20


@dataclass
class _Segment:
    """A run of the view: ``length`` bytes at view offset ``start``; either file bytes at
    ``offset`` (``compressed_bytes == 0``) or the inflated stream of the compressed
    element whose zlib data is ``compressed_bytes`` at ``offset``."""
    start: int
    length: int
    offset: int
    compressed_bytes: int = 0
    # inflater state (compressed segments): position within the inflated bytes
    inflater: object = None
    out_pos: int = 0
    in_pos: int = 0
    tail: bytes = b""


def is_v5(head: bytes) -> bool:
    """Whether the first 128 bytes are a v5 header (version 0x0100, endian ``IM``/``MI``)."""
    return len(head) >= HEADER_BYTES and head[126:128] in (b"IM", b"MI")


class Mat5View(io.RawIOBase):
    """The v5 file ``path`` with its compressed elements inflated (module docstring).

    Attributes
    ----------
    element_bytes : list of int
        For each data element (variable) in file order, the bytes of its uncompressed
        ``miMATRIX`` element as declared (tag included): what reading it holds in memory.
    compressed : list of bool
        For each element, whether it is compressed in the file.
    """

    def __init__(self, path):
        super().__init__()
        self.path = path
        self._fh = open(path, "rb")
        try:
            self._index()
        except BaseException:
            self._fh.close()
            raise
        self._pos = 0

    def _fail(self, message):
        raise CorruptFileError(message, path=self.path)

    def _index(self):
        fh = self._fh
        size = os.fstat(fh.fileno()).st_size
        head = fh.read(HEADER_BYTES)
        if not is_v5(head):
            self._fail("is not a MATLAB v5 MAT-file (no 128-byte header ending in IM or MI)")
        endian = "<" if head[126:128] == b"IM" else ">"
        self._tag = struct.Struct(endian + "II")
        self._segments = [_Segment(0, HEADER_BYTES, 0)]
        self.element_bytes, self.compressed = [], []
        pos, vpos, k = HEADER_BYTES, HEADER_BYTES, 0
        while size - pos >= _TAG:
            fh.seek(pos)
            mdtype, n = self._tag.unpack(fh.read(_TAG))
            if pos + _TAG + n > size:
                self._fail(f"data element {k} (at byte {pos}) declares {n:,} bytes but the "
                           f"file ends {size - pos - _TAG:,} bytes after its tag; the file is "
                           "truncated")
            if mdtype == MI_COMPRESSED:
                inner_type, inner_n = self._tag.unpack(self._inflate_head(pos + _TAG, n, k))
                if inner_type != MI_MATRIX:
                    self._fail(f"compressed data element {k} (at byte {pos}) inflates to an "
                               f"element of type {inner_type}, not a matrix (14)")
                length = _TAG + inner_n
                self._segments.append(_Segment(vpos, length, pos + _TAG, n))
                self.compressed.append(True)
            else:
                length = _TAG + n
                self._segments.append(_Segment(vpos, length, pos))
                self.compressed.append(False)
            self.element_bytes.append(length)
            pos, vpos, k = pos + _TAG + n, vpos + length, k + 1
        if pos < size:     # a few trailing bytes: left for the MAT-file reader to judge
            self._segments.append(_Segment(vpos, size - pos, pos))
            vpos += size - pos
        self._size = vpos

    def _inflate_head(self, offset, n, k) -> bytes:
        """The first 8 inflated bytes of the compressed element at ``offset``."""
        d = zlib.decompressobj()
        self._fh.seek(offset)
        out, left = b"", n
        try:
            while len(out) < _TAG and left > 0:
                chunk = self._fh.read(min(left, 4096))
                left -= len(chunk)
                out += d.decompress(d.unconsumed_tail + chunk, _TAG - len(out))
        except zlib.error as exc:
            self._fail(f"compressed data element {k} cannot be inflated ({exc}); the file is "
                       "damaged")
        if len(out) < _TAG:
            self._fail(f"compressed data element {k} inflates to {len(out)} bytes, less than "
                       "a tag; the file is damaged")
        return out

    def check_element(self, k: int, name: str) -> None:
        """Refuse element ``k`` (variable ``name``) when a tag inside it claims more bytes
        than the element around it holds, at any depth (the fields of a struct, the cells
        of a cell array, a numeric array's real and imaginary parts, a sparse matrix's
        indices): :func:`scipy.io.loadmat` would reserve that much memory before its read
        fails. Only the headers are read (a compressed element is inflated through, never
        held); a nesting deeper than MAX_DEPTH, or more nested elements than the element's
        bytes can hold, is refused too."""
        seg = self._segments[1 + k]
        pos, self._pos = self._pos, seg.start + _TAG
        try:
            self._check_matrix(seg.start + seg.length, name, 0)
        finally:
            self._pos = pos

    def _tag_at(self, end: int, what: str, name: str):
        """``(type, n_bytes, data)`` of the sub-element at the current position, which ends
        by ``end``; ``data`` is its bytes for a small element (in the tag), else None."""
        raw = self.read(_TAG)
        if len(raw) < _TAG:
            self._fail(f"variable {name!r}: {what} is cut short; the file is truncated")
        mdtype, n = self._tag.unpack(raw)
        if mdtype >> 16:                                         # small: data in the tag
            return mdtype & 0xFFFF, mdtype >> 16, raw[4:4 + min(4, mdtype >> 16)]
        room = end - self._pos
        if n > room:
            self._fail(f"variable {name!r}: {what}'s tag claims {n:,} bytes, but its element "
                       f"declares {room:,} bytes for it; the file is damaged or crafted")
        return mdtype, n, None

    def _subelement(self, end: int, what: str, name: str) -> tuple[bytes, int]:
        """The first bytes (at most 4096) and the size of the sub-element at the current
        position; the position moves past it (and its padding)."""
        _, n, small = self._tag_at(end, what, name)
        if small is not None:
            return small, n
        data = self.read(min(n, 4096))
        self._pos = min(end, self._pos + (n - len(data)) + (-n % 8))
        return data, n

    def _check_matrix(self, end: int, name: str, depth: int) -> None:
        """Check the miMATRIX content from the current position to ``end``."""
        if depth > MAX_DEPTH:
            self._fail(f"variable {name!r} nests cells or structs more than {MAX_DEPTH} "
                       "levels deep")
        if self._pos >= end:                                     # an empty matrix
            return
        unpack = struct.Struct(self._tag.format[0] + "I").unpack
        flags, _ = self._subelement(end, "its array flags", name)
        if len(flags) < 4:
            return                                               # scipy refuses it
        word = unpack(flags[:4])[0]
        mx_class, is_complex = word & 0xFF, bool(word & 0x800)
        dims, dims_n = self._subelement(end, "its dimensions", name)
        self._subelement(end, "its name", name)
        if 6 <= mx_class <= 15 or mx_class in (MX_CHAR, MX_SPARSE):   # numeric parts
            parts = (["its row indices", "its column indices"] if mx_class == MX_SPARSE
                     else []) + ["its real part"] + (["its imaginary part"] if is_complex
                                                     else [])
            for what in parts:
                if self._pos < end:
                    self._subelement(end, what, name)
            return
        if mx_class not in (MX_CELL, MX_STRUCT, MX_OBJECT):
            return                                               # scipy judges the rest
        count = 1
        for (d,) in struct.iter_unpack(self._tag.format[0] + "i", dims[:dims_n - dims_n % 4]):
            count *= max(d, 0)
        if mx_class == MX_OBJECT:
            self._subelement(end, "its class name", name)
        if mx_class != MX_CELL:
            length, _ = self._subelement(end, "its field name length", name)
            _, names_n = self._subelement(end, "its field names", name)
            field_len = unpack(length[:4])[0] if len(length) >= 4 else 0
            count *= names_n // field_len if field_len else 0
        if count * _TAG > end - self._pos:
            self._fail(f"variable {name!r} declares {count:,} nested elements, more than "
                       f"the {end - self._pos:,} bytes of its element can hold; the file is "
                       "damaged or crafted")
        for i in range(count):
            mdtype, n, _ = self._tag_at(end, f"its element {i}", name)
            if mdtype != MI_MATRIX:
                self._fail(f"variable {name!r}: its element {i} is of type {mdtype}, not a "
                           "matrix (14): a compressed element inside another, or a damaged "
                           "file")
            inner_end = self._pos + n
            self._check_matrix(inner_end, name, depth + 1)
            self._pos = inner_end

    # -- the file interface scipy.io uses ----------------------------------------------------
    def readable(self):
        return True

    def seekable(self):
        return True

    def tell(self):
        return self._pos

    def seek(self, offset, whence=io.SEEK_SET):
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self._size}[whence]
        self._pos = max(0, base + offset)
        return self._pos

    def read(self, n=-1):
        """Up to ``n`` bytes; memory is taken one segment at a time, so a request beyond a
        compressed variable's declared size (a lying nested tag) never allocates more than
        that size."""
        left = self._size - self._pos
        n = left if n is None or n < 0 else min(n, left)
        chunks = []
        while n > 0:
            seg = self._segment_at(self._pos)
            k = min(n, seg.start + seg.length - self._pos)
            buf = bytearray(k)
            got = self.readinto(buf)
            del buf[got:]
            chunks.append(buf)
            n -= got
            if got < k:
                break
        return bytes(chunks[0]) if len(chunks) == 1 else b"".join(chunks)

    def readinto(self, buffer) -> int:
        view = memoryview(buffer).cast("B")
        done = 0
        while done < len(view) and self._pos < self._size:
            seg = self._segment_at(self._pos)
            at = self._pos - seg.start
            n = min(len(view) - done, seg.length - at)
            got = (self._read_raw(seg, at, view[done:done + n]) if not seg.compressed_bytes
                   else self._read_inflated(seg, at, view[done:done + n]))
            done += got
            self._pos += got
            if got < n:
                break
        return done

    def _segment_at(self, pos) -> _Segment:
        lo, hi = 0, len(self._segments) - 1
        while lo < hi:                      # the last segment starting at or before pos
            mid = (lo + hi + 1) // 2
            if self._segments[mid].start <= pos:
                lo = mid
            else:
                hi = mid - 1
        return self._segments[lo]

    def _read_raw(self, seg, at, out) -> int:
        self._fh.seek(seg.offset + at)
        return self._fh.readinto(out) or 0

    def _read_inflated(self, seg, at, out) -> int:
        if seg.inflater is None or at < seg.out_pos:       # (re)start at the stream's head
            seg.inflater, seg.out_pos, seg.in_pos, seg.tail = zlib.decompressobj(), 0, 0, b""
        while seg.out_pos < at:                            # skip forward, inflating
            if not self._inflate(seg, None, at - seg.out_pos):
                return 0
        done = 0
        while done < len(out):
            got = self._inflate(seg, out[done:], len(out) - done)
            if not got:
                break
            done += got
        return done

    def _inflate(self, seg, out, n) -> int:
        """Inflate up to ``n`` more bytes of ``seg`` (into ``out``, or dropped); 0 at the
        end of its stream (or of its zlib data, for a stream cut short)."""
        d = seg.inflater
        while not d.eof:
            if not seg.tail:
                if seg.in_pos >= seg.compressed_bytes:
                    return 0
                self._fh.seek(seg.offset + seg.in_pos)
                seg.tail = self._fh.read(min(_READ_BLOCK, seg.compressed_bytes - seg.in_pos))
                seg.in_pos += len(seg.tail)
                if not seg.tail:
                    return 0
            try:
                data = d.decompress(seg.tail, min(n, _READ_BLOCK))
            except zlib.error as exc:
                raise OSError(f"a compressed variable cannot be inflated ({exc})") from None
            seg.tail = d.unconsumed_tail
            if data:
                if out is not None:
                    out[:len(data)] = data
                seg.out_pos += len(data)
                return len(data)
        return 0

    def close(self):
        if not self.closed:
            self._fh.close()
        super().close()
