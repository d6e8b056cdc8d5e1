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


class ScattererPhantom:
    """A 2-D field of point scatterers imaged by a pulse: the RF of line ``l`` (lateral
    position ``l * pitch``) is ``sum_s a_s g(x_s - x_l) p(t - 2 z_s / c)``, with ``p`` a
    Gaussian-modulated cosine at ``f0_hz`` (``bandwidth`` the fractional -6 dB bandwidth of
    its spectrum, as :func:`spectrum`) and ``g`` a Gaussian beam of standard deviation
    ``beam_m``; evaluated at each scatterer's exact (off-grid) delay. A frame of moved
    tissue is the same scatterers at moved positions (:meth:`frame`), so the motion of
    every window is known by construction.

    Depths are from the probe face (sample 0 at depth 0); lateral positions from line 0.
    """

    def __init__(self, n_lines, n_samples, rng, *, pitch_m=0.2e-3, beam_m=0.3e-3,
                 density_per_mm2=60.0, margin_m=2e-3, f0_hz=F0_HZ, bandwidth=BANDWIDTH,
                 sampling_frequency_hz=FS_HZ, c_m_s=C_M_S):
        self.n_lines, self.n_samples = n_lines, n_samples
        self.pitch_m, self.beam_m = pitch_m, beam_m
        self.fs, self.c, self.f0 = sampling_frequency_hz, c_m_s, f0_hz
        self.dz = c_m_s / (2 * sampling_frequency_hz)
        width = (n_lines - 1) * pitch_m + 2 * margin_m
        depth = n_samples * self.dz + 2 * margin_m
        n = rng.poisson(density_per_mm2 * width * depth * 1e6)
        self.x = rng.uniform(-margin_m, width - margin_m, n)
        self.z = rng.uniform(-margin_m, depth - margin_m, n)
        self.a = rng.standard_normal(n)
        # the pulse's envelope: a Gaussian whose spectrum is 0.5 at f0 (1 +- bandwidth / 2)
        sigma_f = bandwidth * f0_hz / 2 / np.sqrt(2 * np.log(2))
        self.sigma_t = 1 / (2 * np.pi * sigma_f)

    def line_positions_m(self) -> np.ndarray:
        return np.arange(self.n_lines) * self.pitch_m

    def frame(self, displacement=None, *, rng=None, snr_db=None) -> np.ndarray:
        """RF ``(n_lines, n_samples)`` with each scatterer at ``(x, z) + displacement(x,
        z)`` (``displacement`` a function returning ``(dx_m, dz_m)``; None: at rest)."""
        x, z = self.x, self.z
        if displacement is not None:
            dx, dz = displacement(x, z)
            x, z = x + dx, z + dz
        half = int(np.ceil(4 * self.sigma_t * self.fs))
        taps = np.arange(-half, half + 1)
        out = np.zeros((self.n_lines, self.n_samples))
        t_s = z / self.dz                               # delay of each scatterer, samples
        for li, xl in enumerate(self.line_positions_m()):
            near = np.abs(x - xl) < 4 * self.beam_m
            amp = self.a[near] * np.exp(-0.5 * ((x[near] - xl) / self.beam_m) ** 2)
            t0 = t_s[near]
            k = np.floor(t0).astype(np.int64)[:, None] + taps[None, :]
            tau = (k - t0[:, None]) / self.fs
            v = amp[:, None] * np.exp(-0.5 * (tau / self.sigma_t) ** 2) * np.cos(
                2 * np.pi * self.f0 * tau)
            ok = (k >= 0) & (k < self.n_samples)
            np.add.at(out[li], k[ok], v[ok])
        out /= out.std()
        if snr_db is not None:
            out += 10 ** (-snr_db / 20) * band_noise(out.shape, rng)
        return out


def compression(strain, *, inclusion=None):
    """Axial displacement (metres, + deeper) of a medium compressed from the probe face
    (depth 0) by ``strain`` (0.05 = 5 %): ``u(z) = -strain z``. With ``inclusion = (x_m,
    z_m, radius_m, ratio)`` the strain inside the disc is ``ratio * strain`` (a stiffer
    inclusion), ``u(x, z) = -strain (z - (1 - ratio) L(x, z))`` with ``L`` the length of
    ``[0, z]`` inside the disc along the line at ``x``. Returns ``f(x, z) -> (0, u)``."""
    def u(x, z):
        x, z = np.asarray(x, float), np.asarray(z, float)
        inside = 0.0
        if inclusion is not None:
            xc, zc, r, ratio = inclusion
            h = np.sqrt(np.clip(r * r - (x - xc) ** 2, 0, None))
            inside = (1 - ratio) * np.clip(z - (zc - h), 0, 2 * h)
        return np.zeros_like(z), -strain * (np.clip(z, 0, None) - inside)
    return u


def slide(dx_m):
    """A lateral slide of every scatterer by ``dx_m`` (no axial motion)."""
    return lambda x, z: (np.full_like(x, dx_m), np.zeros_like(z))
