"""MSD identification on the thesis 5.1.4 set-up, simulated independently (tests/_chain.py).

Noise: 0.3 um RMS white on every node's displacement (tracker jitter level), 500 frames/s,
2000 frames (4 s). Targets from the issue: stiffness 2 %, damping 10 %, mass 25 %.
"""
import numpy as np
import pytest

from tests.identification._chain import thesis_motion
from vibroelasto.identification import KalmanSmoother, ThesisFilter
from vibroelasto.identification._normal import fold_known, gram, solve_normal
from vibroelasto.identification.msd import (probe_basis, solve_known, solve_thesis,
                                            solve_vp)


def _kin(rel, dt, est=KalmanSmoother(cutoff_hz=20.0)):
    k = est(rel, dt)
    sl = slice(k.trim, -k.trim)
    return k.x[sl], k.v[sl], k.a[sl], sl


def _err(fit, truth):
    return {key: float(np.max(np.abs(getattr(fit, key) / truth[key] - 1)))
            for key in ("mass", "damping", "stiffness")}


@pytest.fixture(scope="module")
def thesis_1mm():
    return thesis_motion(probe_amplitude_m=1e-3)


@pytest.fixture(scope="module")
def thesis_02mm():
    return thesis_motion(probe_amplitude_m=0.2e-3)


def test_vp_with_band_limited_probe_meets_the_targets(thesis_1mm):
    rel, _, truth, dt = thesis_1mm
    X, V, A, _ = _kin(rel, dt)
    fit = solve_vp(X, V, A, probe_basis=probe_basis(len(X), dt, (14.0, 16.0)))
    e = _err(fit, truth)
    assert fit.converged
    assert e["stiffness"] < 0.02 and e["damping"] < 0.10 and e["mass"] < 0.25, e


def test_known_probe_motion_is_solved_directly(thesis_1mm):
    rel, probe, truth, dt = thesis_1mm
    est = KalmanSmoother(cutoff_hz=20.0)
    X, V, A, sl = _kin(rel, dt, est)
    acs = est(probe[:, None], dt).a[sl, 0]          # the record, filtered like the tissue
    for fit in (solve_known(X, V, A, acs), solve_vp(X, V, A, probe_acceleration=acs)):
        e = _err(fit, truth)
        assert e["stiffness"] < 0.02 and e["damping"] < 0.10 and e["mass"] < 0.25, e


def test_thesis_filter_reproduces_the_thesis_bias(thesis_02mm):
    # thesis 5.1.4: k right, b and m off because v and a are low-passed and x is not
    rel, probe, truth, dt = thesis_02mm
    X, V, A, _ = _kin(rel, dt, ThesisFilter(cutoff_hz=15.0))
    fit = solve_thesis(X, V, A, probe_basis=probe_basis(len(X), dt, (14.0, 16.0)))
    e = _err(fit, truth)
    assert e["stiffness"] < 0.10
    assert e["damping"] > 1.0 and e["mass"] > 0.25, e


def test_thesis_iteration_needs_fewer_steps_with_less_probe_motion(thesis_1mm, thesis_02mm):
    # thesis 5.1.4: 21 iterations to delta_m < 4.5e-3 at 1 mm, 4 at 0.2 mm
    steps = []
    for rel, _, truth, dt in (thesis_1mm, thesis_02mm):
        X, V, A, _ = _kin(rel, dt)
        fit = solve_thesis(X, V, A, solver="ls", tol=4.5e-3,
                           probe_basis=probe_basis(len(X), dt, (14.0, 16.0)))
        assert fit.converged
        steps.append(int(np.argmax(fit.history["delta_m"] < 4.5e-3)) + 1)
        e = _err(fit, truth)
        assert e["stiffness"] < 0.02 and e["damping"] < 0.10 and e["mass"] < 0.25, e
    assert steps[1] < steps[0]
    assert steps[1] <= 6                             # thesis: 4


def test_iv_solver(thesis_1mm, thesis_02mm):
    for rel, _, truth, dt in (thesis_1mm, thesis_02mm):
        X, V, A, _ = _kin(rel, dt)
        fit = solve_thesis(X, V, A, solver="iv",
                           probe_basis=probe_basis(len(X), dt, (14.0, 16.0)))
        e = _err(fit, truth)
        assert fit.converged
        assert e["stiffness"] < 0.02 and e["damping"] < 0.10 and e["mass"] < 0.25, e


def test_free_probe_acceleration_is_exact_without_noise():
    # with the probe acceleration free at every frame the problem is nearly degenerate
    # (see docs/identification.md) but still exact on noise-free data
    rel, _, truth, dt = thesis_motion(probe_amplitude_m=1e-3, noise_m=0.0)
    X, V, A, _ = _kin(rel, dt, KalmanSmoother(cutoff_hz=30.0))
    e = _err(solve_vp(X, V, A), truth)
    assert max(e.values()) < 1e-3, e


def test_non_convergence_is_reported_with_history(thesis_1mm):
    rel, _, _, dt = thesis_1mm
    X, V, A, _ = _kin(rel, dt)
    fit = solve_thesis(X, V, A, tol=1e-12, max_iter=3)
    assert not fit.converged and fit.n_iterations == 3
    assert fit.history["delta_m"].shape == (3,)


def test_projected_normal_equations_equal_dense_least_squares():
    # oracle: the stacked dense system [Phi, C] [theta; c] = -o solved by lstsq
    rng = np.random.default_rng(2)
    n_obs, n_rows, p = 40, 4, 6
    vals = rng.standard_normal((n_obs, n_rows, 3))
    idx = np.array([[0, 1, -1], [1, 2, 3], [3, 4, 5], [5, 0, 2]])
    off = rng.standard_normal((n_obs, n_rows))
    col = rng.uniform(0.5, 1.5, n_rows)
    basis = probe_basis(n_obs, 0.01, (5.0, 20.0))
    v2, i2, o2 = fold_known(vals, idx, off)
    D = np.zeros((n_obs * n_rows, p))
    for r in range(n_rows):
        for s in range(3):
            D[r::n_rows, i2[r, s]] += v2[:, r, s]
    Cfree = np.kron(np.eye(n_obs), col[:, None])
    for C, kw in ((Cfree, {}), (Cfree @ basis, {"basis": basis})):
        ref = np.linalg.lstsq(np.hstack([D, C]), -o2.ravel(), rcond=None)[0][:p]
        ours = solve_normal(gram(v2, i2, o2, p, col=col, **kw))
        np.testing.assert_allclose(ours, ref, rtol=1e-8, atol=1e-10)
