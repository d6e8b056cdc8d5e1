"""The 2-D model-based inversion (identification.inversion, ``method="fem"``): its gradient,
its invariances, and the moduli it recovers from a continuum it does not model exactly."""
import numpy as np
import pytest

from vibroelasto.data.fem import FEMModel, FEMParams
from vibroelasto.data.phantom import Inclusion, Phantom
from vibroelasto.errors import ConfigError, InputError, SchemaError
from vibroelasto.identification import IdentificationParams, identify_array
from vibroelasto.identification.inversion import (HarmonicField, RectangleModel, invert,
                                                  objective)

PITCH = 0.3e-3                                   # RFParams.line_pitch_m


def _field(a):
    """Unit-weight data of the fields ``a`` (n_fields, n_depths, n_lines)."""
    return HarmonicField(a, np.ones(a.shape[1:]), np.ones(a.shape[1:]), np.array([0.0]))


def test_the_adjoint_gradient_matches_central_differences():
    # construction: J on a small model at a random log-modulus against random data; the
    # adjoint's gradient against (J(t + h e_i) - J(t - h e_i)) / 2h on 12 elements
    rng = np.random.default_rng(5)
    z, x = np.linspace(1e-3, 6e-3, 6), np.linspace(-2e-3, 2e-3, 5)
    model = RectangleModel(z, x, element_m=1.5e-3, pad_m=2e-3)
    data = HarmonicField(rng.normal(size=(2, z.size, x.size)),
                         rng.uniform(0.5, 1.5, (z.size, x.size)), np.ones((z.size, x.size)),
                         np.array([5.0]))
    total = objective(model, data, regularization=0.01)
    theta = rng.normal(scale=0.3, size=model.n_elements)
    _, grad = total(theta)
    h = 1e-6
    for i in rng.choice(model.n_elements, 12, replace=False):
        e = np.zeros_like(theta)
        e[i] = h
        fd = (total(theta + e)[0] - total(theta - e)[0]) / (2 * h)
        assert fd == pytest.approx(grad[i], rel=1e-5, abs=1e-9 * np.abs(grad).max())


def _continuum_field(phantom, lines, depths):
    # the static field of the simulator's own domain (an aperture-wide pressure on a
    # half-space 8 depths beyond each side, fixed bottom): what the inversion does not
    # model (its domain is the image plus one image depth either side)
    lateral = (np.arange(lines) - (lines - 1) / 2) * PITCH
    m = FEMModel(phantom, aperture_m=lines * PITCH, params=FEMParams())
    pz, _ = m.grid_operator(depths, lateral)
    uz = (pz @ m.static()).reshape(depths.size, lateral.size)
    return uz - uz[0].mean(), lateral        # relative to the probe, near enough


@pytest.mark.slow                 # over a second
def test_a_3x_inclusion_is_recovered_within_15_percent_at_its_centre():
    # the goal on a noiseless static field of the continuum simulator: a 3 mm
    # inclusion three times the background at 12 mm under a 40-line probe, 2.4 cm deep
    ph = Phantom(name="inc", youngs_modulus_pa=15e3, depth_m=0.024,
                 inclusions=(Inclusion(depth_m=0.012, lateral_m=0.0, radius_m=0.003,
                                       youngs_modulus_pa=45e3),))
    depths = np.arange(0.8e-3, 0.0235, 0.75e-3)
    uz, lateral = _continuum_field(ph, 40, depths)
    fit = invert(_field(uz[None]), depths, lateral, element_m=1e-3, regularization=1e-3,
                 max_iter=300, pad_m=depths[-1] - depths[0])
    g = np.exp(fit.model.element_values(fit.log_modulus, depths, lateral))
    truth = ph.relative_modulus(depths, lateral)
    g /= np.median(g[truth == 1])
    centre = g[np.argmin(np.abs(depths - 0.012)), lateral.size // 2]
    assert centre == pytest.approx(3.0, rel=0.15)
    # the background away from the inclusion (2 radii) and from the prescribed top and
    # bottom rows (3 mm, where the moduli are least determined: 0.55-0.85 there)
    far = (np.hypot(depths[:, None] - 0.012, lateral[None, :]) > 0.006) \
        & (depths[:, None] > 0.004) & (depths[:, None] < 0.020)
    assert np.percentile(np.abs(np.log(g[far])), 90) < np.log(1.2)


def test_translation_and_amplitude_of_the_data_do_not_change_the_moduli():
    # construction: a uniform axial translation of the boundary data translates the
    # quasi-static solution, and the data term is normalised by the homogeneous one's,
    # so 3 u + 1e-5 m gives the same log-modulus as u
    rng = np.random.default_rng(2)
    z, x = np.linspace(1e-3, 8e-3, 8), np.linspace(-3e-3, 3e-3, 7)
    zz, xx = np.meshgrid(z, x, indexing="ij")
    u = 1e-5 * (zz / z[-1]) ** 1.5 * (1 + 0.2 * np.cos(xx / 3e-3)) \
        + 1e-8 * rng.normal(size=zz.shape)
    kw = dict(element_m=2e-3, regularization=1e-2, max_iter=200, pad_m=3e-3)
    a = invert(_field(u[None]), z, x, **kw)
    b = invert(_field(3 * u[None] + 1e-5), z, x, **kw)
    np.testing.assert_allclose(b.log_modulus, a.log_modulus, atol=1e-4)


def _scan(n_lines=6, n_frames=200, fs=100.0, seed=0):
    # a driven, slightly inhomogeneous axial field: every pixel a scaled copy of one
    # 5-25 Hz force, plus tracking noise
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / fs
    drive = sum(np.sin(2 * np.pi * f * t + rng.uniform(0, 6)) for f in range(5, 26))
    depth = np.arange(12) * 0.75e-3 + 1e-3
    lateral = (np.arange(n_lines) - (n_lines - 1) / 2) * PITCH
    shape = (depth[None, :] / depth[-1]) * (1 + 0.05 * lateral[:, None] / PITCH)
    x = 1e-5 * drive[:, None, None] * shape[None] + 1e-9 * rng.normal(size=(n_frames,
                                                                        n_lines, depth.size))
    return x, fs, depth, lateral


def test_identify_array_returns_an_image_on_the_windows_grid():
    x, fs, depth, lateral = _scan()
    res = identify_array(x, frame_rate_hz=fs, depth_m=depth, lateral_m=lateral,
                         params=IdentificationParams(method="fem", model="margins",
                                                     max_iter=30))
    assert res.method == "fem"
    assert res.relative_stiffness.shape == (depth.size - 1, lateral.size)
    np.testing.assert_allclose(res.element_depth_m, 0.5 * (depth[1:] + depth[:-1]))
    # normalised to the median of the n_reference shallowest rows
    assert np.median(res.relative_stiffness[:3]) == pytest.approx(1.0)
    assert res.node_stride == 1
    assert res.n_iterations <= 30 and res.model_elements > 0 and 0 < res.misfit < 1
    assert res.converged or res.notes                         # a stop before it is said
    assert np.all(res.coherence > 0.99)                   # noise 1e-4 of the motion


def test_identify_array_refuses_what_the_inversion_cannot_use():
    x, fs, depth, lateral = _scan()
    p = IdentificationParams(method="fem", model="margins")
    with pytest.raises(ConfigError, match="reference-node compensation"):
        identify_array(x, frame_rate_hz=fs, depth_m=depth, lateral_m=lateral, params=p,
                       motion_reference="node")
    with pytest.raises(SchemaError, match="lateral positions in metres"):
        identify_array(x, frame_rate_hz=fs, depth_m=depth, params=p)
    with pytest.raises(ConfigError, match="at least 3 lines"):
        identify_array(x[:, :2], frame_rate_hz=fs, depth_m=depth, lateral_m=lateral[:2],
                       params=p)
    with pytest.raises(InputError, match="no frequency bin"):
        still = np.random.default_rng(1).normal(size=x.shape) * 1e-6   # noise only
        identify_array(still, frame_rate_hz=fs, depth_m=depth, lateral_m=lateral, params=p)


@pytest.mark.parametrize("change, match", [
    (dict(bottom="glued"), "bottom"),
    (dict(element_m=1.0), "element_m"),
    (dict(regularization=-1.0), "regularization"),
    (dict(pad_m=10.0), "pad_m"),
    (dict(band_hz=(10.0, 5.0)), "band_hz"),
    (dict(band_hz=7.0), "band_hz"),
])
def test_bad_inversion_settings_are_configuration_errors(change, match):
    with pytest.raises(ConfigError, match=match):
        IdentificationParams(method="fem", **change)


def test_the_pipeline_gives_the_inversion_the_motion_relative_to_the_probe():
    from vibroelasto.pipeline.config import load_config
    from vibroelasto.pipeline.stages import identify_input

    cfg = load_config(overrides={"identify.method": "fem"})
    assert identify_input(cfg.identify, cfg.compensate) == "displacement.h5"
