"""Format detection and the one entry point, :func:`read_rf`, for every RF input.

Each format has its own reader module returning an :class:`~vibroelasto.io.RFScan`;
this module only decides which one to call, from the file's content first (HDF5, MAT
and ZIP signatures) and its suffix second, and holds the checks every reader shares
(no link is followed out of the input's folder, inside or outside an HDF5 file; only
regular files are opened) and the boundary every reader call passes: whatever a reader
raises leaves it as one of the project's input errors (:mod:`vibroelasto.io.guard`).
"""
from __future__ import annotations

import importlib
import struct
from pathlib import Path

from vibroelasto.errors import CorruptFileError, InputError, UnsupportedFormatError
from vibroelasto.io.container import RFScan
from vibroelasto.io.guard import check_regular_file, open_regular, reader_errors
from vibroelasto.io.metaimage import SUFFIXES as METAIMAGE_SUFFIXES
from vibroelasto.io.metaimage import looks_like_metaimage
from vibroelasto.io.sequence import is_sequence, join as join_sequence
from vibroelasto.io.sequence import members as sequence_members
from vibroelasto.io.sidecar import check_inside_folder, resolve_options

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
MAT5_TEXT = b"MATLAB 5.0 MAT-file"
MAT73_TEXT = b"MATLAB 7.3 MAT-file"
ZIP_SIGNATURES = (b"PK\x03\x04", b"PK\x05\x06")
#: HDF5 looks for its superblock at 0, 512, 1024, ... (a user block comes first).
HDF5_USERBLOCK_OFFSETS = (0, 512, 1024)

FORMATS = ("native", "uff", "ultrasonix", "mat", "npz", "metaimage")
_READERS = {
    "native": ("vibroelasto.io.native", "read_native"),
    "uff": ("vibroelasto.io.uff", "read_uff"),
    "ultrasonix": ("vibroelasto.io.ultrasonix", "read_ultrasonix"),
    "mat": ("vibroelasto.io.matlab", "read_mat"),
    "npz": ("vibroelasto.io.npz", "read_npz"),
    "metaimage": ("vibroelasto.io.metaimage", "read_metaimage"),
}
_SUFFIXES = {".h5": "native", ".hdf5": "native", ".hdf": "native", ".uff": "uff",
             ".rf": "ultrasonix", ".mat": "mat", ".npz": "npz",
             ".mhd": "metaimage", ".mha": "metaimage"}
#: Every suffix a reader knows (the files a folder sequence is made of).
SUFFIXES = tuple(_SUFFIXES)


def _head(path: Path, n: int = 1024 + 8) -> bytes:
    try:
        with open_regular(path) as fh:
            return fh.read(n)
    except OSError as exc:
        raise InputError(f"cannot be read ({exc.strerror})", path=path) from None


def _hdf5_kind(path: Path) -> str:
    """``native``, ``uff`` or ``mat`` for an HDF5 file, from its root attributes."""
    from vibroelasto.io.h5access import text_attr
    from vibroelasto.io.hdf5 import open_hdf5

    with open_hdf5(path) as f:
        if text_attr(f, "format", path=path) == "vibroelasto.rf":
            return "native"
        from vibroelasto.io.uff import looks_like_uff

        if looks_like_uff(f, path):
            return "uff"
    suffix = path.suffix.lower()
    return "mat" if suffix == ".mat" else "uff" if suffix == ".uff" else "native"


def _looks_like_mat4(head: bytes) -> bool:
    """Whether ``head`` opens a MATLAB v4 matrix: five int32 (type MOPT with M the byte
    order 0 or 1, O 0, P the precision 0-5, T the matrix type 0-2; rows; columns; an
    imaginary flag 0 or 1; the name's length with its NUL) in either byte order."""
    if len(head) < 20:
        return False
    for order in "<>":
        mopt, rows, cols, imag, namelen = struct.unpack(order + "5i", head[:20])
        m, o, p, t = mopt // 1000, mopt // 100 % 10, mopt // 10 % 10, mopt % 10
        if (0 <= mopt and m in (0, 1) and o == 0 and p <= 5 and t <= 2 and rows >= 0
                and cols >= 0 and imag in (0, 1) and 1 < namelen <= 64):
            return True
    return False


def detect_format(path) -> str:
    """Name of the reader for ``path``: one of :data:`FORMATS`.

    Content decides first: an HDF5 file is ``native`` (root attribute ``format``),
    ``uff`` (a group with attribute ``class = "uff.beamformed_data"``) or ``mat`` (a
    MATLAB 7.3 header, or suffix ``.mat``); ``MATLAB 5.0`` text means ``mat``; a ZIP
    archive means ``npz``. Otherwise the suffix (``.rf`` for Ultrasonix) decides, and a
    known suffix whose content does not match raises :class:`CorruptFileError`.
    """
    path = Path(path)
    with reader_errors(path, "its format"):
        return _detect(path)


def _detect(path: Path) -> str:
    head = _head(path)
    suffix = path.suffix.lower()
    if head.startswith(MAT73_TEXT):
        return "mat"
    if any(head[o:o + 8] == HDF5_SIGNATURE for o in HDF5_USERBLOCK_OFFSETS):
        return _hdf5_kind(path)
    if head.startswith(MAT5_TEXT):
        return "mat"
    if head.startswith(ZIP_SIGNATURES):
        return "npz"
    if suffix == ".rf":
        return "ultrasonix"
    if suffix in METAIMAGE_SUFFIXES and looks_like_metaimage(head):
        return "metaimage"
    if suffix == ".mat" and _looks_like_mat4(head):
        raise UnsupportedFormatError("is a MATLAB v4 MAT-file (no header; -v4), which no "
                                     "reader here reads: save it with -v7 or -v7.3",
                                     path=path)
    if suffix in _SUFFIXES:
        what = {"native": "an HDF5 file", "uff": "an HDF5 (UFF) file",
                "mat": "a MAT-file (no 'MATLAB 5.0' or 'MATLAB 7.3' header)",
                "npz": "a .npz (ZIP) archive",
                "metaimage": "a MetaImage text header (Key = Value lines)"}[_SUFFIXES[suffix]]
        raise CorruptFileError(f"is named {suffix} but is not {what} (its first bytes are "
                               f"{head[:8]!r}); the file is damaged or misnamed",
                               path=path)
    raise UnsupportedFormatError(
        f"unsupported file type {suffix or '(no suffix)'!r}; supported: native HDF5 (.h5), "
        "USTB UFF (.uff/.h5), Ultrasonix (.rf), MATLAB (.mat v5/v7.3), NumPy (.npz), "
        "MetaImage (.mhd/.mha)",
        path=path)


def read_rf(path, *, format: str | None = None, **options) -> RFScan:
    """Open any supported RF file as an :class:`RFScan` (frames read on demand).

    Parameters
    ----------
    path : path-like, or a list of them
        The input file. It must not be a link leading out of its folder. A folder, a
        glob pattern (that is not a file's name) or a list of files is a frame sequence,
        read as one scan (docs/FORMATS.md, "Frame sequences").
    format : str, optional
        Skip detection and use this reader (one of :data:`FORMATS`).
    **options
        Reader options (docs/FORMATS.md, "Reader options"): metadata in SI units
        (``sampling_frequency_hz``, ``center_frequency_hz``, ``speed_of_sound_m_s``,
        ``frame_rate_hz``, ``line_pitch_m``, ``start_depth_m``) overriding or supplying
        the file's, ``sidecar`` (a TOML file of options), and per format
        ``rf_variable``, ``axis_order``, ``variables``, ``scale`` (``.mat``, ``.npz``),
        ``group``, ``channel``, ``wave``, ``upsample`` (UFF). An unknown option raises
        :class:`~vibroelasto.errors.ConfigError`.

    Returns
    -------
    RFScan
        The scan, its frames read on demand from the file, which stays open until
        ``scan.close()`` (or the end of a ``with`` block). A file that cannot be read is
        an :class:`~vibroelasto.errors.InputError` naming it and the problem.

    Examples
    --------
    >>> import vibroelasto as ve
    >>> from vibroelasto.testing import EXAMPLE_METADATA, example_rf, write_npz_fixture
    >>> path = write_npz_fixture(tmp / "scan.npz", example_rf(), EXAMPLE_METADATA)
    >>> scan = ve.read_rf(path)
    >>> scan
    <RFScan 4 frames x 8 lines x 256 samples | 0.0-4.9 mm deep, 2.4 mm wide | 100 frames/s, 5 MHz | npz: scan.npz>
    >>> scan[0].shape                      # frame 0: (n_lines, n_samples)
    (8, 256)
    >>> scan.close()
    """
    if is_sequence(path):
        return _with_geometry_notes(_read_sequence(path, format, options))
    path = Path(path)
    fmt, opts = _resolve(path, format, options)
    return _with_geometry_notes(_read_file(path, fmt, opts))


def _with_geometry_notes(scan: RFScan) -> RFScan:
    """The scan with a note for a geometry no probe has that a default made
    (:func:`~vibroelasto.io.container.geometry_notes`)."""
    from vibroelasto.io.container import geometry_notes

    notes = geometry_notes(scan)
    return scan.with_changes(notes=scan.notes + notes) if notes else scan


def _resolve(path: Path, format, options):
    check_inside_folder(path, what="input")
    check_regular_file(path)          # a FIFO would block the reader's open()
    fmt = detect_format(path) if format is None else format
    if fmt not in _READERS:
        raise UnsupportedFormatError(f"no reader for format {fmt!r}; known: "
                                     f"{', '.join(FORMATS)}", path=path)
    return fmt, resolve_options(fmt, path, options)


#: What each reader reads, for the messages of :func:`~vibroelasto.io.guard.reader_errors`.
_WHAT = {"native": "a native RF file", "uff": "a UFF file", "ultrasonix": "an Ultrasonix .rf",
         "mat": "a MAT-file", "npz": "a .npz archive", "metaimage": "a MetaImage file"}


def _read_file(path: Path, fmt: str, opts) -> RFScan:
    """One reader call: any exception it raises leaves as an
    :class:`~vibroelasto.errors.InputError` naming the file (:mod:`vibroelasto.io.guard`)."""
    module, func = _READERS[fmt]
    reader = getattr(importlib.import_module(module), func)
    with reader_errors(path, f"reading it as {_WHAT[fmt]}"):
        scan = reader(path) if fmt == "native" else reader(path, opts)
        if fmt == "native" and opts.values:
            scan = scan.with_changes(**opts.values)
    return scan


def _member(path: Path, fmt: str, opts) -> RFScan:
    """A file of a sequence read for its metadata and records, then closed: its frames are
    a :class:`~vibroelasto.io.sequence.MemberSource`, the file opened again (and checked to
    be the same file, :func:`~vibroelasto.io.guard.expect_file`) when they are read."""
    import os

    from vibroelasto.io.container import sequence_member
    from vibroelasto.io.guard import expect_file, file_identity
    from vibroelasto.io.sequence import MemberSource

    identity = file_identity(os.stat(path))
    with expect_file(path, identity):
        scan = _read_file(path, fmt, opts)
    shape, dtype = scan.rf.shape, scan.rf.dtype
    scan.close()

    def reopen() -> RFScan:
        with expect_file(path, identity), sequence_member():
            return _read_file(path, fmt, opts)

    return scan.with_changes(rf=MemberSource(reopen, shape=shape, dtype=dtype, where=path),
                             truth=None)


def _read_sequence(spec, format, options) -> RFScan:
    """A frame sequence (docs/FORMATS.md, "Frame sequences") as one scan: each file opened
    as it would be alone (MetaImage files as parts, so that one frame is enough)."""
    from vibroelasto.io.container import sequence_member
    from vibroelasto.io.metaimage import open_part

    with reader_errors(spec, "listing the files of the frame sequence"):
        files = sequence_members(spec, SUFFIXES)
    source = (str(spec) if not isinstance(spec, (list, tuple)) else
              f"{files[0]} (+{len(files) - 1} files)" if len(files) > 1 else str(files[0]))
    opened, first_opts = [], None
    try:
        for f in files:
            fmt, opts = _resolve(f, format, options)
            first_opts = first_opts or opts
            with sequence_member():
                if fmt == "metaimage":
                    with reader_errors(f, "reading it as a MetaImage file"):
                        opened.append((f, open_part(f, opts)))
                else:
                    opened.append((f, _member(f, fmt, opts)))
        with reader_errors(source, "joining the files of the sequence"):
            return join_sequence(source, opened, first_opts)
    except BaseException:
        for _, item in opened:
            if isinstance(item, RFScan):
                item.close()
        raise
