"""Excitation forces: band-limited white noise, swept sine, multi-tone, tone, or a user array.

Every kind is scaled by ``amplitude_n``: the peak of a tone or a sweep; for noise and
multi-tone, the RMS is ``amplitude_n / sqrt(2)`` (the power of a tone of that amplitude).
A raised-cosine ramp of ``ramp_s`` starts the force smoothly from zero.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vibroelasto._util.limits import check_ceiling
from vibroelasto._util.validate import check_nonnegative, check_option, check_positive

EXCITATION_KINDS = ("noise", "sweep", "tone", "multitone", "array")


@dataclass(frozen=True)
class Excitation:
    """What drives the tissue.

    Parameters
    ----------
    kind : str
        ``noise`` (band-limited white noise, band ``[band_low_hz, band_high_hz]``, default
        5-30 Hz: below 5 Hz the probe on the hand, resonant at 1.9 Hz, would swing by
        millimetres),
        ``sweep`` (linear swept sine ``sweep_start_hz`` to ``sweep_stop_hz`` over
        ``sweep_s``, repeated), ``tone`` (``frequency_hz``), ``multitone``
        (``frequencies_hz`` with random phases), ``array`` (``samples_n`` at
        ``sample_rate_hz``, linearly interpolated; not scaled).
    amplitude_n : float
        Force scale, in N (see the module docstring). Default 0.5 N: the total force the
        exciter applies, which the probe feels as a reaction.
    """
    kind: str = "sweep"
    amplitude_n: float = 0.5
    band_low_hz: float = 5.0
    band_high_hz: float = 30.0
    sweep_start_hz: float = 5.0
    sweep_stop_hz: float = 25.0
    sweep_s: float = 10.0
    frequency_hz: float = 10.0
    frequencies_hz: tuple = (5.0, 10.0, 15.0, 20.0, 25.0)
    samples_n: np.ndarray | None = None
    sample_rate_hz: float | None = None
    ramp_s: float = 0.2

    def __post_init__(self):
        check_option("excitation kind", self.kind, EXCITATION_KINDS)
        check_nonnegative("amplitude_n", self.amplitude_n)
        check_ceiling("amplitude_n", self.amplitude_n, "exciter_force_n",
                      fix="the exciter's force in newtons")
        check_nonnegative("ramp_s", self.ramp_s)
        if self.kind == "noise":
            check_positive("band_high_hz", self.band_high_hz)
            if not 0 <= self.band_low_hz < self.band_high_hz:
                raise ValueError(f"band_low_hz={self.band_low_hz} must be in [0, "
                                 f"band_high_hz={self.band_high_hz})")
        if self.kind == "sweep":
            check_positive("sweep_start_hz", self.sweep_start_hz)
            check_positive("sweep_stop_hz", self.sweep_stop_hz)
            check_positive("sweep_s", self.sweep_s)
        if self.kind == "tone":
            check_positive("frequency_hz", self.frequency_hz)
        if self.kind == "multitone":
            object.__setattr__(self, "frequencies_hz", tuple(float(f) for f in
                                                             self.frequencies_hz))
            if not self.frequencies_hz:
                raise ValueError("multitone needs at least one frequency in frequencies_hz")
            for f in self.frequencies_hz:
                check_positive("frequencies_hz[...]", f)
        if self.kind == "array":
            if self.samples_n is None or self.sample_rate_hz is None:
                raise ValueError("an array excitation needs samples_n and sample_rate_hz")
            a = np.asarray(self.samples_n, dtype=float)
            if a.ndim != 1 or a.size < 2 or not np.all(np.isfinite(a)):
                raise ValueError("samples_n must be a 1-D array of >= 2 finite forces in N")
            check_positive("sample_rate_hz", self.sample_rate_hz)
            object.__setattr__(self, "samples_n", a)


    def max_frequency_hz(self, frame_rate_hz: float) -> float:
        """The highest frequency this excitation drives, Hz (an array: half the frame
        rate, all that a scan can see)."""
        if self.kind == "noise":
            return float(self.band_high_hz)
        if self.kind == "sweep":
            return float(max(self.sweep_start_hz, self.sweep_stop_hz))
        if self.kind == "tone":
            return float(self.frequency_hz)
        if self.kind == "multitone":
            return float(max(self.frequencies_hz))
        return 0.5 * float(frame_rate_hz)


@dataclass(frozen=True)
class ForceSignal:
    """A sampled force.

    Attributes
    ----------
    time_s : (T,) sample instants ``k dt``, in seconds; the force holds over each step.
    force_n : (T,) force pushing the skin (into the tissue), in N.
    instantaneous_frequency_hz : (T,) array or None; the sweep's frequency at each instant
        (for retuning an active absorber), or a tone's constant frequency.
    """
    time_s: np.ndarray
    force_n: np.ndarray
    instantaneous_frequency_hz: np.ndarray | None = None


def make_force(exc: Excitation, n_steps: int, dt_s: float, *, rng: np.random.Generator
               ) -> ForceSignal:
    """Sample the excitation at ``n_steps`` instants ``k dt_s``."""
    dt = check_positive("dt_s", dt_s)
    n = int(n_steps)
    t = np.arange(n) * dt
    inst = None
    if exc.kind == "tone":
        f = exc.amplitude_n * np.sin(2 * np.pi * exc.frequency_hz * t)
        inst = np.full(n, exc.frequency_hz)
    elif exc.kind == "sweep":
        tau = np.mod(t, exc.sweep_s)
        rate = (exc.sweep_stop_hz - exc.sweep_start_hz) / exc.sweep_s
        # phase = 2 pi (f0 tau + rate tau^2 / 2); frequency f0 + rate tau
        f = exc.amplitude_n * np.sin(2 * np.pi * (exc.sweep_start_hz * tau + 0.5 * rate * tau ** 2))
        inst = exc.sweep_start_hz + rate * tau
    elif exc.kind == "multitone":
        phases = rng.uniform(0, 2 * np.pi, len(exc.frequencies_hz))
        f = sum(np.sin(2 * np.pi * fr * t + ph) for fr, ph in zip(exc.frequencies_hz, phases))
        f = f * exc.amplitude_n / np.sqrt(len(exc.frequencies_hz))
    elif exc.kind == "noise":
        # white Gaussian noise, band-limited exactly in the DFT domain
        w = rng.standard_normal(n)
        spec = np.fft.rfft(w)
        freq = np.fft.rfftfreq(n, dt)
        spec[(freq < exc.band_low_hz) | (freq > exc.band_high_hz)] = 0
        spec[0] = 0
        f = np.fft.irfft(spec, n)
        rms = np.sqrt(np.mean(f ** 2))
        f = f * (exc.amplitude_n / np.sqrt(2) / rms) if rms > 0 else f
    else:  # array
        src_t = np.arange(exc.samples_n.size) / exc.sample_rate_hz
        if t[-1] > src_t[-1] + 1e-12:
            raise ValueError(f"the array excitation lasts {src_t[-1]:g} s, shorter than the "
                             f"{t[-1]:g} s simulated; give more samples or a shorter duration")
        f = np.interp(t, src_t, exc.samples_n)
    if exc.ramp_s > 0 and exc.kind != "array":
        ramp = np.clip(t / exc.ramp_s, 0, 1)
        f = f * 0.5 * (1 - np.cos(np.pi * ramp))
    return ForceSignal(time_s=t, force_n=np.asarray(f, float), instantaneous_frequency_hz=inst)
