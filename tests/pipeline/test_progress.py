"""The progress display of a run: one bar per stage labelled [k/5], a closing line of each
stage's time; none with --json or off a terminal; the identify stage's progress callback."""
import json
import sys

import pytest

from vibroelasto import testing as fx
from vibroelasto.cli import main
from vibroelasto.pipeline import load_config, run_scan, stages


@pytest.fixture
def short_scan(tmp_path):
    # 40 frames x 8 lines of example_rf speckle (frame k: frame 0 shifted by k samples)
    rf = fx.example_rf(n_frames=40, n_lines=8, n_samples=1024)
    return fx.write_npz_fixture(tmp_path / "scan.npz", rf, fx.EXAMPLE_METADATA)


def test_a_run_shows_every_stage_and_a_closing_line(tmp_path, short_scan, capsys):
    run = run_scan(short_scan, tmp_path / "D", load_config(overrides={"image.dpi": 20}),
                   progress=True)
    err = capsys.readouterr().err
    for k, name in enumerate(("ingest", "track", "compensate", "identify", "image"), 1):
        assert f"[{k}/5] {name}" in err
    times = ", ".join(f"{n} {s['elapsed_s']:.1f} s" for n, s in run["stages"].items())
    assert f"stages: {times} (total " in err
    # a second run: every stage current, said in the closing line
    run_scan(short_scan, tmp_path / "D", load_config(overrides={"image.dpi": 20}),
             progress=True)
    assert ("stages: none ran (total 0.0 s); skipped, up to date: ingest, track, compensate, "
            "identify, image") in capsys.readouterr().err


def test_nothing_of_it_with_json_or_off_a_terminal(tmp_path, short_scan, capsys,
                                                   monkeypatch):
    argv = ["run", str(short_scan), "--out", str(tmp_path / "D"), "--set", "image.dpi=20"]
    assert main(argv) == 0                      # stdout captured: not a terminal
    assert "[2/5]" not in capsys.readouterr().err
    monkeypatch.setattr(sys.stdout, "isatty", lambda: True)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    assert main([*argv, "--force", "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["stages"]["track"]["ran"] and "[2/5]" not in err
    assert "stages:" not in err


def test_identify_passes_a_step_callback_where_the_method_takes_one(tmp_path, capsys,
                                                                    monkeypatch):
    # a method that takes progress(step, n_steps) gets one (its steps move the bar to
    # 3/3); the real one, which does not take it, is called as before
    import vibroelasto.identification as ident
    from vibroelasto.identification import IdentificationParams
    from vibroelasto.tracking.product import write_displacement

    path = write_displacement(tmp_path / "d.h5", fx.chain_displacements(n_lines=2,
                                                                          duration_s=1.0))
    real, calls = ident.identify, []

    def with_steps(motion, params, *, progress):
        calls.append(progress)
        for step in range(4):
            progress(step, 3)
        return real(motion, params)

    monkeypatch.setattr(ident, "identify", with_steps)
    stages.identify(path, tmp_path / "r.h5", IdentificationParams(), provenance={},
                    progress=True)
    assert len(calls) == 1 and callable(calls[0])
    assert "3/3" in capsys.readouterr().err
    monkeypatch.setattr(ident, "identify", real)
    stages.identify(path, tmp_path / "r2.h5", IdentificationParams(), provenance={},
                    progress=True)
    assert (tmp_path / "r2.h5").is_file()
