"""RF speckle synthesis: spectrum, noise, speckle statistics, sub-sample motion."""
import numpy as np
import pytest
import scipy.signal

from vibroelasto.data import RFParams, RFRenderer, make_scatterers

N_NODES = 40
DL = 1e-3


def _renderer(params, n_lines=32, seed=0):
    sc = make_scatterers(params, n_lines=n_lines, tissue_depth_m=0.04,
                         rng=np.random.default_rng(seed))
    return RFRenderer(params, sc, node_spacing_m=DL, n_nodes=N_NODES,
                      n_samples=params.n_samples(0.04))


def _still(n_frames, n_lines=32):
    return np.zeros((n_frames, n_lines, N_NODES)), np.zeros(n_frames)


def _subsample_delay(a, b, up=64):
    """Delay of b relative to a (samples), from the cross-correlation upsampled ``up`` times
    in the frequency domain and refined with a parabola (resolution well below 1e-3)."""
    n = len(a)
    xa, xb = np.fft.rfft(a, 2 * n), np.fft.rfft(b, 2 * n)
    cc = np.fft.irfft(np.conj(xa) * xb, 2 * n * up)
    cc = np.roll(cc, n * up)
    i = int(np.argmax(cc))
    d = 0.5 * (cc[i - 1] - cc[i + 1]) / (cc[i - 1] - 2 * cc[i] + cc[i + 1])
    return (i + d - n * up) / up


def spectrum_centre_and_width(lines, sampling_frequency_hz):
    """Centre and -6 dB width (Hz) of the mean amplitude spectrum of ``lines``
    ``(n, n_samples)``, and the spectrum itself ``(freq, amp)``.

    The peak of a noisy spectrum is biased high, so a -6 dB crossing read against it is
    biased narrow; instead fit a parabola to log(amplitude) over the band (amplitude above
    a quarter of its peak): its vertex is the centre, its -6 dB width 2 sqrt(2 ln 2) sigma.
    """
    freq, psd = scipy.signal.welch(lines, fs=sampling_frequency_hz, nperseg=512, axis=-1)
    amp = np.sqrt(psd.mean(axis=0))
    band = amp >= 0.25 * amp.max()
    a, b, _ = np.polyfit(freq[band] / 1e6, np.log(amp[band]), 2)
    centre_hz = -b / (2 * a) * 1e6
    width_hz = 2 * np.sqrt(2 * np.log(2)) * np.sqrt(-1 / (2 * a)) * 1e6
    return centre_hz, width_hz, freq, amp


def test_pulse_spectrum_centre_and_bandwidth():
    p = RFParams(snr_db=None, dtype="float32", center_frequency_hz=5e6,
                 fractional_bandwidth=0.6, sampling_frequency_hz=40e6)
    rf = _renderer(p).frames(*_still(2)).astype(float)
    seg = rf[:1, :, 200:1900].reshape(-1, 1700)
    centre_hz, width_hz, freq, amp = spectrum_centre_and_width(seg, 40e6)
    # configured: centre 5 MHz, -6 dB width 0.6 * 5 MHz = 3 MHz
    assert centre_hz == pytest.approx(5e6, rel=0.05)
    assert width_hz == pytest.approx(3e6, rel=0.05)
    # and the direct -6 dB crossings against the peak agree to within the peak's bias
    above = freq[amp >= 0.5 * amp.max()]
    assert (above[0] + above[-1]) / 2 == pytest.approx(5e6, rel=0.05)


def test_snr_as_configured():
    clean = _renderer(RFParams(snr_db=None, dtype="float32")).frames(*_still(2))
    r = _renderer(RFParams(snr_db=20.0, dtype="float32"))
    noisy = r.frames(*_still(2), noise_seed=3)
    noise = noisy.astype(float) - clean
    snr_db = 20 * np.log10(np.sqrt(np.mean(clean[0].astype(float) ** 2)) / noise.std())
    # 2 x 32 x 2078 noise samples: the std is known to 0.3 %, i.e. 0.03 dB
    assert snr_db == pytest.approx(20.0, abs=0.1)
    assert abs(noise.mean()) < 0.01 * noise.std()
    # Gaussian: kurtosis 3 (its estimate from 133k samples scatters by about 0.013) and
    # P(|n| > 3 sigma) = 0.0027 (binomial scatter about 0.00014)
    z = (noise / noise.std()).ravel()
    assert np.mean(z ** 4) == pytest.approx(3.0, abs=0.06)
    assert np.mean(np.abs(z) > 3) == pytest.approx(0.0027, abs=0.0006)
    # white: neighbouring samples and the same sample of consecutive frames uncorrelated
    assert abs(np.corrcoef(noise[0, :, :-1].ravel(), noise[0, :, 1:].ravel())[0, 1]) < 0.015
    assert abs(np.corrcoef(noise[0].ravel(), noise[1].ravel())[0, 1]) < 0.015


def test_fully_developed_speckle_is_rayleigh():
    # envelope SNR mean/std of a Rayleigh law: sqrt(pi / (4 - pi)) = 1.913 (Wagner 1983)
    # Gaussian amplitudes at random depths give a compound-Gaussian field whose local power
    # varies with the scatterer count; it reaches the Rayleigh limit with many per cell
    # (about 1.8 at the default 10, 1.90 at 100 by our measurement)
    p = RFParams(snr_db=None, dtype="float32", scatterers_per_cell=100)
    rf = _renderer(p, n_lines=64).frames(*_still(1, n_lines=64))[0].astype(float)
    env = np.abs(scipy.signal.hilbert(rf[:, 100:-100], axis=1))
    ratio = env.mean() / env.std()
    # about 32 independent lines x 150 resolution cells: about 1 % scatter
    assert ratio == pytest.approx(np.sqrt(np.pi / (4 - np.pi)), rel=0.02)


@pytest.mark.parametrize("shift", [0.3, 1.37, -0.71])
def test_rigid_fractional_shift_recovered(shift):
    # moving the probe by -shift samples moves every echo by +shift samples (construction)
    p = RFParams(snr_db=None, dtype="float32")
    r = _renderer(p, n_lines=4)
    disp, probe = _still(2, n_lines=4)
    probe[1] = -shift * p.axial_step_m
    rf = r.frames(disp, probe).astype(float)
    for line in range(4):
        got = _subsample_delay(rf[0, line, 100:-100], rf[1, line, 100:-100])
        assert got == pytest.approx(shift, abs=0.01)


def test_tissue_motion_moves_scatterers_not_the_image():
    # a rigid tissue displacement u gives the same echo shift as a probe motion of -u
    p = RFParams(snr_db=None, dtype="float32")
    r = _renderer(p, n_lines=2)
    disp, probe = _still(2, n_lines=2)
    disp[1] = 0.8 * p.axial_step_m          # every node (the boundary is deeper than the window)
    rf = r.frames(disp, probe).astype(float)
    got = _subsample_delay(rf[0, 0, 100:1000], rf[1, 0, 100:1000])
    # node 0..39 all at +0.8 samples above 39 mm; interpolation to the fixed boundary at 40 mm
    assert got == pytest.approx(0.8, abs=0.01)


def test_int16_output_scaled_without_clipping():
    rf = _renderer(RFParams()).frames(*_still(2))
    assert rf.dtype == np.int16
    assert 1000 < np.abs(rf).max() < 32767


def test_bad_rf_params():
    with pytest.raises(ValueError, match="below sampling_frequency_hz/2"):
        RFParams(center_frequency_hz=25e6, sampling_frequency_hz=40e6)
    with pytest.raises(ValueError, match="amplitudes"):
        RFParams(amplitudes="uniform")


def test_out_of_plane_motion_decorrelates_as_the_elevational_beam():
    # amplitudes weighted by g(y - y_p), g Gaussian of FWHM F: the RF of two frames with
    # y_p = 0 and D correlates as int g(y) g(y - D) dy / int g^2 = exp(-2 ln 2 D^2 / F^2)
    # (scatterers uniform in elevation over +-1.5 F, where g has fallen to 0.002)
    fwhm = 1.5e-3
    shift = fwhm / 2
    axial = 1e-9                                  # negligible axial motion (5e-5 sample)
    p = RFParams(snr_db=None, dtype="float32", out_of_plane_fraction=shift / axial,
                 elevation_fwhm_m=fwhm)
    r = _renderer(p, n_lines=32)
    disp, probe = _still(2, n_lines=32)
    probe[1] = axial
    rf = r.frames(disp, probe).astype(float)
    rho = np.mean([np.corrcoef(rf[0, i, 100:-100], rf[1, i, 100:-100])[0, 1] for i in range(32)])
    # 32 lines x ~170 cells: the sample correlation scatters by about 0.01
    assert rho == pytest.approx(np.exp(-2 * np.log(2) * (shift / fwhm) ** 2), abs=0.03)


def test_attenuation_and_tgc():
    # two-way amplitude 10^(-2 alpha f0 z / 20): 0.5 dB/(cm MHz) x 5 MHz x 2 x 3 cm = 15 dB
    p = RFParams(snr_db=None, dtype="float32", attenuation_db_per_cm_mhz=0.5)
    rf = _renderer(p, n_lines=64).frames(*_still(1, n_lines=64))[0].astype(float)
    dz = p.axial_step_m
    shallow = rf[:, int(0.004 / dz):int(0.006 / dz)].std()     # around 5 mm
    deep = rf[:, int(0.034 / dz):int(0.036 / dz)].std()        # around 35 mm
    # 64 lines x ~9 cells per 2 mm band: the RMS ratio scatters by about 0.3 dB
    assert 20 * np.log10(shallow / deep) == pytest.approx(15.0, abs=1.0)
    p = RFParams(snr_db=None, dtype="float32", attenuation_db_per_cm_mhz=0.5, tgc=True)
    rf = _renderer(p, n_lines=64).frames(*_still(1, n_lines=64))[0].astype(float)
    shallow = rf[:, int(0.004 / dz):int(0.006 / dz)].std()
    deep = rf[:, int(0.034 / dz):int(0.036 / dz)].std()
    assert 20 * np.log10(shallow / deep) == pytest.approx(0.0, abs=1.0)
