"""Content hashes that decide whether a product is current: input, configuration, code.

* input: SHA-256 of the input file's bytes, read in 1 MiB chunks (memory stays flat), and
  of the data files of a MetaImage header and the members of a frame sequence
  (:func:`input_sha256`);
* configuration: SHA-256 of the canonical JSON (sorted keys, no spaces) of a stage's own
  section and every section upstream of it, so a change reruns that stage and the ones
  after it, never the ones before;
* code: the package version and a SHA-256 of the package's own source files, so that an
  edited checkout (or an installed copy that differs) does not reuse the products of the
  code it replaced.
"""
from __future__ import annotations

import functools
import hashlib
import json
import math
import platform
from pathlib import Path

from vibroelasto._util.validate import check_option
from vibroelasto._util.version import __version__
from vibroelasto.pipeline.config import STAGE_SECTIONS, PipelineConfig

CHUNK_BYTES = 1 << 20


def file_sha256(path, *, chunk_bytes: int = CHUNK_BYTES) -> str:
    """Hex SHA-256 of a file's content, streamed."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk_bytes):
            h.update(block)
    return h.hexdigest()


def input_sha256(spec, *, chunk_bytes: int = CHUNK_BYTES) -> str:
    """Hex SHA-256 of everything an input's frames are read from: a file's bytes; for a
    MetaImage header (``.mhd``) the header and each data file it names, in order; for a
    frame sequence (a folder, a glob, a list) each member's hash with its name, in the
    sequence's order. A changed data file or frame file then makes the products stale."""
    from vibroelasto.io.readers import _SUFFIXES
    from vibroelasto.io.sequence import is_sequence, members

    if is_sequence(spec):
        h = hashlib.sha256(b"sequence")
        for f in members(spec, tuple(_SUFFIXES)):
            h.update(f.name.encode() + b"\0" + input_sha256(f).encode())
        return h.hexdigest()
    path = Path(spec)
    if path.suffix.lower() != ".mhd":
        return file_sha256(path, chunk_bytes=chunk_bytes)
    from vibroelasto.io.metaimage import read_header

    h = hashlib.sha256(file_sha256(path, chunk_bytes=chunk_bytes).encode())
    for f in read_header(path).data_files:
        h.update(file_sha256(f, chunk_bytes=chunk_bytes).encode())
    return h.hexdigest()


def _canon(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return repr(obj)  # JSON has no inf/nan; keep them distinct and stable
    if isinstance(obj, dict):
        return {str(k): _canon(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_canon(v) for v in obj]
    return obj


def canonical_json(obj) -> str:
    """Sorted-key, compact JSON: the same data always gives the same text."""
    return json.dumps(_canon(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False)


def stage_sections(stage: str) -> tuple:
    """The configuration sections a stage's product depends on (its own and upstream)."""
    check_option("stage", stage, STAGE_SECTIONS)
    return STAGE_SECTIONS[:STAGE_SECTIONS.index(stage) + 1]


def stage_config(config: PipelineConfig, stage: str) -> dict:
    return config.as_dict(stage_sections(stage))


def config_sha256(config: PipelineConfig, stage: str) -> str:
    """Hex SHA-256 of the canonical JSON of ``stage``'s section and those upstream."""
    return hashlib.sha256(canonical_json(stage_config(config, stage)).encode()).hexdigest()


#: The package folder (``vibroelasto/``).
PACKAGE_ROOT = Path(__file__).resolve().parents[1]


@functools.lru_cache(maxsize=4)
def source_sha256(root: Path = PACKAGE_ROOT) -> str:
    """Hex SHA-256 of a package's Python sources (default: this package's): every
    ``*.py`` under ``root``, by relative path (sorted) and content, so the same code gives
    the same value wherever it is installed; read once per process (about 1 MB)."""
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


def code_version() -> str:
    """What products are reused across: the package version and the first 12 hex digits
    of :func:`source_sha256`, e.g. ``"0.1.0+src.3f2a9c81d0e4"``.

    Editing any source file of the package changes it, so the stages rerun on the next
    run (no ``--force`` needed after an edit).
    """
    return f"{__version__}+src.{source_sha256()[:12]}"


@functools.lru_cache(maxsize=1)
def library_versions() -> dict:
    """Versions of Python and the libraries that shape the numbers."""
    import h5py
    import numpy
    import scipy

    out = {"python": platform.python_version(), "numpy": numpy.__version__,
           "scipy": scipy.__version__, "h5py": h5py.__version__,
           "vibroelasto": code_version()}
    try:
        import numba
        out["numba"] = numba.__version__
    except ImportError:  # numba is a dependency; an odd install still gets a record
        out["numba"] = "absent"
    return out
