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


#: The limits a hostile case runs under in a child process: address space (Numba and LLVM
#: reserve a few hundred MB of it; 3 GiB is less than any of the bombs), file size, time.
LIMIT_AS_BYTES = 3 << 30
LIMIT_FILE_BYTES = 256 << 20
LIMIT_SECONDS = 180


def run_limited(args, *, cwd, timeout: float = LIMIT_SECONDS, env=None):
    """``python -m vibroelasto ARGS`` in a child process under the limits above (file size
    past its limit fails the write, EFBIG, as a full disk does)."""
    import os
    import resource
    import subprocess
    import sys

    def limits():
        resource.setrlimit(resource.RLIMIT_AS, (LIMIT_AS_BYTES, LIMIT_AS_BYTES))
        resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT_FILE_BYTES, LIMIT_FILE_BYTES))

    return subprocess.run([sys.executable, "-m", "vibroelasto", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=cwd,
                          preexec_fn=limits, env={**os.environ, **(env or {})})
