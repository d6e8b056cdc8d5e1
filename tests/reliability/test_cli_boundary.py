"""The command line's one boundary: every way a command ends is an exit code with at most
one line on stderr, Ctrl-C always ends it with 130 and nothing half-written, hostile
configuration inputs are refused before they are read, a batch survives hostile file
names, and no warning reaches a user on success (docs/FORMATS.md, "Exit codes",
"Ceilings")."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vibroelasto import testing as fx
from vibroelasto._util.atomic import atomic_path, write_text_atomic
from vibroelasto._util.toml import MAX_TOML_BYTES
from tests.reliability.checks import one_line, sha, temporaries
from vibroelasto.cli import main
from vibroelasto.pipeline.manifest import Manifest

#: Slow (most cases a command in a child process (signals, pipes, limits)):
#: left out of `make test-fast`.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def run_cli(args, *, timeout=120, preexec=None, env=None):
    return subprocess.run([sys.executable, "-m", "vibroelasto", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          preexec_fn=preexec, env={**os.environ, **(env or {})})


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """A small RF scan (npz) the whole pipeline runs on in a few seconds."""
    path = tmp_path_factory.mktemp("scan") / "scan.npz"
    fx.write_npz_fixture(path, fx.example_rf(32, 6, 1024, seed=1), fx.EXAMPLE_METADATA)
    return path


# -- 4. one boundary ----------------------------------------------------------------------
def test_a_bug_is_one_line_asking_for_a_report(tmp_path, scan, capsys, monkeypatch):
    import vibroelasto.cli.info as info

    def broken(args):
        write_text_atomic(tmp_path / "partial.txt", "x")   # a finished file is kept
        with atomic_path(tmp_path / "out.txt") as tmp:
            tmp.write_text("half")
            raise TypeError("an unexpected bug")

    monkeypatch.setattr(info, "_info", broken)
    assert main(["info", str(scan)]) == 3
    line = one_line(capsys.readouterr().err)
    assert "internal error: TypeError: an unexpected bug" in line and "please report" in line
    assert sorted(os.listdir(tmp_path)) == ["partial.txt"]
    monkeypatch.setenv("VIBROELASTO_DEBUG", "1")
    assert main(["info", str(scan)]) == 3
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1].endswith(
        "VIBROELASTO_DEBUG=1 for the traceback)")


def test_a_ctrl_c_a_library_swallowed_still_stops_the_command(tmp_path, scan, capsys,
                                                               monkeypatch):
    import vibroelasto.cli.info as info

    class Finalized:   # a Ctrl-C that lands in a __del__ is printed and lost by Python
        def __del__(self):
            raise KeyboardInterrupt

    def handler(args):
        obj = Finalized()
        del obj
        write_text_atomic(tmp_path / "out.txt", "done")   # must not appear
        print("finished")
        return 0

    monkeypatch.setattr(info, "_info", handler)
    assert main(["info", str(scan)]) == 130
    out, err = capsys.readouterr()
    assert "interrupted" in one_line(err)
    assert os.listdir(tmp_path) == []


def _interrupt_when_writing(args, folder, delay_s, *, preexec=None):
    """Start ``args``, send SIGINT ``delay_s`` after its first temporary file appears."""
    proc = subprocess.Popen([sys.executable, "-m", "vibroelasto", *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=preexec)
    deadline = time.monotonic() + 60
    while not temporaries(folder) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    assert proc.poll() is None, "the command finished before it could be interrupted"
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    return proc.returncode, err


def test_ctrl_c_during_convert_ends_with_130_and_no_temporaries(tmp_path):
    big = tmp_path / "big.npz"
    rng = np.random.default_rng(0)
    fx.write_npz_fixture(big, rng.integers(-3000, 3000, (200, 64, 2048), dtype=np.int16),
                         fx.EXAMPLE_METADATA)   # 52 MB: about 0.2 s of writing
    before = sha(big)
    out = tmp_path / "out"
    for delay_s in (0.0, 0.02):
        code, err = _interrupt_when_writing(["convert", big, out / "rf.h5"], out, delay_s)
        assert code == 130, err
        assert "interrupted" in one_line(err)
        assert os.listdir(out) == []
    # started with SIGINT ignored (the background of a shell without job control, or a
    # parent that ignores it, hands it down): a SIGINT sent to the command still ends it
    code, err = _interrupt_when_writing(["convert", big, out / "rf.h5"], out, 0.02,
                                        preexec=lambda: signal.signal(signal.SIGINT,
                                                                      signal.SIG_IGN))
    assert code == 130, err
    assert "interrupted" in one_line(err) and os.listdir(out) == []
    assert sha(big) == before


# -- 5. configuration inputs ----------------------------------------------------------------
AS_LIMIT = """
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))   # /dev/zero must not be read
sys.argv = ["vibroelasto", *sys.argv[1:]]
from vibroelasto.cli import main
sys.exit(main())
"""


def test_a_device_or_fifo_as_configuration_is_refused_unread(tmp_path, capsys):
    # /dev/zero would be read until memory runs out: in a process with 2 GiB of it
    res = subprocess.run([sys.executable, "-c", AS_LIMIT, "config", "--config", "/dev/zero"],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 2, res.stderr
    assert "/dev/zero: is a character device, not a regular file" in one_line(res.stderr)
    # a FIFO would block until a writer comes: an alarm ends the test if it does
    fifo = tmp_path / "config.toml"
    os.mkfifo(fifo)
    old = signal.signal(signal.SIGALRM, lambda *a: pytest.fail("blocked on the FIFO"))
    signal.alarm(20)
    try:
        for args, fragment in [
                (["config", "--config", fifo], "configuration file must be a regular file"),
                (["simulate", "--phantom", fifo, "--out", tmp_path / "s.h5"],
                 "a phantom file must be a regular file"),
                (["controlsim", "tune", "--controller", "pi", "--frequency-hz", "10",
                  "--params", fifo], "a parameter file must be a regular file")]:
            assert main(list(map(str, args))) == 2
            line = one_line(capsys.readouterr().err)
            assert "is a FIFO (named pipe), not a regular file" in line and fragment in line
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert sorted(os.listdir(tmp_path)) == ["config.toml"]


def test_oversized_or_deep_toml_is_refused(tmp_path, capsys):
    big = tmp_path / "big.toml"
    big.write_text("[track]\n" + "# padding\n" * (MAX_TOML_BYTES // 10 + 1))
    deep = tmp_path / "deep.toml"
    deep.write_text("[track]\nwindow_m = " + "[" * 5000 + "]" * 5000 + "\n")
    for path, fragment in [(big, f"more than the {MAX_TOML_BYTES} a configuration file"),
                           (deep, "nested too deeply")]:
        before = sha(path)
        assert main(["config", "--config", str(path)]) == 2
        assert fragment in one_line(capsys.readouterr().err)
        assert sha(path) == before


def test_a_toml_file_that_is_not_utf8_is_a_configuration_error(tmp_path, capsys):
    # as any other TOML that does not parse: the file on the command line is what has to
    # change (it was exit 1, as if it were an input)
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"[track]\nwindow_m = 0.002 # \xff\n")
    for argv in (["config", "--config", bad],
                 ["controlsim", "range", "--controller", "pi", "--params", bad],
                 ["simulate", "--phantom", bad, "--out", tmp_path / "s.h5"]):
        assert main(list(map(str, argv))) == 2
        line = one_line(capsys.readouterr().err)
        # byte 27: after the 8 bytes of "[track]\n" and the 19 of "window_m = 0.002 # "
        assert f"{bad}: not valid TOML (byte 27 is not UTF-8 text" in line
    assert sorted(os.listdir(tmp_path)) == ["bad.toml"]


WARNS = """
import sys, warnings
import vibroelasto.cli.info as info

def noisy(args):
    warnings.warn("a library's warning", RuntimeWarning)
    print("done")
    return 0

info._info = noisy
from vibroelasto.cli import main
sys.exit(main(["info", "x.h5"]))
"""


def test_a_library_warning_is_shown_only_when_debugging():
    # outside the test suite warnings are not errors: the boundary keeps them off stderr
    # (one line or nothing); VIBROELASTO_DEBUG=1 shows them
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONWARNINGS",
                                                           "VIBROELASTO_DEBUG")}
    quiet = subprocess.run([sys.executable, "-c", WARNS], capture_output=True, text=True,
                           timeout=60, cwd=ROOT, env=env)
    assert (quiet.returncode, quiet.stdout, quiet.stderr) == (0, "done\n", "")
    shown = subprocess.run([sys.executable, "-c", WARNS], capture_output=True, text=True,
                           timeout=60, cwd=ROOT, env={**env, "VIBROELASTO_DEBUG": "1"})
    assert shown.returncode == 0 and "RuntimeWarning: a library's warning" in shown.stderr


@pytest.mark.parametrize("setting,fragment", [
    ("track.window_m=[1, 2]", "track.window_m=[1, 2] (command line) must be a number"),
    ("track.window_m=inf", "track.window_m=inf (command line) must be a finite number"),
    ("identify.msd.tol=nan", "identify.msd.tol=nan (command line) must be a finite number"),
    ("identify.msd.tol=[1e-6]", "identify.msd.tol=[1e-06] (command line) must be a number, not an"),
    ("identify.tf.node_stride=1.5", "identify.tf.node_stride=1.5 (command line) must be an integer"),
    ("track.chunk_frames=" + "9" * 300, "track.chunk_frames=<an integer of about 300 digits>"),
    ("track.window_m=" + "[" * 5000, "--set 'track.window_m': arrays or inline tables nested"),
    ("track." + "k" * 100_000 + "=1", "unknown key 'track.kkkk"),
])
def test_a_wrong_setting_is_one_short_line_naming_the_key(setting, fragment, capsys):
    assert main(["config", "--set", setting]) == 2
    line = one_line(capsys.readouterr().err)
    assert fragment in line and "configuration error" in line
    assert len(line) < 400   # a 300-digit integer or a 100 kB key is echoed cut short


@pytest.mark.parametrize("seed", ["1e23", str(10 ** 23), "-1"])
def test_simulate_seed_out_of_range_exits_2(tmp_path, seed, capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--seed", seed, "--out", str(tmp_path / "s.h5")])
    assert e.value.code == 2
    assert "argument --seed: must be an integer from 0 to" in one_line(capsys.readouterr().err)
    assert os.listdir(tmp_path) == []


def test_a_fifo_in_a_batch_fails_alone_without_blocking(tmp_path):
    fifo = tmp_path / "live.h5"
    os.mkfifo(fifo)
    res = run_cli(["batch", fifo, "--out", tmp_path / "out", "--executor", "serial",
                   "--workers", "64", "--json"], timeout=60)
    assert res.returncode == 1, res.stderr
    summary = json.loads(res.stdout)
    assert summary["n_failed"] == 1
    assert "live.h5: is a FIFO (named pipe), not a regular file" in summary["failed"][0][1]
    # -- 6. more workers than cores are capped, and the batch says so
    cores = len(os.sched_getaffinity(0))
    assert summary["workers"] == cores
    assert f"workers=64 capped at {cores}" in res.stderr
    assert (tmp_path / "out" / "index.html").is_file() and temporaries(tmp_path) == []


def test_a_batch_glob_does_not_follow_a_loop_of_folder_links(tmp_path):
    # batch expanded a recursive glob with glob.glob, which follows links to folders: a
    # link to the folder's parent made it walk (and grow in memory) until it was killed
    data = tmp_path / "data"
    (data / "sub").mkdir(parents=True)
    for i, where in enumerate([data, data / "sub"]):
        fx.write_npz_fixture(where / f"s{i}.npz", fx.example_rf(24, 4, 768, seed=i),
                             fx.EXAMPLE_METADATA)
    os.symlink("..", data / "sub" / "up")
    os.symlink(".", data / "self")
    res = run_cli(["batch", data / "**" / "*.npz", "--out", tmp_path / "out", "--executor",
                   "serial", "--set", "image.dpi=30", "--json"], timeout=200)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["n_ok"] == 2 and summary["n_failed"] == 0


# -- 6. batch: hostile file names -------------------------------------------------------
def test_hostile_names_do_not_break_the_batch_folder(tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    stems = [b"bad\xff", b"index.html", b"manifest.jsonl", b".vibroelasto-tmp-x"]
    paths = [Path(os.fsdecode(data)) / (os.fsdecode(s) + ".npz") for s in stems]
    for p in paths:   # a smaller scan still identified (4 lines)
        fx.write_npz_fixture(p, fx.example_rf(24, 4, 768, seed=1), fx.EXAMPLE_METADATA)
    before = {p: sha(p) for p in paths}
    out = tmp_path / "out"
    assert main(["batch", *map(str, paths), "--out", str(out), "--executor", "serial",
                 "--set", "image.dpi=30", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_ok"] == len(paths)
    assert (out / "index.html").is_file() and (out / "manifest.jsonl").is_file()
    assert (out / ".vibroelasto-lock").is_file()
    assert len(Manifest(out).records()) == len(paths)
    folders = sorted(p.name for p in out.iterdir() if p.is_dir())
    assert folders == sorted(["bad_", "index.html-scan", "manifest.jsonl-scan",
                              "_vibroelasto-tmp-x"])
    assert all((out / f / "elastogram.png").is_file() for f in folders)
    assert "bad\\xff.npz" in (out / "index.html").read_text(encoding="utf-8")
    assert {p: sha(p) for p in paths} == before and temporaries(out) == []


# -- 7. no warning reaches a user on success ---------------------------------------------
def test_constant_scans_and_a_motionless_probe_raise_no_warning(tmp_path, capsys):
    # the test run turns every warning into an error: the boundary would make it exit 3.
    # A scan that is all zeros or constant tracks to a motion that never changes, which
    # the identification refuses (one line, exit 1: nothing to identify) instead of
    # imaging noise; tracking it warns of nothing
    rf = fx.example_rf(32, 6, 1024, seed=1)
    for name, data in (("zero", np.zeros_like(rf)), ("constant", np.full_like(rf, 100))):
        path = tmp_path / f"{name}.npz"
        fx.write_npz_fixture(path, data, fx.EXAMPLE_METADATA)
        assert main(["run", str(path), "--out", str(tmp_path / name),
                     "--set", "image.dpi=30"]) == 1
        err = capsys.readouterr().err
        assert "does not change from frame to frame" in err and err.count("\n") == 1
        assert (tmp_path / name / "displacement.h5").is_file()
        assert not (tmp_path / name / "results.h5").exists()
    # no force: nothing moves, so no absorption to report (not a division by zero)
    assert main(["controlsim", "simulate", "--amplitude-n", "0", "--duration-s", "0.2",
                 "--json"]) == 0
    out, err = capsys.readouterr()
    assert err == "" and json.loads(out)["absorption_vs_none_pct"]["pi"] is None
