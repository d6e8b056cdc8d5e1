"""Excitation forces on the probe, sampled every ``dt_s`` from t = 0.

Every generator returns an :class:`Excitation` with the force and, where it has one, the
instantaneous frequency (which a controller can be retuned to). Phases are integrated from the
instantaneous frequency, so a frequency step or sweep is phase-continuous.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vibroelasto._util.limits import check_ceiling
from vibroelasto._util.validate import check_nonnegative, check_positive
from vibroelasto.errors import ConfigError


@dataclass(frozen=True)
class Excitation:
    time_s: np.ndarray                       # (n,)
    force_n: np.ndarray                      # (n,), positive into the tissue
    frequency_hz: np.ndarray | None          # (n,) instantaneous frequency, None for noise
    amplitude_n: np.ndarray | None           # (n,) instantaneous amplitude, None for noise
    dt_s: float


#: The fewest samples per period of a sine force: the force is held constant over each
#: sample interval, and the residual amplitude is read as the peak over one period.
SAMPLES_PER_PERIOD = 10


def _time(duration_s, dt_s):
    check_positive("duration_s", duration_s)
    check_positive("dt_s", dt_s)
    check_ceiling("duration_s / dt_s (steps)", duration_s / dt_s, "controlsim_steps",
                  fix="a shorter run or a longer dt_s")
    n = int(round(duration_s / dt_s))
    if n < 2:
        raise ConfigError(f"duration_s={duration_s} with dt_s={dt_s} gives fewer than 2 samples")
    return np.arange(n) * dt_s


def _sine(t, f, a, dt):
    for name, v in (("amplitude_n", a), ("frequency_hz", f)):
        if not np.all(np.isfinite(v)):
            raise ConfigError(f"{name}={float(np.ravel(v)[~np.isfinite(np.ravel(v))][0])!r} "
                              "must be finite")
    f_max = float(np.max(np.abs(f)))
    check_ceiling("frequency_hz", f_max, "controlsim_frequency_hz", fix="a frequency in Hz")
    check_ceiling("amplitude_n", float(np.max(np.abs(a))), "controlsim_force_n",
                  fix="a force in N")
    if f_max * dt > 1 / SAMPLES_PER_PERIOD:   # the force is held over each sample
        raise ConfigError(f"dt_s={dt:g} samples the {f_max:g} Hz force "
                          f"{1 / (f_max * dt):.3g} times per period; use dt_s <= "
                          f"{1 / (SAMPLES_PER_PERIOD * f_max):.3g} s ({SAMPLES_PER_PERIOD} "
                          "samples per period at least)")
    phase = 2 * np.pi * np.concatenate([[0.0], np.cumsum(f[:-1]) * dt])
    return Excitation(time_s=t, force_n=a * np.sin(phase), frequency_hz=f, amplitude_n=a, dt_s=dt)


def tone(frequency_hz: float, *, amplitude_n: float = 1.0, duration_s: float = 10.0,
         dt_s: float = 1e-4) -> Excitation:
    """A sine of constant frequency and amplitude."""
    t = _time(duration_s, dt_s)
    check_positive("frequency_hz", frequency_hz)
    return _sine(t, np.full(t.size, float(frequency_hz)), np.full(t.size, float(amplitude_n)), dt_s)


def frequency_step(f1_hz: float, f2_hz: float, *, step_time_s: float, amplitude_n: float = 1.0,
                   duration_s: float = 10.0, dt_s: float = 1e-4) -> Excitation:
    """Frequency f1 before ``step_time_s``, f2 after (thesis Fig 4.10 a1)."""
    t = _time(duration_s, dt_s)
    check_positive("f1_hz", f1_hz)
    check_positive("f2_hz", f2_hz)
    check_nonnegative("step_time_s", step_time_s)
    f = np.where(t < step_time_s, float(f1_hz), float(f2_hz))
    return _sine(t, f, np.full(t.size, float(amplitude_n)), dt_s)


def amplitude_step(frequency_hz: float, a1_n: float, a2_n: float, *, step_time_s: float,
                   duration_s: float = 10.0, dt_s: float = 1e-4) -> Excitation:
    """Amplitude a1 before ``step_time_s``, a2 after, at one frequency (Fig 4.10 b1)."""
    t = _time(duration_s, dt_s)
    check_positive("frequency_hz", frequency_hz)
    check_nonnegative("step_time_s", step_time_s)
    a = np.where(t < step_time_s, float(a1_n), float(a2_n))
    return _sine(t, np.full(t.size, float(frequency_hz)), a, dt_s)


def linear_sweep(f0_hz: float, f1_hz: float, *, start_s: float = 0.0, amplitude_n: float = 1.0,
                 duration_s: float = 10.0, dt_s: float = 1e-4) -> Excitation:
    """Constant f0 until ``start_s``, then linear in time to f1 at the end (Fig 4.10 c1)."""
    t = _time(duration_s, dt_s)
    check_positive("f0_hz", f0_hz)
    check_positive("f1_hz", f1_hz)
    check_nonnegative("start_s", start_s)
    end = t[-1]
    frac = np.clip((t - start_s) / max(end - start_s, dt_s), 0.0, 1.0)
    f = f0_hz + (f1_hz - f0_hz) * frac
    return _sine(t, f, np.full(t.size, float(amplitude_n)), dt_s)


def amplitude_ramp(frequency_hz: float, a0_n: float, a_start_n: float, a_end_n: float, *,
                   start_s: float, duration_s: float = 10.0, dt_s: float = 1e-4) -> Excitation:
    """Amplitude a0 until ``start_s``; from there linear from a_start to a_end at the end
    (Fig 4.10 d1: 1 N, then 2 N rising to 8 N)."""
    t = _time(duration_s, dt_s)
    check_positive("frequency_hz", frequency_hz)
    check_nonnegative("start_s", start_s)
    frac = np.clip((t - start_s) / max(t[-1] - start_s, dt_s), 0.0, 1.0)
    a = np.where(t < start_s, float(a0_n), a_start_n + (a_end_n - a_start_n) * frac)
    return _sine(t, np.full(t.size, float(frequency_hz)), a, dt_s)


def band_noise(*, band_hz: float, rms_n: float = 1.0, duration_s: float = 10.0,
               dt_s: float = 1e-4, seed: int = 0) -> Excitation:
    """Gaussian white noise low-passed to ``band_hz`` (brick-wall in the DFT), scaled to ``rms_n``."""
    t = _time(duration_s, dt_s)
    check_positive("band_hz", band_hz)
    check_ceiling("rms_n", check_nonnegative("rms_n", rms_n), "controlsim_force_n",
                  fix="a force in N")
    rng = np.random.default_rng(seed)
    spec = np.fft.rfft(rng.standard_normal(t.size))
    spec[np.fft.rfftfreq(t.size, dt_s) > band_hz] = 0.0
    x = np.fft.irfft(spec, n=t.size)
    x *= rms_n / np.sqrt(np.mean(x * x))
    return Excitation(time_s=t, force_n=x, frequency_hz=None, amplitude_n=None, dt_s=dt_s)


def user_force(force_n, *, dt_s: float, frequency_hz=None) -> Excitation:
    """Wrap a user's force record (and optionally its instantaneous frequency)."""
    f = np.asarray(force_n, dtype=float)
    if f.ndim != 1 or f.size < 2:
        raise ConfigError(f"force_n must be 1-D with at least 2 samples, not shape {f.shape}")
    check_positive("dt_s", dt_s)
    fr = None if frequency_hz is None else np.broadcast_to(
        np.asarray(frequency_hz, float), f.shape).copy()
    return Excitation(time_s=np.arange(f.size) * dt_s, force_n=f, frequency_hz=fr,
                      amplitude_n=None, dt_s=dt_s)


#: The four excitations of thesis Fig 4.10 (Tables 4.1-4.2), with the time Table 4.3 compares at.
SCENARIOS = {
    "fig4.10a": ("frequency step 4.8 -> 4.1 Hz at 4 s, 1 N", 7.0,
                 lambda dt: frequency_step(4.8, 4.1, step_time_s=4.0, dt_s=dt)),
    "fig4.10b": ("amplitude step 1 -> 1.5 N at 4 s, 4.3 Hz", 7.0,
                 lambda dt: amplitude_step(4.3, 1.0, 1.5, step_time_s=4.0, dt_s=dt)),
    "fig4.10c": ("6 Hz to 4 s, then linear to 4 Hz at 10 s, 1 N", 10.0,
                 lambda dt: linear_sweep(6.0, 4.0, start_s=4.0, dt_s=dt)),
    "fig4.10d": ("1 N to 4 s, then 2 N rising linearly to 8 N at 10 s, 4.2 Hz", 7.0,
                 lambda dt: amplitude_ramp(4.2, 1.0, 2.0, 8.0, start_s=4.0, dt_s=dt)),
}


def scenario(name: str, *, dt_s: float = 1e-4) -> tuple[Excitation, float]:
    """The excitation of a Fig 4.10 scenario and the time (s) Table 4.3 reads the amplitude at."""
    try:
        _, t_read, make = SCENARIOS[name]
    except KeyError:
        raise ConfigError(f"{name=} is not a scenario; choose one of {sorted(SCENARIOS)}") from None
    return make(dt_s), t_read
