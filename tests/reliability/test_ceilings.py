"""Every size or magnitude a parameter sets has a ceiling, checked before any work: a value
above it is a configuration error (exit 2) naming the ceiling, and nothing is written
(issue 15; the ceilings are vibroelasto._util.limits.LIMITS, docs/FORMATS.md "Ceilings")."""
import time

import pytest

from vibroelasto.cli import main

CASES = [
    # (arguments, message fragment); each of these ran out of memory, crashed or ran for
    # minutes to hours before its ceiling
    (["simulate", "--force", "1e17"], "amplitude_n=1e+17 exceeds the ceiling 100"),
    (["simulate", "--force", "50", "--duration", "0.2", "--lines", "4"],
     "the probe moves"),
    (["simulate", "--duration", "1e9"], "exceeds the ceiling 200000 on frames"),
    (["simulate", "--lines", "100000"], "n_lines=100000 exceeds the ceiling 1024"),
    (["controlsim", "tune", "--controller", "pi", "--frequency-hz", "1e9"],
     "frequency_hz=1e+09 exceeds the ceiling 10000"),
    (["controlsim", "tune", "--controller", "dr", "--frequency-hz", "10", "--branch",
      "1000000"], "branch=1e+06 exceeds the ceiling 50"),
    (["controlsim", "range", "--controller", "dr", "--grid-hz", "0.001"],
     "scan points)=99500 exceeds the ceiling 10000"),
    (["controlsim", "simulate", "--duration-s", "1e4"], "exceeds the ceiling 5e+06 on time"),
    (["controlsim", "simulate", "--dt-s", "1e-9"], "exceeds the ceiling 5e+06 on time"),
    (["controlsim", "simulate", "--amplitude-n", "nan"], "amplitude_n=nan must be finite"),
    # values that ran, and answered with aliasing, 1e299 mm or a silently ignored setting
    (["controlsim", "simulate", "--dt-s", "1"],
     "dt_s=1 samples the 10 Hz force 0.1 times per period; use dt_s <= 0.01 s"),
    (["controlsim", "simulate", "--amplitude-n", "1e300"],
     "amplitude_n=1e+300 exceeds the ceiling 100 on a force of the controlsim models"),
    (["controlsim", "simulate", "--excitation", "amplitude-step", "--change-at-s", "inf"],
     "step_time_s=inf must be finite"),
    (["controlsim", "simulate", "--absorber-only", "--absorber", "dr", "--dr-gain-factor",
      "1e300"], "dr_gain_factor=1e+300 must be in (0, 10]"),
    (["controlsim", "simulate", "--absorber-only", "--initial-absorber-mm", "1e9"],
     "initial_absorber_displacement_m=1e+06 exceeds the ceiling 0.02"),
    (["controlsim", "chart", "--controller", "pi", "--kind", "amplitude", "--friction-n",
      "1e9"], "friction_n=1e+09 exceeds the ceiling 100 on a force of the controlsim models"),
    (["simulate", "--excitation", "tone", "--frequency", "1e9"],
     "force steps (n_frames * steps_per_frame)=1e+11 exceeds the ceiling 2e+07"),
    (["simulate", "--excitation", "noise", "--band", "1e9"],
     "force steps (n_frames * steps_per_frame)=1e+11 exceeds the ceiling 2e+07"),
    (["simulate", "--probe-acceleration", "--accelerometer-noise", "1e300"],
     "accelerometer_noise_m_s2=1e+300 must be in [0, 100] m/s^2"),
    (["config", "--set", "ingest.chunk_frames=1000000000"],
     "chunk_frames=1e+09 exceeds the ceiling 1024 on frames per block read and written by "
     "ingest"),
    (["simulate", "--attenuation", "1e9"],
     "attenuation_db_per_cm_mhz=1000000000.0 must be in [0, 20] dB/cm/MHz"),
]


@pytest.mark.parametrize("args,fragment", CASES, ids=lambda a: " ".join(a)
                         if isinstance(a, list) else None)
def test_a_value_above_its_ceiling_is_refused_at_once(tmp_path, capsys, args, fragment):
    writes = args[0] == "simulate" or args[1] == "chart"      # tune and range write nothing
    out = ["--out", str(tmp_path / ("out.h5" if args[0] == "simulate" else "out.png"))]
    t0 = time.perf_counter()
    rc = main(args + (out if writes else []))
    assert rc == 2
    err = capsys.readouterr().err
    assert fragment in err and err.count("\n") == 1
    assert ("VIBROELASTO_LIMIT_" in err) == ("ceiling" in fragment or "moves" in fragment)
    assert time.perf_counter() - t0 < 20          # refused before the work, not after
    assert list(tmp_path.iterdir()) == []          # nothing written, no temporary left


def test_tracking_lengths_have_a_ceiling(tmp_path, capsys):
    from vibroelasto.errors import ConfigError
    from vibroelasto.tracking import TrackingParams

    with pytest.raises(ConfigError, match="window_m=1e\\+308 exceeds the ceiling 0.05"):
        TrackingParams(window_m=1e308)
    with pytest.raises(ConfigError, match="chunk_frames=1e\\+09 exceeds the ceiling 1024"):
        TrackingParams(chunk_frames=10 ** 9)


def test_a_ceiling_can_be_raised_for_the_process(monkeypatch):
    from vibroelasto.errors import ConfigError
    from vibroelasto.io.limits import max_array_bytes
    from vibroelasto.tracking import TrackingParams

    monkeypatch.setenv("VIBROELASTO_LIMIT_TRACK_CHUNK_FRAMES", "4096")
    assert TrackingParams(chunk_frames=2048).chunk_frames == 2048
    # one rule and one message for every ceiling's variable, a parameter's (exit 2 when a
    # value exceeds it) as a reader's (exit 1 when a file does)
    for var, value, kind in [("TRACK_CHUNK_FRAMES", "-1", "integer"),
                             ("TRACK_CHUNK_FRAMES", "2.5", "integer"),
                             ("TRACK_LENGTH_M", "inf", "number"),
                             ("ARRAY_BYTES", "lots", "integer")]:
        monkeypatch.setenv(f"VIBROELASTO_LIMIT_{var}", value)
        with pytest.raises(ConfigError, match=rf"environment variable VIBROELASTO_LIMIT_{var}="
                                              rf"'{value}' must be a positive {kind}: it sets "
                                              r"the ceiling on .*; unset it for the default"):
            TrackingParams(chunk_frames=2048) if var.startswith("TRACK") else max_array_bytes()
        monkeypatch.delenv(f"VIBROELASTO_LIMIT_{var}")
    monkeypatch.setenv("VIBROELASTO_LIMIT_ARRAY_BYTES", "2e9")      # a whole number, written
    assert max_array_bytes() == 2_000_000_000                        # as a float


def test_identification_iterations_and_filter_corners_have_bounds():
    from vibroelasto.errors import ConfigError
    from vibroelasto.identification import IdentificationParams

    with pytest.raises(ConfigError, match="max_iter=100000 exceeds the ceiling 10000"):
        IdentificationParams(method="msd-ls", max_iter=100000)
    with pytest.raises(ConfigError, match="max_iter=100000 exceeds the ceiling 10000"):
        IdentificationParams(method="fem", max_iter=100000)
    with pytest.raises(ConfigError, match="tol=0"):
        IdentificationParams(method="msd-ls", tol=0.0)
    with pytest.raises(ConfigError, match="cutoff_hz=0.0001 must be in"):
        IdentificationParams(method="msd-ls", cutoff_hz=1e-4)


@pytest.mark.parametrize("text, fragment", [
    ("youngs_modulus_pa = 1e308\n", "phantom.youngs_modulus_pa=1e+308 must be in [0.001, 1e+12]"),
    ("density_kg_m3 = 1e-30\n", "phantom.density_kg_m3=1e-30 must be in [1, 100000]"),
    ("[[inclusion]]\ndepth_m = 0.02\nlateral_m = 0.0\nradius_m = 1e300\n"
     "youngs_modulus_pa = 3e4\n",
     "inclusion.radius_m=1e+300 exceeds the ceiling 0.25 on a phantom's depth"),
    ("[[layer]]\ntop_m = 0.01\nbottom_m = 10.0\nyoungs_modulus_pa = 3e4\n",
     "layer bottom_m=10 exceeds the ceiling 0.25 on a phantom's depth"),
], ids=["modulus-1e308", "density-1e-30", "radius-1e300", "layer-10m"])
def test_a_phantom_of_values_no_tissue_has_is_refused(tmp_path, capsys, text, fragment):
    # a modulus of 1e308 Pa moved the tissue by NaN mm (and warned); a radius of 1e300 m
    # overflowed to an internal error (exit 3)
    phantom = tmp_path / "ph.toml"
    phantom.write_text(text)
    assert main(["simulate", "--phantom", str(phantom), "--duration", "0.2", "--lines", "4",
                 "--out", str(tmp_path / "s.h5")]) == 2
    err = capsys.readouterr().err
    assert fragment in err and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ph.toml"]
