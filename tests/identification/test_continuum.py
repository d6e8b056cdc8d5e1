"""The dynamic 2-D inversion (identification.continuum, ``method="fem"``, ``model="image"``): its gradient, the
closed forms its model must reproduce, and the moduli it recovers from a continuum computed
by another discretisation (tests/identification/_q1_continuum.py: Q1-P0 quadrilaterals
assembled in numpy, nothing shared with the inversion's quadratic triangles)."""
import numpy as np
import pytest

from vibroelasto.errors import ConfigError, SchemaError
from vibroelasto.identification import IdentificationParams, identify_array
from vibroelasto.identification.continuum import (ContinuumModel, HarmonicField, Problem,
                                                  harmonic_field, invert)

from vibroelasto.identification._fem import MODEL_DEFAULTS

from . import _q1_continuum as q1


def _model(depth, lateral, **kw):
    kw = {"element_m": 2e-3, "knot_m": 4e-3, "density_kg_m3": 1000.0, **kw}
    return ContinuumModel(depth, lateral, **kw)


@pytest.mark.parametrize("probe", [None, np.array([0.3 + 0.1j, -0.2j])])
def test_the_adjoint_gradient_matches_central_differences(probe):
    # construction: the data term on a small model at random moduli against random data, the
    # lateral edges and the probe eliminated; the adjoint's gradient against central
    # differences, for log G and log eta, with the probe recorded and unknown
    rng = np.random.default_rng(1)
    z, x = np.linspace(1e-3, 9e-3, 9), np.linspace(-4e-3, 4e-3, 9)
    m = _model(z, x)
    f = rng.normal(size=(2, 9, 9)) + 1j * rng.normal(size=(2, 9, 9))
    data = HarmonicField(f, rng.uniform(0.5, 1.5, (2, 9, 9)), np.ones((9, 9)),
                         np.array([10.0, 25.0]), probe)
    pb = Problem(m, data)
    th = np.log(300) + rng.normal(scale=0.3, size=m.n_cells)
    ph = np.log(0.5) + rng.normal(scale=0.3, size=m.n_cells)
    ev = pb.evaluate(th, ph)
    h = 1e-6
    for i in rng.choice(m.n_cells, 4, replace=False):
        e = np.zeros_like(th)
        e[i] = h
        for grad, shift in ((ev.grad_theta, (e, 0 * e)), (ev.grad_phi, (0 * e, e))):
            up = pb.evaluate(th + shift[0], ph + shift[1], gradient=False).chi2
            dn = pb.evaluate(th - shift[0], ph - shift[1], gradient=False).chi2
            # 1e-3: the eliminated unknowns are solved by normal equations (their
            # optimum, on which the partial gradient rests, to about 1e-4)
            assert (up - dn) / (2 * h) == pytest.approx(grad[i], rel=1e-3,
                                                        abs=1e-4 * np.abs(grad).max())


def test_a_3x_circular_inclusion_strains_half_the_far_field_as_eshelby_says():
    # closed form: in an infinite incompressible plane-strain medium under a uniform far
    # field, the strain inside a circular inclusion of shear modulus ratio r is uniform and
    # 2 / (1 + r) of the far field's (Eshelby's cylinder, nu = 1/2): 0.5 for r = 3. The
    # model's static field on a block 20 radii wide, its edges in pure shear
    # (u_z = eps z, u_x = -eps x)
    d = np.linspace(-0.03, 0.03, 61)
    m = _model(d, d, element_m=1e-3)
    cz = np.repeat(m.cell_depth_m, m.shape[1])
    cx = np.tile(m.cell_lateral_m, m.shape[0])
    radius = 3e-3
    g = np.where(cx ** 2 + cz ** 2 < radius ** 2, 3.0, 1.0) * 1e3
    eps = 1e-3
    u = m.solve(g, 0 * g, 1e-6, eps * m.axial_bc_xz[1], -eps * m.lateral_bc_xz[0])
    pz = m.basis.probes(np.array([[0.0, 0.0], [-0.5e-3, 0.5e-3]]))   # (x, z) at the centre
    uz = (pz @ u).real[2:]
    assert (uz[1] - uz[0]) / 1e-3 / eps == pytest.approx(0.5, abs=0.03)


def test_a_plane_shear_wave_gives_kelvin_voigts_complex_modulus():
    # closed form: a shear wave polarised along depth and travelling across the lines,
    # u_z = exp(-i k x) with k = w sqrt(rho / (G + i w eta)), solves the model in a
    # homogeneous Kelvin-Voigt medium (div u = 0, no lateral motion); the inversion of that
    # field at 20 and 30 Hz, weighted as 0.1 % noise, recovers G and says the scale is
    # identified (inertia; at 1 % noise over this 2 cm it says it is not). Over
    # 0.35 wavelength the wave loses 5 % of its amplitude to eta: eta comes within a
    # factor of 2 (measured 3.1 for 2; the fit's weakest part, see the module docstring)
    g, eta, rho = 3e3, 2.0, 1000.0
    freqs = np.array([20.0, 30.0])
    w = 2 * np.pi * freqs
    k = w * np.sqrt(rho / (g + 1j * w * eta))
    z, x = np.linspace(1e-3, 21e-3, 21), np.linspace(-10e-3, 10e-3, 41)
    field = np.exp(-1j * k[:, None, None] * x[None, None, :]) * np.ones((1, z.size, 1))
    data = HarmonicField(field, np.full(field.shape, 1e6), np.ones(field.shape[1:]), freqs,
                         np.zeros(2, complex))
    fit = invert(data, z, x, element_m=2.5e-3, knot_m=5e-3, density_kg_m3=rho,
                 regularization=1e-2, max_iter=60)
    assert np.median(np.exp(fit.log_modulus)) == pytest.approx(g, rel=0.03)
    assert 0.5 * eta < np.median(np.exp(fit.log_viscosity)) < 2 * eta
    assert fit.scale_identified


def _q1_field(modulus, freqs, depth, lateral, *, noise=0.01, seed=0):
    f, z, x = q1.solve(modulus, freqs, h_m=1e-3)
    d = q1.sample(f, z, x, depth, lateral)
    rng = np.random.default_rng(seed)
    sd = noise * np.sqrt(np.mean(np.abs(d) ** 2, axis=(1, 2)))[:, None, None]
    d = d + sd * (rng.normal(size=d.shape) + 1j * rng.normal(size=d.shape)) / np.sqrt(2)
    return HarmonicField(d, np.broadcast_to(1 / sd ** 2, d.shape).copy(),
                         np.ones(d.shape[1:]), freqs, np.ones(freqs.size, complex))


def _invert_q1(modulus):
    """The fit of the Q1 continuum's fields at 5, 11, 18 and 25 Hz on 128 lines x 80
    depths with 1 % noise, and its shear moduli (n_depth_cells, n_lateral_cells)."""
    freqs = np.array([5.0, 11.0, 18.0, 25.0])
    depth, lateral = np.linspace(1e-3, 40e-3, 80), (np.arange(128) - 63.5) * 0.3e-3
    data = _q1_field(modulus, freqs, depth, lateral)
    fit = invert(data, depth, lateral, element_m=2e-3, knot_m=4e-3, density_kg_m3=1000.0,
                 regularization=None, max_iter=MODEL_DEFAULTS["image"]["max_iter"],
                 poisson_ratio=q1.NU)
    return fit, np.exp(fit.log_modulus).reshape(fit.model.shape)


@pytest.mark.slow                 # a minute or two
def test_a_3x_inclusion_in_an_independent_continuum_is_recovered():
    # the target on the Q1 continuum: a bonded probe 38 mm wide moving on a block
    # 10 cm wide and 7 cm deep (E = 10 kPa, eta = 2 Pa s; a 6 mm inclusion 3x at 20 mm), its
    # motion relative to the probe at 5, 11, 18 and 25 Hz on 128 lines x 80 depths with 1 %
    # noise. (On 64 lines x 40 depths at 5, 15, 25 Hz the same noise leaves 1.5: a quarter
    # of the data, and the discrepancy principle smooths more.)
    fit, g = _invert_q1(q1.inclusion())
    cz, cx = np.meshgrid(fit.model.cell_depth_m, fit.model.cell_lateral_m, indexing="ij")
    r2 = cx ** 2 + (cz - 0.02) ** 2
    inside, out = r2 <= 0.005 ** 2, r2 >= 0.009 ** 2
    contrast = np.median(g[inside]) / np.median(g[out])
    below = np.median(g[out & (cz > 0.028)]) / np.median(g[out & (cz < 0.012)])
    assert contrast == pytest.approx(3.0, rel=0.15)
    assert below == pytest.approx(1.0, abs=0.15)
    # a scale claimed must be right (E = 3 G within 15 %); check_scale may decline it
    if fit.scale_identified:
        assert 3 * np.median(g[out]) == pytest.approx(10e3, rel=0.15)


@pytest.mark.slow                 # a minute or two
def test_three_layers_in_an_independent_continuum_are_each_within_ten_percent():
    # the layered target on the Q1 continuum (1 / 3 / 1, the 3x layer from 13 to
    # 27 mm; E = 10 kPa, eta = 2 Pa s), the same probe, frequencies, grid and noise as
    # above: each layer's median (away from its faces by a cell) within 10 % of the truth,
    # relative to the top layer's, and the left and right halves within 10 % of each other
    # (the truth is symmetric)
    fit, g = _invert_q1(q1.layers())
    cz = fit.model.cell_depth_m
    half = g.shape[1] // 2
    medians = []
    for lo, hi in ((0.0, 0.013), (0.013, 0.027), (0.027, 0.041)):
        rows = g[(cz >= lo + 1e-3) & (cz < hi - 1e-3)]
        medians.append(np.median(rows))
        assert np.median(rows[:, :half]) / np.median(rows[:, half:]) == \
            pytest.approx(1.0, abs=0.1)
    ratio = np.array(medians) / medians[0]
    np.testing.assert_allclose(ratio, [1.0, 3.0, 1.0], rtol=0.1)
    # a scale claimed must be right (E = 3 G within 15 %); check_scale may decline it, and
    # says why
    if fit.scale_identified:
        assert 3 * medians[0] == pytest.approx(10e3, rel=0.15)
    else:
        assert fit.scale_reason


def _motion(field, freqs, fs, n_frames):
    """Time series (n_frames, n_lines, n_depths) of harmonic fields (n_freq, n_depths,
    n_lines), each tone of unit reference."""
    t = np.arange(n_frames) / fs
    x = sum((f[None] * np.exp(2j * np.pi * fr * t)[:, None, None]).real
            for f, fr in zip(field, freqs))
    return 1e-5 * x.transpose(0, 2, 1)


def test_harmonic_field_reads_tones_off_the_welch_bins_at_their_own_frequencies():
    # construction: two tones (6.3 and 14.7 Hz: between the 1 Hz bins of 1 s Welch segments)
    # of known fields, the second with no total compression at all (a reference dividing the
    # field would vanish there); the tones are found to 1e-4 Hz and every pixel's phasor
    # (metres, no reference) is the construction's to 1e-4 (the frequencies' residual error
    # over the 4 s record)
    rng = np.random.default_rng(2)
    freqs = np.array([6.3, 14.7])
    shape = (2, 12, 8)
    field = np.cumsum(rng.normal(size=shape) + 1j * rng.normal(size=shape), axis=1)
    field[1] -= np.linspace(0, 1, 12)[:, None] * (field[1, -1] - field[1, 0])   # no compression
    x = _motion(field, freqs, 200.0, 800)
    data = harmonic_field(x, 200.0, segment_s=1.0, min_coherence=0.5)
    assert data.estimate == "tones"
    np.testing.assert_allclose(data.frequency_hz, freqs, atol=1e-4)
    np.testing.assert_allclose(data.field, 1e-5 * field, rtol=1e-4, atol=1e-10)


def test_harmonic_field_reads_a_chirp_by_welch_transfer_functions():
    # construction: one field driven by a 5-25 Hz chirp (no line spectrum); the transfer
    # functions from the lines' total compression are the field's ratio to it at every bin
    from scipy.signal import chirp
    rng = np.random.default_rng(3)
    field = np.cumsum(rng.normal(size=(12, 8)), axis=0)          # real: in phase everywhere
    t = np.arange(2000) / 200.0
    x = 1e-5 * chirp(t, 5, t[-1], 25)[:, None, None] * field.T[None]
    data = harmonic_field(x, 200.0, segment_s=1.0, min_coherence=0.5)
    assert data.estimate == "welch"
    ref = (field[0] - field[-1]).mean()
    np.testing.assert_allclose(data.field, np.broadcast_to(field / ref, data.field.shape),
                               rtol=1e-6, atol=1e-9)


def test_pixel_noise_reads_white_noise_on_a_smooth_field():
    # construction: a smooth field (a quadratic in depth and across lines: no second
    # difference left but a constant, 1e-3 of the noise) plus complex white noise of
    # variance 4e-4; the estimate within 10 % at every pixel's patch on average
    from vibroelasto.identification.continuum import pixel_noise
    rng = np.random.default_rng(4)
    z, x = np.meshgrid(np.linspace(0, 1, 60), np.linspace(-1, 1, 40), indexing="ij")
    smooth = (1 + 0.5j) * (z ** 2 + 0.3 * x * z)
    noise = 0.02 / np.sqrt(2) * (rng.normal(size=z.shape) + 1j * rng.normal(size=z.shape))
    v = pixel_noise(smooth + noise)
    assert v.shape == z.shape
    assert np.mean(v) == pytest.approx(4e-4, rel=0.1)


def test_identify_array_refuses_what_the_inversion_cannot_use():
    x = np.zeros((40, 2, 8))
    x[:, :, 1:] = np.sin(np.arange(40) / 3)[:, None, None] * np.arange(1, 8)
    depth = np.arange(8) * 1e-3
    with pytest.raises(ConfigError, match="at least 3 lines"):
        identify_array(x, frame_rate_hz=50.0, depth_m=depth, lateral_m=[0.0, 1e-3],
                       method="fem", model="image")
    with pytest.raises(SchemaError, match="lateral positions"):
        identify_array(np.tile(x, (1, 2, 1)), frame_rate_hz=50.0, depth_m=depth,
                       method="fem", model="image")


@pytest.mark.parametrize("change,match", [
    (dict(lateral_edges="glued"), "lateral_edges"),
    (dict(element_m=1e-5), "element_m"),
    (dict(regularization=-1.0), "regularization"),
    (dict(density_kg_m3=10.0), "density_kg_m3"),
    (dict(poisson_ratio=0.5), "poisson_ratio"),
    (dict(model="dynamic"), "model"),
])
def test_bad_inversion_settings_are_configuration_errors(change, match):
    with pytest.raises(ConfigError, match=match):
        IdentificationParams(method="fem", **{"model": "image", **change})


def test_the_absolute_moduli_round_trip_through_results_h5(tmp_path):
    # construction: a fem result with the image model's fields; results.h5 keeps the
    # moduli in Pa, the viscosity in Pa s, the density and where the scale came from
    import dataclasses

    from vibroelasto.identification.product import read_results, write_results
    from vibroelasto.identification.result import IdentificationResult

    rng = np.random.default_rng(3)
    e = rng.uniform(5e3, 3e4, (6, 4))
    res = IdentificationResult(
        method="fem", params=IdentificationParams(method="fem", model="image"),
        relative_stiffness=e / np.median(e), coherence=np.ones((6, 4)),
        element_depth_m=np.arange(6) * 1e-3, lateral_m=np.arange(4) * 3e-4,
        node_depth_m=np.arange(7) * 1e-3 - 5e-4, band_hz=np.tile([5.0, 25.0], (4, 1)),
        normalisation="n", youngs_modulus_pa=e, shear_viscosity_pa_s=e * 1e-4,
        density_kg_m3=1000.0, scale_source="inertia", regularization=1e-3,
        scale_error=0.02)
    back = read_results(write_results(tmp_path / "r.h5", res))
    np.testing.assert_array_equal(back.youngs_modulus_pa, e)
    np.testing.assert_array_equal(back.shear_viscosity_pa_s, e * 1e-4)
    assert (back.density_kg_m3, back.scale_source, back.scale_error) == (1000.0, "inertia",
                                                                         0.02)
    assert back.params.fem.model == "image"
    relative = read_results(write_results(tmp_path / "s.h5", dataclasses.replace(
        res, youngs_modulus_pa=None, shear_viscosity_pa_s=None, scale_source="none")))
    assert relative.youngs_modulus_pa is None and relative.scale_source == "none"
    # the elastogram of such a result is drawn in kPa
    import matplotlib
    matplotlib.use("Agg")
    ax = back.plot(quantity="youngs_modulus_pa")
    assert "kPa" in ax.figure.axes[-1].get_ylabel()
    assert np.nanmax(ax.images[0].get_array()) == pytest.approx(e.max() / 1e3)


@pytest.mark.slow                 # about 10 s: 40 fits of a small model
def test_the_modulus_error_is_a_lower_bound_within_a_factor_of_two_of_the_scatter():
    # construction: one small Q1 continuum (a 3 mm inclusion 3x at 9 mm; 10 and 25 Hz on 17
    # x 17 pixels, 4 mm cells) with 40 draws of 1 % complex white noise, fitted at a fixed
    # regularisation; the fits' scatter of each cell's log G (less the cells' mean: the
    # scale is relative here) against the standard error the fit reports. The error leaves
    # out the noise of the edges' measured motion, which the model takes as its boundary:
    # measured, the scatter is 1.6 times it (median over the cells)
    freqs = np.array([10.0, 25.0])
    depth, lateral = np.linspace(1e-3, 17e-3, 17), np.linspace(-8e-3, 8e-3, 17)
    f, z, x = q1.solve(q1.inclusion(radius=3e-3, centre_z=9e-3), freqs, h_m=1e-3,
                       half_width_m=0.03, depth_m=0.04, aperture_m=0.02)
    d0 = q1.sample(f, z, x, depth, lateral)
    sd = 0.01 * np.sqrt(np.mean(np.abs(d0) ** 2, axis=(1, 2)))[:, None, None]
    th, se = [], []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        d = d0 + sd * (rng.normal(size=d0.shape) + 1j * rng.normal(size=d0.shape)) / np.sqrt(2)
        data = HarmonicField(d, np.broadcast_to(1 / sd ** 2, d.shape).copy(),
                             np.ones(d.shape[1:]), freqs, np.ones(2, complex))
        fit = invert(data, depth, lateral, element_m=4e-3, knot_m=4e-3, density_kg_m3=1000.0,
                     regularization=1e-3, max_iter=200, poisson_ratio=q1.NU)
        assert not fit.scale_identified
        th.append(fit.log_modulus - np.mean(fit.log_modulus))
        se.append(fit.log_modulus_error)
    ratio = np.median(np.std(th, axis=0, ddof=1) / np.median(se, axis=0))
    assert 1.0 <= ratio <= 2.0
