"""Ceilings on the sizes and magnitudes a parameter sets, checked before anything is
allocated or computed, and the one reader of every ceiling's environment variable
(docs/FORMATS.md, "Ceilings").

Each ceiling is far beyond any realistic value (so that no real scan meets one) and below
what would exhaust a workstation's memory, disk or patience. A value above one is a
configuration error (exit 2) naming the ceiling and how to raise it: the environment
variable ``VIBROELASTO_LIMIT_<NAME>`` (``NAME`` upper case) sets a different ceiling for
the process, for a user who really means it. The readers' limits on what a file declares
(:mod:`vibroelasto.io.limits`: an input error, exit 1, when a file exceeds one) are set by
variables of the same prefix, read by the same :func:`env_override`.
"""
from __future__ import annotations

import math
import os

from vibroelasto._util.validate import shorten
from vibroelasto.errors import ConfigError

#: The prefix of every ceiling's and limit's environment variable.
ENV_PREFIX = "VIBROELASTO_LIMIT_"

#: name -> (ceiling, what it bounds and why it is enough)
LIMITS = {
    "track_length_m": (0.05, "a tracking window, search range or jump (5 cm: deeper than "
                             "most images)"),
    "track_chunk_frames": (1024, "frames per tracking block (memory grows with it)"),
    "ingest_chunk_frames": (1024, "frames per block read and written by ingest and convert "
                                  "(memory grows with it)"),
    "exciter_force_n": (100.0, "the exciter's force amplitude (hand-held exciters give "
                               "0.1-10 N)"),
    "motion_m": (0.02, "the simulated probe and tissue motion (20 mm, a hand's reach; the "
                       "models are for small motion: elastography moves tissue by "
                       "micrometres to a millimetre)"),
    "scan_frames": (200_000, "frames of a simulated scan"),
    "scan_frame_rate_hz": (20_000.0, "frames per second of a simulated scan (20 kHz: "
                                     "plane-wave imaging's fastest)"),
    "force_steps": (20_000_000, "steps of a simulation's force (160 MB per record)"),
    "scan_lines": (1024, "A-lines of a simulated scan"),
    "phantom_depth_m": (0.25, "a phantom's depth"),
    "chain_elements": (2000, "elements of a chain per line"),
    "output_bytes": (64 * 2 ** 30, "the RF a simulation writes (64 GiB)"),
    "controlsim_steps": (5_000_000, "time steps of a controlsim run (about 300 MB of records)"),
    "controlsim_frequency_hz": (1e4, "a controlsim frequency: tuning, scan or chart edge "
                                     "(10 kHz; the absorber works at 1-100 Hz)"),
    "controlsim_branch": (50, "the delayed resonator's delay branch"),
    "controlsim_force_n": (100.0, "a force of the controlsim models: an excitation's "
                                  "amplitude, a Coulomb friction (hand-held devices give "
                                  "0.01-10 N)"),
    "controlsim_grid_points": (10_000, "points of a frequency scan (about 1 ms each)"),
    "identify_iterations": (10_000, "iterations of an iterative fit"),
    "fem_elements": (200_000, "elements of the simulated continuum (about 800,000 "
                              "unknowns; its factorisation takes about a GB)"),
    "fem_step_unknowns": (10_000_000_000, "time steps x unknowns of the simulated "
                                          "continuum (each step is a solve over every "
                                          "unknown, about 150 ns each: 1e10 is about half "
                                          "an hour)"),
}


def env_override(name: str, default, *, integer: bool, what: str):
    """The ceiling (or limit) ``name`` for this process: the value of the environment
    variable ``VIBROELASTO_LIMIT_<NAME>`` when it is set and not empty, else ``default``.

    One rule for every such variable: a finite number > 0 (``2e9`` as well as
    ``2000000000``), and a whole number below 2**63 where the ceiling counts something
    (``integer``: bytes, frames, steps). Anything else is a :class:`ConfigError` (exit 2)
    naming the variable and ``what`` it bounds. Read at every call, so that a caller (or a
    test) may change it at any time.
    """
    var = ENV_PREFIX + name.upper()
    text = os.environ.get(var, "").strip()
    if not text:
        return default
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v > 0 and (not integer or (v.is_integer() and v < 2 ** 63))):
        raise ConfigError(f"environment variable {var}={shorten(text)} must be a positive "
                          f"{'integer' if integer else 'number'}: it sets the ceiling on "
                          f"{what}; unset it for the default {default:,}")
    return int(v) if integer else v


def limit(name: str) -> float:
    """The ceiling ``name`` (LIMITS), or the value of ``VIBROELASTO_LIMIT_<NAME>``."""
    ceiling, why = LIMITS[name]
    return env_override(name, ceiling, integer=isinstance(ceiling, int), what=why)


def check_ceiling(what: str, value, name: str, *, fix: str | None = None) -> None:
    """Raise a ConfigError if ``value`` (a finite number, already checked) exceeds the
    ceiling ``name``."""
    ceiling = limit(name)
    if abs(float(value)) > ceiling:
        _, why = LIMITS[name]
        raise ConfigError(
            f"{what}={float(value):.6g} exceeds the ceiling {ceiling:.6g} on {why}"
            + (f"; {fix}" if fix else "")
            + f" (set VIBROELASTO_LIMIT_{name.upper()} to raise the ceiling)")
