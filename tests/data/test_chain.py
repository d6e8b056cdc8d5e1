"""Exact batched motion of MSD chains (docs/theory.md section 2)."""
import numpy as np
import pytest
import scipy.signal

from vibroelasto.data import (ChainStepper, chain_matrices, displacement_at_depth,
                              simulate_chain)

RNG = np.random.default_rng(1)
N = 6
MASS = RNG.uniform(0.8, 1.2, (3, N)) * 8e-5
STIFF = RNG.uniform(0.5, 2.0, (3, N)) * 24.0
DAMP = STIFF / 500.0


def _state_space(m, b, k):
    mm, bb, kk = chain_matrices(m, b, k)
    n = len(m)
    a = np.block([[np.zeros((n, n)), np.eye(n)],
                  [-np.linalg.solve(mm, kk), -np.linalg.solve(mm, bb)]])
    bvec = np.zeros((2 * n, 1))
    bvec[n, 0] = 1 / m[0]
    return a, bvec


def test_matrices_follow_equations_md():
    _, _, kk = chain_matrices(np.ones(3), np.ones(3), np.array([1.0, 2.0, 3.0]))
    # rows [k1, -k1], [-k1, k1+k2, -k2], [-k2, k2+k3] (docs/theory.md section 2)
    np.testing.assert_array_equal(kk, [[1, -1, 0], [-1, 3, -2], [0, -2, 5]])


def test_matches_scipy_zero_order_hold_every_line():
    # independent oracle: scipy.signal.cont2discrete (zoh) + dlsim, line by line
    dt = 1e-3
    f = RNG.standard_normal(700) * 1e-3
    res = simulate_chain(MASS, DAMP, STIFF, f, dt, output_every=7)
    for line in range(3):
        a, bvec = _state_space(MASS[line], DAMP[line], STIFF[line])
        sysd = scipy.signal.cont2discrete((a, bvec, np.eye(2 * N), np.zeros((2 * N, 1))), dt)
        _, y, _ = scipy.signal.dlsim(sysd[:4] + (dt,), f)
        np.testing.assert_allclose(res.node_displacement_m[:, line], y[::7, :N],
                                   atol=1e-12 * np.abs(y).max(), rtol=1e-9)


def test_streaming_in_blocks_equals_one_call():
    f = RNG.standard_normal(960)
    st = ChainStepper(MASS, DAMP, STIFF, 1e-3, output_every=3)
    parts = [st.advance(f[i:i + st.block * 4]) for i in range(0, 960, st.block * 4)]
    whole = simulate_chain(MASS, DAMP, STIFF, f, 1e-3, output_every=3).node_displacement_m
    # same arithmetic up to the block boundaries: float rounding only
    np.testing.assert_allclose(np.concatenate(parts), whole, rtol=1e-10, atol=1e-14)


def test_static_compliance_is_series_springs():
    # a 0.5 Hz tone, far below the first mode (> 20 Hz): the compression of element i over
    # the total is (1/k_i) / sum(1/k_j) (series springs); dynamic error ~ (f/f1)^2 < 1e-3
    dt, fs = 1e-3, 0.5
    t = np.arange(20000) * dt
    f = np.sin(2 * np.pi * fs * t)
    x = simulate_chain(MASS, DAMP, STIFF, f, dt).node_displacement_m   # (T, L, n)
    comp = x - np.concatenate([x[:, :, 1:], np.zeros_like(x[:, :, :1])], axis=2)
    keep = t > 10.0                                                  # transient gone
    basis = np.stack([np.sin(2 * np.pi * fs * t[keep]), np.cos(2 * np.pi * fs * t[keep])], 1)
    coef, *_ = np.linalg.lstsq(basis, comp[keep].reshape(keep.sum(), -1), rcond=None)
    amp = np.hypot(coef[0], coef[1]).reshape(3, N)
    expect = (1 / STIFF) / np.sum(1 / STIFF, axis=1, keepdims=True)
    np.testing.assert_allclose(amp / amp.sum(axis=1, keepdims=True), expect, rtol=2e-3)
    # and the skin moves by F * sum(1/k) (static compliance)
    np.testing.assert_allclose(amp.sum(axis=1), np.sum(1 / STIFF, axis=1), rtol=2e-3)


def test_natural_frequencies_match_eigenvalues():
    # lightly damped chain (k/b = 5e4), impulse response; spectral peaks vs sqrt(eig(M^-1 K))
    m, k = MASS[0], STIFF[0]
    b = k / 5e4
    dt = 1e-3
    f = np.zeros(2 ** 15)
    f[0] = 1.0 / dt
    x = simulate_chain(m, b, k, f, dt).node_displacement_m[:, 0, 0]
    mm, _, kk = chain_matrices(m, b, k)
    fn = np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(mm, kk)).real)) / (2 * np.pi)
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x))))
    freq = np.fft.rfftfreq(len(x), dt)
    found = []
    for fk in fn:
        band = np.abs(freq - fk) < 0.03 * fk
        i = np.flatnonzero(band)[np.argmax(spec[band])]
        la, lb, lc = np.log(spec[i - 1:i + 2])
        found.append(freq[i] + 0.5 * (la - lc) / (la - 2 * lb + lc) * (freq[1] - freq[0]))
    # resolution 1/(T) = 0.03 Hz, refined by a log-parabola; damping shifts < 1e-6
    np.testing.assert_allclose(found, fn, rtol=2e-3)
    assert fn[0] > 10


def test_displacement_between_nodes_is_linear_and_zero_at_boundary():
    u = np.array([[4.0, 2.0, 1.0]])
    got = displacement_at_depth(u, [0.0, 1.0, 2.0], 3.0, [0.0, 0.5, 1.5, 2.5, 3.0, 4.0])
    np.testing.assert_allclose(got, [[4.0, 3.0, 1.5, 0.5, 0.0, 0.0]])  # by hand


def test_bad_parameters():
    with pytest.raises(ValueError, match="must be finite and > 0"):
        chain_matrices([1.0, -1.0], [1.0, 1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="multiple of output_every"):
        ChainStepper(MASS, DAMP, STIFF, 1e-3, output_every=3).advance(np.zeros(10))
