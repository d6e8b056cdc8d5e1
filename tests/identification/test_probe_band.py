"""Finding the unknown probe's band from the tracked motion (probe_band.py, probe="auto").

Motion: the thesis presets (vibroelasto.data, 6-node chain, k/m = 3e5, k/b = 500, force
white to 15 Hz, 1 kHz, 10 s) with 0.3 um RMS white tracking noise on every node, and the
independent chain of tests/_chain.py with a probe pushed back by the vibrator's reaction.
Targets from the issue: stiffness 2 %, damping 10 %, mass 25 %.
"""
import numpy as np
import pytest

from tests.identification._chain import band_noise, simulate_chain, thesis_chain
from tests.identification._params import chain_params
from vibroelasto.data import thesis_preset
from vibroelasto.identification import identify_array
from vibroelasto.identification.probe_band import detect_probe_band

NOISE_M = 0.3e-6


def _preset(name, seed, **kw):
    cm = thesis_preset(name, seed=seed, **kw)
    rng = np.random.default_rng(100 + seed)
    y = cm.relative_displacement_m + NOISE_M * rng.standard_normal(cm.relative_displacement_m.shape)
    m, b, k = cm.mass_kg, cm.damping_n_s_per_m, cm.stiffness_n_per_m
    n = len(m)
    truth = {"stiffness": k[:n - 1] / k[0], "damping": b[:n - 1] / k[0],
             "mass": m[1:n - 1] / k[0]}
    return y[:, None, :], 1.0 / cm.dt_s, truth


def _errors(res, truth):
    return {"stiffness": float(np.max(np.abs(res.stiffness[:, 0] / truth["stiffness"] - 1))),
            "damping": float(np.max(np.abs(res.damping[:, 0] / truth["damping"] - 1))),
            "mass": float(np.max(np.abs(res.mass[1:, 0] / truth["mass"] - 1)))}


def _identify(y, fs, **kw):
    return identify_array(y, frame_rate_hz=fs, depth_m=np.arange(y.shape[2]) * 1e-3,
                          params=chain_params(**kw))


@pytest.mark.parametrize("name, tone_hz", [("5.1.4-1mm", 15.0), ("5.1.4-0.2mm", 15.0),
                                           ("5.2.2", 1.0)])
def test_the_presets_probe_tone_is_found(name, tone_hz):
    y, fs, _ = _preset(name, seed=1)
    dec = detect_probe_band(y, fs)
    # construction: the preset's probe is a single tone at tone_hz
    assert len(dec.bands_hz) == 1, dec.reason
    lo, hi = dec.bands_hz[0]
    assert lo < tone_hz < hi and hi - lo <= 4.0
    assert dec.evidence["peaks"][0]["share"] > 0.999           # equal amplitude and phase


@pytest.mark.parametrize("name", ["5.1.4-1mm", "5.1.4-0.2mm"])
@pytest.mark.parametrize("method", ["msd-vp", "msd-ls"])
def test_default_run_meets_the_targets_without_a_probe_record(name, method):
    y, fs, truth = _preset(name, seed=2)
    res = _identify(y, fs, method=method)                      # probe="auto", kalman 20 Hz
    assert res.probe.band_source == "detected"
    e = _errors(res, truth)
    assert e["stiffness"] < 0.02 and e["damping"] < 0.10 and e["mass"] < 0.25, e
    assert res.converged and res.line_converged.all()


def test_stationary_probe_claims_no_band_and_is_taken_as_stationary():
    y, fs, truth = _preset("5.1.4-1mm", seed=3, probe_amplitude_m=0.0)
    dec = detect_probe_band(y, fs)
    assert not dec.claimed and "no narrowband" in dec.reason
    # what is left after conditioning on the compression is tissue motion whose amplitude
    # falls with depth: its common share stays below the 0.98 threshold
    assert dec.evidence["max_share_above_snr"] < 0.98 and dec.evidence["peaks"] == []
    res = _identify(y, fs, method="msd-vp")
    assert res.probe.model == "stationary"
    assert res.probe.band_source == "none"
    e = _errors(res, truth)
    assert e["stiffness"] < 0.02 and e["damping"] < 0.10 and e["mass"] < 0.25, e
    # the free model (the thesis's) on the same data: degenerate, and its own standard
    # errors say damping is unsupported
    free = _identify(y, fs, method="msd-vp", probe="unknown")
    assert np.nanmax(free.relative_se["damping"]) > 0.1


@pytest.fixture(scope="module")
def reaction():
    """tests/_chain.py's thesis chain, 500 frames/s, 4 s; a 0.5 kg probe on the hand's
    200 N/m, 5 N s/m pushed back by the vibrator's reaction (as test_tf.py)."""
    rng = np.random.default_rng(5)
    dt, n, sub = 1 / 500.0, 2000, 10
    m, b, k = thesis_chain()
    f = band_noise((n + 500) * sub, dt / sub, 15.0, rng)
    x = simulate_chain(m, b, k, f, dt / sub, every=sub)[500:]
    scale = 1e-3 / x[:, 0].std()
    x *= scale
    probe = simulate_chain([0.5], [5.0], [200.0], -f * scale, dt / sub, every=sub)[500:, 0]
    tone = 1e-3 * np.sin(2 * np.pi * 15.0 * np.arange(n) * dt)
    noise = NOISE_M * rng.standard_normal(x.shape)
    truth = {"stiffness": k[:5] / k[0], "damping": b[:5] / k[0], "mass": m[1:5] / k[0]}
    return {"reaction": (x - probe[:, None] + noise)[:, None, :],
            "reaction + tone": (x - (probe + tone)[:, None] + noise)[:, None, :]}, truth


def test_reaction_driven_probe_band_holds_its_resonance_and_beats_free(reaction):
    cases, truth = reaction
    y = cases["reaction"]
    dec = detect_probe_band(y, 500.0)
    free = _errors(_identify(y, 500.0, method="msd-vp", probe="unknown"), truth)
    assert dec.claimed, dec.reason
    # the probe on the hand's spring (resonance sqrt(200 / 0.5) / 2 pi = 3.2 Hz) moves
    # mostly near that resonance; its motion there is only partly coherent with the
    # force at 1 Hz resolution, so the band is claimed: it must contain the
    # resonance and the fit must be no worse than free
    assert any(lo < 3.2 < hi for lo, hi in dec.bands_hz), dec.reason
    band = _errors(_identify(y, 500.0, method="msd-vp"), truth)
    for key in band:
        assert band[key] <= free[key], (band, free)
    assert band["stiffness"] < 0.02 and band["damping"] < 0.10 and band["mass"] < 0.25


def test_tone_on_a_reaction_driven_probe_is_no_worse_than_free(reaction):
    cases, truth = reaction
    y = cases["reaction + tone"]
    band = _identify(y, 500.0, method="msd-vp")
    assert band.probe.band_source == "detected"
    free = _identify(y, 500.0, method="msd-vp", probe="unknown")
    eb, ef = _errors(band, truth), _errors(free, truth)
    for key in eb:
        assert eb[key] <= ef[key], (eb, ef)
    assert eb["stiffness"] < 0.02                               # issue target for k


def test_tone_between_fourier_frequencies_is_held_by_the_slepian_sequences():
    # a 1 mm tone at 12.3 Hz in a 4 s record falls between the Fourier frequencies k / T;
    # without the Slepian sequences at the refined tone the damping error reached 180 %
    from tests.identification._chain import thesis_motion
    rel, _, truth, dt = thesis_motion(probe_amplitude_m=1e-3, probe_frequency_hz=12.3, seed=1)
    y = rel[:, None, :]
    dec = detect_probe_band(y, 1 / dt)
    assert len(dec.tones_hz) == 1 and abs(dec.tones_hz[0] - 12.3) < 0.1   # 8x padded bins
    res = _identify(y, 1 / dt, method="msd-vp")
    e = _errors(res, truth)
    assert e["stiffness"] < 0.02 and e["damping"] < 0.10 and e["mass"] < 0.25, e
