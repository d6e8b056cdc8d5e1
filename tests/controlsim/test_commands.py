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
    # docs/theory.md section 7: 3.98-10.27 Hz, edges to +-0.006 Hz (test_stability.py).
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


def test_simulate_absorber_only_free_retuning_json_and_png(capsys, tmp_path):
    # Tables 3.1-3.4, probe fixed, DR and PI retuned 15 -> 12 Hz at 0.5 s, from 1 mm. The
    # summary carries the analysed dominant roots of the final tuning (same functions).
    from vibroelasto.controlsim import dr_dominant_root, pi_dominant_root

    png = tmp_path / "alone.png"
    d = _json(capsys, ["controlsim", "simulate", "--absorber-only", "--excitation", "free",
                       "--frequency-hz", "15", "--to-frequency-hz", "12", "--change-at-s", "0.5",
                       "--duration-s", "1", "--absorber", "dr", "--absorber", "pi",
                       "--out", str(png), "--json"])
    p = named_parameters("thesis-ch3")
    assert d["primary"] == "fixed" and d["initial_absorber_m"] == 1e-3
    assert d["dominant_root"]["dr"]["root_1_per_s"][0] == pytest.approx(
        dr_dominant_root(p, 12.0).real_1_per_s, rel=1e-9)
    assert d["dominant_root"]["pi"]["settling_time_s"] == pytest.approx(
        pi_dominant_root(p, 12.0).settling_time_s, rel=1e-9)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_thesis_fig_4_2_needs_absorber_only_and_writes_png(capsys, tmp_path):
    err = _json(capsys, ["controlsim", "simulate", "--excitation", "fig4.2"], code=2)
    assert "add --absorber-only" in err
    png = tmp_path / "f42.png"
    d = _json(capsys, ["controlsim", "simulate", "--absorber-only", "--excitation", "fig4.2",
                       "--out", str(png), "--json"])
    amp = d["absorber_peak_last_tenth_m"]
    # Passive trio decays (e^{-zeta wn t}: 1 mm -> ~0.02 mm by 0.45 s); the tuned DR keeps
    # oscillating; the 5 % gain and the 6.5 Hz tuning grow beyond the tuned one.
    assert amp["(a) no control force (passive)"] < 0.05e-3
    tuned = amp["(b) DR tuned to 10 Hz"]
    assert amp["(c) DR gain x 1.05"] > 1.1 * tuned and amp["(d) DR tuned to 6.5 Hz"] > 1.5 * tuned
    assert png.stat().st_size > 1000
