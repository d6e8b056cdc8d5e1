"""Frame sequences: several RF files read as one scan, in natural (numeric-aware) order.

A sequence is a folder (its files with a known RF suffix, not recursively, hidden files
left out), a glob pattern (``**`` for any depth of folders; its wildcards never enter a
symbolic link to a folder, so a loop of links cannot make it endless), or a list of files; each file is of any supported format and
holds one or more frames (MetaImage files may hold one; the other formats at least two,
as alone), but MetaImage files with no other format. The files must agree on the lines and samples per frame and on every metadata
value they hold; the first disagreement is one :class:`~vibroelasto.errors.SchemaError`
naming the file and the frame. :func:`~vibroelasto.io.readers.read_rf` opens each file
and calls :func:`join` here.
"""
from __future__ import annotations

import fnmatch
import glob
import math
import os
import re
from pathlib import Path

import numpy as np

from vibroelasto.errors import InputError, SchemaError
from vibroelasto.io.container import FrameSource, METADATA_FIELDS, PROBE_RECORD_FIELDS, RFScan
from vibroelasto.io.metaimage import MetaImagePart, frame_timing
from vibroelasto.io.sidecar import resolve_metadata

#: Two metadata values of the files of a sequence agree within this relative tolerance.
METADATA_RTOL = 1e-6


def natural_key(path) -> tuple:
    """Sort key of a file name with its digit runs compared as numbers (``f2`` < ``f10``)."""
    parts = re.split(r"(\d+)", Path(path).name)
    return tuple((0, int(p), "") if p.isdigit() else (1, 0, p.lower()) for p in parts) \
        + (str(path),)


def is_sequence(spec) -> bool:
    """Whether ``spec`` names a sequence: a list of files, a folder, or a glob pattern that
    is not itself the name of a file."""
    if isinstance(spec, (list, tuple)):
        return True
    p = Path(spec)
    return p.is_dir() or (not p.exists() and glob.has_magic(str(spec)))


def expand_pattern(pattern, *, folders: bool = False) -> list[Path]:
    """The files (with ``folders``, also the folders) a glob pattern names, unsorted.

    As :func:`glob.glob` (``*``, ``?``, ``[...]``; hidden names only for a part that starts
    with a dot), and ``**`` as a whole part matches any number of folders, none included.
    The wildcards never enter a symbolic link to a folder (links to files are matched, and
    links in the pattern's literal leading folders are followed), so a loop of links
    cannot make the walk endless.
    """
    parts = Path(pattern).parts
    n_fixed = next((i for i, p in enumerate(parts) if glob.has_magic(p)), len(parts))
    base = Path(*parts[:n_fixed]) if n_fixed else Path(".")
    rest = parts[n_fixed:]
    if not rest:
        return [base] if base.is_file() else []
    found: list[Path] = []

    def entries(folder: Path):
        try:
            with os.scandir(folder) as it:
                return sorted(it, key=lambda e: e.name)
        except OSError:
            return []

    def matches(name: str, part: str) -> bool:
        return (not name.startswith(".") or part.startswith(".")) and \
            fnmatch.fnmatch(name, part)

    def walk(folder: Path, k: int, prefix: Path) -> None:
        part, last = rest[k], k == len(rest) - 1
        if part == "**":
            if last:                                   # "dir/**": every file below
                for e in entries(folder):
                    if e.name.startswith("."):
                        continue
                    if e.is_dir(follow_symlinks=False):
                        walk(Path(e.path), k, prefix / e.name)
                    elif e.is_file():
                        found.append(prefix / e.name)
                return
            walk(folder, k + 1, prefix)                # ** as no folder at all
            for e in entries(folder):
                if not e.name.startswith(".") and e.is_dir(follow_symlinks=False):
                    walk(Path(e.path), k, prefix / e.name)
            return
        if not glob.has_magic(part):
            target = folder / part
            if last:
                if target.is_file() or (folders and target.is_dir()):
                    found.append(prefix / part)
            elif target.is_dir() and not target.is_symlink():
                walk(target, k + 1, prefix / part)
            return
        for e in entries(folder):
            if not matches(e.name, part):
                continue
            if last:
                if e.is_file() or (folders and e.is_dir()):
                    found.append(prefix / e.name)
            elif e.is_dir(follow_symlinks=False):
                walk(Path(e.path), k + 1, prefix / e.name)

    walk(base, 0, base if n_fixed else Path())
    return found


def _distinct(files: list[Path], where) -> list[Path]:
    """Refuse a sequence that holds one file twice (reached through a link)."""
    seen: dict[str, Path] = {}
    for f in files:
        real = os.path.realpath(f)
        if real in seen:
            raise InputError(f"{seen[real]} and {f} are the same file {real} (through a "
                             "symbolic link); a frame sequence holds each file once: remove "
                             "the link or narrow the pattern", path=where)
        seen[real] = f
    return files


def members(spec, suffixes) -> list[Path]:
    """The files of a sequence in natural order (a list keeps its order)."""
    if isinstance(spec, (list, tuple)):
        files = [Path(p) for p in spec]
    elif Path(spec).is_dir():
        folder = Path(spec)
        named = [f for f in folder.iterdir()
                 if f.suffix.lower() in suffixes and not f.name.startswith(".")]
        # an entry named like a frame that is no regular file (a FIFO, a socket, a device)
        # is refused, never skipped: skipped, the scan would lose that frame silently
        from vibroelasto.io.guard import not_regular

        for f in sorted(named, key=natural_key):
            kind = not_regular(f)
            if kind is not None and kind != "a folder":
                raise InputError(f"{f.name} is named like a frame of this sequence but is "
                                 f"{kind}, not a regular file: move it out of the folder, or "
                                 "pass the frames as a quoted glob or a list", path=folder)
        files = sorted((f for f in named if f.is_file()), key=natural_key)
        if not files:
            raise InputError(f"the folder holds no RF file (suffixes {', '.join(suffixes)})",
                             path=folder)
        _one_or_the_other(folder, files)
        files = _distinct(files, folder)
    else:
        files = sorted(expand_pattern(spec), key=natural_key)
        if not files:
            raise InputError("the pattern matches no file", path=spec)
        files = _distinct(files, spec)
    if not files:
        raise InputError("an empty list of files is not a sequence")
    return files


def _one_or_the_other(folder: Path, files: list[Path]) -> None:
    """Refuse a folder holding a MetaImage sequence header (one that lists its frame files)
    beside the frames' own headers: read together they would be every frame twice."""
    from vibroelasto.io.metaimage import lists_frames

    headers = [f for f in files if f.suffix.lower() == ".mhd"]
    for h in headers:
        listed = lists_frames(h)
        if not listed:
            continue
        others = [f for f in files if f != h]
        if others:
            raise InputError(
                f"the folder holds both {h.name} (a header listing {len(listed)} frame "
                f"files) and {len(others)} other RF file(s) ({others[0].name} ...), which "
                f"would be read twice: pass one or the other, {h} alone or the frames as a "
                f"quoted glob ('{folder / (others[0].stem.rstrip('0123456789') + '*')}"
                f"{others[0].suffix}')", path=folder)


class MemberSource(FrameSource):
    """The frames of one file of a sequence, its file open only while they are read.

    ``opener()`` opens the file again as an :class:`RFScan` (checked to be the file first
    opened); :meth:`release` closes it. A sequence of thousands of files thus holds one
    open at a time, not all of them (open-file limits, and the memory each open file
    costs)."""

    def __init__(self, opener, *, shape, dtype, where):
        super().__init__(np.empty((0,) + tuple(shape[1:])), shape=shape, dtype=dtype,
                         where=where)
        self._opener, self._scan = opener, None

    def read(self, start: int, stop: int) -> np.ndarray:
        if self._scan is None:
            scan = self._opener()
            if tuple(scan.rf.shape) != self.shape:
                scan.close()
                raise SchemaError(f"has {' x '.join(map(str, scan.rf.shape))} frames x lines "
                                  f"x samples now, {' x '.join(map(str, self.shape))} when "
                                  "the sequence was opened: the file changed while it was "
                                  "read", path=self._where)
            self._scan = scan
        return self._scan.rf.read(start, stop)

    def release(self) -> None:
        if self._scan is not None:
            scan, self._scan = self._scan, None
            scan.close()

    def close(self) -> None:
        self.release()


class _Joined:
    """Frames of several :class:`FrameSource` objects one after another (of the members
    whose file is opened on demand, one held open at a time)."""

    def __init__(self, sources):
        self.sources = list(sources)
        first = self.sources[0].shape
        self.shape = (sum(s.shape[0] for s in self.sources),) + tuple(first[1:])
        self.dtype = np.result_type(*(s.dtype for s in self.sources))
        self._held = None

    def __getitem__(self, index):
        start, stop, _ = index.indices(self.shape[0])
        out, first = [], 0
        for s in self.sources:
            lo, hi = max(start, first), min(stop, first + s.shape[0])
            if lo < hi:
                if self._held is not None and self._held is not s:
                    self._held.release()
                    self._held = None
                out.append(s.read(lo - first, hi - first).astype(self.dtype, copy=False))
                if isinstance(s, MemberSource):
                    self._held = s
            first += s.shape[0]
        return np.concatenate(out) if out else np.empty((0,) + self.shape[1:], self.dtype)

    def close(self):
        for s in self.sources:
            s.close()


def _agree(a, b) -> bool:
    if a is None or b is None:
        return a is b
    return math.isclose(a, b, rel_tol=METADATA_RTOL, abs_tol=0.0)


def _one_kind_of_geometry(opened) -> None:
    """Refuse MetaImage files mixed with files of another format: a MetaImage header holds
    the sample spacing in mm (a sampling frequency only through an assumed speed of
    sound) and no centre frequency, the others hold frequencies, so their metadata cannot
    be held to agree."""
    meta = [p for p, item in opened if isinstance(item, MetaImagePart)]
    other = [(p, item) for p, item in opened if not isinstance(item, MetaImagePart)]
    if meta and other:
        path, item = other[0]
        raise SchemaError(
            f"a MetaImage file among {item.format} files ({path} ...): a MetaImage header "
            "holds the sample spacing in mm, not the sampling and centre frequencies the "
            f"{item.format} files hold, so the sequence's metadata cannot be checked to agree; "
            "read the MetaImage files as a sequence of their own, or convert them first "
            "(vibroelasto convert)", path=meta[0])


def join(source: str, opened, opts) -> RFScan:
    """One scan from the opened files of a sequence.

    ``opened`` is a list of ``(path, item)`` in order, each ``item`` an
    :class:`~vibroelasto.io.metaimage.MetaImagePart` or an :class:`RFScan`; ``opts`` the
    reader options of the first file (they resolve the sequence's metadata).
    """
    _one_kind_of_geometry(opened)
    parts = []
    for path, item in opened:
        if isinstance(item, MetaImagePart):
            parts.append(dict(path=path, rf=FrameSource(item.frames, where=path),
                              found=item.found, hints=item.hints, notes=item.notes,
                              stamps=item.header.timestamps_s, used=(), records={}))
        else:
            parts.append(dict(path=path, rf=item.rf, found=item.metadata(), hints={},
                              notes=item.notes, stamps=None, used=item.defaults_used,
                              records={n: getattr(item, n) for n in PROBE_RECORD_FIELDS}))
    p0, frame = parts[0], 0
    for p in parts:
        if p["rf"].shape[1:] != p0["rf"].shape[1:]:
            raise SchemaError(
                f"frame {frame} (the file's first) has {p['rf'].shape[1]} lines x "
                f"{p['rf'].shape[2]} samples, but the sequence's first file {p0['path']} has "
                f"{p0['rf'].shape[1]} x {p0['rf'].shape[2]}: the files of a sequence must "
                "have frames of one shape", path=p["path"])
        for name in METADATA_FIELDS:
            if name in opts.values or (name == "frame_rate_hz" and p["stamps"] is not None):
                continue   # an option overrides every file; timestamps are joined below
            if not _agree(p["found"][name], p0["found"][name]):
                raise SchemaError(
                    f"frame {frame} (the file's first): {name}={p['found'][name]} differs from "
                    f"{name}={p0['found'][name]} of the sequence's first file {p0['path']}: "
                    "the files of a sequence must agree on their metadata", path=p["path"])
        frame += p["rf"].shape[0]
    found = dict(p0["found"])
    joined_timing = all(p["stamps"] is not None for p in parts)
    # the files' own frame-status notes count frames within each file, and their timing
    # notes are redone on the joined timestamps: both are made again for the sequence
    notes = [n for p in parts for n in p["notes"] if not n.startswith("frame_status=")
             and not (joined_timing and n.startswith("frame_timing="))]
    status, first = [], 0
    for (_, item), p in zip(opened, parts):
        if isinstance(item, MetaImagePart):
            status += [(first + k, v) for k, v in item.header.frame_status]
        first += p["rf"].shape[0]
    if status:
        notes.append("frame_status=" + ", ".join(f"{k}:{v}" for k, v in status))
    if joined_timing:
        rate, timing = frame_timing(np.concatenate([p["stamps"] for p in parts]), where=source)
        found["frame_rate_hz"] = rate
        notes.append(timing)
    meta, used = resolve_metadata(opts, found, where=source, hints=p0["hints"])
    records = {}
    for name in PROBE_RECORD_FIELDS:
        recs = [p["records"].get(name) for p in parts]
        if all(r is not None for r in recs):
            records[name] = np.concatenate(recs)
        elif any(r is not None for r in recs):
            notes.append(f"{name}=dropped (not every file of the sequence has one)")
    counts = [p["rf"].shape[0] for p in parts]
    each = (f"{counts[0]} frames" if len(counts) == 1 else
            f"{counts[0]} frame{'s' if counts[0] > 1 else ''} each" if len(set(counts)) == 1
            else "+".join(map(str, counts)) + " frames")
    notes.append(f"sequence={len(parts)} file{'s' if len(parts) > 1 else ''}, {each}")
    joined = _Joined([p["rf"] for p in parts])
    fmts = {"metaimage" if isinstance(item, MetaImagePart) else item.format
            for _, item in opened}
    fmt = fmts.pop() if len(fmts) == 1 else "mixed"
    return RFScan(rf=FrameSource(joined, close=joined.close, where=source), source=source,
                  format=fmt, defaults_used=tuple(dict.fromkeys(used + tuple(
                      u for p in parts for u in p["used"]))),
                  notes=tuple(dict.fromkeys(n for n in notes if n)),
                  sequence=tuple((str(p["path"]), c) for p, c in zip(parts, counts)),
                  **records, **meta)
