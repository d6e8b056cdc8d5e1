"""Transfer-function elasticity of a three-layer chain, simulated independently.

12 masses of a 1 cm^2 column (k = 250 N/m per element in the soft layers, 750 N/m in the
stiff middle layer, k/m = 3e5, k/b = 500), white-noise force to 15 Hz, 200 frames/s,
4000 frames (20 s), 0.3 um RMS tracking noise.
"""
import numpy as np
import pytest

from tests.identification._chain import simulate_chain, three_layer_motion
from tests.identification._params import chain_params
from vibroelasto.errors import InputError
from vibroelasto.identification import identify_array
from vibroelasto.identification.tf import transfer_functions

FS, N, SUB, NODES = 200.0, 4000, 10, 12


@pytest.fixture(scope="module")
def layered():
    rng = np.random.default_rng(3)
    x, k, f, scale = three_layer_motion(rng, frame_rate_hz=FS, n_frames=N, substeps=SUB)
    dt = 1 / FS
    t = np.arange(N) * dt
    # a hand-held probe of 0.5 kg on the hand's 200 N/m, 5 N s/m, pushed back by the
    # reaction to the vibrator's force (same force, opposite sign), simulated the same way
    probe_mass = simulate_chain([0.5], [5.0], [200.0], -f * scale, dt / SUB, every=SUB)[500:, 0]
    probes = {"stationary": 0 * t, "1 mm at 1 Hz": 1e-3 * np.sin(2 * np.pi * t),
              "reaction-driven": probe_mass}
    noise = {name: 0.3e-6 * rng.standard_normal(x.shape) for name in probes}
    rel = {name: (x - p[:, None] + noise[name])[:, None, :] for name, p in probes.items()}
    return rel, k[:NODES - 1] / k[0], probe_mass


def _tf(rel, **kw):
    return identify_array(rel, frame_rate_hz=FS, depth_m=np.arange(NODES) * 8e-3,
                          params=chain_params(method="tf", **kw))


def test_three_layer_stiffness_with_any_probe_motion(layered):
    rel, truth, probe_mass = layered
    assert np.abs(probe_mass).max() > 1e-4               # the reaction moves the probe
    answers = {}
    for name, r in rel.items():
        res = _tf(r)
        k = res.relative_stiffness[:, 0]
        np.testing.assert_allclose(k, truth, rtol=0.05, err_msg=name)   # issue: 5 %
        assert res.coherence.min() > 0.99
        answers[name] = k
    # same answer within noise: the probe cancels exactly in relative motion; what is left
    # is the independent tracking noise of each run (~0.5 % here)
    ref = answers["stationary"]
    for name, k in answers.items():
        np.testing.assert_allclose(k, ref, rtol=0.02, err_msg=name)


def test_transfer_functions_are_reported(layered):
    rel, _, _ = layered
    res = _tf(rel["stationary"])
    n_el = NODES - 1
    assert res.relative_stiffness.shape == (n_el, 1)
    # one axis order for every per-element array: (n_elements, n_lines, ...)
    assert res.transfer_magnitude.shape == (n_el, 1, res.frequency_hz.size)
    assert res.coherence_spectra.shape == res.transfer_magnitude.shape
    assert res.band_hz[0, 1] <= 5.0
    # construction: the reference signal is the sum of the element compressions, so by
    # linearity of the cross-spectrum sum_e H_e = 1 at every bin
    tfs = transfer_functions(rel["stationary"], FS)
    np.testing.assert_allclose(tfs.element_transfer.sum(axis=1)[:, 1:], 1.0, atol=1e-9)


def test_viscosity_fit_reports_what_the_data_cannot_support(layered):
    rel, _, _ = layered
    res = _tf(rel["stationary"], fit_viscosity=True)
    # with 0.3 um noise and the reference node's motion unknown per frequency, damping and
    # mass are not identifiable to 10 %: the fit says so (NaN + its relative errors)
    assert res.relative_se["damping"].shape == res.damping.shape == (NODES - 1, 1)
    unsupported = ~np.isfinite(res.damping)
    assert np.all(res.relative_se["damping"][unsupported] > 0.1)


def test_band_errors(layered):
    rel, _, _ = layered
    with pytest.raises(InputError, match="Nyquist"):
        _tf(rel["stationary"], band_hz=(1.0, 150.0))
    with pytest.raises(InputError, match="holds no frequency bin"):
        _tf(rel["stationary"][:200], band_hz=(0.05, 0.2))


def test_line_averaging_averages_the_lines_spectra_before_the_ratio():
    # construction: every line compresses its elements in fixed shares of one total
    # compression s(t) (white noise), d_e = c_e s; line l's shares c^(l) differ. Each line
    # alone: H_e = c_e^(l) exactly. With line_average=1 the spectra of lines l-1..l+1 are
    # averaged first, S_sd = mean c_e^(j) S_ss, so H_e is the mean of those lines' shares
    # (two lines at the image's sides, three inside)
    from vibroelasto.identification.tf import transfer_functions

    rng = np.random.default_rng(71)
    s = rng.standard_normal(2000)
    c = rng.uniform(0.1, 0.5, (4, 3))                  # (lines, elements)
    c /= c.sum(axis=1, keepdims=True)                  # shares of the total: sum_e c_e = 1
    d = s[:, None, None] * c[None]                     # (frames, lines, elements)
    # node positions from the compressions: y_0 = 0, y_{e+1} = y_e - d_e
    x = np.concatenate([np.zeros((2000, 4, 1)), -np.cumsum(d, axis=2)], axis=2)
    alone = transfer_functions(x, 100.0)
    np.testing.assert_allclose(np.abs(alone.element_transfer[:, :, 5]), c, rtol=1e-9)
    avg = transfer_functions(x, 100.0, line_average=1)
    expect = np.stack([c[max(l - 1, 0):l + 2].mean(axis=0) for l in range(4)])
    np.testing.assert_allclose(np.abs(avg.element_transfer[:, :, 5]), expect, rtol=1e-9)
