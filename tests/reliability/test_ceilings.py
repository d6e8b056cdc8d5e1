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
    from vibroelasto.tracking import TrackingParams

    monkeypatch.setenv("VIBROELASTO_LIMIT_TRACK_CHUNK_FRAMES", "4096")
    assert TrackingParams(chunk_frames=2048).chunk_frames == 2048
    monkeypatch.setenv("VIBROELASTO_LIMIT_TRACK_CHUNK_FRAMES", "-1")
    with pytest.raises(ConfigError, match="must be a positive number"):
        TrackingParams(chunk_frames=2048)


def test_identification_iterations_and_filter_corners_have_bounds():
    from vibroelasto.errors import ConfigError
    from vibroelasto.identification import IdentificationParams

    with pytest.raises(ConfigError, match="max_iter=100000 exceeds the ceiling 10000"):
        IdentificationParams(max_iter=100000)
    with pytest.raises(ConfigError, match="tol=0"):
        IdentificationParams(tol=0.0)
    with pytest.raises(ConfigError, match="cutoff_hz=0.0001 must be in"):
        IdentificationParams(cutoff_hz=1e-4)
