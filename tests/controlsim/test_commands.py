"""``vibroelasto controlsim ...`` run in-process."""
import json

import pytest

from vibroelasto.cli import main
from vibroelasto.controlsim import named_parameters, tune_dr, tune_pi

from .test_params import ISSUE_EXAMPLE


def _json(capsys, argv, code=0):
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc == code, err
    return json.loads(out) if code == 0 else err


def test_tune_dr_and_pi_json(capsys, tmp_path):
    d = _json(capsys, ["controlsim", "tune", "--controller", "dr", "--frequency-hz", "10", "--json"])
    t = tune_dr(named_parameters("thesis-ch3"), 10.0)
    assert d["gain"] == pytest.approx(t.gain, rel=1e-12)
    assert d["delay_s"] == pytest.approx(t.delay_s, rel=1e-12)
    f = tmp_path / "p.toml"
    f.write_text(ISSUE_EXAMPLE.replace("[actuator]", "[x]").split("[x]")[0]
                 + "[filters]\nlowpass_hz = 80.0\nhighpass_hz = 0.5\n")
    d = _json(capsys, ["controlsim", "tune", "--controller", "pi", "--frequency-hz", "12",
                       "--params", str(f), "--json"])
    t = tune_pi(named_parameters("thesis-ch3").without_actuator(), 12.0)
    assert (d["kp"], d["ki"]) == (pytest.approx(t.kp, rel=1e-12), pytest.approx(t.ki, rel=1e-12))
    assert d["kp_unit"] == "kg"


def test_range_json(capsys):
    d = _json(capsys, ["controlsim", "range", "--controller", "dr", "--params", "thesis-ch4",
                       "--from-hz", "1", "--to-hz", "30", "--json"])
    assert d["controller"] == "dr" and not d["absorber_only"]
    # EQUATIONS.md: 3.98-10.27 Hz, edges to +-0.006 Hz (test_stability.py).
    assert d["min_hz"] == pytest.approx(3.98, abs=0.006)
    assert d["max_hz"] == pytest.approx(10.27, abs=0.006)
    assert d["stable_intervals_hz"] == [[d["min_hz"], d["max_hz"]]]


def test_out_of_range_and_bad_file_exit_2(capsys, tmp_path):
    err = _json(capsys, ["controlsim", "tune", "--controller", "dr", "--frequency-hz", "5"], 2)
    assert "outside the stable range" in err and "7.66" in err
    f = tmp_path / "bad.toml"
    f.write_text("[absorber]\nmass_g = 200\n")
    err = _json(capsys, ["controlsim", "range", "--controller", "pi", "--params", str(f)], 2)
    assert "unknown key 'mass_g' in [absorber]" in err and "bad.toml" in err


def test_simulate_json_and_png(capsys, tmp_path):
    png = tmp_path / "run.png"
    d = _json(capsys, ["controlsim", "simulate", "--frequency-hz", "10", "--duration-s", "8",
                       "--dt-s", "2e-4", "--out", str(png), "--json"])
    assert png.stat().st_size > 10000
    amp = d["probe_amplitude_m"]
    assert set(amp) == {"none", "passive", "dr", "pi"}
    # The hand mode excited at the start decays as exp(-bp t / 2 mp) = exp(-t): by 8 s it is gone.
    assert d["absorption_vs_none_pct"]["pi"] > 90


def test_chart_writes_png(capsys, tmp_path):
    png = tmp_path / "pi.png"
    d = _json(capsys, ["controlsim", "chart", "--controller", "pi", "--params", "thesis-ch4",
                       "--from-hz", "1", "--to-hz", "30", "--out", str(png), "--json"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert d["stable_intervals_hz"][0][1] == pytest.approx(11.75, abs=0.006)
