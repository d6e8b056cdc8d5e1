"""The native RF file (``rf.h5``), format version 1: reader and atomic, streaming writer.

Schema (see docs/FORMATS.md): dataset ``/rf`` ``(n_frames, n_lines, n_samples)`` int16 or
float32, chunked one frame per chunk with the Fletcher-32 checksum filter; root attributes
``format = "vibroelasto.rf"``, ``format_version = 1`` and the acquisition metadata; optional
``/probe_displacement_m``, ``/probe_acceleration_m_s2``, ``/probe_force_n``, ``/lateral_m`` and
``/truth`` group.
"""
from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from vibroelasto.errors import SchemaError
from vibroelasto.io.chunks import FrameChunks
from vibroelasto.io.container import (METADATA_FIELDS, PROBE_RECORD_FIELDS, TRUTH_RECORDS,
                                      FrameSource, RFScan, Truth)
from vibroelasto.io.h5access import (check_dataset, members, number_attr, open_dataset,
                                     open_group, read_array, read_vector, real_kind, text_attr)
from vibroelasto.io.hdf5 import (FrameBlockWriter, check_product_format, open_hdf5,
                                 provenance_attrs)

FORMAT_NAME = "vibroelasto.rf"
FORMAT_VERSION = 1
RF_DTYPES = (np.dtype("int16"), np.dtype("float32"))
TRUTH_ARRAYS = ("node_depth_m", "node_displacement_m", "probe_displacement_m", "mass_kg",
                "damping_n_s_per_m", "stiffness_n_per_m", "relative_modulus", "depth_m")
REQUIRED_ATTRS = METADATA_FIELDS[:-1]  # start_depth_m defaults to 0
#: Optional ``/truth`` datasets read into their own :class:`Truth` field.
TRUTH_OPTIONAL = TRUTH_RECORDS


def _attr(f, name, path):
    value = number_attr(f, name, path=path)
    if value is None:
        raise SchemaError(f"root attribute {name!r} is missing; a native RF file needs "
                          f"{', '.join(REQUIRED_ATTRS)}", path=path)
    return value


def read_native(path) -> RFScan:
    """Open a native ``rf.h5``; the frames stay in the file and are read on demand.

    Every object is opened through :mod:`vibroelasto.io.h5access` (links, storage and
    attributes checked before anything is read).
    """
    path = Path(path)
    f = open_hdf5(path, kind="a native RF file")
    try:
        if text_attr(f, "format", path=path) is None:
            raise SchemaError(f"is an HDF5 file without the root attribute format="
                              f"{FORMAT_NAME!r}, so not a native RF file (nor a UFF file with "
                              "a uff.beamformed_data group); a MATLAB v7.3 file must be "
                              "named .mat", path=path)
        check_product_format(f, FORMAT_NAME, FORMAT_VERSION, path,
                             fix="convert it with the version that wrote it")
        ds = open_dataset(f, "rf", path=path, required=True,
                          need="a native RF file holds its frames in /rf")
        if ds.dtype not in RF_DTYPES:
            raise SchemaError(f"/rf has dtype {ds.dtype}, expected int16 or float32", path=path)
        if ds.ndim != 3:
            raise SchemaError(f"/rf has shape {ds.shape}, expected 3 axes (n_frames, n_lines, "
                              "n_samples)", path=path)
        meta = {name: _attr(f, name, path) for name in REQUIRED_ATTRS}
        start = number_attr(f, "start_depth_m", path=path)
        meta["start_depth_m"] = 0.0 if start is None else start
        records = {name: read_vector(f, name, path=path, one_axis=True)
                   for name in PROBE_RECORD_FIELDS}
        lateral = read_vector(f, "lateral_m", path=path)
        truth = open_group(f, "truth", path=path,
                           need="/truth holds the ground-truth datasets of a simulated scan")
        truth = None if truth is None else _read_truth(truth, path)
        return RFScan(rf=FrameSource(FrameChunks(ds), close=f.close, where=path),
                      **records,
                      truth=truth, lateral_m=lateral, source=str(path), format="native",
                      **meta)
    except BaseException:
        f.close()
        raise


def _read_truth(g, path) -> Truth:
    found = members(g, path=path)
    missing = [n for n in TRUTH_ARRAYS if not isinstance(found.get(n), h5py.Dataset)]
    if missing:
        raise SchemaError(f"/truth lacks the datasets {', '.join(missing)}", path=path)
    for n, obj in found.items():
        if isinstance(obj, h5py.Dataset):
            check_dataset(obj, path=path)
    small = {n: read_array(found[n], path=path, real=False) for n in TRUTH_ARRAYS
             if n != "node_displacement_m"}
    optional = {n: np.asarray(read_array(found[n], path=path), dtype=float)
                for n in TRUTH_OPTIONAL if isinstance(found.get(n), h5py.Dataset)}
    extra = {n: read_array(obj, path=path, real=False) for n, obj in found.items()
             if n not in TRUTH_ARRAYS + TRUTH_OPTIONAL and isinstance(obj, h5py.Dataset)}
    node = found["node_displacement_m"]
    real_kind(node, path=path)
    return Truth(node_depth_m=small["node_depth_m"],
                 node_displacement_m=FrameSource(FrameChunks(node), where=path),
                 probe_displacement_m=small["probe_displacement_m"],
                 mass_kg=small["mass_kg"], damping_n_s_per_m=small["damping_n_s_per_m"],
                 stiffness_n_per_m=small["stiffness_n_per_m"],
                 relative_modulus=small["relative_modulus"],
                 relative_modulus_depth_m=small["depth_m"], extra=extra, **optional)


class NativeRFWriter(FrameBlockWriter):
    """Stream frames into a new native RF file, atomically.

    Use as a context manager; the file appears at ``path`` only when the block ends
    without an error and every frame was written.

    Examples
    --------
    >>> with NativeRFWriter("scan.h5", n_frames=100, n_lines=64, n_samples=2048,
    ...                     dtype="int16", metadata=meta) as w:   # doctest: +SKIP
    ...     for first, block in blocks:
    ...         w.write_frames(first, block)
    """

    def __init__(self, path, *, n_frames: int, n_lines: int, n_samples: int, dtype="float32",
                 metadata: dict, provenance: dict | None = None,
                 n_truth_nodes: int | None = None):
        self.path = Path(path)
        self.shape = (int(n_frames), int(n_lines), int(n_samples))
        self.dtype = np.dtype(dtype)
        if self.dtype not in RF_DTYPES:
            raise SchemaError(f"a native RF file holds int16 or float32, not {self.dtype}",
                              path=path)
        missing = [n for n in METADATA_FIELDS if n not in metadata]
        if missing:
            raise SchemaError(f"metadata lacks {', '.join(missing)}", path=path)
        self.metadata = {n: float(metadata[n]) for n in METADATA_FIELDS}
        self.provenance = provenance_attrs() if provenance is None else provenance
        self.n_truth_nodes = n_truth_nodes

    def _create(self, f) -> None:
        f.attrs["format"] = FORMAT_NAME
        f.attrs["format_version"] = FORMAT_VERSION
        for k, v in self.metadata.items():
            f.attrs[k] = v
        for k, v in self.provenance.items():
            f.attrs[k] = v
        self.rf = f.create_dataset("rf", shape=self.shape, dtype=self.dtype,
                                   chunks=(1,) + self.shape[1:], fletcher32=True)

    def write_frames(self, first: int, block) -> None:
        """Write frames ``first : first + len(block)``."""
        block = np.asarray(block)
        if block.shape[1:] != self.shape[1:] or first < 0 or first + len(block) > self.shape[0]:
            raise ValueError(f"block of shape {block.shape} at frame {first} does not fit "
                             f"the file's shape {self.shape}")
        if self.dtype.kind == "i":
            info = np.iinfo(self.dtype)
            if block.dtype.kind == "f":
                block = np.clip(np.rint(block), info.min, info.max)
        self.rf[first:first + len(block)] = block.astype(self.dtype, copy=False)
        self._mark_written(first, len(block))

    def write_array(self, name: str, data, *, chunk_frames: bool = False) -> None:
        """Write a whole dataset (``probe_displacement_m``, ``probe_acceleration_m_s2``,
        ``probe_force_n``, ``lateral_m``, ``truth/...``); returns it (for its attributes)."""
        data = np.asarray(data)
        chunks = ((1,) + data.shape[1:]) if chunk_frames and data.ndim > 1 else True
        return self.file.create_dataset(name, data=data, chunks=chunks if data.size else None,
                                        fletcher32=bool(data.size))

    def create_truth_displacement(self, n_nodes: int, dtype="float32") -> h5py.Dataset:
        """The ``/truth/node_displacement_m`` dataset, to fill block by block."""
        return self.file.create_dataset(
            "truth/node_displacement_m", shape=(self.shape[0], self.shape[1], int(n_nodes)),
            dtype=dtype, chunks=(1, self.shape[1], int(n_nodes)), fletcher32=True)


def write_native(path, scan: RFScan, *, dtype=None, chunk_frames: int = 32,
                 provenance: dict | None = None, progress=None) -> Path:
    """Write ``scan`` as a native RF file (``rf.h5``, docs/FORMATS.md), atomically,
    reading it block by block.

    Parameters
    ----------
    path : path-like
        The file to write; it appears only when every frame is written.
    scan : RFScan
        Any scan (:func:`~vibroelasto.io.read_rf`); its records and truth are written too.
    dtype : "int16", "float32" or None
        The samples' type; None: int16 for integer input that fits, else float32.
    chunk_frames : int
        Frames read and written at a time (memory grows with it, not with the scan).
    provenance : dict, optional
        Root attributes naming where the file came from (default: the scan's source).
    progress : callable, optional
        ``progress(n_frames_done)`` after each block (for a progress bar).

    Returns
    -------
    Path
        ``path``.

    Examples
    --------
    >>> from vibroelasto.io import read_native, write_native
    >>> from vibroelasto.testing import small_scan
    >>> path = write_native(tmp / "rf.h5", small_scan())
    >>> with read_native(path) as scan:
    ...     scan.shape, scan.rf.dtype
    ((8, 4, 1024), dtype('int16'))
    """
    if dtype is None:
        kind = scan.rf.dtype
        dtype = "int16" if kind.kind in "iu" and kind.itemsize <= 2 and kind != np.uint16 \
            else "float32"
    prov = provenance_attrs(scan.source or None) if provenance is None else provenance
    with NativeRFWriter(path, n_frames=scan.n_frames, n_lines=scan.n_lines,
                        n_samples=scan.n_samples, dtype=dtype, metadata=scan.metadata(),
                        provenance=prov) as w:
        for first, block in scan.iter_chunks(chunk_frames):
            w.write_frames(first, block)
            if progress is not None:
                progress(len(block))
        for name in PROBE_RECORD_FIELDS:
            if getattr(scan, name) is not None:
                w.write_array(name, getattr(scan, name))
        if scan.lateral_m is not None:
            w.write_array("lateral_m", scan.lateral_m)
        if scan.truth is not None:
            _write_truth(w, scan.truth, chunk_frames)
    return Path(path)


def _write_truth(w: NativeRFWriter, t: Truth, chunk_frames: int) -> None:
    for name, arr in (("node_depth_m", t.node_depth_m), ("probe_displacement_m",
                      t.probe_displacement_m), ("mass_kg", t.mass_kg),
                      ("damping_n_s_per_m", t.damping_n_s_per_m),
                      ("stiffness_n_per_m", t.stiffness_n_per_m),
                      ("relative_modulus", t.relative_modulus),
                      ("depth_m", t.relative_modulus_depth_m), *t.extra.items()):
        w.write_array(f"truth/{name}", arr)
    for name in TRUTH_OPTIONAL:
        if getattr(t, name) is not None:
            w.write_array(f"truth/{name}", getattr(t, name))
    src = t.node_displacement_m
    src = src if isinstance(src, FrameSource) else FrameSource(np.asarray(src))
    ds = w.create_truth_displacement(src.shape[2])
    for i in range(0, src.shape[0], chunk_frames):
        ds[i:i + chunk_frames] = src.read(i, min(i + chunk_frames, src.shape[0]))
