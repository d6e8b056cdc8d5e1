"""Hostile outputs: every command that writes refuses an output that would replace its
input, a device or FIFO, a folder, a path under a file or in a read-only folder; a
temporary file belongs to the process that writes it; a full disk or a closed standard
output ends a command with one line, nothing left behind (docs/FORMATS.md, "Output paths",
"Temporary files", "Exit codes")."""
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vibroelasto import testing as fx
from vibroelasto._util import outputs
from vibroelasto._util.atomic import TMP_PREFIX, host_tag
from tests.reliability.checks import one_line, sha, temporaries
from vibroelasto.cli import main

#: Slow (every case a command in a child process under a file-size limit):
#: left out of `make test-fast`.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def run_cli(args, *, timeout=120, preexec=None, env=None, **kw):
    """``python -m vibroelasto ARGS`` in a subprocess (the program's own entry)."""
    return subprocess.run([sys.executable, "-m", "vibroelasto", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          preexec_fn=preexec, env={**os.environ, **(env or {})}, **kw)


def dead_pid() -> int:
    """The pid of a process that has ended (and been reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """A small RF scan (npz): 32 frames x 6 lines x 1024 samples, the whole pipeline runs
    on it in a few seconds."""
    path = tmp_path_factory.mktemp("scan") / "scan.npz"
    fx.write_npz_fixture(path, fx.example_rf(32, 6, 1024, seed=1), fx.EXAMPLE_METADATA)
    return path


@pytest.fixture
def inputs(tmp_path, scan):
    """The inputs the commands read, written in ``tmp_path``: an RF file, a displacement
    product (any bytes: the command must refuse before it reads it), a controlsim
    parameter file, a phantom file."""
    from vibroelasto.controlsim.paramfile import parameters_to_toml, resolve_parameters

    rf = tmp_path / "scan.npz"
    rf.write_bytes(scan.read_bytes())
    disp = tmp_path / "d.h5"
    disp.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(200))
    params = tmp_path / "p.toml"
    params.write_text(parameters_to_toml(resolve_parameters("thesis-ch3")))
    phantom = tmp_path / "ph.toml"
    phantom.write_text("name = 'soft'\ndepth_m = 0.03\n")
    return {"rf": rf, "disp": disp, "params": params, "phantom": phantom}


# -- 1. output paths ------------------------------------------------------------------
SAME_AS_INPUT = {
    "track": lambda i, o: ["track", i["rf"], "--out", o("rf")],
    "identify": lambda i, o: ["identify", i["disp"], "--out", o("disp")],
    "compensate": lambda i, o: ["compensate", i["disp"], "--out", o("disp")],
    "convert": lambda i, o: ["convert", i["rf"], o("rf")],
    "controlsim-chart": lambda i, o: ["controlsim", "chart", "--controller", "dr",
                                      "--params", i["params"], "--out", o("params")],
    "controlsim-simulate": lambda i, o: ["controlsim", "simulate", "--params", i["params"],
                                         "--absorber", "none", "--duration-s", "0.2",
                                         "--out", o("params")],
    "simulate": lambda i, o: ["simulate", "--phantom", i["phantom"], "--out", o("phantom")],
}


@pytest.mark.parametrize("how", ["same path", "hard link", "symbolic link"])
@pytest.mark.parametrize("command", SAME_AS_INPUT)
def test_an_output_that_is_the_input_is_refused(tmp_path, inputs, command, how, capsys):
    def out(name):
        if how == "same path":
            return inputs[name]
        link = tmp_path / f"link-{inputs[name].name}"
        (os.link if how == "hard link" else os.symlink)(inputs[name], link)
        return link

    argv = [str(a) for a in SAME_AS_INPUT[command](inputs, out)]
    before = {k: sha(p) for k, p in inputs.items()}
    names = sorted(os.listdir(tmp_path))
    assert main(argv) == 2
    line = one_line(capsys.readouterr().err)
    assert "configuration error" in line and "is the input" in line
    assert {k: sha(p) for k, p in inputs.items()} == before
    assert sorted(os.listdir(tmp_path)) == names and temporaries(tmp_path) == []


def test_a_device_or_fifo_is_never_replaced(tmp_path, inputs, capsys):
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    targets = [(fifo, "FIFO (named pipe)", stat.S_ISFIFO)]
    if os.geteuid() == 0:   # a device node of our own (the null device's numbers)
        dev = tmp_path / "null"
        os.mknod(dev, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
        targets.append((dev, "character device", stat.S_ISCHR))
    for target, kind, is_kind in targets:
        assert main(["track", str(inputs["rf"]), "--out", str(target)]) == 2
        line = one_line(capsys.readouterr().err)
        assert f"is a {kind}, not a regular file" in line
        assert is_kind(os.lstat(target).st_mode)
    assert temporaries(tmp_path) == []


def test_run_refuses_an_input_named_as_its_product_in_the_output_folder(tmp_path, inputs,
                                                                        capsys):
    folder = tmp_path / "scan1"
    folder.mkdir()
    disp = folder / "displacement.h5"
    disp.write_bytes(inputs["rf"].read_bytes())   # an RF file that happens to bear the name
    before = sha(disp)
    assert main(["run", str(disp), "--out", str(folder)]) == 2
    line = one_line(capsys.readouterr().err)
    assert "is the displacement.h5 this command writes" in line
    assert sha(disp) == before and sorted(os.listdir(folder)) == ["displacement.h5"]
    # a frame sequence (a folder of frames) may not receive the products either
    assert main(["run", str(folder), "--out", str(folder / "out")]) == 2
    assert "inside the input folder" in one_line(capsys.readouterr().err)
    assert sorted(os.listdir(folder)) == ["displacement.h5"]


def test_folder_under_a_file_and_read_only_outputs_exit_2(tmp_path, inputs, capsys,
                                                          monkeypatch):
    rf = inputs["rf"]
    before = sha(rf)
    cases = [(tmp_path, "is a folder; give a file name"),
             (rf / "d.h5", f"{rf} is a file, not a folder")]
    for out, fragment in cases:
        assert main(["track", str(rf), "--out", str(out)]) == 2
        assert fragment in one_line(capsys.readouterr().err)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    if os.geteuid() == 0:
        # root writes anywhere: see the folder as an ordinary user would, by its mode
        real = os.access
        monkeypatch.setattr(outputs.os, "access", lambda p, mode, **kw: (
            not (mode & os.W_OK and not os.stat(p).st_mode & stat.S_IWUSR)
            and real(p, mode)))
    try:
        assert main(["track", str(rf), "--out", str(ro / "d.h5")]) == 2
        assert f"cannot create files in {ro} (permission denied)" in \
            one_line(capsys.readouterr().err)
        assert main(["run", str(rf), "--out", str(ro / "scan")]) == 2
        assert "cannot create files in" in one_line(capsys.readouterr().err)
    finally:
        ro.chmod(0o755)
    assert os.listdir(ro) == [] and sha(rf) == before and temporaries(tmp_path) == []


# -- 2. temporary files belong to their writer -----------------------------------------
def test_only_a_dead_writers_temporaries_are_removed(tmp_path, inputs, capsys):
    folder = tmp_path / "out"
    folder.mkdir()
    host, dead = host_tag(), dead_pid()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        names = {
            "dead, this output": f"{TMP_PREFIX}{host}~{dead}~d.h5.abc12345.h5",
            "dead, another output": f"{TMP_PREFIX}{host}~{dead}~other.h5.abc12345.h5",
            "live writer": f"{TMP_PREFIX}{host}~{live.pid}~d.h5.abc12345.h5",
            "another host": f"{TMP_PREFIX}elsewhere~{dead}~d.h5.abc12345.h5",
            "look-alike": f"{TMP_PREFIX}d.h5.abc12345.h5",   # no owner in its name
        }
        for name in names.values():
            (folder / name).write_bytes(b"partial")
        (folder / f"{TMP_PREFIX}{host}~{dead}~dir").mkdir()   # a folder: never removed
        # the next writer of d.h5 removes the dead writer's temporary file of d.h5 only
        assert main(["track", str(inputs["rf"]), "--out", str(folder / "d.h5")]) == 0
        capsys.readouterr()
        left = set(os.listdir(folder))
        assert names["dead, this output"] not in left
        assert {names[k] for k in ("dead, another output", "live writer", "another host",
                                   "look-alike")} <= left
        # a run (which holds the folder's lock) removes every dead writer's, and keeps its
        # input even when the input's name looks like a dead writer's temporary file
        disguised = folder / f"{TMP_PREFIX}{host}~{dead}~scan.npz.abc12345.npz"
        disguised.write_bytes(inputs["rf"].read_bytes())
        before = sha(disguised)
        assert main(["run", str(disguised), "--out", str(folder), "--set", "image.dpi=30"]) == 0
        capsys.readouterr()
        left = set(os.listdir(folder))
        assert names["dead, another output"] not in left
        assert {names[k] for k in ("live writer", "another host", "look-alike")} <= left
        assert disguised.is_file() and sha(disguised) == before
        assert (folder / f"{TMP_PREFIX}{host}~{dead}~dir").is_dir()
    finally:
        live.kill()
        live.wait()


def test_a_killed_writers_debris_is_removed_by_the_next_writer(tmp_path):
    big = tmp_path / "big.npz"
    rng = np.random.default_rng(0)
    fx.write_npz_fixture(big, rng.integers(-3000, 3000, (60, 64, 2048), dtype=np.int16),
                         fx.EXAMPLE_METADATA)
    out = tmp_path / "rf.h5"
    proc = subprocess.Popen([sys.executable, "-m", "vibroelasto", "convert", str(big),
                             str(out)], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while not temporaries(tmp_path) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert proc.poll() is None, "convert finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert len(temporaries(tmp_path)) == 1 and not out.exists()   # a kill -9's debris
    res = run_cli(["convert", big, out])
    assert res.returncode == 0, res.stderr
    assert out.is_file() and temporaries(tmp_path) == []


# -- 3. a full disk, a closed or full standard output -----------------------------------
FSIZE = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # the write then fails with EFBIG
resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))
resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))
from vibroelasto._util.atomic import abandoned
from vibroelasto.cli import main
code = main(sys.argv[1:])
print("HDF5 left broken:", abandoned(), flush=True)
sys.exit(code)   # the interpreter's own exit, which frees every HDF5 object left
"""

FULL_DISK = {   # command -> (arguments, the output named, whether HDF5 saw the failure)
    "convert": (["convert", "{rf}", "{out}/rf.h5"], "{out}/rf.h5", False),
    "track": (["track", "{rf}", "--out", "{out}/d.h5"], "{out}/d.h5", False),
    "compensate": (["compensate", "{disp}", "--out", "{out}/c.h5"], "{out}/c.h5", False),
    "run": (["run", "{rf}", "--out", "{out}/scan"], "{out}/scan/rf.h5", False),
    "simulate": (["simulate", "--duration", "0.3", "--lines", "4", "--out", "{out}/s.h5"],
                 "{out}/s.h5", False),
    "batch": (["batch", "{rf}", "--out", "{out}/b", "--executor", "serial"],
              "{out}/b/scan/rf.h5", False),
    "controlsim chart": (["controlsim", "chart", "--controller", "pi", "--out",
                          "{out}/chart.png"], "{out}/chart.png", False),
    "controlsim simulate": (["controlsim", "simulate", "--duration-s", "0.5", "--out",
                             "{out}/run.png"], "{out}/run.png", False),
    "identify": (["identify", "{disp}", "--out", "{out}/r.h5"], "{out}/r.h5", False),
}


@pytest.fixture(scope="module")
def products(tmp_path_factory, scan):
    """The complete products of convert, track and identify on the module's scan."""
    folder = tmp_path_factory.mktemp("products")
    for argv in (["convert", scan, folder / "rf.h5"], ["track", scan, "--out", folder / "d.h5"],
                 ["identify", folder / "d.h5", "--out", folder / "r.h5"]):
        assert main([str(a) for a in argv]) == 0
    return {"convert": folder / "rf.h5", "track": folder / "d.h5", "identify": folder / "r.h5"}


@pytest.mark.parametrize("command, limit", [(c, "20kB") for c in FULL_DISK] + [
    (c, limit) for c in ("convert", "track", "identify") for limit in ("600B", "90%")])
def test_a_full_disk_is_one_line_and_leaves_nothing(tmp_path, inputs, products, command, limit):
    # a file-size limit fails the write as a full disk does (EFBIG), wherever it falls: in
    # the file's first metadata (600 B), among its chunks (20 kB), in its last flush (90 %
    # of the complete product). HDF5 products are written through vibroelasto.io.h5write,
    # so the library never sees the failure: it closes the file and the process ends as
    # any other (no segmentation fault, no os._exit)
    limit = {"20kB": 20_000, "600B": 600}.get(limit) or int(
        0.9 * products[command].stat().st_size)
    out = tmp_path / "out"
    out.mkdir()
    rf = tmp_path / "scan.npz"
    rf.write_bytes(inputs["rf"].read_bytes())
    disp = tmp_path / "d.h5"
    disp.write_bytes(products["track"].read_bytes())
    before = {p: sha(p) for p in (rf, disp)}
    args, dest, broken = FULL_DISK[command]
    argv = [a.format(rf=rf, out=out, disp=disp) for a in args]
    res = subprocess.run([sys.executable, "-c", FSIZE.format(limit=limit), *argv],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 1, res.stderr   # not a traceback (3), not a segfault (-11)
    line = one_line(res.stderr)
    assert f"cannot write {dest.format(out=out)} (File too large); nothing was written" in line
    assert res.stdout.strip().splitlines()[-1] == f"HDF5 left broken: {broken}"
    left = sorted(p.name for p in out.rglob("*") if p.is_file()
                  and p.name != ".vibroelasto-lock")
    # (a batch records the failed scan in its index and manifest)
    assert left == ([] if command != "batch" else ["index.html", "manifest.jsonl"])
    assert temporaries(tmp_path) == [] and {p: sha(p) for p in (rf, disp)} == before


def test_json_to_a_closed_pipe_or_a_full_device_ends_cleanly(tmp_path, inputs):
    argv = [sys.executable, "-m", "vibroelasto", "info", str(inputs["rf"]), "--json"]
    # a reader that has gone (`| head -c0`): nothing said, 128 + SIGPIPE
    proc = subprocess.Popen(argv,
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    with proc.stderr:
        err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141 and err == ""
    # a full device: one line, exit 1
    with open("/dev/full", "w") as full:
        res = subprocess.run(argv, cwd=ROOT, stdout=full, stderr=subprocess.PIPE, text=True,
                             timeout=60)
    assert res.returncode == 1
    assert "cannot write to standard output (No space left on device)" in one_line(res.stderr)
