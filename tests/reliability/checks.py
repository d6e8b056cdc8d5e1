"""What every hostile case asserts of a command's aftermath (shared by the reliability
tests): the input unchanged (its hash), no temporary file left, one line on stderr."""
from __future__ import annotations

import hashlib
from pathlib import Path

from vibroelasto._util.atomic import TMP_PREFIX


def sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def temporaries(folder) -> list:
    return sorted(p.name for p in Path(folder).rglob(TMP_PREFIX + "*"))


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]
