"""The issue's hostile cases as a checker runs them: each command in a child process under
an address-space, file-size and time limit (checks.run_limited), asserting the exit code,
one line naming the problem, no traceback, the input unchanged and nothing left behind.
(The other reliability tests check each case's details in process; these check that the
refusals hold where memory, disk and time are bounded.)"""
from __future__ import annotations

import os
from pathlib import Path

import h5py
import pytest

from vibroelasto import testing as fx
from vibroelasto.testing import example_rf, write_npz_fixture

from . import hostile
from .checks import one_line, run_limited, sha, temporaries
from .hostile import META, native

#: Slow (every case a command in a child process under limits): left out of `make test-fast`.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def _million_frames(d):
    return native(d / "scan.h5", lambda f: f.create_dataset(
        "rf", shape=(1_000_000, 128, 2048), dtype="int16", chunks=(1, 128, 2048)))


def _external(d):
    (d / "elsewhere").mkdir()
    with h5py.File(d / "elsewhere" / "secret.h5", "w") as f:
        f["rf"] = hostile.RF

    def build(f):
        f["ext"] = h5py.ExternalLink(str(d / "elsewhere" / "secret.h5"), "/")
        f["rf"] = h5py.SoftLink("/ext/rf")
    return native(d / "scan.h5", build)


def _scan(d):
    return write_npz_fixture(d / "scan.npz", example_rf(32, 6, 1024, seed=1), META)


def _chain_motion(d):
    # the three-layer chains' exact motion (testing.chain_displacements): 40 windows
    from vibroelasto.tracking.product import write_displacement

    return write_displacement(d / "d.h5", fx.chain_displacements(n_lines=2, duration_s=2.0))


def _fifo_sidecar(d):
    os.mkfifo(d / "scan.toml")            # found beside the input: read, it would block
    return write_npz_fixture(d / "scan.npz", hostile.RF, META)


def _fifo_config(d):
    os.mkfifo(d / "c.toml")
    return write_npz_fixture(d / "scan.npz", hostile.RF, META)


def _fifo_data_file(d):
    header = fx.write_metaimage_fixture(d / "s.mhd", hostile.RF)
    os.unlink(d / "s.raw")
    os.mkfifo(d / "s.raw")
    return header


def _lowpass(d):
    (d / "p.toml").write_text("[filters]\nlowpass_hz = 10000.0\nhighpass_hz = 0.5\n")
    return d / "p.toml"


# (id, builder of the input in the case's folder, arguments with {in} and {d}, exit code,
#  a fragment of the line; None: success, whose stderr must be empty)
CASES = [
    ("npz bomb, convert", lambda d: hostile.npz_bomb(d / "scan.npz"),
     ["convert", "{in}", "{d}/out/rf.h5"], 1, "VIBROELASTO_LIMIT_ARRAY_BYTES"),
    ("mat5 bomb, run", lambda d: hostile.mat5_bomb(d / "scan.mat"),
     ["run", "{in}", "--out", "{d}/out"], 1, "declares 2,600,468,552 bytes"),
    ("mat5 lie in a cell, info", lambda d: hostile.mat5_nested(d / "scan.mat", "cell-lie"),
     ["info", "{in}"], 1, "its real part's tag claims 2,600,468,480 bytes"),
    ("a million frames declared, run", _million_frames,
     ["run", "{in}", "--out", "{d}/out"], 1, "0 of the 1,000,000 chunks"),
    ("soft link to an external link, convert", _external,
     ["convert", "{in}", "{d}/out/rf.h5"], 1, "is an external link to"),
    ("config from /dev/zero", None, ["config", "--config", "/dev/zero"], 2,
     "is a character device, not a regular file"),
    ("guided range past the largest search, track", _scan,
     ["track", "{in}", "--out", "{d}/out/d.h5", "--guided-mm", "2"], 2,
     "guided_m=0.002 must be <= max_search_m=0.0015"),
    ("force of 1e17 N, simulate", None, ["simulate", "--force", "1e17", "--out", "{d}/s.h5"],
     2, "amplitude_n=1e+17 exceeds the ceiling 100"),
    ("a billion-second scan, simulate", None,
     ["simulate", "--duration", "1e9", "--out", "{d}/s.h5"], 2, "exceeds the ceiling 200000"),
    ("tuning at 1 GHz", None, ["controlsim", "tune", "--controller", "pi",
                               "--frequency-hz", "1e9"], 2, "exceeds the ceiling 10000"),
    ("a 1e-6 Hz grid, range", None, ["controlsim", "range", "--controller", "dr",
                                     "--grid-hz", "1e-6"], 2, "exceeds the ceiling 10000"),
    ("10 kHz low-pass, range", _lowpass,
     ["controlsim", "range", "--controller", "dr", "--params", "{in}"], 0, None),
    ("10 kHz low-pass, 3 s run", _lowpass,
     ["controlsim", "simulate", "--duration-s", "3", "--params", "{in}"], 0, None),
    ("default scan past the file-size limit, simulate", None,
     ["simulate", "--out", "{d}/s.h5"], 1, "(File too large); nothing was written"),
    # test_exit_codes.py: a node_stride leaving fewer than 3 nodes is the user's to change
    ("node_stride past the column, identify", _chain_motion,
     ["identify", "{in}", "--out", "{d}/out/r.h5", "--method", "tf", "--node-stride", "40",
      "--no-progress"], 2, "node_stride=40 leaves 1 node(s) per line on 40 tracking windows"),
    # test_messages.py: --sequences over a pattern that matches files alone
    ("batch --sequences over files alone", _scan,
     ["batch", "{d}/*.npz", "--sequences", "--out", "{d}/out/b", "--no-progress"], 2,
     "matches 1 file(s) and no folder"),
    # FIFOs are refused unopened, never blocked on (test_readers_hostile.py,
    # test_cli_boundary.py; FORMATS.md, "Input formats")
    ("a FIFO sidecar beside the input, info", _fifo_sidecar, ["info", "{in}"], 2,
     "scan.toml is a FIFO (named pipe), not a regular file"),
    ("a FIFO configuration file, run", _fifo_config,
     ["run", "{in}", "--out", "{d}/out", "--config", "{d}/c.toml"], 2,
     "c.toml: is a FIFO (named pipe), not a regular file"),
    ("a FIFO MetaImage data file, convert", _fifo_data_file,
     ["convert", "{in}", "{d}/out/rf.h5", "--center-frequency", "5e6", "--frame-rate", "100"],
     1, "named by s.mhd is a FIFO (named pipe), not a regular file"),
]


@pytest.mark.parametrize("build, argv, code, fragment", [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_a_hostile_case_under_limits(tmp_path, build, argv, code, fragment):
    inp = build(tmp_path) if build else None
    (tmp_path / "out").mkdir()
    before = sha(inp) if inp else None
    names = sorted(os.listdir(tmp_path))
    res = run_limited([a.format(**{"in": inp, "d": tmp_path}) for a in argv], cwd=ROOT)
    assert res.returncode == code, res.stderr
    if fragment is None:
        assert res.stderr == ""                     # no warning on success
    else:
        assert fragment in one_line(res.stderr)
        left = [p for p in (tmp_path / "out").rglob("*") if p.name != ".vibroelasto-lock"]
        assert [p for p in left if p.is_file()] == []
        assert sorted(os.listdir(tmp_path)) == names
    assert temporaries(tmp_path) == []
    assert before is None or sha(inp) == before
