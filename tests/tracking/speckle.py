"""A compact speckle RF generator for the tracking tests and benchmark (independent of
vibroelasto.data): band-limited random echoes with a Gaussian spectrum, shifted exactly
by spectral phase ramps, or warped by a smooth displacement field."""
from __future__ import annotations

import numpy as np

FS_HZ = 40e6        # sampling frequency
F0_HZ = 5e6         # transducer centre frequency
BANDWIDTH = 0.6     # fractional -6 dB bandwidth of the echo amplitude spectrum
C_M_S = 1540.0
#: The sample grid of these signals as the tracker takes it.
GEOMETRY = {"sampling_frequency_hz": FS_HZ, "speed_of_sound_m_s": C_M_S}


def spectrum(n: int, *, sampling_frequency_hz=FS_HZ, f0_hz=F0_HZ,
             bandwidth=BANDWIDTH) -> np.ndarray:
    """Gaussian amplitude spectrum on rfftfreq(n): 0.5 at f0 (1 +- bandwidth / 2)."""
    f = np.fft.rfftfreq(n, 1 / sampling_frequency_hz)
    sigma = bandwidth * f0_hz / 2 / np.sqrt(2 * np.log(2))
    return np.exp(-((f - f0_hz) ** 2) / (2 * sigma ** 2))


def band_noise(shape, rng, **kw) -> np.ndarray:
    """Zero-mean noise with the echo spectrum, unit RMS, along the last axis."""
    n = shape[-1]
    x = np.fft.irfft(np.fft.rfft(rng.standard_normal(shape), axis=-1) * spectrum(n, **kw),
                     n=n, axis=-1)
    return x / x.std(axis=-1, keepdims=True)


def shifted_pair(shape, shift_samples, rng, *, snr_db=None, **kw):
    """Speckle lines ``a`` and ``b`` with ``b(t) = a(t - shift)`` exactly (circular).

    ``shift_samples`` broadcasts against ``shape[:-1]``. With ``snr_db`` each line gets
    its own band-limited noise at that amplitude SNR (RMS signal / RMS noise).
    """
    n = shape[-1]
    spec = np.fft.rfft(band_noise(shape, rng, **kw), axis=-1)
    f = np.fft.rfftfreq(n)
    ramp = np.exp(-2j * np.pi * f * np.asarray(shift_samples, float)[..., None])
    a = np.fft.irfft(spec, n=n, axis=-1)
    b = np.fft.irfft(spec * ramp, n=n, axis=-1)
    if snr_db is not None:
        g = 10 ** (-snr_db / 20)
        a = a + g * band_noise(shape, rng, **kw)
        b = b + g * band_noise(shape, rng, **kw)
    return a, b


class WarpedSpeckle:
    """Speckle of a medium whose material at depth z0 (samples) moves to z0 + u(z0).

    A reference line is built at ``upsample`` x the sampling rate; a frame samples it at
    the material coordinate of each sample (inverse of the monotonic map z0 -> z0 + u).
    """

    def __init__(self, n_lines, n_samples, rng, *, upsample=16, margin=160, **kw):
        self.n_lines, self.n_samples, self.margin = n_lines, n_samples, margin
        n_ref = n_samples + 2 * margin
        ref = band_noise((n_lines, n_ref), rng, **kw)
        self.fine = np.fft.irfft(np.fft.rfft(ref, axis=-1), n=n_ref * upsample,
                                 axis=-1) * upsample
        self.fine_z = (np.arange(n_ref * upsample) / upsample) - margin
        self.kw = kw

    def frame(self, u_samples, rng=None, snr_db=None) -> np.ndarray:
        """RF (n_lines, n_samples) for material displacement ``u_samples`` given on the
        material grid ``self.fine_z`` ((n_lines, len(fine_z)) or broadcastable)."""
        z = np.arange(self.n_samples, dtype=float)
        out = np.empty((self.n_lines, self.n_samples))
        u = np.broadcast_to(u_samples, (self.n_lines, self.fine_z.size))
        for li in range(self.n_lines):
            z0 = np.interp(z, self.fine_z + u[li], self.fine_z)   # material at each sample
            out[li] = np.interp(z0, self.fine_z, self.fine[li])
        if snr_db is not None:
            out += 10 ** (-snr_db / 20) * band_noise(out.shape, rng, **self.kw)
        return out
