"""Content hashes that decide whether a product is current: input, configuration, code.

* input: SHA-256 of the input file's bytes, read in 1 MiB chunks (memory stays flat);
* configuration: SHA-256 of the canonical JSON (sorted keys, no spaces) of a stage's own
  section and every section upstream of it, so a change reruns that stage and the ones
  after it, never the ones before;
* code: the package version.
"""
from __future__ import annotations

import functools
import hashlib
import json
import math
import platform

import vibroelasto
from vibroelasto.pipeline.config import STAGE_SECTIONS, PipelineConfig

CHUNK_BYTES = 1 << 20


def file_sha256(path, *, chunk_bytes: int = CHUNK_BYTES) -> str:
    """Hex SHA-256 of a file's content, streamed."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk_bytes):
            h.update(block)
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
    if stage not in STAGE_SECTIONS:
        raise ValueError(f"{stage=} must be one of {', '.join(STAGE_SECTIONS)}")
    return STAGE_SECTIONS[:STAGE_SECTIONS.index(stage) + 1]


def stage_config(config: PipelineConfig, stage: str) -> dict:
    return config.as_dict(stage_sections(stage))


def config_sha256(config: PipelineConfig, stage: str) -> str:
    """Hex SHA-256 of the canonical JSON of ``stage``'s section and those upstream."""
    return hashlib.sha256(canonical_json(stage_config(config, stage)).encode()).hexdigest()


def code_version() -> str:
    """The package version (``vibroelasto.__version__``) that products are reused across.

    A development checkout whose code changed without a version bump reuses products of
    the old code: run with ``--force`` (or delete the outputs) after editing the stages.
    """
    return str(vibroelasto.__version__)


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
