"""Provenance of every product, and the test of whether a product is current.

Every product of a stage records, beside ``created_by``, ``created_utc`` and ``source``:

``pipeline_stage``   the stage that wrote it
``input_sha256``     SHA-256 of the scan's input file
``config_sha256``    SHA-256 of the canonical JSON of the stage's section and upstream ones
``config_json``      that canonical JSON itself
``code_version``     the package version and a hash of its sources (``0.1.0+src.<hex>``)
``versions_json``    Python and library versions

HDF5 products keep them as root attributes, PNG images as text chunks, the HTML report
in a ``<meta name="vibroelasto-provenance">`` tag, JSON summaries under ``"provenance"``.
"""
from __future__ import annotations

import html
import json
import re
from dataclasses import dataclass
from pathlib import Path

from vibroelasto._util.outputs import printable
from vibroelasto.io.hdf5 import provenance_attrs
from vibroelasto.pipeline.hashing import (canonical_json, code_version, config_sha256,
                                          library_versions, stage_config)

KEYS = ("input_sha256", "config_sha256", "code_version")
PROVENANCE_KEYS = ("created_by", "created_utc", "source", "pipeline_stage", *KEYS,
                   "config_json", "versions_json")
META_NAME = "vibroelasto-provenance"


@dataclass(frozen=True)
class StageKey:
    """What a current product of a stage must record."""
    stage: str
    input_sha256: str
    config_sha256: str
    code_version: str
    config_json: str
    source: str

    @classmethod
    def for_stage(cls, config, stage: str, *, input_sha256: str, source) -> "StageKey":
        return cls(stage=stage, input_sha256=input_sha256,
                   config_sha256=config_sha256(config, stage), code_version=code_version(),
                   config_json=canonical_json(stage_config(config, stage)),
                   source=printable(source))

    def attrs(self) -> dict:
        """Root attributes (all strings) for a product of this stage."""
        return provenance_attrs(self.source, pipeline_stage=self.stage,
                                input_sha256=self.input_sha256,
                                config_sha256=self.config_sha256,
                                code_version=self.code_version, config_json=self.config_json,
                                versions_json=canonical_json(library_versions()))

    def matches(self, recorded: dict | None) -> bool:
        return recorded is not None and all(str(recorded.get(k, "")) == getattr(self, k)
                                            for k in KEYS)


def _h5(path: Path) -> dict:
    import h5py

    with h5py.File(path, "r") as f:
        return {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}


def _png(path: Path) -> dict:
    from PIL import Image

    with Image.open(path) as im:
        return dict(im.text)


def _html(path: Path) -> dict:
    m = re.search(rf'<meta name="{META_NAME}" content="([^"]*)"',
                  path.read_text(encoding="utf-8", errors="replace"))
    return json.loads(html.unescape(m.group(1))) if m else {}


def _json(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8")).get("provenance", {})


def read_provenance(path) -> dict | None:
    """The provenance a product records, or None if it is absent or unreadable."""
    path = Path(path)
    if not path.is_file():
        return None
    reader = {".h5": _h5, ".hdf5": _h5, ".png": _png, ".html": _html,
              ".json": _json}.get(path.suffix.lower())
    if reader is None:
        return None
    try:
        return reader(path)
    except Exception:  # a damaged product is simply not current: it is rebuilt
        return None


def html_meta(attrs: dict) -> str:
    """The ``<meta>`` tag that carries ``attrs`` in an HTML page."""
    return f'<meta name="{META_NAME}" content="{html.escape(json.dumps(attrs), quote=True)}">'
