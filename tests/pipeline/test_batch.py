"""Batches: bad files among good ones, SIGKILL and resume, the Dask executor."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from PIL import Image

from vibroelasto.cli import main
from vibroelasto.pipeline.manifest import Manifest
from vibroelasto.pipeline.runner import ALL_PRODUCTS as _ALL

#: A valid native scan is read in place: every product but rf.h5 (docs/FORMATS.md).
ALL_PRODUCTS = tuple(p for p in _ALL if p != "rf.h5")

from .conftest import assert_same_products, temporaries

#: Slow (process pools, a Dask cluster, a killed batch): left out of `make test-fast`.
pytestmark = pytest.mark.slow


def _folder_with(tmp_path, scan_file, scan_file_b, *, bad=True):
    d = tmp_path / "inputs"
    d.mkdir()
    shutil.copy(scan_file, d / "a.h5")
    shutil.copy(scan_file_b, d / "b.h5")
    if bad:
        data = Path(scan_file).read_bytes()
        (d / "truncated.h5").write_bytes(data[: len(data) // 2])
        (d / "random.h5").write_bytes(os.urandom(20000))
    (d / "notes.txt").write_text("not an RF file: a folder's files need an RF suffix")
    return d


def test_bad_files_are_reported_and_the_rest_finish(tmp_path, scan_file, scan_file_b, capsys,
                                                    run_dir):
    inputs = _folder_with(tmp_path, scan_file, scan_file_b)
    out = tmp_path / "out"
    rc = main(["batch", str(inputs), "--out", str(out), "--executor", "processes",
               "--workers", "2", "--set", "image.dpi=60", "--no-progress"])
    assert rc == 1
    err = capsys.readouterr().err
    recs = {Path(r["input"]).name: r for r in Manifest(out).records()}
    assert sorted(recs) == ["a.h5", "b.h5", "random.h5", "truncated.h5"]
    assert recs["a.h5"]["status"] == recs["b.h5"]["status"] == "ok"
    for bad in ("truncated.h5", "random.h5"):
        assert recs[bad]["status"] == "failed"
        assert bad in err
    assert "truncated" in recs["truncated.h5"]["error"]
    assert "not an HDF5 file" in recs["random.h5"]["error"] or \
        "is not an HDF5" in recs["random.h5"]["error"]
    for good in ("a", "b"):
        assert all((out / good / p).is_file() for p in ALL_PRODUCTS)
    # nothing half-written anywhere, and no folder left for the failed scans' products
    assert temporaries(out) == []
    assert not (out / "random").exists() and not (out / "truncated").exists()
    # a worker process gives the products run_scan gives in this process (same input, config)
    assert_same_products(out / "a", run_dir[0])
    index = (out / "index.html").read_text()
    assert 'href="a/report.html"' in index and 'src="b/elastogram.png"' in index
    assert "failed" in index


def _batch_cmd(inputs, out):
    return [sys.executable, "-m", "vibroelasto", "batch", *map(str, inputs), "--out", str(out),
            "--executor", "serial", "--set", "image.dpi=60", "--no-progress", "--json"]


def test_sigkill_midway_then_rerun_finishes_without_recomputing(tmp_path, scan_file,
                                                                run_dir):
    # three inputs with the content of scan_file, so that run_dir (a clean, uninterrupted
    # run of that content with the same configuration) is the reference for each
    inputs = [tmp_path / f"s{i}.h5" for i in range(3)]
    for p in inputs:
        shutil.copy(scan_file, p)
    out = tmp_path / "killed"
    proc = subprocess.Popen(_batch_cmd(inputs, out), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    manifest = Manifest(out)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if any(r["status"] == "ok" for r in manifest.records()):
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the batch finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)      # kill -9 the batch and anything it started
    proc.wait()
    done = [r for r in manifest.records() if r["status"] == "ok"]
    assert 1 <= len(done) < 3
    first = out / done[0]["scan"]
    mtimes = {p: (first / p).stat().st_mtime_ns for p in ALL_PRODUCTS}

    res = subprocess.run(_batch_cmd(inputs, out), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["n_skipped"] == len(done) and summary["n_ok"] == 3 - len(done)
    recs = manifest.records()
    # the finished scan was not run again: still one record, products untouched
    assert sum(r["scan"] == done[0]["scan"] for r in recs) == 1
    assert {p: (first / p).stat().st_mtime_ns for p in ALL_PRODUCTS} == mtimes
    assert temporaries(out) == []

    for p in inputs:
        assert_same_products(out / p.stem, run_dir[0])
        for name in ALL_PRODUCTS:                    # every output opens
            path = out / p.stem / name
            if name.endswith(".png"):
                with Image.open(path) as im:
                    im.verify()
            elif name.endswith(".json"):
                assert json.loads(path.read_text())["figures"]
            elif name.endswith(".html"):
                assert path.read_text().rstrip().endswith("</html>")


def test_dask_local_cluster(tmp_path, scan_file, scan_file_b, run_dir):
    pytest.importorskip("dask.distributed",
                        reason="dask is not installed: pip install 'vibroelasto[dask]'")
    inputs = _folder_with(tmp_path, scan_file, scan_file_b, bad=False)
    out = tmp_path / "dask"
    rc = main(["batch", str(inputs), "--out", str(out), "--executor", "dask", "--workers", "1",
               "--set", "image.dpi=60", "--no-progress"])
    assert rc == 0
    recs = Manifest(out).records()
    assert sorted(r["scan"] for r in recs) == ["a", "b"]
    assert all(r["status"] == "ok" for r in recs)
    assert_same_products(out / "a", run_dir[0])   # as in this process
    # the products are those of any other executor: a serial rerun skips both scans
    assert main(["batch", str(inputs), "--out", str(out), "--executor", "serial",
                 "--set", "image.dpi=60", "--no-progress"]) == 0
    assert len(Manifest(out).records()) == 2


def test_missing_pattern_is_a_usage_error(tmp_path, capsys):
    rc = main(["batch", str(tmp_path / "nothing*.h5"), "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "matches no file" in capsys.readouterr().err


def test_dask_missing_names_the_extra(monkeypatch):
    import builtins

    from vibroelasto.pipeline.executors import dask_client

    real_import = builtins.__import__

    def no_dask(name, *args, **kwargs):
        if name.startswith("dask"):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    with pytest.raises(ImportError, match=r"pip install 'vibroelasto\[dask\]'"):
        dask_client()
