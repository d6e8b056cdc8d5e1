"""Least-squares axial strain."""
import numpy as np
import pytest

from vibroelasto.tracking import axial_strain


def test_uniform_strain_is_recovered_exactly_everywhere_including_the_ends():
    # construction: u = e z + u0 is a line; every least-squares slope is e (float64)
    z = 0.005 + np.arange(40) * 0.4e-3
    u = np.broadcast_to(-0.01 * z + 3e-5, (3, 2, 40))
    s = axial_strain(u, z, n_windows=7)
    assert s.shape == (3, 2, 40) and s.dtype == np.float64
    assert s == pytest.approx(np.full((3, 2, 40), -0.01), rel=1e-9)


def test_slope_over_k_windows_matches_numpy_polyfit():
    # oracle: numpy.polyfit of degree 1 over the same K consecutive windows
    rng = np.random.default_rng(0)
    z = np.sort(rng.uniform(0, 0.04, 25))
    u = rng.standard_normal(25) * 1e-6
    k = 5
    s = axial_strain(u, z, n_windows=k)
    for j in (0, 1, 2, 12, 23, 24):
        lo = min(max(j - k // 2, 0), 25 - k)
        assert s[j] == pytest.approx(np.polyfit(z[lo:lo + k], u[lo:lo + k], 1)[0], rel=1e-8)


def test_float32_in_float32_out_and_bad_arguments():
    z = np.arange(10) * 1e-3
    assert axial_strain(np.zeros(10, np.float32), z).dtype == np.float32
    with pytest.raises(ValueError, match="n_windows=1 must be an integer >= 2"):
        axial_strain(np.zeros(10), z, n_windows=1)
    with pytest.raises(ValueError, match="one depth per entry"):
        axial_strain(np.zeros(10), z[:9])
    with pytest.raises(ValueError, match="increase strictly"):
        axial_strain(np.zeros(10), z[::-1])
