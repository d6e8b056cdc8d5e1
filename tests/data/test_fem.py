"""The 2-D plane-strain continuum (vibroelasto.data.fem) against closed forms and the chain."""
import numpy as np
import pytest
import scipy.optimize
import scipy.sparse.linalg as spla

from vibroelasto.data import ChainStepper, displacement_at_depth, phantom_chains
from vibroelasto.data.fem import FEMModel, FEMParams, FEMStepper
from vibroelasto.data.phantom import Inclusion, Layer, Phantom, named_phantom
from vibroelasto.errors import ConfigError

PITCH = 0.3e-3                                   # RFParams.line_pitch_m


def _lines(n):
    return (np.arange(n) - (n - 1) / 2) * PITCH


def _rel_rms(a, b):
    return np.sqrt(np.mean(np.abs(a - b) ** 2)) / np.sqrt(np.mean(np.abs(b) ** 2))


def test_halving_the_element_size_changes_the_field_by_less_than_1_percent():
    # mesh convergence (the criterion): the default mesh of the inclusion phantom
    # under a 32-line probe against one with every spacing halved, static and at 25 Hz,
    # both displacement components on the grid under the probe
    ph = named_phantom("inclusion")
    grid = dict(grid_depth_m=np.linspace(0, ph.depth_m, 41), grid_lateral_m=_lines(32))
    coarse = FEMStepper(ph, aperture_m=32 * PITCH, dt_s=1e-3, output_every=1,
                        params=FEMParams(margin_m=0.02), **grid)
    h = coarse.model.element_size_m
    fine = FEMStepper(ph, aperture_m=32 * PITCH, dt_s=1e-3, output_every=1, **grid,
                      params=FEMParams(margin_m=0.02, element_size_m=h / 2,
                                       elements_per_radius=12))
    for solve in (lambda s: s.static(100.0), lambda s: s.harmonic(25.0, 100.0)):
        a, b = solve(coarse), solve(fine)
        both_a = np.stack([a.uz_m, a.ux_m])
        both_b = np.stack([b.uz_m, b.ux_m])
        assert _rel_rms(both_a, both_b) < 0.01


@pytest.mark.slow                 # over a second
def test_laterally_uniform_layers_move_as_the_chain_with_the_confined_modulus():
    # Roller sides (u_x = 0) and a load over the whole width leave a 1-D column in uniaxial
    # *strain*: its axial modulus is the confined (P-wave) modulus
    # M = E (1 - nu) / ((1 + nu)(1 - 2 nu)), not E, and M -> infinity as nu -> 1/2 (a
    # nearly incompressible column cannot shorten without bulging). So the comparison is
    # made with a compressible nu = 0.3 against the project's chain with E and eta replaced
    # by M and its viscous twin (the same factor), 400 elements so that the chain's own
    # lumping error (about 3 % of the motion at its default 40 elements, O(dl^2)) is far
    # below the 1 % of the issue. The pressure F / force_area is the chain's stress
    # F column_area / force_area over its column's area.
    nu = 0.3
    factor = (1 - nu) / ((1 + nu) * (1 - 2 * nu))
    ph = named_phantom("three-layer")          # 10 kPa, a 30 kPa layer at 13-27 mm
    lay = ph.layers[0]
    confined = Phantom(name="confined", youngs_modulus_pa=ph.youngs_modulus_pa * factor,
                       viscosity_pa_s=ph._eta(ph) * factor,
                       layers=(Layer(lay.top_m, lay.bottom_m, lay.youngs_modulus_pa * factor,
                                     viscosity_pa_s=ph._eta(lay) * factor),))
    dt, n = 1e-3, 600
    t = np.arange(n) * dt
    pressure = 100.0 * np.sin(2 * np.pi * (5 * t + 10 * t ** 2)) * np.minimum(1, t / 0.1)
    z = np.linspace(0, ph.depth_m, 41)
    fem = FEMStepper(ph, aperture_m=4e-3, dt_s=dt, output_every=2, grid_depth_m=z,
                     grid_lateral_m=[-2e-3, 0.0, 2e-3],
                     params=FEMParams(poisson_ratio=nu, sides="roller", margin_m=0.0))
    u = fem.advance(pressure)
    area = 1e-4
    ch = phantom_chains(confined, [0.0], n_elements=400, column_area_m2=area)
    x = ChainStepper(ch.mass_kg, ch.damping_n_s_per_m, ch.stiffness_n_per_m, dt,
                     output_every=2).advance(pressure * area)[:, 0, :]
    ref = displacement_at_depth(x, ch.node_depth_m, ch.boundary_depth_m, z)
    for line in range(3):
        assert _rel_rms(u.uz_m[:, :, line], ref) < 0.01
    # u_x = 0 but for the discretization: the triangles' diagonals all lean one way, which
    # breaks the lateral symmetry at the level of the (small) dynamic discretization error
    assert np.abs(u.ux_m).max() < 1e-3 * np.abs(ref).max()


def test_a_plane_shear_wave_travels_at_sqrt_g_over_rho():
    # A uniform lateral traction T on the top of a column fixed at the bottom, with sides
    # that carry shear (u_z = 0, normal traction free), drives a plane shear wave in depth:
    # u_x(z) = T sin(k (D - z)) / (G* k cos(k D)), k = omega sqrt(rho / G*),
    # G* = G (1 + i omega tau) (Kelvin-Voigt; G_v / G = eta / E = tau). The speed c of the
    # closed form that fits the elements' profile is the shear speed sqrt(G / rho),
    # G = E / (2 (1 + nu)), within 2 % (P2 at 10 elements per wavelength: a dispersion
    # error of order (k h)^4, far below that).
    from skfem import FacetBasis, LinearForm, asm

    e, nu, rho, f, omega_tau = 3e3, 0.495, 1000.0, 50.0, 0.05
    g = e / (2 * (1 + nu))
    cs = np.sqrt(g / rho)
    depth = 1.5 * cs / f                         # 1.5 wavelengths: k D = 3 pi, no resonance
    tau = omega_tau / (2 * np.pi * f)
    ph = Phantom(depth_m=depth, youngs_modulus_pa=e, viscosity_pa_s=e * tau,
                 density_kg_m3=rho)
    model = FEMModel(ph, aperture_m=6e-3, params=FEMParams(margin_m=0.0, max_frequency_hz=f))
    mesh, basis, half = model.mesh, model.basis, model.width_m / 2
    sides = mesh.facets_satisfying(lambda x: np.isclose(np.abs(x[0]), half))
    keep = ~np.isin(model.free, basis.get_dofs(sides).all("u^2"))
    top = mesh.facets_satisfying(lambda x: np.isclose(x[1], 0.0))
    traction = asm(LinearForm(lambda v, w: v[0]), FacetBasis(mesh, basis.elem, facets=top))
    w = 2 * np.pi * f
    a = (model.stiffness + 1j * w * model.damping - w ** 2 * model.mass)[keep][:, keep]
    u = np.zeros(model.free.size, complex)
    u[keep] = spla.spsolve(a.tocsc(), traction[model.free[keep]].astype(complex))
    z = np.linspace(0, depth, 61)
    _, px = model.grid_operator(z, [0.0])
    ux = px @ u

    def closed_form(c):
        gs = rho * c ** 2 * (1 + 1j * omega_tau)
        k = w * np.sqrt(rho / gs)
        return np.sin(k * (depth - z)) / (gs * k * np.cos(k * depth))

    fit = scipy.optimize.minimize_scalar(lambda c: np.sum(np.abs(closed_form(c) - ux) ** 2),
                                         bounds=(0.8 * cs, 1.2 * cs), method="bounded",
                                         options=dict(xatol=1e-6 * cs))
    assert fit.x == pytest.approx(cs, rel=0.02)
    assert _rel_rms(ux, closed_form(cs)) < 0.02


def _eshelby_strain(e, e1, nu, nu1, stress):
    """Uniform strain ``(eps_zz, eps_xx)`` inside a circular inclusion (E1, nu1) in an
    infinite plane-strain matrix (E, nu) under remote uniaxial stress ``sigma_zz``
    (tension +), ``sigma_xx = 0``. Eshelby (1957) / Muskhelishvili: with the Kolosov
    constant kappa = 3 - 4 nu, the remote mean stress P = S/2 and shear tau = S/2 give inside
    P_in = P (kappa + 1) G1 / (G (kappa1 - 1) + 2 G1), tau_in = tau (kappa + 1) G1 /
    (G + kappa G1); the in-plane strains follow from K1 = lambda1 + G1 and G1."""
    g, g1 = e / (2 * (1 + nu)), e1 / (2 * (1 + nu1))
    kap, kap1 = 3 - 4 * nu, 3 - 4 * nu1
    p_in = stress / 2 * (kap + 1) * g1 / (g * (kap1 - 1) + 2 * g1)
    tau_in = stress / 2 * (kap + 1) * g1 / (g + kap * g1)
    dil = p_in * (1 - 2 * nu1) / g1              # eps_zz + eps_xx = P_in / (lambda1 + G1)
    dev = tau_in / g1                            # eps_zz - eps_xx
    return (dil + dev) / 2, (dil - dev) / 2


def test_eshelby_formula_reduces_to_plane_strain_uniaxial():
    # the oracle itself: no inclusion (E1 = E) gives eps_zz = S (1 - nu^2) / E,
    # eps_xx = -S nu (1 + nu) / E (plane-strain Hooke's law)
    ezz, exx = _eshelby_strain(10e3, 10e3, 0.3, 0.3, 1.0)
    assert ezz == pytest.approx((1 - 0.3 ** 2) / 10e3, rel=1e-12)
    assert exx == pytest.approx(-0.3 * 1.3 / 10e3, rel=1e-12)


@pytest.mark.parametrize("nu", [0.495, 0.4999])
@pytest.mark.parametrize("e1", [45e3, 5e3])
def test_static_inclusion_strain_matches_eshelby(nu, e1):
    # A 5 mm inclusion in the middle of a 40-radius square on a slip bottom with free sides,
    # pushed over the whole top: far from it the field is uniaxial stress sigma_zz = -p
    # exactly, and inside, the strain is uniform at the value of the analytic solution for
    # an infinite plate (_eshelby_strain). The 5 % of the issue covers the finite plate
    # (the inclusion's disturbance decays as (a / r)^2: 0.25 % at the edges) and the
    # element-wise sampling of its edge (measured: within 1.6 % at 3-12 elements per radius;
    # docs/simulation.md). At nu = 0.4999 (lambda = 5000 G) the same error as at 0.495 shows
    # that the P2-P0 elements do not lock.
    a, p = 5e-3, 100.0
    side = 40 * a
    ph = Phantom(depth_m=side, youngs_modulus_pa=15e3,
                 inclusions=(Inclusion(depth_m=side / 2, lateral_m=0.0, radius_m=a,
                                       youngs_modulus_pa=e1),))
    r = np.linspace(-0.7 * a, 0.7 * a, 15)
    st = FEMStepper(ph, aperture_m=side, dt_s=1e-3, output_every=1, grid_depth_m=side / 2 + r,
                    grid_lateral_m=r,
                    params=FEMParams(poisson_ratio=nu, bottom="slip", margin_m=0.0,
                                     element_size_m=2 * a, max_frequency_hz=1.0))
    u = st.static(p)
    zz, xx = np.meshgrid(r, r, indexing="ij")
    inside = zz ** 2 + xx ** 2 <= (0.7 * a) ** 2
    design = np.column_stack([np.ones(inside.sum()), zz[inside], xx[inside]])
    (_, ezz, _), *_ = np.linalg.lstsq(design, u.uz_m[inside], rcond=None)
    (_, _, exx), *_ = np.linalg.lstsq(design, u.ux_m[inside], rcond=None)
    # + z is deeper and p pushes deeper: the remote stress is sigma_zz = -p (compression)
    ref_zz, ref_xx = _eshelby_strain(15e3, e1, nu, nu, -p)
    assert ezz == pytest.approx(ref_zz, rel=0.05)
    assert exx == pytest.approx(ref_xx, rel=0.05)


@pytest.mark.slow                 # over a second
def test_steps_reach_the_static_solution_and_stream():
    # construction: a constant load held long after the transients have died (relaxation
    # time eta / E = 10 ms: a mode of f >= 5 Hz decays as exp(-(2 pi f)^2 tau t / 2), below
    # 1e-4 after 1 s) gives the static solution; the stretches of one run give the same
    # outputs as one call (the state carries over)
    ph = Phantom(youngs_modulus_pa=15e3, viscosity_pa_s=150.0)
    kw = dict(aperture_m=32 * PITCH, dt_s=1e-3, output_every=4,
              grid_depth_m=np.linspace(0, ph.depth_m, 9), grid_lateral_m=_lines(8),
              params=FEMParams(margin_m=0.02), force_area_m2=1e-2)
    load = np.full(1200, 0.5)                   # N over 1e-2 m^2: 50 Pa
    one = FEMStepper(ph, **kw)
    whole = one.advance(load)
    assert whole.uz_m.shape == (300, 9, 8)
    assert np.all(whole.uz_m[0] == 0)           # the state at step 0, before f[0] acts
    static = one.static(0.5)
    np.testing.assert_allclose(whole.uz_m[-1], static.uz_m, rtol=1e-3,
                               atol=1e-3 * np.abs(static.uz_m).max())
    assert static.uz_m[0].mean() > 0            # the push moves the skin deeper
    two = FEMStepper(ph, **kw)
    parts = [two.advance(load[i:i + 400]) for i in range(0, 1200, 400)]
    np.testing.assert_allclose(np.concatenate([p.uz_m for p in parts]), whole.uz_m,
                               rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize("make, match", [
    (lambda: FEMModel(Phantom(inclusions=(Inclusion(0.035, 0.0, 0.01, 30e3),)),
                      aperture_m=0.01), r"inclusion 0 .*radius_m=0.01.* leaves the domain"),
    (lambda: FEMModel(Phantom(inclusions=(Inclusion(0.02, 0.1, 0.005, 30e3),)),
                      aperture_m=0.01, params=FEMParams(margin_m=0.02)),
     r"lateral_m=0.1.*leaves the domain.*margin_m"),
    (lambda: FEMModel(Phantom(youngs_modulus_pa=1e3), aperture_m=0.01,
                      params=FEMParams(element_size_m=0.01)),
     r"element_size_m=0.01 gives .* elements per shear wavelength.*need >= 8"),
    (lambda: FEMModel(Phantom(youngs_modulus_pa=50.0), aperture_m=0.01),
     r"phantom youngs_modulus_pa=50.0 must be in \[100, 1e\+07\] Pa"),
    (lambda: FEMModel(Phantom(layers=(Layer(0.01, 0.02, 2e7),)), aperture_m=0.01),
     r"layer 0 youngs_modulus_pa=20000000.0 must be in \[100, 1e\+07\] Pa"),
    (lambda: FEMModel(Phantom(viscosity_pa_s=1e5), aperture_m=0.01),
     r"phantom viscosity_pa_s=100000.0 must be in \[0.001, 10000\] Pa s"),
    (lambda: FEMModel(Phantom(inclusions=(Inclusion(0.02, 0.0, 0.005, 30e3,
                                                    density_kg_m3=5000.0),)),
                      aperture_m=0.01),
     r"inclusion 0 density_kg_m3=5000.0 must be in \[500, 3000\] kg/m\^3"),
    (lambda: FEMParams(poisson_ratio=0.5), r"poisson_ratio=0.5 must be in \[0, 0.49999\]"),
    (lambda: FEMParams(sides="periodic"), r"sides='periodic' must be one of free, roller"),
    (lambda: FEMStepper(Phantom(), aperture_m=0.01, dt_s=4e-3, output_every=1,
                        grid_depth_m=[0.0], grid_lateral_m=[0.0]),
     r"dt_s=0.004 gives 5 steps per period at max_frequency_hz=50; need >= 10"),
    (lambda: FEMStepper(Phantom(), aperture_m=0.01, dt_s=1e-3, output_every=1,
                        grid_depth_m=[0.0], grid_lateral_m=[0.5]),
     r"grid_lateral_m holds 0.5, outside the domain"),
])
def test_bad_input_is_refused_with_the_value(make, match):
    with pytest.raises(ConfigError, match=match):
        make()
