"""Independent simulation of the tissue chain for the identification tests.

Exact zero-order-hold discretisation (``scipy.linalg.expm`` of the augmented matrix) of
``M a + B v + K x = u`` for an n-mass chain whose element n ties mass n to a fixed
boundary (docs/theory.md section 2). Nothing here imports vibroelasto.
"""
from __future__ import annotations

import numpy as np
from scipy import linalg, signal


def chain_matrices(mass, damping, stiffness):
    """M, B, K of the chain: element i joins mass i and i+1, the last one the boundary."""
    m = np.asarray(mass, float)
    n = len(m)

    def tri(c):
        c = np.asarray(c, float)
        A = np.zeros((n, n))
        for i in range(n):
            A[i, i] += c[i]
            if i + 1 < n:
                A[i, i + 1] -= c[i]
                A[i + 1, i] -= c[i]
                A[i + 1, i + 1] += c[i]
        return A

    return np.diag(m), tri(damping), tri(stiffness)


def simulate_chain(mass, damping, stiffness, force_n, dt_s, *, every: int = 1):
    """Node displacements for a force on mass 0 held constant over each step of ``dt_s``.

    Returns every ``every``-th state, shape (len(force_n) // every, n). Integrate at a
    step finer than the frame interval with a force generated at that rate (see
    :func:`band_noise`), so that the hold's steps carry no content that would alias
    into the frame rate.
    """
    M, B, K = chain_matrices(mass, damping, stiffness)
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ B]])
    Bu = np.zeros((2 * n, 1))
    Bu[n:, 0] = Minv[:, 0]
    aug = np.zeros((2 * n + 1, 2 * n + 1))
    aug[:2 * n, :2 * n] = A
    aug[:2 * n, 2 * n:] = Bu
    E = linalg.expm(aug * dt_s)                 # exact zero-order-hold discretisation
    Ad, Bd = E[:2 * n, :2 * n], E[:2 * n, 2 * n]
    f = np.asarray(force_n, float)
    s = np.zeros(2 * n)
    out = np.empty((len(f) // every, n))
    for j in range(out.shape[0] * every):
        if j % every == 0:
            out[j // every] = s[:n]
        s = Ad @ s + Bd * f[j]
    return out


def band_noise(n, dt_s, band_hz, rng):
    """Gaussian white noise low-passed (8th-order Butterworth, zero phase) to band_hz."""
    sos = signal.butter(8, band_hz, fs=1.0 / dt_s, output="sos")
    w = rng.standard_normal(n + 2000)
    return signal.sosfiltfilt(sos, w)[1000:-1000]


def three_layer_motion(rng, *, frame_rate_hz=200.0, n_frames=4000, substeps=10, n_nodes=12,
                       skin_rms_m=1e-3):
    """A 12-node chain whose middle third is 3x stiffer, driven by white noise to 15 Hz,
    k/m = 3e5 1/s^2, k/b = 500 1/s, integrated at ``substeps`` per frame and scaled so that
    the skin moves ``skin_rms_m`` RMS. Returns (absolute node motion (n_frames, n_nodes),
    stiffness (n_nodes,), force (n_frames * substeps + warm-up), force-to-motion scale)."""
    e_rel = np.r_[np.ones(4), 3 * np.ones(4), np.ones(4)][:n_nodes]
    k = 250.0 * e_rel
    m = np.full(n_nodes, 250.0 / 3e5)
    b = k / 500.0
    dt = 1 / frame_rate_hz
    f = band_noise((n_frames + 500) * substeps, dt / substeps, 15.0, rng)
    x = simulate_chain(m, b, k, f, dt / substeps, every=substeps)[500:]
    scale = skin_rms_m / x[:, 0].std()
    return x * scale, k, f, scale


def thesis_chain():
    """Six masses, k/m = 3e5 1/s^2 and k/b = 500 1/s (thesis 5.1.4), varied per element.

    Absolute scale: a 1 cm^2 column of fat (E = 20 kPa, rho = 1000 kg/m^3, dl = 8 mm):
    k = E A / dl = 250 N/m, m = rho A dl = 8e-4 kg.
    """
    k = 250.0 * np.array([1.0, 2.0, 1.0, 1.5, 0.8, 1.0])
    m = 250.0 / 3e5 * np.array([1.0, 1.2, 0.9, 1.1, 1.0, 1.0])
    b = k / 500.0 * np.array([1.0, 0.8, 1.2, 1.0, 1.1, 1.0])
    return m, b, k


def thesis_motion(n_frames=2000, *, frame_rate_hz=500.0, probe_amplitude_m=1e-3,
                  probe_frequency_hz=15.0, noise_m=0.3e-6, seed=1, substeps=10):
    """Thesis 5.1.4 set-up: six masses, white-noise force to 15 Hz, sinusoidal probe.

    Node 0 moves 1 mm RMS; tracking noise ``noise_m`` RMS (white, Gaussian) is added to
    every node's motion relative to the probe. Returns (relative (n_frames, 6), probe
    displacement (n_frames,), truth dict relative to k_0, dt).
    """
    dt = 1.0 / frame_rate_hz
    rng = np.random.default_rng(seed)
    m, b, k = thesis_chain()
    warm = 500
    f = band_noise((n_frames + warm) * substeps, dt / substeps, 15.0, rng)
    x = simulate_chain(m, b, k, f, dt / substeps, every=substeps)[warm:]
    x *= 1e-3 / x[:, 0].std()
    t = np.arange(n_frames) * dt
    probe = probe_amplitude_m * np.sin(2 * np.pi * probe_frequency_hz * t)
    rel = x - probe[:, None] + noise_m * rng.standard_normal(x.shape)
    n = len(m)
    truth = {"mass": m[1:n - 1] / k[0], "damping": b[:n - 1] / k[0],
             "stiffness": k[:n - 1] / k[0]}
    return rel, probe, truth, dt
