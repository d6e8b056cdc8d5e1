"""Thesis presets of 5.1.4 and 5.2.2 (motion only)."""
import numpy as np
import pytest

from vibroelasto.data import chain_matrices, simulate_chain
from vibroelasto.data.presets import THESIS_PRESETS, thesis_preset


@pytest.mark.parametrize("name, freq, amp", [("5.1.4-1mm", 15, 1e-3), ("5.1.4-0.2mm", 15, 2e-4),
                                             ("5.2.2", 1, 1e-3)])
def test_presets(name, freq, amp):
    m = thesis_preset(name, duration_s=4.0)
    assert name in THESIS_PRESETS
    assert m.node_displacement_m.shape == (4000, 6)
    # thesis 5.1.4: k/m = 3e5 1/s^2 (background), k/b = 500 1/s
    assert np.min(m.stiffness_n_per_m / m.mass_kg) == pytest.approx(3e5)
    np.testing.assert_allclose(m.stiffness_n_per_m / m.damping_n_s_per_m, 500.0)
    # probe: sinusoid of the preset's frequency and amplitude (by construction)
    np.testing.assert_allclose(m.probe_displacement_m, amp * np.sin(2 * np.pi * freq * m.time_s))
    np.testing.assert_allclose(m.relative_displacement_m,
                               m.node_displacement_m - m.probe_displacement_m[:, None])
    assert np.sqrt(np.mean(m.node_displacement_m[:, 0] ** 2)) == pytest.approx(0.4e-3)
    # the stored force reproduces the stored motion (linearity of the scaling)
    x = simulate_chain(m.mass_kg, m.damping_n_s_per_m, m.stiffness_n_per_m, m.force_n,
                       m.dt_s).node_displacement_m[:, 0]
    np.testing.assert_allclose(x, m.node_displacement_m, rtol=1e-9, atol=1e-15)
    # white noise to 15 Hz: no force power above the band edge
    spec = np.abs(np.fft.rfft(m.force_n)) ** 2
    freq_hz = np.fft.rfftfreq(len(m.force_n), m.dt_s)
    assert spec[freq_hz > 15.0].sum() < 1e-20 * spec.sum()
    # the band lies below the first mode: sqrt of the smallest eigenvalue of M^-1 K
    mm, _, kk = chain_matrices(m.mass_kg, m.damping_n_s_per_m, m.stiffness_n_per_m)
    assert np.sqrt(np.linalg.eigvals(np.linalg.solve(mm, kk)).real.min()) / (2 * np.pi) > 15


def test_unknown_preset():
    with pytest.raises(ValueError, match="5.1.4-1mm"):
        thesis_preset("5.3")
