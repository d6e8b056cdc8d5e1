"""Format detection and the one entry point, :func:`read_rf`, for every RF input.

Each format has its own reader module returning an :class:`~vibroelasto.io.RFScan`;
this module only decides which one to call, from the file's content first (HDF5, MAT
and ZIP signatures) and its suffix second.
"""
from __future__ import annotations

from pathlib import Path

from vibroelasto.errors import CorruptFileError, UnsupportedFormatError
from vibroelasto.io.container import RFScan

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _head(path: Path, n: int = 1024 + 8) -> bytes:
    with open(path, "rb") as fh:
        return fh.read(n)


def detect_format(path) -> str:
    """Name of the reader for ``path``: ``native`` (more formats join as readers land)."""
    path = Path(path)
    if not path.is_file():
        raise CorruptFileError("no such file", path=path)
    head = _head(path)
    if head.startswith(HDF5_SIGNATURE) or path.suffix.lower() in (".h5", ".hdf5"):
        return "native"
    raise UnsupportedFormatError(
        f"unsupported file type {path.suffix or '(no suffix)'!r}; supported: native HDF5 (.h5)",
        path=path)


def read_rf(path, **options) -> RFScan:
    """Open any supported RF file as an :class:`RFScan` (frames read on demand)."""
    fmt = detect_format(path)
    if fmt == "native":
        from vibroelasto.io.native import read_native

        if options:
            raise TypeError(f"a native RF file takes no reader options, got {sorted(options)}")
        return read_native(path)
    raise UnsupportedFormatError(f"no reader for format {fmt!r}", path=path)
