"""The tracking product ``displacement.h5``, format version 1: streaming atomic writer
and reader.

Schema (see docs/FORMATS.md, "Displacement product"): ``/displacement_m``,
``/correlation`` and ``/outlier`` ``(n_frames, n_lines, n_windows)``, ``/depth_m``,
``/time_s``, ``/lateral_m``, optional ``/probe_displacement_m``, ``/probe_acceleration_m_s2``,
``/probe_force_n``, ``/replaced`` and ``/lateral_displacement_m``; root attributes
``format = "vibroelasto.displacement"``, ``format_version``, ``frame_rate_hz``, the
tracking parameters as ``tracking_<name>``, the provenance attributes and, for compensated
motion, ``motion_reference`` (+ ``motion_reference_node``).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from vibroelasto._util.validate import check_all_finite, check_range
from vibroelasto.errors import PhysicalRangeError, SchemaError
from vibroelasto.io.chunks import ChunkWriter
from vibroelasto.io.container import (FRAME_RATE_RANGE_HZ, PROBE_DISPLACEMENT_LIMIT_M,
                                      PROBE_RECORD_FIELDS)
from vibroelasto.io.h5access import open_dataset, read_vector, real_kind, resolve
from vibroelasto.io.hdf5 import (FrameBlockWriter, check_product_format, open_hdf5,
                                 provenance_attrs)
from vibroelasto.tracking.params import TrackingParams
from vibroelasto.tracking.result import TrackingQuality
from vibroelasto.tracking.result import MOTION_REFERENCES, Displacements

#: Largest |displacement| read from a product: the probe records' limit (tissue moves by
#: micrometres to millimetres; 5 cm is an arm's swing). Beyond, the file is damaged.
DISPLACEMENT_LIMIT_M = PROBE_DISPLACEMENT_LIMIT_M
FORMAT_NAME = "vibroelasto.displacement"
FORMAT_VERSION = 1
FIELDS = ("displacement_m", "correlation", "outlier")
#: Root attribute ``motion_reference`` (one of ``MOTION_REFERENCES``; absent: the probe, as
#: tracked); with ``"node"``, ``motion_reference_node`` is the reference window.
AXES = ("depth_m", "time_s", "lateral_m")
#: The RF file's external probe records, copied when it has them (``(n_frames,)`` each).
PROBE_RECORDS = PROBE_RECORD_FIELDS


class DisplacementWriter(FrameBlockWriter):
    """Write ``displacement.h5`` block by block of frames; the file appears at ``path``
    only when the ``with`` block ends without error and every frame was written."""

    def __init__(self, path, *, n_frames: int, depth_m, time_s, lateral_m,
                 frame_rate_hz: float, params, probe_displacement_m=None,
                 probe_acceleration_m_s2=None, probe_force_n=None,
                 provenance: dict | None = None, chunk_frames: int = 16):
        self.path = Path(path)
        self.depth_m = np.asarray(depth_m, float)
        self.time_s = np.asarray(time_s, float)
        self.lateral_m = np.asarray(lateral_m, float)
        self.shape = (int(n_frames), self.lateral_m.size, self.depth_m.size)
        if self.time_s.shape != (self.shape[0],):
            raise ValueError(f"time_s has shape {self.time_s.shape}, expected "
                             f"({self.shape[0]},)")
        self.frame_rate_hz = float(frame_rate_hz)
        self.params = params
        self.records = {}
        for name, rec in zip(PROBE_RECORDS, (probe_displacement_m, probe_acceleration_m_s2,
                                             probe_force_n)):
            if rec is not None:
                rec = self.records[name] = np.asarray(rec, float)
                if rec.shape != (self.shape[0],):
                    raise ValueError(f"{name} has shape {rec.shape}, expected "
                                     f"({self.shape[0]},)")
        # the provenance attributes every product carries, completed by the caller's
        self.provenance = {**provenance_attrs(), **(provenance or {})}
        self.chunk_frames = max(1, min(int(chunk_frames), self.shape[0]))

    def _create(self, f) -> None:
        f.attrs["format"] = FORMAT_NAME
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["frame_rate_hz"] = self.frame_rate_hz
        for k, v in self.provenance.items():
            f.attrs[k] = v
        if self.params is not None:
            for k, v in self.params.attrs().items():
                f.attrs[k] = v
        chunks = (self.chunk_frames,) + self.shape[1:]
        self._writers = {}
        self.ds = {name: f.create_dataset(name, shape=self.shape, dtype=dt, chunks=chunks,
                                          fletcher32=True)
                   for name, dt in (("displacement_m", "float32"),
                                    ("correlation", "float32"), ("outlier", "bool"))}
        self.ds["displacement_m"].attrs["units"] = "m"
        self.ds["displacement_m"].attrs["axes"] = "frame, line, window"
        for name in AXES:
            f.create_dataset(name, data=getattr(self, name), fletcher32=True,
                             chunks=True).attrs["units"] = name.rsplit("_", 1)[1]
        for name, rec in self.records.items():
            f.create_dataset(name, data=rec, fletcher32=True, chunks=True)

    def write_block(self, first: int, displacement_m, correlation, outlier,
                    replaced=None, lateral_displacement_m=None) -> None:
        """Write frames ``first : first + len(displacement_m)`` (``lateral_displacement_m``
        optional, in every block or none)."""
        n = len(displacement_m)
        if first < 0 or first + n > self.shape[0]:
            raise ValueError(f"block of {n} frames at frame {first} does not fit "
                             f"{self.shape[0]} frames")
        self._write("displacement_m", first, np.asarray(displacement_m, np.float32))
        self._write("correlation", first, np.asarray(correlation, np.float32))
        self._write("outlier", first, np.asarray(outlier, bool))
        if replaced is not None:
            if "replaced" not in self.ds:
                self.ds["replaced"] = self.file.create_dataset(
                    "replaced", shape=self.shape, dtype="bool",
                    chunks=self.ds["outlier"].chunks, fletcher32=True)
            self._write("replaced", first, np.asarray(replaced, bool))
        if lateral_displacement_m is not None:
            if "lateral_displacement_m" not in self.ds:
                ds = self.ds["lateral_displacement_m"] = self.file.create_dataset(
                    "lateral_displacement_m", shape=self.shape, dtype="float32",
                    chunks=self.ds["displacement_m"].chunks, fletcher32=True)
                ds.attrs["units"] = "m"
                ds.attrs["axes"] = "frame, line, window"
            self._write("lateral_displacement_m", first,
                        np.asarray(lateral_displacement_m, np.float32))
        self._mark_written(first, n)

    def write_series(self, name: str, values) -> None:
        """A per-frame series known once the frames are tracked (``lateral_shift_m``)."""
        v = np.asarray(values, dtype=np.float64)
        if v.shape != (self.shape[0],):
            raise ValueError(f"{name} has shape {v.shape}, expected ({self.shape[0]},)")
        self.file.create_dataset(name, data=v, fletcher32=True, chunks=True)

    def _write(self, name: str, first: int, block: np.ndarray) -> None:
        # a block of whole chunks goes in as the chunks' bytes with our checksums
        # (io/chunks.py); any other block through h5py's slicing
        writer = self._writers.get(name)
        if writer is None:
            writer = self._writers[name] = ChunkWriter(self.ds[name])
        if not writer.write(first, block):
            self.ds[name][first:first + len(block)] = block


def write_displacement(path, disp, *, provenance: dict | None = None) -> Path:
    """Write a :class:`~vibroelasto.tracking.Displacements` as ``displacement.h5``."""
    prov = {**provenance_attrs(disp.source or None), **(provenance or {})}
    if disp.motion_reference != "probe":
        prov.update(motion_reference=disp.motion_reference,
                    motion_reference_node=int(disp.motion_reference_node))
    with DisplacementWriter(path, n_frames=disp.n_frames, depth_m=disp.depth_m,
                            time_s=disp.time_s, lateral_m=disp.lateral_m,
                            frame_rate_hz=disp.frame_rate_hz, params=disp.params,
                            probe_displacement_m=disp.probe_displacement_m,
                            probe_acceleration_m_s2=disp.probe_acceleration_m_s2,
                            probe_force_n=disp.probe_force_n, provenance=prov) as w:
        step = w.chunk_frames
        for i in range(0, disp.n_frames, step):
            sl = slice(i, i + step)
            w.write_block(i, disp.displacement_m[sl], disp.correlation[sl], disp.outlier[sl],
                          None if disp.replaced is None else disp.replaced[sl],
                          None if disp.lateral_displacement_m is None
                          else disp.lateral_displacement_m[sl])
        if disp.lateral_shift_m is not None:
            w.write_series("lateral_shift_m", disp.lateral_shift_m)
        if disp.quality is not None:
            w.set_attributes({f"quality_{k}": v for k, v in disp.quality.as_dict().items()})
    return Path(path)


def _params_from_attrs(attrs):
    kw = {}
    for fld in dataclasses.fields(TrackingParams):
        key = f"tracking_{fld.name}"
        if key in attrs:
            v = attrs[key]
            v = v.decode() if isinstance(v, bytes) else v
            v = v.item() if isinstance(v, np.generic) else v
            kw[fld.name] = v
    return TrackingParams(**kw)


class DisplacementFile:
    """An open ``displacement.h5``, checked, read block by block of frames.

    Use as a context manager: ``with DisplacementFile(path) as src:``; then ``src.depth_m``,
    ``time_s``, ``lateral_m``, ``frame_rate_hz``, ``params``, ``probe_displacement_m``,
    ``probe_acceleration_m_s2``, ``probe_force_n`` (None when absent), ``source``, ``n_frames``,
    ``has_replaced``, ``has_lateral`` describe the product (:meth:`lateral` reads
    ``/lateral_displacement_m``) and :meth:`iter_blocks` yields its frames.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.file = f = open_hdf5(self.path, kind="a displacement product")
        try:
            self._check(f)
        except BaseException:
            f.close()
            raise

    def _check(self, f) -> None:
        # every object through the containment layer (io.h5access), as an RF file's: links
        # resolved and kept inside the file, storage checked before it is read
        path = self.path
        check_product_format(f, FORMAT_NAME, FORMAT_VERSION, path)
        missing = [n for n in FIELDS + AXES if resolve(f, n, path=path) is None]
        if missing or "frame_rate_hz" not in f.attrs:
            raise SchemaError(f"lacks {', '.join(missing or ['attribute frame_rate_hz'])}",
                              path=path)
        for n in AXES:
            setattr(self, n, read_vector(f, n, path=path))
        try:
            self.params = _params_from_attrs(f.attrs)
        except (TypeError, ValueError) as exc:
            raise SchemaError(f"tracking parameter attributes are invalid: {exc}",
                              path=path) from None
        for name in PROBE_RECORDS:
            setattr(self, name, read_vector(f, name, path=path))
        self._ds = {n: open_dataset(f, n, path=path)
                    for n in FIELDS + ("replaced", "lateral_displacement_m")}
        self.has_replaced = self._ds["replaced"] is not None
        self.has_lateral = self._ds["lateral_displacement_m"] is not None
        for n in ("displacement_m", "correlation") + (
                ("lateral_displacement_m",) if self.has_lateral else ()):
            real_kind(self._ds[n], path=path)
        self.lateral_shift_m = read_vector(f, "lateral_shift_m", path=path)
        ref = f.attrs.get("motion_reference", "probe")
        self.motion_reference = ref.decode() if isinstance(ref, bytes) else str(ref)
        if self.motion_reference not in MOTION_REFERENCES:
            raise SchemaError(f"attribute motion_reference={self.motion_reference!r} is not "
                              f"one of {', '.join(MOTION_REFERENCES)}", path=path)
        self.motion_reference_node = int(f.attrs.get("motion_reference_node", 0))
        figures = {k[8:]: (v.item() if isinstance(v, np.generic) else v)
                   for k, v in f.attrs.items() if k.startswith("quality_")}
        self.quality = TrackingQuality.from_dict(figures) if figures else None
        source = f.attrs.get("source", "")
        self.source = source.decode() if isinstance(source, bytes) else str(source)
        self.frame_rate_hz = check_range("frame_rate_hz", f.attrs["frame_rate_hz"],
                                         *FRAME_RATE_RANGE_HZ, where=path, unit="Hz",
                                         error=PhysicalRangeError)
        #: False where the RF did not state its frame rate (time then counts frames)
        self.frame_rate_stated = bool(f.attrs.get("frame_rate_stated", True))
        shape = (self.time_s.size, self.lateral_m.size, self.depth_m.size)
        for n in FIELDS + (("replaced",) if self.has_replaced else ()) + (
                ("lateral_displacement_m",) if self.has_lateral else ()):
            if self._ds[n].shape != shape:
                raise SchemaError(f"/{n} has shape {self._ds[n].shape}, expected {shape} "
                                  "(frames of /time_s, lines of /lateral_m, windows of "
                                  "/depth_m)", path=path)
        for n in PROBE_RECORDS:
            rec = getattr(self, n)
            if rec is not None and rec.shape != shape[:1]:
                raise SchemaError(f"/{n} has shape {rec.shape}, expected {shape[:1]} (the "
                                  "frames of /time_s)", path=path)
        self.n_frames = shape[0]

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.file.close()
        return False

    def frames(self, start: int, stop: int):
        """``(displacement_m, correlation, outlier, replaced or None)`` of frames
        ``start:stop``."""
        ds = self._ds
        sl = slice(start, stop)
        disp = ds["displacement_m"][sl].astype(np.float32, copy=False)
        check_all_finite("displacement_m", disp, where=self.path, offset=start)
        big = np.abs(disp) > DISPLACEMENT_LIMIT_M
        if big.any():
            at = tuple(int(i) for i in np.argwhere(big)[0])
            raise PhysicalRangeError(
                f"displacement_m holds {int(big.sum())} value(s) beyond +-"
                f"{DISPLACEMENT_LIMIT_M:g} m in frames {start}:{stop}, the first at "
                f"{(at[0] + start,) + at[1:]} ({float(disp[at]):.4g} m): tissue moves by "
                "micrometres to millimetres; the file is damaged or in other units",
                path=self.path)
        return (disp, ds["correlation"][sl].astype(np.float32, copy=False),
                ds["outlier"][sl].astype(bool, copy=False),
                ds["replaced"][sl].astype(bool) if self.has_replaced else None)

    def lateral(self, start: int, stop: int):
        """``/lateral_displacement_m`` of frames ``start:stop`` (metres), or None where the
        product has none; checked as ``displacement_m`` is."""
        if not self.has_lateral:
            return None
        lat = self._ds["lateral_displacement_m"][start:stop].astype(np.float32, copy=False)
        check_all_finite("lateral_displacement_m", lat, where=self.path, offset=start)
        big = np.abs(lat) > DISPLACEMENT_LIMIT_M
        if big.any():
            raise PhysicalRangeError(
                f"lateral_displacement_m holds {int(big.sum())} value(s) beyond +-"
                f"{DISPLACEMENT_LIMIT_M:g} m in frames {start}:{stop}: the file is damaged "
                "or in other units", path=self.path)
        return lat

    def iter_blocks(self, n_frames: int):
        """Yield ``(first, displacement_m, correlation, outlier, replaced or None)`` per
        block of ``n_frames`` frames."""
        for first in range(0, self.n_frames, n_frames):
            yield (first,) + self.frames(first, min(first + n_frames, self.n_frames))

    def read(self) -> Displacements:
        """The whole product as a :class:`~vibroelasto.tracking.Displacements`."""
        disp, corr, out, rep = self.frames(0, self.n_frames)
        try:
            return Displacements(
                displacement_m=disp, correlation=corr, outlier=out, depth_m=self.depth_m,
                time_s=self.time_s, lateral_m=self.lateral_m,
                frame_rate_hz=self.frame_rate_hz, params=self.params,
                probe_displacement_m=self.probe_displacement_m,
                probe_acceleration_m_s2=self.probe_acceleration_m_s2,
                probe_force_n=self.probe_force_n, replaced=rep,
                source=self.source, motion_reference=self.motion_reference,
                motion_reference_node=self.motion_reference_node, quality=self.quality,
                lateral_shift_m=self.lateral_shift_m,
                lateral_displacement_m=self.lateral(0, self.n_frames))
        except ValueError as exc:
            raise SchemaError(str(exc), path=self.path) from None

    def writer(self, path, *, probe_displacement_m=None, probe_acceleration_m_s2=None,
               probe_force_n=None, provenance: dict | None = None):
        """A :class:`DisplacementWriter` for a product on the same grid (frames, lines,
        windows, tracking parameters), with other probe records (none unless given)."""
        return DisplacementWriter(path, n_frames=self.n_frames, depth_m=self.depth_m,
                                  time_s=self.time_s, lateral_m=self.lateral_m,
                                  frame_rate_hz=self.frame_rate_hz, params=self.params,
                                  probe_displacement_m=probe_displacement_m,
                                  probe_acceleration_m_s2=probe_acceleration_m_s2,
                                  probe_force_n=probe_force_n,
                                  provenance={**provenance_attrs(self.source or None),
                                              **(provenance or {})})


def read_displacement(path) -> Displacements:
    """Read ``displacement.h5`` into a :class:`~vibroelasto.tracking.Displacements`."""
    with DisplacementFile(path) as src:
        return src.read()


def require_frame_rate(src, path) -> None:
    """Refuse a displacement product tracked without a stated frame rate (an input
    error): compensation and identification need the motion's time scale."""
    if not getattr(src, "frame_rate_stated", True):
        raise SchemaError("was tracked from a file that does not state its frame rate (its "
                          "time counts frames), so its motion has no time scale for "
                          "compensation or identification; track it again with --frame-rate "
                          "HZ (or --option frame_rate_hz=HZ)", path=path)

