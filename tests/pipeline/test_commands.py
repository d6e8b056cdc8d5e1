"""The run, image and config commands."""
import json
import shutil
import tomllib

import pytest

from vibroelasto.cli import main
from vibroelasto.pipeline.config import default_config, load_config


def test_run_json_reports_stages_and_figures(tmp_path, run_dir, capsys):
    out, run = run_dir
    work = tmp_path / "w"
    shutil.copytree(out, work)
    assert main(["run", run["input"], "--out", str(work), "--set", "image.dpi=60",
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert set(s["stages"]) == {"ingest", "track", "compensate", "identify", "image"}
    assert not any(v["ran"] for v in s["stages"].values())    # all current: skipped
    assert s["figures"]["truth"]["cnr"] is not None


def test_run_text_names_the_elastogram(tmp_path, run_dir, capsys):
    out, run = run_dir
    work = tmp_path / "w"
    shutil.copytree(out, work)
    assert main(["run", run["input"], "--out", str(work), "--set", "image.dpi=60"]) == 0
    text = capsys.readouterr().out
    assert str(work / "elastogram.png") in text and "skipped, up to date" in text


def test_run_missing_input_exits_1(tmp_path, capsys):
    assert main(["run", str(tmp_path / "none.h5"), "--out", str(tmp_path / "o")]) == 1
    assert "no such file" in capsys.readouterr().err


def test_image_command_redraws(tmp_path, run_dir, capsys):
    out, _ = run_dir
    dest = tmp_path / "img"
    assert main(["image", str(out / "results.h5"), "--out", str(dest), "--set",
                 "image.dynamic_range_db=30"]) == 0
    for name in ("elastogram.png", "bmode.png", "strain.png", "coherence.png", "report.html"):
        assert (dest / name).is_file()


def test_config_dump_defaults_is_valid_toml(tmp_path, capsys):
    assert main(["config", "--dump-defaults"]) == 0
    text = capsys.readouterr().out
    p = tmp_path / "d.toml"
    p.write_text(text)
    assert set(tomllib.loads(text)) == {"ingest", "track", "compensate", "identify", "image",
                                        "batch"}
    assert load_config(p).as_dict() == default_config().as_dict()


def test_config_unknown_key_exits_2(capsys):
    assert main(["config", "--set", "identify.no_such_key=1"]) == 2
    assert "unknown key 'identify.no_such_key'" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_small(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--lines", "6", "--duration", "1.5",
                 "--set", "image.dpi=40"]) == 0
    text = capsys.readouterr().out
    assert f"elastogram: {out / 'elastogram.png'}" in text
    assert "three-layer phantom, absorber pi, 6 lines, 1.5 s" in text
    assert (out / "report.html").is_file() and (out / "simulated_scan.h5").is_file()
    assert not (out / "rf.h5").exists()          # the native scan is read in place
    # the same settings again: the scan and every product reused, nothing rewritten
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert main(["demo", "--out", str(out), "--lines", "6", "--duration", "1.5",
                 "--set", "image.dpi=40"]) == 0
    text = capsys.readouterr().out
    assert f"reused {out / 'simulated_scan.h5'}" in text
    assert ("(ran: nothing; skipped, up to date: track, compensate, identify, image; read "
            "in place (native input, no rf.h5): ingest)") in text
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == mtimes


@pytest.mark.slow
def test_demo_with_other_settings_simulates_again(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--lines", "4", "--duration", "1.5",
            "--set", "image.dpi=30", "--json"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["simulated"] is True
    assert main([*argv, "--seed", "2"]) == 0       # another scan: simulated, every stage run
    run = json.loads(capsys.readouterr().out)
    assert run["simulated"] is True
    assert all(run["run"]["stages"][s]["ran"] for s in ("track", "compensate", "identify",
                                                         "image"))


def test_single_stage_commands_write_the_pipelines_products(tmp_path, run_dir, capsys):
    # the stage commands run the pipeline's stage functions with the same defaults: chained
    # by hand on the run's input they give its products bit for bit (the run read its
    # native input in place: the copy `convert` makes is tracked to the same motion)
    from tests.pipeline.conftest import assert_same_products

    out, run = run_dir
    d = tmp_path
    assert main(["convert", run["input"], str(d / "rf.h5")]) == 0
    assert main(["track", str(d / "rf.h5"), "--out", str(d / "displacement.h5")]) == 0
    assert main(["compensate", str(d / "displacement.h5"), "--out",
                 str(d / "compensated.h5")]) == 0
    assert main(["identify", str(d / "compensated.h5"), "--out", str(d / "results.h5")]) == 0
    capsys.readouterr()
    assert_same_products(out, d)


def test_stage_commands_take_the_configuration(tmp_path, run_dir, capsys):
    # a flag and its --set are the same setting; a bad value is exit 2, one line
    out, run = run_dir
    rf = run["input"]        # a native input: the run read it in place
    assert main(["track", str(rf), "--out", str(tmp_path / "a.h5"), "--window-mm", "2",
                 "--json"]) == 0
    a = json.loads(capsys.readouterr().out)
    assert main(["track", str(rf), "--out", str(tmp_path / "b.h5"), "--set",
                 "track.window_m=0.002", "--json"]) == 0
    b = json.loads(capsys.readouterr().out)
    assert a["window_samples"] == b["window_samples"] == 104   # 2 mm at 40 MHz, 1540 m/s
    assert main(["compensate", str(out / "displacement.h5"), "--out", str(tmp_path / "c.h5"),
                 "--set", "compensate.mode='sideways'"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "mode='sideways' must be one of" in err
    assert not (tmp_path / "c.h5").exists()
