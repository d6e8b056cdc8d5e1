"""The batch manifest: an append-only JSON Lines file, one record per scan attempt.

Each line is one JSON object (fields in docs/FORMATS.md): ``input``, ``scan``,
``input_sha256``, ``config_sha256``, ``code_version``, ``outputs`` (paths relative to the
batch folder), ``status`` (``"ok"`` or ``"failed"``), ``error`` (the reason, or null),
``started_utc``, ``finished_utc``, ``elapsed_s``, ``figures``. Lines are written whole,
then flushed and fsynced, by the one coordinating process; a process killed while writing
can leave at most one partial last line, which readers skip and the next append starts
after.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

from vibroelasto._util.validate import check_option

MANIFEST_NAME = "manifest.jsonl"
STATUSES = ("ok", "failed")


class Manifest:
    """Append-only record of a batch's scan attempts, at ``folder/manifest.jsonl``."""

    def __init__(self, folder):
        self.path = Path(folder) / MANIFEST_NAME

    def records(self) -> list[dict]:
        """Every complete, parseable record, in file order."""
        if not self.path.is_file():
            return []
        out = []
        with open(self.path, "r", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if not line.endswith("\n"):
                    break  # a partial last line from a killed writer
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(rec, dict) and rec.get("status") in STATUSES:
                    out.append(rec)
        return out

    def last_by_input(self) -> dict:
        """``{input path: its last record}``."""
        return {rec.get("input"): rec for rec in self.records()}

    def append(self, record: dict) -> None:
        """Add one record as one line; flush and fsync before returning."""
        check_option("record status", record.get("status"), STATUSES, error=ValueError)
        line = json.dumps(json_safe(record), sort_keys=False, allow_nan=False, default=str) + "\n"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "ab") as fh:
            if fh.tell() > 0 and not _ends_with_newline(self.path):
                fh.write(b"\n")  # close a partial line left by a killed writer
            fh.write(line.encode("utf-8"))
            fh.flush()
            os.fsync(fh.fileno())


def json_safe(obj):
    """``obj`` with NaN and infinities replaced by None and numpy scalars by Python ones."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist") and callable(obj.tolist):   # numpy scalars and arrays
        return json_safe(obj.tolist())
    if isinstance(obj, bytes):
        return obj.decode("utf-8", errors="replace")
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _ends_with_newline(path: Path) -> bool:
    with open(path, "rb") as fh:
        fh.seek(-1, os.SEEK_END)
        return fh.read(1) == b"\n"
