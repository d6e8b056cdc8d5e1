"""Thousands of files in one frame sequence (issue 25, item 2): a sequence holds one member
file open at a time, not all of them, so 2,000 single-frame files are read under a 1,024
open-file limit (each file held open failed at the 1,019th with "Too many open files") and
the memory a sequence takes does not grow with open files (2,000 native files held open
took 786 MB; 25,000 ran out of memory at 2.8 GB). ``info`` reads the headers alone, and
``info --verify`` every frame, reopening each member in turn."""
from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from vibroelasto import testing as fx

from . import hostile
from .checks import LIMIT_AS_BYTES, one_line, temporaries

ROOT = Path(__file__).resolve().parents[2]
N_FILES = 2000
OPEN_FILES = 1024


def _limited(args):
    def limits():
        resource.setrlimit(resource.RLIMIT_NOFILE, (OPEN_FILES, OPEN_FILES))
        resource.setrlimit(resource.RLIMIT_AS, (LIMIT_AS_BYTES, LIMIT_AS_BYTES))

    return subprocess.run([sys.executable, "-m", "vibroelasto", *map(str, args)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT,
                          preexec_fn=limits)


@pytest.mark.slow
def test_two_thousand_members_under_an_open_file_limit(tmp_path):
    seq = tmp_path / "seq"
    seq.mkdir()
    rf = fx.example_rf(1, 4, 16, seed=8)            # one frame of 4 lines x 16 samples
    for k in range(N_FILES):
        hostile.native(seq / f"f{k}.h5", rf=rf)
    for extra in ([], ["--verify"]):
        res = _limited(["info", seq, "--json", *extra])
        assert res.returncode == 0, one_line(res.stderr)
        s = json.loads(res.stdout)
        assert (s["n_frames"], len(s["sequence"])) == (N_FILES, N_FILES)
        assert s["checked_frames"] == ("all" if extra else "none")
    # a member broken at its samples is found by --verify alone (headers only without it)
    bad = rf.astype("f4")
    bad[0, 1, 2] = float("nan")
    os.unlink(seq / f"f{N_FILES - 1}.h5")
    hostile.native(seq / f"f{N_FILES - 1}.h5", rf=bad)
    assert _limited(["info", seq]).returncode == 0
    res = _limited(["info", seq, "--verify"])
    # the joined scan's frame 1999 is the last member's frame 0
    assert res.returncode == 1 and f"({N_FILES - 1}, 1, 2)" in one_line(res.stderr)
    assert temporaries(tmp_path) == [] and len(os.listdir(seq)) == N_FILES
