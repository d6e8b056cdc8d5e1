"""One scan through the five stages: products, provenance, skipping, determinism, images."""
import json
import shutil

import h5py
import numpy as np
import pytest
from PIL import Image

from vibroelasto.pipeline.config import load_config
from vibroelasto.pipeline.hashing import code_version, config_sha256, file_sha256
from vibroelasto.pipeline.provenance import read_provenance
from vibroelasto.pipeline.runner import IN_PLACE, PRODUCTS, STAGES, run_scan

from .conftest import assert_same_products, temporaries


#: The stages after ingest: the simulated scan is a valid native file, read in place.
AFTER_INGEST = STAGES[1:]


def test_every_product_exists_with_provenance(run_dir, scan_file, small_config):
    out, run = run_dir
    assert run["stages"]["ingest"] == {"ran": False, "elapsed_s": run["stages"]["ingest"][
        "elapsed_s"], "in_place": IN_PLACE}
    assert all(run["stages"][s]["ran"] for s in AFTER_INGEST)
    # no copy of the native input: the products name the file the stages read
    assert not (out / "rf.h5").exists() and "rf.h5" not in run["outputs"]
    assert run["rf_file"] == str(scan_file.resolve())
    sha = file_sha256(scan_file)
    for stage in AFTER_INGEST:
        for name in PRODUCTS[stage]:
            prov = read_provenance(out / name)
            assert prov is not None, name
            assert prov["pipeline_stage"] == stage
            assert prov["input_sha256"] == sha
            assert prov["config_sha256"] == config_sha256(small_config, stage)
            assert prov["code_version"] == code_version()
            assert json.loads(prov["config_json"])       # the configuration itself
            assert "numpy" in json.loads(prov["versions_json"])
            assert prov["created_by"].startswith("vibroelasto ")
            assert prov["rf_file"] == str(scan_file.resolve())
    assert temporaries(out) == []


def test_second_run_skips_every_stage(run_dir, small_config):
    out, _ = run_dir
    mtimes = {p: (out / p).stat().st_mtime_ns for p in run_dir[1]["outputs"]}
    # 3 HDF5 products after ingest, 7 images (the transfer functions'), report, summary
    assert len(mtimes) == 12
    again = run_scan(run_dir[1]["input"], out, small_config, progress=False)
    assert not any(s["ran"] for s in again["stages"].values())
    assert {p: (out / p).stat().st_mtime_ns for p in again["outputs"]} == mtimes


@pytest.mark.parametrize("override, first_rerun", [
    ("image.dynamic_range_db=40.0", "image"),
    ("track.window_m=0.002", "track"),
])
def test_changed_config_reruns_that_stage_and_downstream(tmp_path, run_dir, override,
                                                          first_rerun):
    out, run = run_dir
    work = tmp_path / "copy"
    shutil.copytree(out, work)
    cfg = load_config(overrides=["image.dpi=60", override])
    again = run_scan(run["input"], work, cfg, progress=False)
    k = STAGES.index(first_rerun)
    assert [again["stages"][s]["ran"] for s in STAGES] == [False] * k + [True] * (5 - k)
    # and once more with the same change: all skipped
    third = run_scan(run["input"], work, cfg, progress=False)
    assert not any(s["ran"] for s in third["stages"].values())


def test_edited_source_reruns_every_stage(tmp_path, run_dir, small_config, monkeypatch):
    # an edited checkout has another source hash: nothing of the old code is reused
    from vibroelasto.pipeline import hashing

    out, run = run_dir
    work = tmp_path / "copy"
    shutil.copytree(out, work)
    monkeypatch.setattr(hashing, "source_sha256", lambda: "0" * 64)
    again = run_scan(run["input"], work, small_config, progress=False)
    assert all(again["stages"][s]["ran"] for s in AFTER_INGEST)
    assert read_provenance(work / "displacement.h5")["code_version"].endswith("+src.000000000000")


def test_damaged_product_is_rebuilt(tmp_path, run_dir, small_config):
    out, run = run_dir
    work = tmp_path / "copy"
    shutil.copytree(out, work)
    (work / "results.h5").write_bytes(b"not hdf5")
    again = run_scan(run["input"], work, small_config, progress=False)
    assert [again["stages"][s]["ran"] for s in STAGES] == [False, False, False, True, True]
    assert_same_products(out, work)


def test_same_input_and_config_give_identical_products(tmp_path, run_dir, small_config):
    out, run = run_dir
    again = run_scan(run["input"], tmp_path / "second", small_config, progress=False)
    assert all(again["stages"][s]["ran"] for s in AFTER_INGEST)
    assert_same_products(out, tmp_path / "second")
    assert json.loads((out / "summary.json").read_text())["figures"] == \
        json.loads((tmp_path / "second" / "summary.json").read_text())["figures"]


def test_images_have_the_expected_size(run_dir, scan_file):
    from vibroelasto.identification.product import read_results
    from vibroelasto.io.native import read_native
    from vibroelasto.plotting import figure_size_in
    from vibroelasto.tracking.product import read_displacement

    out, _ = run_dir
    # each figure is sized for its image at true aspect (plotting.figure_size_in), at dpi
    # 60 (small_config)
    res = read_results(out / "results.h5")
    disp = read_displacement(out / "displacement.h5")
    with read_native(scan_file) as scan:
        rf_axes = (scan.depth_m, scan.lateral_positions_m)
    extents = {"elastogram.png": (res.element_depth_m, res.lateral_m),
               "coherence.png": (res.element_depth_m, res.lateral_m),
               "bmode.png": rf_axes, "strain.png": (disp.depth_m, disp.lateral_m)}
    for name, axes in extents.items():
        (w, h), _ = figure_size_in(*axes)
        with Image.open(out / name) as im:
            assert im.size == (round(w * 60), round(h * 60)), name
            assert im.format == "PNG"
            # not a blank image: the colours vary
            assert np.asarray(im.convert("L")).std() > 10


def test_report_is_self_contained_and_states_definitions(run_dir):
    out, _ = run_dir
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 6    # 4 images, transfer functions, probe
    assert "src=\"elastogram.png\"" not in html          # embedded, not linked
    for text in ("CNR = sqrt(2 (m_t - m_b)^2 / (s_t^2 + s_b^2))",
                 "SNRe = |mean(strain)| / std(strain)", "Relative stiffness error of region",
                 "Lost tracking windows"):
        assert text in html
    fig = json.loads((out / "summary.json").read_text())["figures"]
    # the three-layer phantom has three regions, the middle one 3x stiffer (data.named_phantom)
    regions = fig["truth"]["regions"]
    assert [r["true_relative_modulus"] for r in regions] == pytest.approx([1, 3, 1])


def test_results_h5_opens_and_has_image_orientation(run_dir, scan_file):
    out, _ = run_dir
    with h5py.File(out / "results.h5") as f, h5py.File(scan_file) as rf:
        n_lines = rf["rf"].shape[1]
        assert f["relative_stiffness"].shape[1] == n_lines


def test_a_second_process_on_the_same_folder_is_refused(tmp_path, run_dir, small_config):
    import subprocess
    import sys

    from vibroelasto.errors import ConfigError
    from vibroelasto.pipeline.runner import folder_lock

    out, run = run_dir
    work = tmp_path / "copy"
    shutil.copytree(out, work)
    # another process holds the folder (flock locks are per open file, so a child process)
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from vibroelasto.pipeline.runner import folder_lock\n"
        f"with folder_lock({str(work)!r}):\n"
        "    print('held', flush=True); time.sleep(30)")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ConfigError, match="another process is writing into this folder"):
            run_scan(run["input"], work, small_config, progress=False)
    finally:
        holder.kill()
        holder.communicate()     # reap it and close its pipe
    with folder_lock(work):     # free again once the holder died
        pass


def test_a_deleted_optional_image_is_redrawn(tmp_path, run_dir, small_config):
    out, run = run_dir
    work = tmp_path / "copy"
    shutil.copytree(out, work)
    (work / "transfer_functions.png").unlink()        # listed in summary.json's products
    again = run_scan(run["input"], work, small_config, progress=False)
    assert [again["stages"][s]["ran"] for s in STAGES] == [False] * 4 + [True]
    assert (work / "transfer_functions.png").is_file()


def test_an_rf_h5_left_by_an_earlier_run_is_removed(tmp_path, run_dir, scan_file, small_config):
    # a native input is read in place: an rf.h5 in the folder (another input's copy) would
    # be an image's B-mode from another scan, so it goes; nothing else reruns
    out, run = run_dir
    work = tmp_path / "copy"
    shutil.copytree(out, work)
    shutil.copy(scan_file, work / "rf.h5")
    again = run_scan(run["input"], work, small_config, progress=False)
    assert not (work / "rf.h5").exists()
    assert "in_place" in again["stages"]["ingest"]
    assert not any(s["ran"] for s in again["stages"].values())


def test_image_reads_the_native_input_the_run_read_in_place(tmp_path, run_dir, scan_file,
                                                            capsys):
    import h5py

    from vibroelasto.cli import main

    out, run = run_dir
    work = tmp_path / "copy"
    shutil.copytree(out, work)
    moved = shutil.copy(scan_file, tmp_path / "moved.h5")
    with h5py.File(work / "results.h5", "r+") as f:      # as if the run had read moved.h5
        f.attrs["rf_file"] = str(moved)
    argv = ["image", str(work / "results.h5"), "--out", str(tmp_path / "img"),
            "--set", "image.dpi=30"]
    assert main(argv) == 0
    with Image.open(tmp_path / "img" / "bmode.png") as im:
        assert np.asarray(im.convert("L")).std() > 10    # a B-mode, not a blank image
    capsys.readouterr()
    with h5py.File(moved, "r+") as f:                     # the RF changed since the run
        f["rf"][0, 0, :4] = 0
    assert main(argv) == 1
    assert "has changed since this product was written" in capsys.readouterr().err
    (tmp_path / "moved.h5").unlink()
    assert main(argv) == 1
    assert "which `vibroelasto run` read in place" in capsys.readouterr().err
