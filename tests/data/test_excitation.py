"""Excitation forces."""
import numpy as np
import pytest

from vibroelasto.data import Excitation, make_force

RNG = np.random.default_rng(0)


def test_sweep_frequency_and_amplitude():
    f = make_force(Excitation(kind="sweep", ramp_s=0.0), 10000, 1e-3, rng=RNG)
    # linear 5 -> 25 Hz over 10 s (thesis 2.3: 2 Hz/s)
    np.testing.assert_allclose(f.instantaneous_frequency_hz[[0, 5000]], [5.0, 15.0])
    assert np.abs(f.force_n).max() == pytest.approx(0.5, rel=1e-3)
    # the instantaneous frequency is the derivative of the phase: zero crossings near 10 s
    # are 1 / (2 * 25 Hz) = 20 ms apart
    zc = np.flatnonzero(np.diff(np.sign(f.force_n[9800:])) != 0)
    assert np.diff(zc).mean() == pytest.approx(20.0, rel=0.05)


def test_noise_band_and_rms():
    f = make_force(Excitation(kind="noise", band_low_hz=5, band_high_hz=15, amplitude_n=1.0,
                              ramp_s=0.0), 20000, 1e-3, rng=RNG).force_n
    assert np.sqrt(np.mean(f ** 2)) == pytest.approx(1 / np.sqrt(2))   # by scaling
    spec = np.abs(np.fft.rfft(f)) ** 2
    freq = np.fft.rfftfreq(len(f), 1e-3)
    outside = (freq < 5) | (freq > 15)
    assert spec[outside].sum() < 1e-20 * spec.sum()                   # exact DFT band


def test_tone_multitone_and_array():
    t = make_force(Excitation(kind="tone", frequency_hz=7.0, ramp_s=0.0), 1000, 1e-3, rng=RNG)
    np.testing.assert_allclose(t.force_n, 0.5 * np.sin(2 * np.pi * 7 * t.time_s), atol=1e-12)
    m = make_force(Excitation(kind="multitone", frequencies_hz=(5, 10, 20), ramp_s=0.0), 10000,
                   1e-3, rng=RNG).force_n
    # 3 tones of amplitude 0.5/sqrt(3): RMS 0.5/sqrt(2) over whole periods
    assert np.sqrt(np.mean(m ** 2)) == pytest.approx(0.5 / np.sqrt(2), rel=1e-3)
    a = make_force(Excitation(kind="array", samples_n=np.array([0.0, 1.0, 0.0]),
                              sample_rate_hz=1.0), 5, 0.5, rng=RNG).force_n
    np.testing.assert_allclose(a, [0, 0.5, 1, 0.5, 0])                 # linear interpolation
    with pytest.raises(ValueError, match="shorter than"):
        make_force(Excitation(kind="array", samples_n=np.zeros(3), sample_rate_hz=1.0), 10, 0.5,
                   rng=RNG)


def test_ramp_starts_from_zero():
    f = make_force(Excitation(kind="tone", ramp_s=0.2), 1000, 1e-3, rng=RNG)
    t = f.time_s
    # raised cosine 0.5 (1 - cos(pi t / 0.2)) times the 0.5 N tone (by construction)
    ramp = np.where(t < 0.2, 0.5 * (1 - np.cos(np.pi * t / 0.2)), 1.0)
    np.testing.assert_allclose(f.force_n, ramp * 0.5 * np.sin(2 * np.pi * 10 * t), atol=1e-12)


def test_bad_excitations():
    with pytest.raises(ValueError, match="kind='chirp' must be one of"):
        Excitation(kind="chirp")
    with pytest.raises(ValueError, match="band_low_hz=20 must be in"):
        Excitation(kind="noise", band_low_hz=20, band_high_hz=10)
    with pytest.raises(ValueError, match="needs samples_n"):
        Excitation(kind="array")
