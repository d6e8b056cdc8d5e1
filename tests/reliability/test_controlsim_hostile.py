"""controlsim under extreme parameters (issue 15): a 1-10 kHz accelerometer low-pass is a
realistic value and works, in bounded memory, giving what the frequency domain gives; values
no probe has are refused before any work, naming the parameter."""
import math
import tracemalloc

import numpy as np
import pytest

from tests.reliability.checks import one_line
from vibroelasto.cli import main
from vibroelasto.controlsim import operational_range, probe_motion
from vibroelasto.controlsim.analysis import amplitude_at, frequency_response
from vibroelasto.controlsim.excitation import tone
from vibroelasto.controlsim.models import dr_characteristic, polynomials
from vibroelasto.controlsim.paramfile import parameters_from_dict
from vibroelasto.controlsim.roots import count_rhp_roots, quasi_roots
from vibroelasto.controlsim.stability import _dr_gain_delay

#: An ideal force actuator (no [actuator]) behind a 10 kHz accelerometer low-pass
WIDEBAND = parameters_from_dict({"filters": {"lowpass_hz": 10000.0, "highpass_hz": 0.5}})


@pytest.mark.slow                 # over a second
def test_the_dr_range_with_a_10_khz_low_pass_is_counted_in_bounded_memory():
    # Tuned below about 7 Hz, |D1 / D0| > 1 over a band far above the resonances (up to
    # 8e6 rad/s at 0.75 Hz): roots right of the line, one per 2 pi / tau along it. They
    # used to be counted one by one, 1.9 million of them, sampling 4.5 million points of the
    # axis per count (1 GB, 20 s for the range); the band itself now settles the count.
    # The edge, 7.08075 Hz, is the one the exhaustive count found (checkout before this
    # change, same scan and bisection)
    tracemalloc.start()
    rng = operational_range.__wrapped__(WIDEBAND, "dr")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert rng.stable_intervals_hz == ((7.08075, 100.0),)
    assert peak < 50e6


@pytest.mark.parametrize("frequency_hz", [1.0, 3.0, 5.0])
def test_a_wide_band_of_large_delayed_term_has_roots_right_of_the_line(frequency_hz):
    # what the count concludes from the band, checked by Newton's method from a grid
    # (quasi_roots, independent of the argument principle): a root with Re s > 0
    polys = polynomials(WIDEBAND)
    gain, tau = (float(v[0]) for v in _dr_gain_delay(polys, np.array([2 * np.pi * frequency_hz]),
                                                       1))
    d0, d1 = dr_characteristic(polys, gain, combined=True)
    assert math.isinf(count_rhp_roots(d0, d1, tau, shift=1e-3))
    roots = quasi_roots(d0, d1, tau, re_min=-50.0, im_max=2000.0)
    assert roots.real.max() > 1.0


@pytest.mark.parametrize("absorber", ["dr", "pi"])
def test_a_10_khz_low_pass_run_matches_the_frequency_response(absorber):
    # Detuned (9 Hz force, tuned to 10 Hz) so that the probe moves; 15 s: the transients
    # have decayed. The sub-step follows the fastest mode of the equations (the filter's
    # 62,832 1/s, less with PI's feedback on it): h |lambda| <= 1 keeps RK4 stable, where the
    # run at the fixed 1e-4 s (h w = 6.3) gave NaN
    f, ft, dt = 9.0, 10.0, 1e-4
    m = probe_motion(tone(f, duration_s=15.0, dt_s=dt).force_n, dt, absorber=absorber,
                     params=WIDEBAND, tune_frequency_hz=ft)
    assert np.isfinite(m.probe_displacement_m).all()
    assert m.step_s <= 2e-5
    fr = frequency_response(WIDEBAND, [f], absorber=absorber, tune_frequency_hz=ft)
    # the peak of the sampled sine is within (pi f dt)^2 / 2 = 4e-6 of the amplitude
    assert amplitude_at(m.probe_displacement_m, dt, 15.0, f) == \
        pytest.approx(abs(fr.probe_m_per_n[0]), rel=5e-3)


def _params(tmp_path, **tables):
    text = "".join(f"[{t}]\n" + "".join(f"{k} = {v}\n" for k, v in kv.items())
                   for t, kv in tables.items())
    path = tmp_path / "p.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("tables, fragment", [
    (dict(absorber={"stiffness_n_per_m": "1e308"}),
     "absorber.stiffness_n_per_m=1e+308 is outside [1e-09, 1e+09], the magnitudes"),
    (dict(absorber={"mass_kg": "1e-12"}), "absorber.mass_kg=1e-12 is outside [1e-09, 1e+09]"),
    (dict(filters={"lowpass_hz": "1e9"}),
     "filters.lowpass_hz=1e+09 exceeds the ceiling 10000 on a controlsim frequency"),
], ids=["stiffness-1e308", "mass-1e-12", "lowpass-1e9"])
def test_parameters_no_probe_has_are_refused_naming_them(tmp_path, capsys, tables, fragment):
    # 1e308 N/m overflowed the polynomials ("Array must not contain infs or NaNs")
    path = _params(tmp_path, **tables)
    for argv in (["controlsim", "range", "--controller", "dr", "--params", str(path)],
                 ["controlsim", "simulate", "--duration-s", "1", "--params", str(path)]):
        assert main(argv) == 2
        line = one_line(capsys.readouterr().err)
        assert fragment in line and str(path) in line


def test_a_stiff_absorber_is_judged_quickly_and_its_run_bounded(tmp_path, capsys):
    # 0.2 kg on 1e12 N/m (a 356 kHz absorber): the range used to run for minutes; the run
    # needs sub-steps of its fastest mode, beyond the ceiling on steps
    path = _params(tmp_path, absorber={"mass_kg": "0.2", "stiffness_n_per_m": "1e9"})
    assert main(["controlsim", "range", "--controller", "dr", "--params", str(path)]) == 0
    assert "DR operational range" in capsys.readouterr().out
    assert main(["controlsim", "simulate", "--absorber", "passive", "--duration-s", "100",
                 "--params", str(path)]) == 2
    line = one_line(capsys.readouterr().err)
    assert "integration steps (samples x sub-steps)" in line and "exceeds the ceiling" in line
