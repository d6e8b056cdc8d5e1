"""Scans too short to identify (pairs, a few frames): `run`, `batch` and `image` write the
B-mode, displacement and strain images and a report, exit 0 and say in one line why
identification was not run."""
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from vibroelasto.cli import main
from vibroelasto.io.native import write_native
from vibroelasto.io.container import RFScan
from vibroelasto.plotting import figure_size_in
from vibroelasto.testing import EXAMPLE_METADATA, write_mat_v5_fixture, write_npz_fixture

#: Axial strain of each frame from the one before (uniform compression), by construction.
EPS = 0.005
N_LINES, N_SAMPLES = 8, 1024            # 8 lines 0.3 mm apart, 19.7 mm at 40 MHz


def compressed_rf(n_frames: int, *, seed: int = 0) -> np.ndarray:
    """RF of point scatterers under a 5 MHz Gaussian pulse (60 % bandwidth), frame k
    compressed uniformly towards the probe: a scatterer at depth z in frame 0 lies at
    z (1 - k EPS) in frame k, so the displacement from frame 0 is -k EPS z and the axial
    strain from frame i to frame j is -(j - i) EPS (compression negative)."""
    rng = np.random.default_rng(seed)
    fs, f0, c = 40e6, 5e6, 1540.0
    t = np.arange(N_SAMPLES) / fs
    sigma_t = np.sqrt(2 * np.log(2)) / (np.pi * 0.6 * f0)      # 60 % -6 dB bandwidth
    rf = np.empty((n_frames, N_LINES, N_SAMPLES))
    z_max = N_SAMPLES / fs * c / 2
    for line in range(N_LINES):
        z = rng.uniform(-1e-3, z_max + 1e-3, 1200)
        amp = rng.standard_normal(z.size)
        for k in range(n_frames):
            tau = 2 * z * (1 - k * EPS) / c                        # two-way delay
            d = t[:, None] - tau[None, :]
            pulse = np.exp(-0.5 * (d / sigma_t) ** 2) * np.cos(2 * np.pi * f0 * d)
            rf[k, line] = pulse @ amp
    return (rf / np.abs(rf).max() * 8000).astype(np.int16)


@pytest.fixture(scope="module")
def pair_rf():
    return compressed_rf(2)


def _lines(text):
    return [x for x in text.splitlines() if x.strip()]


def _summary(folder):
    return json.loads((Path(folder) / "summary.json").read_text())


@pytest.mark.parametrize("kind", ["npz", "mat"])
def test_run_on_a_pair_writes_images_and_says_why_not_identified(tmp_path, pair_rf, capsys,
                                                                 kind):
    path = tmp_path / f"pair.{kind}"
    (write_npz_fixture if kind == "npz" else write_mat_v5_fixture)(path, pair_rf,
                                                                   EXAMPLE_METADATA)
    out = tmp_path / "D"
    assert main(["run", str(path), "--out", str(out), "--set", "image.dpi=40"]) == 0
    text = capsys.readouterr().out
    assert _lines(text)[-1] == ("identification not run: 2 frames, transfer functions need "
                                "at least 16 (two Welch segments of 8); images of B-mode, "
                                "displacement and strain only")
    assert sum("identification not run" in x for x in _lines(text)) == 1
    for name in ("bmode.png", "displacement.png", "strain.png", "report.html", "summary.json"):
        assert (out / name).is_file(), name
    for name in ("compensated.h5", "results.h5", "elastogram.png", "coherence.png"):
        assert not (out / name).exists(), name
    fig = _summary(out)["figures"]
    assert fig["identification"] == {"run": False, "message": _lines(text)[-1]}
    # construction: strain -EPS from frame 0 to frame 1 (the automatic frame of a pair);
    # the median over the image within 0.05 % strain, a tenth of it (the slope of
    # sub-sample estimates over a 3 mm kernel, each good to a fraction of a micrometre)
    st = fig["strain"]
    assert (st["from_frame"], st["to_frame"]) == (0, 1)
    assert st["median"] == pytest.approx(-EPS, abs=5e-4)
    assert fig["tracking"]["quality"]["flagged_fraction"] < 0.05
    # the kernel stated in mm: 5 windows of 1.5 mm at 50 % overlap, centres 4 x 0.75 mm
    assert st["kernel_windows"] == 5
    assert st["kernel_span_m"] == pytest.approx(3.0e-3, rel=0.02)
    report = (out / "report.html").read_text()
    assert "whose centres span 3 mm" in report and "compression negative" in report
    assert "+ = extension" not in report and "largest compression" not in report


@pytest.mark.slow
def test_a_sequence_strain_frames_rerun_and_stale_products(tmp_path, capsys):
    rf = compressed_rf(6, seed=1)
    scan = RFScan(rf=rf, source="", format="array", **EXAMPLE_METADATA)
    path = write_native(tmp_path / "six.h5", scan)
    out = tmp_path / "D"
    out.mkdir()
    for stale in ("results.h5", "elastogram.png", "compensated.h5"):   # an earlier run's
        (out / stale).write_bytes(b"x")
    assert main(["run", str(path), "--out", str(out), "--set", "image.dpi=40",
                 "--strain-frames", "2", "5", "--strain-range", "2"]) == 0
    assert _lines(capsys.readouterr().out)[-1].startswith("identification not run: 6 frames")
    assert not any((out / s).exists() for s in ("results.h5", "elastogram.png",
                                                "compensated.h5"))
    st = _summary(out)["figures"]["strain"]
    # construction: from frame 2 to frame 5 the strain is -3 EPS (within a tenth)
    assert (st["from_frame"], st["to_frame"], st["automatic_frame"]) == (2, 5, False)
    assert st["median"] == pytest.approx(-3 * EPS, rel=0.1)
    assert (st["limit_percent"], st["limit_set"]) == (2.0, True)
    # the same input and configuration again: every stage current, nothing rewritten
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert main(["run", str(path), "--out", str(out), "--set", "image.dpi=40",
                 "--strain-frames", "2", "5", "--strain-range", "2", "--json"]) == 0
    run = json.loads(capsys.readouterr().out)
    assert not any(s["ran"] for s in run["stages"].values())
    assert run["stages"]["identify"]["not_run"].startswith("6 frames")
    assert run["identification"]["run"] is False
    # a valid native scan is read in place: no rf.h5
    assert sorted(run["outputs"]) == sorted(["displacement.h5", "bmode.png",
                                             "displacement.png", "strain.png",
                                             "probe_motion.png", "report.html",
                                             "summary.json"])
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == mtimes
    # the automatic frame: the largest deformation from frame 0 is frame 5, -5 EPS
    assert main(["image", str(out / "displacement.h5"), "--out", str(tmp_path / "img"),
                 "--set", "image.dpi=40"]) == 0
    text = capsys.readouterr().out
    assert _lines(text)[-1].startswith("identification not run: 6 frames")
    st = _summary(tmp_path / "img")["figures"]["strain"]
    assert (st["from_frame"], st["to_frame"], st["automatic_frame"]) == (0, 5, True)
    assert st["median"] == pytest.approx(-5 * EPS, rel=0.1)
    assert not (tmp_path / "img" / "elastogram.png").exists()


def test_images_at_true_aspect_and_symmetric_strain_range(tmp_path, pair_rf):
    from vibroelasto.pipeline import load_config, run_scan
    from vibroelasto.tracking.product import read_displacement
    from vibroelasto.io.native import read_native

    path = write_npz_fixture(tmp_path / "pair.npz", pair_rf, EXAMPLE_METADATA)
    out = tmp_path / "D"
    run_scan(path, out, load_config(overrides={"image.dpi": 40}), progress=False)
    disp = read_displacement(out / "displacement.h5")
    with read_native(out / "rf.h5") as scan:
        extents = {"bmode.png": (scan.depth_m, scan.lateral_positions_m)}
    extents["displacement.png"] = extents["strain.png"] = (disp.depth_m, disp.lateral_m)
    for name, (depth, lateral) in extents.items():
        # a figure sized for its depth x width at 1 mm = 1 mm (figure_size_in; the axes'
        # box at that ratio: tests/pipeline/test_images.py)
        (w, h), _ = figure_size_in(depth, lateral)
        with Image.open(out / name) as im:
            assert im.size == (round(w * 40), round(h * 40)), name
    # the default strain range: symmetric, +- the 98th percentile of |strain| away from
    # the 2 rows at the top and bottom a 5-window kernel runs off (numpy, independently)
    ax = disp.plot(frame=1, n_windows=5)
    s = disp.strain(1, n_windows=5)[2:-2] * 100
    top = np.percentile(np.abs(s), 98)
    assert ax.images[0].get_clim() == pytest.approx((-top, top))
    assert ax.figure.axes[1].get_ylabel() == "axial strain (%), compression negative"
    assert _summary(out)["figures"]["strain"]["limit_percent"] == pytest.approx(top)
    import matplotlib.pyplot as plt
    plt.close("all")


def test_one_frame_exits_1_with_the_reason(tmp_path, pair_rf, capsys):
    path = write_npz_fixture(tmp_path / "one.npz", pair_rf[:1], EXAMPLE_METADATA)
    assert main(["run", str(path), "--out", str(tmp_path / "D")]) == 1
    assert "1 frame(s); at least 2 are needed to measure motion" in capsys.readouterr().err


def test_image_refuses_a_file_that_is_no_product(tmp_path, pair_rf, capsys):
    path = write_npz_fixture(tmp_path / "pair.npz", pair_rf, EXAMPLE_METADATA)
    out = tmp_path / "D"
    assert main(["run", str(path), "--out", str(out), "--set", "image.dpi=40"]) == 0
    capsys.readouterr()
    assert main(["image", str(out / "rf.h5")]) == 1
    err = capsys.readouterr().err
    assert "root attribute format='vibroelasto.rf': the image command takes results.h5" in err


def test_batch_reports_each_scan_not_identified(tmp_path, pair_rf, capsys):
    a = write_npz_fixture(tmp_path / "a.npz", pair_rf, EXAMPLE_METADATA)
    b = write_mat_v5_fixture(tmp_path / "b.mat", pair_rf, EXAMPLE_METADATA)
    out = tmp_path / "B"
    assert main(["batch", str(a), str(b), "--out", str(out), "--executor", "serial",
                 "--set", "image.dpi=40"]) == 0
    text = capsys.readouterr().out
    for p in (a, b):
        assert f"  {p}: identification not run: 2 frames" in text
    index = (out / "index.html").read_text()
    assert 'src="a/strain.png"' in index and 'src="b/strain.png"' in index
    records = [json.loads(x) for x in (out / "manifest.jsonl").read_text().splitlines()]
    assert all(r["status"] == "ok" and "results.h5" not in r["outputs"] for r in records)


FOREARM = Path(__file__).resolve().parents[3] / "shared" / "real" / "deepuse_forearm"


@pytest.mark.slow
@pytest.mark.skipif(not (FOREARM / "304" / "sequence.mhd").is_file(),
                    reason="the forearm recordings (../shared/real/deepuse_forearm) are absent")
def test_the_forearm_sequence(tmp_path, capsys):
    # in vivo forearm, freehand compression, 6 frames (Delaunay, Hu and Vercauteren, Phys.
    # Med. Biol. 66 (2021); ../shared/real/deepuse_forearm/README.md: compressive in every
    # frame pair, so the accumulated strain's median is negative)
    cfg = tmp_path / "forearm.toml"
    cfg.write_text("[ingest.reader]\ncenter_frequency_hz = 4.2e6\nframe_rate_hz = 23.0\n")
    out = tmp_path / "F"
    assert main(["run", str(FOREARM / "304" / "sequence.mhd"), "--out", str(out),
                 "--config", str(cfg), "--set", "image.dpi=40"]) == 0
    assert _lines(capsys.readouterr().out)[-1].startswith("identification not run: 6 frames")
    assert (out / "bmode.png").is_file() and (out / "strain.png").is_file()
    assert _summary(out)["figures"]["strain"]["median"] < 0


def test_a_demo_too_short_to_identify_names_no_elastogram(tmp_path, capsys):
    # 0.05 s at 200 frames/s: 10 frames, under the 16 every method needs; the demo prints
    # why, and no path of an elastogram it did not write
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--duration", "0.05", "--lines", "4",
                 "--no-progress", "--set", "image.dpi=40"]) == 0
    text = _lines(capsys.readouterr().out)
    assert text[-2].startswith("identification not run: 10 frames, transfer functions")
    assert not any(x.startswith("elastogram:") for x in text)
    assert not (out / "elastogram.png").exists()
    assert _summary(out)["figures"]["motion_reference"] == "probe"
