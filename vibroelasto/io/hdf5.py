"""HDF5 mechanics every HDF5-based format shares: opening a file, its format and version
check, the provenance attributes of a product, contained access to its objects, and the
atomic, streaming block writer of the products.

A leaf of ``io``: the format modules (native, UFF, MATLAB v7.3) and the stages' product
schemas (``tracking.product``, ``identification.product``) import it; it imports none of them.
"""
from __future__ import annotations

import datetime as _dt
from pathlib import Path

import h5py
import numpy as np

from vibroelasto._util.version import __version__
from vibroelasto._util.atomic import atomic_path
from vibroelasto.errors import CorruptFileError, InputError, SchemaError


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
    """Open an HDF5 file read-only, turning h5py's OSError into a :class:`CorruptFileError`."""
    path = Path(path)
    if not path.is_file():
        raise CorruptFileError("no such file", path=path)
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        reason = str(exc).split("(", 1)[-1].rstrip(")") if "(" in str(exc) else str(exc)
        raise CorruptFileError(
            f"cannot be opened as {kind} ({reason}); the file is truncated, damaged or not "
            "an HDF5 file: copy it again from its source", path=path) from None


def check_product_format(f, name: str, version: int, path, *, fix: str = "") -> None:
    """Raise a :class:`SchemaError` unless ``f`` is a ``name`` file of format ``version``."""
    fmt = f.attrs.get("format")
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    if fmt != name:
        raise SchemaError(f"root attribute format={fmt!r}, expected {name!r}", path=path)
    got = int(np.asarray(f.attrs.get("format_version", -1)).item())
    if got != version:
        raise SchemaError(f"format_version={got} is not supported (this vibroelasto reads "
                          f"version {version}){'; ' + fix if fix else ''}", path=path)


class FrameBlockWriter:
    """Base of the streaming HDF5 product writers: a context manager that writes into a
    temporary file and moves it onto ``path`` only when the block ends without an error
    and every frame was marked written. Subclasses set ``path`` and ``shape`` (frames
    first) and implement ``_create(f)``, which lays out the new file."""

    path: Path
    shape: tuple

    def __enter__(self):
        self._written = np.zeros(self.shape[0], dtype=bool)
        self._ctx = atomic_path(self.path)
        tmp = self._ctx.__enter__()
        self.file = None
        try:
            self.file = h5py.File(tmp, "w")
            self._create(self.file)
        except BaseException as exc:
            self._abort(exc)
            raise
        return self

    def _create(self, f) -> None:
        raise NotImplementedError

    def _mark_written(self, first: int, n: int) -> None:
        self._written[first:first + n] = True

    def set_attributes(self, attrs: dict) -> None:
        """Root attributes known only once the frames are written (summaries)."""
        for k, v in attrs.items():
            self.file.attrs[k] = v

    def _abort(self, exc) -> None:
        if self.file is not None:
            self.file.close()
            self.file = None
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
        self.file.close()
        self.file = None
        ctx, self._ctx = self._ctx, None
        ctx.__exit__(None, None, None)
        return False


def safe_item(group, name: str, *, path=None):
    """``group[name]`` without following an external link, external storage or a
    virtual dataset (which could read files outside the input's folder).

    Returns ``None`` when ``name`` does not exist.
    """
    node = group
    for part in [p for p in name.split("/") if p]:
        if not isinstance(node, h5py.Group):
            return None
        link = node.get(part, getlink=True)
        if link is None:
            return None
        if isinstance(link, h5py.ExternalLink):
            raise InputError(f"{node.name.rstrip('/')}/{part} is an external link to "
                             f"{link.filename}:{link.path}; readers do not follow links out "
                             "of the input file", path=path)
        node = node[part]
    if isinstance(node, h5py.Dataset) and (node.external or node.is_virtual):
        raise InputError(f"dataset {node.name} keeps its data in other files (external or "
                         "virtual storage); readers do not follow links out of the input "
                         "file: repack it with h5repack", path=path)
    return node
