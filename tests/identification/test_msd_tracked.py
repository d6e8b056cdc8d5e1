"""MSD identification of motion as a tracker delivers it: drift, jitter, elements that span
several of the tissue's masses, probe records as displacement or acceleration, and the
motion's reference.

Motion: an independent 24-mass chain (tests/identification/_chain.py, exact zero-order-hold
simulation, nothing from vibroelasto), 1 mm apart, the middle third 3x stiffer, damping
k/500, first mode near 15 Hz, driven by band noise to 25 Hz at 500 frames/s for 4 s and
scaled to 0.2 mm RMS at the skin; the probe moves by 0.3 mm at 7.3 Hz plus 0.2 mm at
1.1 Hz. Identified with elements of 4 masses (node stride 4), whose true relative
stiffness is the series combination of the chain's springs between two nodes (and the
damping the same multiple of it, every spring having b = k / 500).
The tracker's error is modelled as the issue measured it on tracked RF: a random walk of
0.25 um per frame pair in every window (accumulated motion), independent between windows.
"""
import numpy as np
import pytest

from tests.identification._chain import band_noise, simulate_chain
from vibroelasto.errors import ConfigError, PhysicalRangeError, SchemaError
from vibroelasto.identification import IdentificationParams, identify_array

FS = 500.0
N_MASSES = 24
N_LINES = 8
STRIDE = 4
W1, A1, W2, A2 = 2 * np.pi * 7.3, 0.3e-3, 2 * np.pi * 1.1, 0.2e-3


@pytest.fixture(scope="module")
def chain():
    n = N_MASSES
    m = np.full(n, 1e-4)
    k = np.full(n, 1e-4 * (2 * np.pi * 15 * 2 * n / np.pi) ** 2)   # f1 = sqrt(k/m) pi/(2n)
    k[8:16] *= 3
    b = k / 500
    sub = 8
    rng = np.random.default_rng(0)
    f = band_noise(int(4 * FS) * sub, 1 / (FS * sub), 25.0, rng)
    x = simulate_chain(m, b, k, f, 1 / (FS * sub), every=sub)
    x *= 0.2e-3 / x[:, 0].std()
    t = np.arange(len(x)) / FS
    probe = A1 * np.sin(W1 * t) + A2 * np.sin(W2 * t)
    acc = -W1 ** 2 * A1 * np.sin(W1 * t) - W2 ** 2 * A2 * np.sin(W2 * t)
    rel = np.repeat((x - probe[:, None])[:, None, :], N_LINES, axis=1)
    walk = np.cumsum(0.25e-6 * rng.standard_normal(rel.shape), axis=0)
    nodes = np.arange(0, n, STRIDE)
    ks = np.array([1 / np.sum(1 / k[i:j]) for i, j in zip(nodes[:-1], nodes[1:])])
    return {"rel": rel, "walk": walk, "probe": probe, "acc": acc, "m": m, "k": k, "b": b,
            "k_rel": ks / ks[0], "b_rel": ks / 500 / ks[0], "rng": rng}


def _run(y, **kw):
    records = {key: kw.pop(key) for key in ("probe_displacement_m", "probe_acceleration_m_s2",
                                            "motion_reference") if key in kw}
    return identify_array(y, frame_rate_hz=FS, depth_m=np.arange(y.shape[2]) * 1e-3,
                          params=IdentificationParams(**{"node_stride": STRIDE, **kw}),
                          **records)


def _errors(res, c):
    n = res.stiffness.shape[0]                               # (n_elements, n_lines)
    k = np.median(res.stiffness, axis=1) / c["k_rel"][:n] - 1
    b = np.median(res.damping, axis=1) / c["b_rel"][:n] - 1
    return float(np.max(np.abs(k))), float(np.max(np.abs(b)))


def test_averaged_mass_matrix_is_exact_for_elements_spanning_several_masses(chain):
    # noise-free, the probe known: lumping the elements' inertia at the nodes
    # underestimates the masses by ~(kL)^2, the consistent mass matrix overestimates them
    # as much; their mean (the default) cancels the leading error
    x = chain["rel"][:, :1]
    out = {}
    for stride in (4, 8):
        for model in ("lumped", "consistent", "averaged"):
            res = _run(x, node_stride=stride, mass_model=model, method="msd-ls",
                       probe_displacement_m=chain["probe"], cutoff_hz=40.0)
            nodes = np.arange(0, N_MASSES, stride)
            ks0 = 1 / np.sum(1 / chain["k"][0:stride])
            # a node's mass: the chain's masses of the half elements either side of it,
            # relative to k_0 (uniform masses)
            m_true = chain["m"][0] * stride / ks0
            out[stride, model] = np.nanmedian(res.mass[1:len(nodes) - 1, 0] / m_true)
    # measured: stride 4 -0.9 / +1.0 / -0.03 %, stride 8 (two interior nodes, one on the
    # layer boundary) -1.4 / +3.3 / +0.9 % (lumped / consistent / averaged)
    assert abs(out[4, "averaged"] - 1) < 0.001 and abs(out[8, "averaged"] - 1) < 0.012, out
    for stride in (4, 8):
        e = {model: abs(out[stride, model] - 1) for model in ("lumped", "consistent")}
        assert out[stride, "lumped"] < 1 < out[stride, "consistent"], out
        assert abs(out[stride, "averaged"] - 1) < 0.7 * min(e.values()), out


def test_drift_of_accumulated_motion_is_survived(chain):
    y = chain["rel"] + chain["walk"]
    p = chain["probe"]
    # the earlier default (Kalman smoother, least squares): the drift reaches the stiffness
    # terms and the deeper elements collapse
    k_old, _ = _errors(_run(y, method="msd-ls", derivative="kalman", cutoff_hz=30.0,
                            probe_displacement_m=p), chain)
    assert k_old > 0.5
    # the band-pass removes the drift's low frequencies; what is left in the band still
    # biases least squares (errors in variables), and the instruments remove that bias
    k_ls, b_ls = _errors(_run(y, method="msd-ls", probe_displacement_m=p), chain)
    k_iv, b_iv = _errors(_run(y, method="msd-iv", probe_displacement_m=p), chain)
    assert k_ls > 0.1 and b_ls > 0.1
    assert k_iv < 0.05 and b_iv < 0.05, (k_iv, b_iv)
    # noise-free, both are exact (the band-pass keeps the equation)
    for method in ("msd-ls", "msd-iv"):
        k0, b0 = _errors(_run(chain["rel"], method=method, probe_displacement_m=p), chain)
        assert k0 < 0.01 and b0 < 0.01, (method, k0, b0)


def test_an_accelerometer_record_is_used_as_it_is(chain):
    y = chain["rel"] + chain["walk"]
    rng = np.random.default_rng(7)
    acc = chain["acc"] + 0.05 * rng.standard_normal(chain["acc"].shape)   # MEMS-like noise
    res = _run(y, method="msd-iv", probe_acceleration_m_s2=acc,
               probe_displacement_m=chain["probe"])
    assert res.probe.model == "external"
    assert res.probe.record == "acceleration"                        # preferred when both
    assert "accelerometer" in res.probe.reason
    k_acc, b_acc = _errors(res, chain)
    assert k_acc < 0.05 and b_acc < 0.05, (k_acc, b_acc)
    # the probe acceleration the fit used is the record smoothed by the band-pass: at
    # 7.3 Hz its gain is exp(-ln2 (7.3/fc)^2 / 2) - exp(-ln2 (7.3/2)^2 / 2)
    fc = res.cutoff_hz
    gain = np.exp(-np.log(2) * (7.3 / fc) ** 2 / 2) - np.exp(-np.log(2) * (7.3 / 2) ** 2 / 2)
    used = res.probe_acceleration[:, 0]                              # (n_frames, n_lines)
    ok = np.isfinite(used)
    fit = np.linalg.lstsq(np.stack([np.sin(W1 * np.arange(len(used))[ok] / FS),
                                    np.cos(W1 * np.arange(len(used))[ok] / FS)], 1),
                          used[ok], rcond=None)[0]
    assert np.hypot(*fit) == pytest.approx(W1 ** 2 * A1 * gain, rel=0.01)


def test_the_motion_reference_decides_which_probe_models_are_valid(chain):
    y = chain["rel"][:, :2]
    node_ref = y - y[:, :, :1]
    # motion relative to a tissue node: the MSD methods need the motion relative to the
    # probe (with its records), whatever probe model is asked for
    for probe in ("auto", "external", "stationary", "unknown", "rigid-boundary"):
        with pytest.raises(ConfigError, match="relative to node 0 of each line .*"
                                              "identify the tracked motion"):
            _run(node_ref, method="msd-ls", probe=probe, probe_displacement_m=chain["probe"],
                 motion_reference="node")
    inertial = y + chain["probe"][:, None, None]
    with pytest.raises(ConfigError, match="already relative to a reference fixed in space"):
        _run(inertial, method="msd-ls", probe="external", probe_displacement_m=chain["probe"],
             motion_reference="inertial")
    res = _run(inertial, method="msd-ls", motion_reference="inertial",
               probe_displacement_m=chain["probe"])
    assert res.probe.model == "stationary"
    # the absolute motion with a stationary probe model is the tracked motion with the
    # record: the same chain (noise-free: the same to rounding)
    ref = _run(y, method="msd-ls", probe_displacement_m=chain["probe"])
    np.testing.assert_allclose(res.stiffness, ref.stiffness, rtol=1e-6)


def test_bad_probe_records_are_refused_naming_the_record(chain):
    y = chain["rel"][:, :1]
    p = chain["probe"]
    with pytest.raises(SchemaError, match=r"probe_acceleration_m_s2 has shape \(10,\)"):
        _run(y, method="msd-ls", probe_acceleration_m_s2=np.zeros(10))
    bad = p.copy()
    bad[5] = np.nan
    with pytest.raises(PhysicalRangeError, match="probe_displacement_m holds 1 non-finite"):
        _run(y, method="msd-ls", probe_displacement_m=bad)
    with pytest.raises(PhysicalRangeError, match="probe_displacement_m.* must be within .*mm or um"):
        _run(y, method="msd-ls", probe_displacement_m=p * 1e3)        # mm written as m
    with pytest.raises(PhysicalRangeError, match="probe_acceleration_m_s2.* must be within"):
        _run(y, method="msd-ls", probe_acceleration_m_s2=chain["acc"] * 1e6)
