"""MetaImage (ITK) ``.mhd`` + raw data and single-file ``.mha``, as PLUS writes sequences.

Layout (docs/FORMATS.md, "MetaImage"): a text header of ``Key = Value`` lines ending with
``ElementDataFile``, whose value is a file name beside the header, a printf pattern with
start, stop and step (``name%03d.raw 1 6 1``), ``LIST`` followed by one file per line,
or ``LOCAL`` (the data follow the header in the same file, ``.mha``). ``DimSize = lines
samples [frames]`` with the first dimension varying fastest, so one frame on disk is
``(n_samples, n_lines)`` in C order; the reader transposes it to the container's
``(n_lines, n_samples)``.

PLUS sequence metadata: ``ElementSpacing = lateral axial [frame]`` in millimetres (PLUS
writes mm; the header does not say so) gives the line pitch and the axial step, and from
the step the sampling frequency ``fs = c / (2 * axial_step)``; ``Seq_FrameNNNN_Timestamp``
fields give the frame rate (1 / the median interval); ``UltrasoundImageOrientation`` is
brought to PLUS's reference orientation ``MF`` (line 0 on the marked side, sample 0
nearest the probe) by flipping the lines (``U``) or the samples (``N``).
"""
from __future__ import annotations

import os
import re
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vibroelasto._util.validate import shorten
from vibroelasto.errors import CorruptFileError, InputError, SchemaError
from vibroelasto.io.container import METADATA_FIELDS, FrameSource, RFScan
from vibroelasto.io.guard import file_identity, not_regular, open_regular
from vibroelasto.io.limits import LimitExceededError, check_array_bytes, max_header_bytes
from vibroelasto.io.sidecar import DEFAULTS, ReaderOptions, check_inside_folder, resolve_metadata

SUFFIXES = (".mhd", ".mha")
#: MetaImage element types and their NumPy types (byte order set by the header).
MET_TYPES = {"MET_CHAR": "i1", "MET_UCHAR": "u1", "MET_SHORT": "i2", "MET_USHORT": "u2",
             "MET_INT": "i4", "MET_UINT": "u4", "MET_LONG": "i4", "MET_ULONG": "u4",
             "MET_LONG_LONG": "i8", "MET_ULONG_LONG": "u8", "MET_FLOAT": "f4",
             "MET_DOUBLE": "f8"}
MM = 1e-3                      # ElementSpacing is in millimetres (PLUS's unit)
#: A frame interval further than this fraction from the median makes the timing non-uniform.
TIMING_TOLERANCE = 0.1
_KEY = re.compile(r"[A-Za-z_]\w*")
#: Compressed data are read and inflated this many bytes at a time.
INFLATE_BLOCK_BYTES = 1 << 20
# (a frame number of more digits than any count of frames is no frame's key)
_TIMESTAMP = re.compile(r"^Seq_Frame(\d{1,18})_Timestamp$")
_STATUS = re.compile(r"^Seq_Frame(\d{1,18})_ImageStatus$")


def looks_like_metaimage(head: bytes) -> bool:
    """Whether ``head`` (the first bytes of a file) starts with a ``Key = Value`` line."""
    first = head.lstrip().split(b"\n", 1)[0].decode("ascii", errors="replace")
    return _key_value(first) is not None


def _key_value(text: str):
    """``(key, value)`` of a ``Key = Value`` line (both stripped), or None: split at the
    first ``=``, in time linear in the line's length (a regular expression with a lazy
    value and trailing blanks is quadratic on a line of blanks)."""
    key, eq, value = text.partition("=")
    key = key.strip()
    if not eq or _KEY.fullmatch(key) is None:
        return None
    return key, value.strip()


def _echo(text: str) -> str:
    """A header value as a message shows it: cut short, control characters escaped."""
    return shorten(text)


def _name(text: str) -> str:
    """A file name as a message shows it: as written when short and printable, else as
    :func:`_echo` does."""
    return text if text.isprintable() and len(text) <= 80 else shorten(text)


@dataclass(frozen=True)
class DataChunk:
    """One data file (or the data of a ``LOCAL`` header): where its frames are."""
    path: Path
    offset: int              # byte offset of the data (uncompressed files)
    n_frames: int
    data: np.ndarray | None = None   # decompressed frames (compressed files), disk layout
    identity: tuple | None = None    # (device, inode) when opened: each read checks it


@dataclass(frozen=True)
class MetaHeader:
    """The parsed header: every field as text, and the layout decoded from it."""
    path: Path
    fields: dict
    n_lines: int
    n_samples: int
    n_frames: int
    dtype: np.dtype          # with the file's byte order
    compressed: bool
    header_size: int         # bytes skipped before the data; -1: the data end the file
    data_files: tuple        # Paths of the data files (empty for LOCAL)
    local_offset: int | None  # start of the data in a LOCAL file
    spacing_mm: tuple | None
    orientation: str | None
    timestamps_s: np.ndarray | None   # one per frame, or None
    frame_status: tuple      # (frame number, status) of frames whose status is not OK

    @property
    def frame_bytes(self) -> int:
        return self.n_lines * self.n_samples * self.dtype.itemsize


def _bool(fields, key, path, default=False) -> bool:
    v = fields.get(key)
    if v is None:
        return default
    if v.lower() in ("true", "1"):
        return True
    if v.lower() in ("false", "0"):
        return False
    raise SchemaError(f"header {key} = {_echo(v)} must be True or False", path=path)


def _too_long(words) -> str:
    """Why a word that looks like an integer is not read as one: more digits than Python
    converts (its int-digit limit, 4300 by default), or "" when no word is."""
    import sys

    limit = sys.get_int_max_str_digits()
    for w in words:
        digits = w.lstrip("+-").replace("_", "")
        if limit and len(digits) > limit and digits.isdigit():
            return (f": a number of {len(digits):,} digits, longer than the {limit:,} digits "
                    "an integer may have (Python's int-digit limit)")
    return ""


def _ints(fields, key, path) -> list[int]:
    words = fields[key].split()
    try:
        return [int(x) for x in words]
    except ValueError:
        raise SchemaError(f"header {key} = {_echo(fields[key])} must be integers"
                          f"{_too_long(words)}", path=path) from None


def _int(fields, key, path, default: int) -> int:
    """A one-integer field, ``default`` when absent or empty."""
    if not fields.get(key, "").strip():
        return default
    values = _ints(fields, key, path)
    if len(values) != 1:
        raise SchemaError(f"header {key} = {_echo(fields[key])} must be one integer",
                          path=path)
    return values[0]


def _read_text_header(path: Path):
    """The ``Key = Value`` fields up to ``ElementDataFile``, the lines after it (the names of
    a ``LIST``; nothing is read after any other value), and the byte offset just past the
    ``ElementDataFile`` line. The header (with a ``LIST``'s names) may take at most
    :func:`~vibroelasto.io.limits.max_header_bytes` bytes; text is UTF-8 (a name is decoded
    as written)."""
    fields, offset = {}, 0
    limit = max_header_bytes()
    with open_regular(path) as fh:
        while True:
            raw = fh.readline(limit - offset + 1)
            if not raw:
                break
            offset += len(raw)
            if offset > limit:
                _header_too_long(path, limit)
            text = _decode(raw, path).strip()
            if not text:
                continue
            kv = _key_value(text)
            if kv is None:
                raise CorruptFileError(f"header line {_echo(text[:60])} is not 'Key = Value'; "
                                       "not a MetaImage header, or one damaged", path=path)
            fields[kv[0]] = kv[1]
            if kv[0] == "ElementDataFile":
                words = kv[1].split()
                if not words:
                    raise SchemaError("ElementDataFile is empty: it must name the data (a "
                                      "file, a %d pattern, LIST or LOCAL)", path=path)
                rest = b""
                if words[0] == "LIST":
                    rest = fh.read(limit - offset + 1)
                    if offset + len(rest) > limit:
                        _header_too_long(path, limit)
                return fields, _decode(rest, path).splitlines(), offset
    raise SchemaError("has no ElementDataFile line (the header's last line, naming the "
                      "data); the header is incomplete", path=path)


def _header_too_long(path: Path, limit: int):
    from vibroelasto.io.limits import ENV_MAX_HEADER_BYTES

    raise LimitExceededError(
        f"the MetaImage header (with the names a LIST gives) is longer than the limit "
        f"{ENV_MAX_HEADER_BYTES}={limit:,} bytes; refused before reading further. If the "
        f"file is genuine, raise the limit (environment variable {ENV_MAX_HEADER_BYTES}"
        "=BYTES)", path=path)


def _decode(raw: bytes, path: Path) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SchemaError(f"header holds bytes that are not UTF-8 text ({exc.reason} at byte "
                          f"{exc.start} of a line); a MetaImage header is text", path=path) \
            from None


def _pattern_range(path: Path, value: str, words: list) -> range:
    try:
        start, stop = int(words[1]), int(words[2])
        step = int(words[3]) if len(words) > 3 else 1
        if step == 0:
            raise ValueError
        return range(start, stop + 1, step)
    except ValueError:
        raise SchemaError(f"ElementDataFile = {_echo(value)} must be PATTERN START STOP "
                          "[STEP] of integers, STEP not 0, with a printf pattern such as "
                          f"name%03d.raw{_too_long(words[1:4])}", path=path) from None


def _pattern_names(path: Path, value: str, words: list, n_files: int) -> list:
    """The names a pattern gives, counted against DimSize before any is built."""
    numbers = _pattern_range(path, value, words)
    if len(numbers) != n_files:
        raise SchemaError(f"ElementDataFile = {_echo(value)} names {len(numbers):,} files, "
                          f"DimSize implies {n_files:,} frames (one file per frame)",
                          path=path)
    try:
        return [words[0] % i for i in numbers]
    except (ValueError, TypeError, OverflowError):
        raise SchemaError(f"ElementDataFile = {_echo(value)}: {_echo(words[0])} is not a "
                          "printf pattern of one integer such as name%03d.raw", path=path) \
            from None


def _data_files(path: Path, value: str, after: list, n_files: int) -> tuple:
    """The data files an ``ElementDataFile`` value names, counted against DimSize before
    any name is built, each named once and beside the header (what the text says; the
    files themselves are checked as they are opened, :func:`open_part`)."""
    words = value.split()
    if words[0] == "LIST":
        if len(words) > 1 and words[1].upper() not in ("2D",):
            raise SchemaError(f"ElementDataFile = {_echo(value)}: only LIST or LIST 2D (one "
                              "frame per file) is read", path=path)
        names = [line.strip() for line in after if line.strip()]
        if len(names) != n_files:
            raise SchemaError(f"ElementDataFile = LIST names {len(names):,} files, DimSize "
                              f"implies {n_files:,} frames (one file per frame)", path=path)
    elif "%" in words[0] and len(words) >= 3:
        names = _pattern_names(path, value, words, n_files)
    else:
        names = [value]
    named = {}
    for k, name in enumerate(names):   # first what the text says: no file is looked at
        if name in named:
            raise SchemaError(f"ElementDataFile names the data file {_name(name)} twice "
                              f"(frames {named[name]} and {k}); each frame is a file of its "
                              "own, named once", path=path)
        named[name] = k
        if Path(name).is_absolute() or ".." in Path(name).parts:
            raise InputError(f"data file {_name(name)} lies outside the header's folder "
                             f"{path.parent}; readers read nothing outside the input's "
                             "folder: move the data beside the header", path=path)
    return tuple(path.parent / name for name in names)


def _contained(hdr: MetaHeader, f: Path, k: int, seen: dict) -> None:
    """Refuse data file ``f`` (the ``k``-th) when it is a link out of the header's folder or
    another name of a file seen before (``seen``: resolved path -> index)."""
    real = check_inside_folder(f, folder=hdr.path.parent, what=f"data file {f.name}")
    if real in seen:   # two names of one file (a link, ./a.raw and a.raw)
        raise SchemaError(f"ElementDataFile names one file twice: {_name(f.name)} (file {k}) "
                          f"is {_name(hdr.data_files[seen[real]].name)} (file {seen[real]}); "
                          "each frame is a file of its own, named once", path=hdr.path)
    seen[real] = k


def _timestamps(fields, n_frames):
    stamps = sorted((int(m.group(1)), v) for k, v in fields.items()
                    if (m := _TIMESTAMP.match(k)))
    if len(stamps) != n_frames or n_frames < 1:
        return None
    try:
        return np.array([float(v) for _, v in stamps])
    except ValueError:
        return None


def read_header(path) -> MetaHeader:
    """Parse and check the header of a ``.mhd``/``.mha`` file (no data are read)."""
    path = Path(path)
    fields, after, end = _read_text_header(path)
    for key in ("NDims", "DimSize", "ElementType"):
        if key not in fields:
            raise SchemaError(f"header has no {key}", path=path)
    ndims = _int(fields, "NDims", path, 0)
    dims = _ints(fields, "DimSize", path)
    if ndims not in (2, 3) or len(dims) != ndims:
        raise SchemaError(f"header NDims = {_echo(fields['NDims'])}, DimSize = "
                          f"{_echo(fields['DimSize'])}: expected "
                          "2 or 3 dimensions, DimSize = lines samples [frames]", path=path)
    if min(dims) < 1:
        raise SchemaError(f"header DimSize = {_echo(fields['DimSize'])} must be >= 1 each",
                          path=path)
    n_lines, n_samples = dims[0], dims[1]
    n_frames = dims[2] if ndims == 3 else 1
    channels = _int(fields, "ElementNumberOfChannels", path, 1)
    if channels != 1:
        raise SchemaError(f"header ElementNumberOfChannels = {channels}: only scalar RF "
                          "(one channel) is read", path=path)
    etype = fields["ElementType"]
    if etype not in MET_TYPES:
        raise SchemaError(f"header ElementType = {_echo(etype)} is not a known type; known: "
                          f"{', '.join(MET_TYPES)}", path=path)
    msb = _bool(fields, "ElementByteOrderMSB", path,
                _bool(fields, "BinaryDataByteOrderMSB", path))
    dtype = np.dtype((">" if msb else "<") + MET_TYPES[etype])
    if not _bool(fields, "BinaryData", path, True):
        raise SchemaError("header BinaryData = False (ASCII data) is not read", path=path)
    compressed = _bool(fields, "CompressedData", path)
    header_size = _int(fields, "HeaderSize", path, 0)
    value = fields["ElementDataFile"]
    local = value.split()[0] == "LOCAL"
    files = () if local else _data_files(path, value, after, n_frames)
    spacing = None
    if "ElementSpacing" in fields:
        try:
            spacing = tuple(float(x) for x in fields["ElementSpacing"].split())
        except ValueError:
            raise SchemaError(f"header ElementSpacing = {_echo(fields['ElementSpacing'])} must be "
                              "numbers", path=path) from None
        if len(spacing) < 2 or not all(np.isfinite(spacing[:2])) or min(spacing[:2]) <= 0:
            raise SchemaError(f"header ElementSpacing = {_echo(fields['ElementSpacing'])} must "
                              "hold the lateral and axial spacing (mm), both finite and > 0",
                              path=path)
    status = tuple(sorted((int(m.group(1)), v) for k, v in fields.items()
                          if (m := _STATUS.match(k)) and v.upper() != "OK"))
    return MetaHeader(path=path, fields=fields, n_lines=n_lines, n_samples=n_samples,
                      n_frames=n_frames, dtype=dtype, compressed=compressed,
                      header_size=header_size, data_files=files,
                      local_offset=end if local else None, spacing_mm=spacing,
                      orientation=fields.get("UltrasoundImageOrientation"),
                      timestamps_s=_timestamps(fields, n_frames), frame_status=status)


def _chunk(hdr: MetaHeader, path: Path, n_frames: int, first_frame: int, *,
           offset: int | None = None) -> DataChunk:
    """Check one data file's size and locate (or decompress) its frames."""
    what = (f"frame {first_frame}" if n_frames == 1 else
            f"frames {first_frame}-{first_frame + n_frames - 1}")
    kind = not_regular(path)
    if kind is not None:
        raise CorruptFileError(f"data file {path.name} ({what}) named by {hdr.path.name} "
                               + ("does not exist" if kind == "missing" else
                                  f"is {kind}, not a regular file"), path=path)
    need = n_frames * hdr.frame_bytes
    with open_regular(path, what=f"data file {path.name}") as fh:
        st = os.fstat(fh.fileno())
        size, identity = st.st_size, file_identity(st)
        if hdr.compressed:
            start = offset if offset is not None else max(hdr.header_size, 0)
            n_comp = _int(hdr.fields, "CompressedDataSize", hdr.path, 0) \
                if offset is not None or len(hdr.data_files) == 1 else 0
            fh.seek(start)
            raw, ended = _inflate(fh, need, n_comp if n_comp > 0 else None, what, path)
    if hdr.compressed:
        if len(raw) == need and not ended:
            raise CorruptFileError(f"compressed data of {what} end before their zlib end "
                                   "marker; the file is truncated or damaged", path=path)
        if len(raw) != need:
            got = f"{len(raw)} bytes" if len(raw) <= need else f"more than {need} bytes"
            raise CorruptFileError(f"compressed data of {what} inflate to {got}, "
                                   f"the header implies {need} ({hdr.n_lines} lines x "
                                   f"{hdr.n_samples} samples x {hdr.dtype.itemsize} bytes per "
                                   "frame)", path=path)
        data = np.frombuffer(raw, dtype=hdr.dtype).reshape(n_frames, hdr.n_samples, hdr.n_lines)
        return DataChunk(path, 0, n_frames, data)
    if hdr.header_size < -1:
        raise SchemaError(f"header HeaderSize = {hdr.header_size} must be >= 0 (bytes before "
                          "the data) or -1 (the data end the file)", path=hdr.path)
    if offset is None:
        offset = size - need if hdr.header_size == -1 else hdr.header_size
    if size < need and hdr.header_size == -1:
        offset = 0     # a file shorter than its data: said below as truncated
    if offset < 0 or size != offset + need:
        raise CorruptFileError(
            f"data file is {size} bytes, but {what} of {hdr.n_lines} lines x {hdr.n_samples} "
            f"samples of {hdr.fields['ElementType']} need {need} bytes"
            + (f" after {offset} header bytes" if offset > 0 else "")
            + (f" (= {offset + need})" if offset > 0 else "")
            + f"; the file is {'truncated' if size < offset + need else 'longer than the header says'}"
            " or the header (DimSize, ElementType) is wrong", path=path)
    return DataChunk(path, offset, n_frames, identity=identity)


def _inflate(fh, need: int, n_comp: int | None, what: str, path: Path):
    """Inflate the zlib stream read from ``fh`` (at most ``n_comp`` bytes of it when given)
    a block at a time, never past ``need + 1`` bytes out (a bomb stops one byte beyond what
    the header declares; a huge file holding a short stream is not read whole).
    ``(bytes, whether the stream ended)``."""
    d = zlib.decompressobj()
    out, have, left = [], 0, n_comp
    try:
        while have <= need and not d.eof:
            block = fh.read(INFLATE_BLOCK_BYTES if left is None else
                            min(INFLATE_BLOCK_BYTES, left))
            if not block:
                break
            if left is not None:
                left -= len(block)
            while block and have <= need and not d.eof:
                piece = d.decompress(block, need + 1 - have)
                out.append(piece)
                have += len(piece)
                block = d.unconsumed_tail
    except zlib.error as exc:
        raise CorruptFileError(f"compressed data of {what} cannot be inflated ({exc}); "
                               "the file is truncated or damaged", path=path) from None
    return b"".join(out), d.eof


class MetaFrames:
    """The frames of a MetaImage file, read on demand as ``(n_frames, n_lines, n_samples)``
    in native byte order, oriented to ``MF`` (see the module's docstring)."""

    def __init__(self, hdr: MetaHeader, chunks, *, flip_lines: bool, flip_samples: bool):
        self.hdr, self.chunks = hdr, tuple(chunks)
        self.shape = (sum(c.n_frames for c in self.chunks), hdr.n_lines, hdr.n_samples)
        self.dtype = hdr.dtype.newbyteorder("=")
        self._flip = (slice(None), slice(None, None, -1 if flip_lines else 1),
                      slice(None, None, -1 if flip_samples else 1))

    def __getitem__(self, index):
        start, stop, step = index.indices(self.shape[0]) if isinstance(index, slice) \
            else (index, index + 1, 1)
        out, first = [], 0
        for c in self.chunks:
            lo, hi = max(start, first), min(stop, first + c.n_frames)
            if lo < hi:
                if c.data is not None:
                    block = c.data[lo - first:hi - first]
                else:
                    count = (hi - lo) * self.hdr.n_lines * self.hdr.n_samples
                    # reopened by descriptor and checked to be the file opened at first
                    with open_regular(c.path, identity=c.identity,
                                      what=f"data file {c.path.name}") as fh:
                        fh.seek(c.offset + (lo - first) * self.hdr.frame_bytes)
                        block = np.fromfile(fh, dtype=self.hdr.dtype, count=count)
                    if block.size != count:
                        raise OSError(f"{c.path}: {block.size} of {count} samples read")
                    block = block.reshape(hi - lo, self.hdr.n_samples, self.hdr.n_lines)
                out.append(block)
            first += c.n_frames
        if not out:
            return np.empty((0,) + self.shape[1:], self.dtype)
        block = np.concatenate(out)[::step].transpose(0, 2, 1)[self._flip]
        return np.ascontiguousarray(block, dtype=self.dtype)


def orientation_flips(orientation: str | None) -> tuple[bool, bool, str | None]:
    """``(flip_lines, flip_samples, note)`` for a PLUS ``UltrasoundImageOrientation``.

    The first letter is the direction of the lines' axis (``M``: towards the probe's
    marked side, ``U``: the unmarked side), the second that of the samples' (``F``: away
    from the probe, ``N``: towards it); a third (``A``/``D``, volume slice order) is
    recorded only. The reference is PLUS's own, ``MF``.
    """
    if not orientation:
        return False, False, None
    o = orientation.strip().upper()
    if len(o) < 2 or o[0] not in "MU" or o[1] not in "FN":
        return False, False, (f"orientation={orientation} (not understood; lines and "
                              "samples kept as stored)")
    flips = [what for what, flip in (("lines", o[0] == "U"), ("samples", o[1] == "N")) if flip]
    note = (f"orientation={o} (reversed {' and '.join(flips)} to MF)" if flips
            else f"orientation={o}")
    return o[0] == "U", o[1] == "N", note


def frame_timing(timestamps_s, *, where=None) -> tuple[float | None, str | None]:
    """Frame rate from per-frame timestamps (1 / the median interval) and a note when the
    intervals are not uniform (any further than :data:`TIMING_TOLERANCE` from the median)
    or not increasing; ``(None, None)`` with fewer than two timestamps."""
    if timestamps_s is None or len(timestamps_s) < 2:
        return None, None
    dt = np.diff(np.asarray(timestamps_s, dtype=float))
    median = float(np.median(dt))
    if median <= 0:
        raise SchemaError(f"frame timestamps do not increase (median interval {median:g} s); "
                          "supply frame_rate_hz as a reader option", path=where)
    note = None
    if np.any(np.abs(dt - median) > TIMING_TOLERANCE * median):
        note = (f"frame_timing=non-uniform (intervals {dt.min() * 1e3:.4g}-"
                f"{dt.max() * 1e3:.4g} ms, median {median * 1e3:.4g} ms used)")
    return 1.0 / median, note


def is_placeholder_spacing(spacing_mm) -> bool:
    """Whether an ``ElementSpacing`` is the placeholder ``1 1 [1]`` (lateral and axial
    spacing both exactly 1 mm), which no RF recording has."""
    return spacing_mm is not None and tuple(spacing_mm[:2]) == (1.0, 1.0)


def lists_frames(path) -> tuple:
    """The data files a ``.mhd`` header names when it names several (``LIST`` or a
    pattern): a sequence header; ``()`` for any other file or header."""
    try:
        fields, _, _ = _read_text_header(Path(path))
        words = fields["ElementDataFile"].split()
        if words[0] == "LIST" or ("%" in words[0] and len(words) >= 3):
            return tuple(f.name for f in read_header(path).data_files)
    except (InputError, ValueError, TypeError, KeyError, IndexError, OSError):
        pass
    return ()


@dataclass(frozen=True)
class MetaImagePart:
    """A MetaImage file opened but not yet a scan (a sequence joins several)."""
    header: MetaHeader
    frames: MetaFrames
    found: dict          # metadata read from the header, SI units (None: absent)
    hints: dict
    notes: tuple


def open_part(path, opts: ReaderOptions = ReaderOptions()) -> MetaImagePart:
    """Open a MetaImage file's header and data files (sizes checked, nothing read but
    compressed data), with the metadata its header holds."""
    path = Path(path)
    hdr = read_header(path)
    if hdr.compressed:   # every data file is inflated into memory: their sum is held
        check_array_bytes(hdr.n_frames * hdr.frame_bytes,
                          f"the compressed data of {hdr.n_frames} frames ({hdr.n_lines} lines x "
                          f"{hdr.n_samples} samples of {hdr.fields['ElementType']} per frame"
                          + (f", in {len(hdr.data_files)} files" if len(hdr.data_files) > 1
                             else "") + ")", path=path)
    if hdr.data_files:
        per_file = hdr.n_frames // len(hdr.data_files)
        chunks, seen = [], {}
        for i, f in enumerate(hdr.data_files):    # one at a time: the first fault said at once
            _contained(hdr, f, i, seen)
            chunks.append(_chunk(hdr, f, per_file, i * per_file))
    else:
        chunks = [_chunk(hdr, path, hdr.n_frames, 0, offset=hdr.local_offset)]
    flip_lines, flip_samples, orient_note = orientation_flips(hdr.orientation)
    frames = MetaFrames(hdr, chunks, flip_lines=flip_lines, flip_samples=flip_samples)
    notes = [n for n in (orient_note,) if n]
    found = dict.fromkeys(METADATA_FIELDS)
    hints = {"sampling_frequency_hz": "no ElementSpacing in the header",
             "center_frequency_hz": "MetaImage headers do not hold it",
             "frame_rate_hz": "no Seq_FrameNNNN_Timestamp fields in the header"}
    if is_placeholder_spacing(hdr.spacing_mm):
        # 1 mm between samples would be RF sampled at 770 kHz: no scan is; it is the
        # value ITK writes when it knows none (a single frame sent over OpenIGTLink)
        shown = hdr.fields["ElementSpacing"]
        hints["sampling_frequency_hz"] = (f"ElementSpacing = {shown} in the header is a "
                                          "placeholder, not the sample spacing")
        if not {"sampling_frequency_hz", "line_pitch_m"} <= set(opts.values):
            notes.append(f"spacing=ElementSpacing = {shown} is a placeholder (not read: an "
                         "axial step of 1 mm would be sampling at 770 kHz); give "
                         "--sampling-frequency and --line-pitch-mm")
    elif hdr.spacing_mm is not None:
        c = opts.values.get("speed_of_sound_m_s", DEFAULTS["speed_of_sound_m_s"])
        found["line_pitch_m"] = hdr.spacing_mm[0] * MM
        found["sampling_frequency_hz"] = c / (2.0 * hdr.spacing_mm[1] * MM)  # fs = c / (2 dz)
    rate, timing_note = frame_timing(hdr.timestamps_s, where=path)
    found["frame_rate_hz"] = rate
    if timing_note:
        notes.append(timing_note)
    if hdr.frame_status:
        notes.append("frame_status=" + ", ".join(f"{n}:{s}" for n, s in hdr.frame_status))
    return MetaImagePart(hdr, frames, found, hints, tuple(notes))


def read_metaimage(path, opts: ReaderOptions = ReaderOptions()) -> RFScan:
    """Open a ``.mhd`` (with its data files) or ``.mha`` as an :class:`RFScan`.

    Uncompressed data are read frame block by frame block on demand; compressed data
    (``CompressedData = True``, zlib) are inflated into memory when the file is opened.
    The centre frequency is never in the header: supply it as an option or in a sidecar.
    """
    part = open_part(path, opts)
    meta, used = resolve_metadata(opts, part.found, where=path, hints=part.hints)
    return RFScan(rf=FrameSource(part.frames, where=path), source=str(path), format="metaimage",
                  defaults_used=used, notes=part.notes, **meta)
