"""HDF5 mechanics every HDF5-based format shares: opening a file, its format and version
check, the provenance attributes of a product, and the atomic, streaming block writer of
the products (contained access to the objects of an input: :mod:`vibroelasto.io.h5access`).

A leaf of ``io``: the format modules (native, UFF, MATLAB v7.3) and the stages' product
schemas (``tracking.product``, ``identification.product``) import it; it imports none of them.
"""
from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path

import h5py
import numpy as np

from vibroelasto._util.version import __version__
from vibroelasto._util.atomic import atomic_path
from vibroelasto.errors import CorruptFileError, SchemaError
from vibroelasto.io.guard import SWAPPED, check_regular_file, file_identity
from vibroelasto.io.h5access import number_attr, text_attr
from vibroelasto.io.h5write import new_hdf5


def provenance_attrs(source=None, **extra) -> dict:
    """Root attributes every product carries: who wrote it, when, from what."""
    attrs = {
        "created_by": f"vibroelasto {__version__}",
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "source": "" if source is None else str(source),
    }
    attrs.update({k: v for k, v in extra.items() if v is not None})
    return attrs


def open_hdf5(path, *, kind: str = "HDF5") -> h5py.File:
    """Open an HDF5 file read-only, turning h5py's OSError into a :class:`CorruptFileError`
    (a path that is not a regular file is refused before it is opened)."""
    path = Path(path)
    identity = file_identity(os.stat(check_regular_file(path)))
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        reason = str(exc).split("(", 1)[-1].rstrip(")") if "(" in str(exc) else str(exc)
        raise CorruptFileError(
            f"cannot be opened as {kind} ({reason}); the file is truncated, damaged or not "
            "an HDF5 file: copy it again from its source", path=path) from None
    # the file is held open and read through this descriptor: it must be the one checked
    if file_identity(os.fstat(f.id.get_vfd_handle())) != identity:
        f.close()
        raise CorruptFileError(f"the input {SWAPPED}", path=path)
    return f


def product_format(path) -> str | None:
    """The root attribute ``format`` of an HDF5 file (``"vibroelasto.results"``, ...),
    None where it has none."""
    with open_hdf5(path, kind="a vibroelasto product") as f:
        return text_attr(f, "format", path=path)


def check_product_format(f, name: str, version: int, path, *, fix: str = "") -> None:
    """Raise a :class:`SchemaError` unless ``f`` is a ``name`` file of format ``version``:
    root attributes ``format``, one UTF-8 string, and ``format_version``, one integer
    (an array, invalid UTF-8, text or NaN where the number belongs is refused)."""
    fmt = text_attr(f, "format", path=path)
    if fmt != name:
        raise SchemaError(f"root attribute format={fmt!r}, expected {name!r}", path=path)
    got = number_attr(f, "format_version", path=path, nonfinite=SchemaError)
    if got is None:
        raise SchemaError(f"root attribute 'format_version' is missing; a {name} file has "
                          f"format_version = {version}", path=path)
    if got != int(got):
        raise SchemaError(f"root attribute format_version={got!r} is not an integer",
                          path=path)
    got = int(got)
    if got != version:
        raise SchemaError(f"format_version={got} is not supported (this vibroelasto reads "
                          f"version {version}){'; ' + fix if fix else ''}", path=path)


class FrameBlockWriter:
    """Base of the streaming HDF5 product writers: a context manager that writes into a
    temporary file and moves it onto ``path`` only when the block ends without an error
    and every frame was marked written. Subclasses set ``path`` and ``shape`` (frames
    first) and implement ``_create(f)``, which lays out the new file. The file is written
    through :func:`~vibroelasto.io.h5write.new_hdf5`: a write that fails (a full disk)
    stops the writer at the next block it marks written, the temporary file is removed
    and the failure is an :class:`~vibroelasto.errors.OutputError`."""

    path: Path
    shape: tuple

    def __enter__(self):
        self._written = np.zeros(self.shape[0], dtype=bool)
        self._ctx = atomic_path(self.path)
        tmp = self._ctx.__enter__()
        self._h5 = new_hdf5(tmp)
        self.file = None
        try:
            self.file, self._guard = self._h5.__enter__()
            self._create(self.file)
            self._guard.check()
        except BaseException as exc:
            self._abort(exc)
            raise
        return self

    def _create(self, f) -> None:
        raise NotImplementedError

    def _mark_written(self, first: int, n: int) -> None:
        self._guard.check()   # a write that failed, or a Ctrl-C during one
        self._written[first:first + n] = True

    def set_attributes(self, attrs: dict) -> None:
        """Root attributes known only once the frames are written (summaries)."""
        for k, v in attrs.items():
            self.file.attrs[k] = v

    def _abort(self, exc) -> None:
        h5, self._h5, self.file = self._h5, None, None
        try:
            if h5 is not None:
                h5.__exit__(type(exc), exc, exc.__traceback__)
        finally:
            ctx, self._ctx = self._ctx, None
            if ctx is not None:
                ctx.__exit__(type(exc), exc, exc.__traceback__)

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None and not self._written.all():
            exc = ValueError(f"{int((~self._written).sum())} of {self.shape[0]} frames were "
                             f"never written to {self.path}; the file was not created")
            self._abort(exc)
            raise exc
        if exc_type is not None:
            self._abort(exc)
            return False
        h5, self._h5, self.file = self._h5, None, None
        try:
            h5.__exit__(None, None, None)   # closes the file; raises a failed write
        except BaseException as failed:
            ctx, self._ctx = self._ctx, None
            ctx.__exit__(type(failed), failed, failed.__traceback__)
            raise
        ctx, self._ctx = self._ctx, None
        ctx.__exit__(None, None, None)
        return False
