"""The 2-D continuum of a phantom: plane-strain Kelvin-Voigt finite elements.

The tissue below the probe is a plane-strain medium of depth ``phantom.depth_m`` (depth
``z``, + away from the probe) and lateral width ``aperture_m + 2 margin_m`` (lateral ``x``,
0 under the middle of the probe), with the phantom's Young's modulus ``E``, viscosity
``eta`` and density ``rho`` in every point (:meth:`Phantom.properties`). It solves, for the
displacement ``u = (u_x, u_z)``::

    rho u'' = div sigma,
    sigma = 2 G eps(u) + lambda tr(eps(u)) I + 2 G_v eps(u') + lambda_v tr(eps(u')) I

with ``G = E / (2 (1 + nu))`` and ``lambda = E nu / ((1 + nu)(1 - 2 nu))`` (``G`` tends to
``E / 3`` as ``nu`` tends to 1/2: within 0.34 % at the default ``nu = 0.495``), and the
viscous ``G_v``, ``lambda_v`` the same expressions in ``eta``: the chain's element damping
is ``A / integral(dz / eta)`` where its stiffness is ``A / integral(dz / E)``, so ``eta``
plays for the velocity the role ``E`` plays for the displacement, and gets the same
factors (``G_v = eta / (2 (1 + nu))``, about ``eta / 3``).

Weak form, for every test function ``v`` vanishing where ``u`` is prescribed::

    int rho u''.v + int 2 G_v eps(u'):eps(v) + int 2 G eps(u):eps(v)
        - int (p + p_v) div v = int_top p_probe(t) v_z,
    int (p / lambda + div u) q = 0,   int (p_v / lambda_v + div u') q = 0   for every q

Elements: continuous quadratic displacement and an element-wise constant pressure (P2-P0,
inf-sup stable, so it does not lock as ``nu -> 1/2``). The pressure is discontinuous, so it
is eliminated element by element: the volumetric stiffness is
``B^T diag(1 / int_e (1/lambda)) B`` with ``B[e, j] = int_e div(phi_j)``, i.e.
``lambda`` times the product of the element means of ``div u`` and ``div v`` (a B-bar
method; the same with ``lambda_v`` for the damping), and a plain symmetric positive
definite displacement system remains. Material values are taken at the quadrature points
(6 per triangle), so an inclusion's edge that cuts an element is sampled inside it rather
than by the element's centroid.

Mesh: a tensor mesh of right triangles through the probe face's edges and the layers'
faces, at the coarse spacing (the shear wavelength at ``max_frequency_hz`` in the softest
region over 10), halved (red-green-blue refinement, conforming) down to
``element_size_m`` within one depth of the probe face, a quarter of the aperture around
the face's edges, and ``radius / elements_per_radius`` around each inclusion.

Boundaries: the bottom (``z = depth``) is fixed (``u = 0``; ``slip``: ``u_z = 0`` only, for
verification); the top is traction-free except under the probe face
(``|x| <= aperture_m / 2``), where the exciter pushes with the normal pressure
``p_probe(t) = F(t) / force_area_m2`` (+ deeper; the same spreading of the force as the
chains' ``F column_area_m2 / force_area_m2`` on a column of area ``column_area_m2``); the
sides are traction-free (``free``, default: the phantom ends there, far enough for an
unbounded tissue, see :class:`FEMParams`), ``roller`` (``u_x = 0``: a wall the tissue
slides along) or ``absorbing`` (dashpots ``sigma n = -rho c_s u'``). Lysmer and
Kuhlemeyer's ``rho c_p`` on the normal motion absorbs a P wave at normal incidence, but
with ``c_p = 10 c_s`` it is nearly a wall to what reaches the sides here, waves guided
along the layer at about the shear speed; ``rho c_s`` on both components reflects far less
of them (measured: benchmarks/fem_margin.py).

Time: the average-acceleration Newmark scheme (the trapezoidal rule on ``(u, v)``), exact
for a force held over the step::

    (M + dt/2 C + dt^2/4 K) du = dt M v - dt^2/2 K u + dt^2/2 f[k] L
    u <- u + du,   v <- 2 du / dt - v

It is unconditionally stable and of second order (relative phase error
``(omega dt)^2 / 12``: 0.2 % at 25 Hz with 1 ms; at most 3.3 % at ``max_frequency_hz``
with the step limit ``dt <= 1 / (10 max_frequency_hz)``, and 0.8 % at half of it, the
scans setting ``max_frequency_hz`` to twice the excitation's top), and the matrix is
factorised once; a step is one sparse product and two triangular solves. A
frequency-domain synthesis would be exact in time but needs one complex factorisation per
frequency bin of the record (5000 for 10 s at 1 ms: tens of times the whole Newmark run,
measured by benchmarks/fem_motion.py) and cannot stream the record in stretches as
:class:`ChainStepper` does.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from vibroelasto._util.validate import (check_integer, check_nonnegative, check_option,
                                        check_positive, check_range)
from vibroelasto._util.limits import LIMITS, limit
from vibroelasto.data._fem_mesh import build_mesh, coarse_spacing, estimated_elements
from vibroelasto.data.phantom import Phantom
from vibroelasto.errors import ConfigError, OutOfMemoryError
from vibroelasto.mechanics import (QUADRATURE_ORDER, c_library_quiet, factor as _factor,
                                   forms, out_of_memory, vector_probes)

SIDE_CHOICES = ("free", "roller", "absorbing")
BOTTOM_CHOICES = ("fixed", "slip")
#: Physical ranges the model accepts (soft tissue, gels and phantoms lie well inside):
#: Young's modulus in Pa, viscosity in Pa s, density in kg/m^3.
YOUNGS_MODULUS_RANGE_PA = (100.0, 10e6)
VISCOSITY_RANGE_PA_S = (1e-3, 1e4)
DENSITY_RANGE_KG_M3 = (500.0, 3000.0)
#: Fewest elements per shear wavelength at ``max_frequency_hz`` that the mesh may have
#: (P2: 16 nodes per wavelength, a phase error far below 1 %), and the default's.
MIN_ELEMENTS_PER_WAVELENGTH = 8
DEFAULT_ELEMENTS_PER_WAVELENGTH = 10
#: Fewest force steps per period of ``max_frequency_hz`` (Newmark phase error <= 3.3 % there,
#: <= 0.8 % at half of it).
MIN_STEPS_PER_PERIOD = 10
#: What to change when the continuum runs out of memory (its size, not chunk_frames).
FEM_MEMORY_FIX = ("use fewer elements (stiffen the softest region, lower the excitation's "
                  "highest frequency, fewer or larger regions) or lower "
                  "VIBROELASTO_LIMIT_FEM_ELEMENTS so that such a setting is refused up front")
#: Default margin beyond each edge of the probe face, in phantom depths, per kind of side
#: (the motion under the probe within 1 % of an unbounded tissue's: benchmarks/fem_margin.py).
MARGIN_DEPTHS = {"free": 8.0, "roller": 8.0, "absorbing": 4.0}
#: Half-side of the refined square around an inclusion, in radii.
INCLUSION_ZONE = 1.25
#: Half-width of the zone beyond each edge of the probe face meshed at ``element_size_m``,
#: in phantom depths (farther out, the coarse spacing).
NEAR_DEPTHS = 1.0


@dataclass(frozen=True)
class FEMParams:
    """How the continuum is meshed and bounded.

    Parameters
    ----------
    element_size_m : float or None
        Leg of the mesh's right triangles within one depth of the probe face, in metres.
        Default: the shear wavelength at ``max_frequency_hz`` in the softest region over 10,
        or a twentieth of the depth if that is smaller (2 mm for 4 cm). Finer around the
        face's edges (a quarter of the aperture) and the inclusions
        (``elements_per_radius``); farther out, up to the wavelength over 10. A given size
        must keep at least 8 elements per shear wavelength.
    margin_m : float or None
        Tissue beyond each edge of the probe face, in metres. Default: a laterally
        unbounded tissue, ``max(aperture, 8 depth)`` (4 depths with ``absorbing`` sides).
        Above the layer's cutoff ``c_s / (4 depth)`` (14 Hz for 15 kPa over 4 cm) waves run
        along the layer and come back from the sides; over 8 depths of viscous tissue (4
        with the dashpots) they die down so that the motion under the probe is within 1 %
        of a wider domain's (free sides at 2 depths: 16 %, at 4: 5 %; for a 5-25 Hz sweep,
        benchmarks/fem_margin.py). Give the phantom's own extent for a finite phantom.
    sides : str
        ``free`` (traction-free, default), ``roller`` (``u_x = 0``) or ``absorbing``
        (dashpots ``rho c_s`` on both components; see the module docstring).
    bottom : str
        ``fixed`` (``u = 0``, default: bone or a rigid holder) or ``slip`` (``u_z = 0``, the
        tissue slides on it; one point is pinned laterally when the sides are not
        ``roller``).
    poisson_ratio : float
        In [0, 0.49999]. Default 0.495: soft tissue is nearly incompressible (0.499 and
        more), and 0.495 already makes ``G`` within 0.34 % of ``E / 3`` while the slow
        compressional wave (``c_p = 10 c_s``, a wavelength of metres at 25 Hz) stays
        quasi-static, as in tissue. The P2-P0 elements do not lock at any value here.
    max_frequency_hz : float
        Highest frequency the motion must resolve, in Hz (default 50: twice the top of the
        default sweep, above the 30 Hz noise band). It sets the default element size and
        the checks of the mesh and of the step.
    elements_per_radius : float
        Inside the square of half-side 1.25 radii around each inclusion the mesh's legs are
        at most ``radius / elements_per_radius`` (default 6; at least 3). The inclusion's
        edge cuts elements, whose material is sampled at their quadrature points; with 3
        to 12 the uniform strain inside a 3:1 or 1:3 inclusion is within 1.6 % of
        Eshelby's (docs/simulation.md).
    """
    element_size_m: float | None = None
    margin_m: float | None = None
    sides: str = "free"
    bottom: str = "fixed"
    poisson_ratio: float = 0.495
    max_frequency_hz: float = 50.0
    elements_per_radius: float = 6.0

    def __post_init__(self):
        if self.element_size_m is not None:
            check_positive("element_size_m", self.element_size_m)
        if self.margin_m is not None:
            check_nonnegative("margin_m", self.margin_m)
        check_option("sides", self.sides, SIDE_CHOICES)
        check_option("bottom", self.bottom, BOTTOM_CHOICES)
        check_range("poisson_ratio", self.poisson_ratio, 0.0, 0.49999,
                    fix="a nearly incompressible tissue is 0.49-0.4999")
        check_positive("max_frequency_hz", self.max_frequency_hz)
        check_range("elements_per_radius", self.elements_per_radius, 3.0, 50.0,
                    fix="an inclusion's edge needs >= 3 elements per radius to be resolved")


class GridDisplacement(NamedTuple):
    """Displacement on the regular grid ``(depth, lateral)``, in metres.

    ``uz_m`` + away from the probe (deeper), ``ux_m`` + towards larger lateral position;
    each ``(..., n_depths, n_lateral)``, absolute (from the fixed bottom's frame).
    """
    uz_m: np.ndarray
    ux_m: np.ndarray


def _regions(phantom: Phantom):
    """``(label, E, eta, rho)`` of every region that lies in the phantom."""
    out = [("phantom", phantom.youngs_modulus_pa, phantom._eta(phantom),
            phantom.density_kg_m3)]
    for kind, regions in (("layer", phantom.layers), ("inclusion", phantom.inclusions)):
        for i, r in enumerate(regions):
            if kind == "layer" and r.top_m >= phantom.depth_m:
                continue
            rho = phantom.density_kg_m3 if r.density_kg_m3 is None else r.density_kg_m3
            out.append((f"{kind} {i}", r.youngs_modulus_pa, phantom._eta(r), rho))
    return out


def _check_phantom(phantom: Phantom, half_width_m: float) -> None:
    fix = {"E": "soft tissue is 1-100 kPa; the model takes Pa",
           "eta": "tissue is about 0.1-100 Pa s",
           "rho": "tissue is about 1000 kg/m^3"}
    for label, e, eta, rho in _regions(phantom):
        check_range(f"{label} youngs_modulus_pa", e, *YOUNGS_MODULUS_RANGE_PA, unit="Pa",
                    fix=fix["E"])
        check_range(f"{label} viscosity_pa_s", eta, *VISCOSITY_RANGE_PA_S, unit="Pa s",
                    fix=fix["eta"])
        check_range(f"{label} density_kg_m3", rho, *DENSITY_RANGE_KG_M3, unit="kg/m^3",
                    fix=fix["rho"])
    for i, c in enumerate(phantom.inclusions):
        if c.depth_m - c.radius_m < 0 or c.depth_m + c.radius_m > phantom.depth_m \
                or abs(c.lateral_m) + c.radius_m > half_width_m:
            raise ConfigError(
                f"inclusion {i} (depth_m={c.depth_m!r}, lateral_m={c.lateral_m!r}, "
                f"radius_m={c.radius_m!r}) leaves the domain depth [0, {phantom.depth_m:g}] m "
                f"x lateral [{-half_width_m:g}, {half_width_m:g}] m; it must lie inside: move "
                "or shrink it, or widen the domain (FEMParams.margin_m)")


def _shear_speed_m_s(e, rho, nu):
    return np.sqrt(e / (2.0 * (1.0 + nu)) / rho)


class FEMModel:
    """The mesh and matrices of a phantom's continuum (see the module docstring).

    Parameters
    ----------
    phantom : Phantom
    aperture_m : float
        Width of the probe face, in metres (``n_lines * line_pitch_m``).
    params : FEMParams

    Attributes
    ----------
    mesh, basis : the scikit-fem mesh (coordinates ``(x, z)``) and P2 vector basis.
    element_size_m, margin_m, width_m : float
    free : (n_free,) indices of the unknown degrees of freedom (the others are 0).
    mass, damping, stiffness : (n_free, n_free) CSR matrices, SI (per metre of elevation).
    load : (n_free,) load vector of a unit pressure (1 Pa) on the probe face.
    """

    def __init__(self, phantom: Phantom, *, aperture_m: float, params: FEMParams = FEMParams(),
                 n_steps: int | None = None, dt_s: float | None = None):
        if not isinstance(phantom, Phantom):
            raise TypeError(f"phantom must be a Phantom, not {type(phantom).__name__}")
        if not isinstance(params, FEMParams):
            raise TypeError(f"params must be FEMParams, not {type(params).__name__}")
        self.phantom, self.params = phantom, params
        self.aperture_m = a = check_positive("aperture_m", aperture_m,
                                             fix="the probe face: n_lines * line_pitch_m")
        depth = float(phantom.depth_m)
        nu = params.poisson_ratio
        self.margin_m = max(a, MARGIN_DEPTHS[params.sides] * depth) \
            if params.margin_m is None else params.margin_m
        self.width_m = a + 2.0 * self.margin_m
        _check_phantom(phantom, self.width_m / 2)
        regions = _regions(phantom)
        c_min = min(float(_shear_speed_m_s(e, rho, nu)) for _, e, _, rho in regions)
        wavelength = c_min / params.max_frequency_hz
        if params.element_size_m is None:
            h = min(wavelength / DEFAULT_ELEMENTS_PER_WAVELENGTH, depth / 20)
        else:
            h = params.element_size_m
            if h * MIN_ELEMENTS_PER_WAVELENGTH > wavelength * (1 + 1e-9):
                raise ConfigError(
                    f"element_size_m={h!r} gives {wavelength / h:.3g} elements per shear "
                    f"wavelength ({wavelength:.4g} m: c_s = {c_min:.4g} m/s in the softest "
                    f"region at max_frequency_hz={params.max_frequency_hz:g}); need >= "
                    f"{MIN_ELEMENTS_PER_WAVELENGTH}: use element_size_m <= "
                    f"{wavelength / MIN_ELEMENTS_PER_WAVELENGTH:.3g} or leave it to the default")
        self.element_size_m = float(h)
        far = max(float(h), wavelength / DEFAULT_ELEMENTS_PER_WAVELENGTH)
        self.coarse_element_size_m = coarse_spacing(h, far, near_fraction=min(
            1.0, (a + 2 * NEAR_DEPTHS * depth) / self.width_m))
        self.face_element_size_m = min(float(h), a / 4)
        self.inclusion_element_size_m = tuple(min(h, c.radius_m / params.elements_per_radius)
                                              for c in phantom.inclusions)
        self._check_size(phantom, c_min)
        if n_steps is not None:
            self._check_steps(n_steps, dt_s)
        try:
            self._assemble(phantom, nu)
        except MemoryError as exc:
            if isinstance(exc, OutOfMemoryError):
                raise
            raise out_of_memory("building the continuum", 4 * self.estimated_elements,
                                FEM_MEMORY_FIX) from None

    def _mesh_plan(self, phantom):
        """The mesh's outline: depth, half-width, breaks, coarse spacing and zones."""
        depth, half, h = float(phantom.depth_m), self.width_m / 2, self.element_size_m
        a2 = self.aperture_m / 2
        # the near field of the probe (its static field decays over about one depth beyond
        # the face's edges) at h, the face's surroundings and the inclusions finer, the rest
        # at the coarse spacing
        near = a2 + NEAR_DEPTHS * depth
        face = self.face_element_size_m      # the load's edges: within an aperture of them
        zones = [(-near, near, 0.0, depth, h), (-3 * a2, 3 * a2, 0.0, 2 * a2, face)]
        for c, size in zip(phantom.inclusions, self.inclusion_element_size_m):
            r = INCLUSION_ZONE * c.radius_m
            zones.append((c.lateral_m - r, c.lateral_m + r, c.depth_m - r, c.depth_m + r, size))
        z_breaks = [z for lay in phantom.layers for z in (lay.top_m, lay.bottom_m)
                    if 0 < z < depth]                                # layer faces on edges
        return dict(depth=depth, half_width=half, x_breaks=[-a2, a2], z_breaks=z_breaks,
                    coarse=self.coarse_element_size_m, zones=zones)

    def _check_size(self, phantom, c_min) -> None:
        """Refuse, before any mesh is built, a continuum whose elements exceed the ceiling
        ``fem_elements`` (memory and time grow with them), naming what sets their number."""
        n = estimated_elements(**self._mesh_plan(phantom))
        self.estimated_elements = n
        ceiling = limit("fem_elements")
        if n <= ceiling:
            return
        e_min = min(e for _, e, _, _ in _regions(phantom))
        causes = [f"element_size_m={self.element_size_m:.3g} (c_s={c_min:.3g} m/s in the "
                  f"softest region, E={e_min:.4g} Pa, at max_frequency_hz="
                  f"{self.params.max_frequency_hz:g}; depth_m={float(phantom.depth_m):g}, "
                  f"width {self.width_m:.3g} m)"]
        if phantom.layers:
            causes.append(f"{len(phantom.layers)} layer(s), each face a row of the mesh")
        if phantom.inclusions:
            causes.append(f"{len(phantom.inclusions)} inclusion(s) of "
                          f"{min(c.radius_m for c in phantom.inclusions):.3g} m radius and "
                          f"more, each meshed at radius / {self.params.elements_per_radius:g}")
        raise ConfigError(
            f"the continuum needs about {n:,} elements ({4 * n:,} unknowns), more than the "
            f"ceiling {ceiling:,} on {LIMITS['fem_elements'][1]}; set by "
            + "; ".join(causes) + ": stiffen the softest region, lower the highest frequency, "
            "narrow or shallow the domain, or use fewer regions (set "
            "VIBROELASTO_LIMIT_FEM_ELEMENTS to raise the ceiling)")

    def _check_steps(self, n_steps: int, dt_s) -> None:
        """Refuse, before any mesh is built, ``n_steps`` time steps over the continuum's
        estimated unknowns beyond the ceiling ``fem_step_unknowns`` (each step is a solve
        over every unknown), naming the step the highest frequency implies."""
        unknowns = 4 * self.estimated_elements
        work, ceiling = n_steps * unknowns, limit("fem_step_unknowns")
        if work <= ceiling:
            return
        f = self.params.max_frequency_hz
        raise ConfigError(
            f"the continuum needs {n_steps:,} time steps of {dt_s:.3g} s (at least "
            f"{MIN_STEPS_PER_PERIOD} per period of max_frequency_hz={f:g}; a simulated scan "
            f"sets it to twice the excitation's highest frequency, at least 50 Hz) over "
            f"about {unknowns:,} unknowns: {float(work):.3g} step-unknowns, more than the "
            f"ceiling {ceiling:.3g} on {LIMITS['fem_step_unknowns'][1]}: lower the "
            "excitation's highest frequency (a tone or noise band of tens of Hz), shorten "
            "the scan, or use fewer elements (set VIBROELASTO_LIMIT_FEM_STEP_UNKNOWNS to "
            "raise the ceiling)")

    # -- assembly ------------------------------------------------------------------------
    def _assemble(self, phantom, nu):
        import skfem as fem             # here: half a second of import, for the continuum alone

        depth, half = float(phantom.depth_m), self.width_m / 2
        a2 = self.aperture_m / 2
        mesh = build_mesh(**self._mesh_plan(phantom))
        with c_library_quiet():
            basis = fem.Basis(mesh, fem.ElementVector(fem.ElementTriP2()),
                              intorder=QUADRATURE_ORDER)
        if getattr(basis, "doflocs", None) is None:      # skfem logs its MemoryError, goes on
            raise MemoryError("the degree-of-freedom locations")
        basis0 = basis.with_element(fem.ElementTriP0())
        self.mesh, self.basis = mesh, basis

        xq = np.asarray(basis.global_coordinates())                # (2, n_elements, n_points)
        e, eta, rho = phantom.properties(xq[1], xq[0])
        g, g_v = e / (2 * (1 + nu)), eta / (2 * (1 + nu))        # G = E / (2 (1 + nu))
        lam_over_e = nu / ((1 + nu) * (1 - 2 * nu))               # lambda = E nu / (...)

        shear, inertia, pressure_div, compliance = forms()
        k = fem.asm(shear, basis, g=g)
        c = fem.asm(shear, basis, g=g_v)
        m = fem.asm(inertia, basis, rho=rho)
        if lam_over_e > 0:
            b = fem.asm(pressure_div, basis0, basis).tocsr()      # (n_dofs, n_elements)

            def volumetric(modulus):          # the element pressures eliminated:
                w_e = fem.asm(compliance, basis0, inv=1.0 / (lam_over_e * modulus))
                return b @ sp.diags(1.0 / w_e.diagonal()) @ b.T   # B^T diag(1/int_e 1/lam) B

            k = k + volumetric(e)
            c = c + volumetric(eta)

        top = mesh.facets_satisfying(lambda x: (np.abs(x[1]) < 1e-9 * depth)
                                     & (np.abs(x[0]) <= a2 * (1 + 1e-9)))
        fb_top = fem.FacetBasis(mesh, basis.elem, facets=top, intorder=QUADRATURE_ORDER)

        @fem.LinearForm
        def normal_push(v, w):                                    # p v_z, p = 1 Pa
            return v[1]

        load = fem.asm(normal_push, fb_top)

        sides = mesh.facets_satisfying(lambda x: np.abs(np.abs(x[0]) - half) < 1e-9 * half)
        if self.params.sides == "absorbing":
            fb = fem.FacetBasis(mesh, basis.elem, facets=sides, intorder=QUADRATURE_ORDER)
            xf = np.asarray(fb.global_coordinates())
            ef, _, rf = phantom.properties(xf[1], xf[0])
            cs = _shear_speed_m_s(ef, rf, nu)
            c = c + fem.asm(inertia, fb, rho=rf * cs)             # dashpots rho c_s u'.v

        fixed = self._fixed_dofs(mesh, basis, depth, half, sides)
        free = np.setdiff1d(np.arange(basis.N), fixed)
        self.free = free
        sub = np.ix_(free, free)
        self.stiffness = k.tocsr()[sub].tocsr()
        self.damping = c.tocsr()[sub].tocsr()
        self.mass = m.tocsr()[sub].tocsr()
        self.load = np.asarray(load)[free]

    def _fixed_dofs(self, mesh, basis, depth, half, sides):
        bottom = mesh.facets_satisfying(lambda x: np.abs(x[1] - depth) < 1e-9 * depth)
        dofs = basis.get_dofs(bottom)
        if self.params.bottom == "fixed":
            fixed = [dofs.all()]
        else:
            fixed = [dofs.all("u^2")]
            if self.params.sides != "roller":   # pin the lateral rigid motion at one point
                nodes = np.unique(mesh.facets[:, bottom])
                pin = nodes[np.argmin(np.abs(mesh.p[0, nodes]))]
                fixed.append(basis.nodal_dofs[0, [pin]])
        if self.params.sides == "roller":
            fixed.append(basis.get_dofs(sides).all("u^1"))
        return np.unique(np.concatenate(fixed))

    # -- solutions -----------------------------------------------------------------------
    def grid_operator(self, grid_depth_m, grid_lateral_m):
        """Sparse ``(Pz, Px)``, each ``(n_depths * n_lateral, n_free)``: the displacement
        on the grid (C order, depth first) from the free degrees of freedom, by the P2
        basis. Depths are clipped to ``[0, depth]`` (below the fixed bottom nothing moves)."""
        z = np.atleast_1d(np.asarray(grid_depth_m, float))
        x = np.atleast_1d(np.asarray(grid_lateral_m, float))
        half = self.width_m / 2
        if z.ndim != 1 or x.ndim != 1 or not (np.all(np.isfinite(z)) and np.all(np.isfinite(x))):
            raise ConfigError("grid_depth_m and grid_lateral_m must be 1-D arrays of finite "
                              "positions in metres")
        if np.any(np.abs(x) > half * (1 + 1e-9)):
            bad = float(x[np.argmax(np.abs(x))])
            raise ConfigError(f"grid_lateral_m holds {bad!r}, outside the domain's lateral "
                              f"[{-half:g}, {half:g}] m; widen FEMParams.margin_m")
        depth = float(self.phantom.depth_m)
        zz, xx = np.meshgrid(np.clip(z, 0.0, depth), np.clip(x, -half, half), indexing="ij")
        pts = np.vstack([xx.ravel(), zz.ravel()])
        px, pz = vector_probes(self.basis, pts)
        return pz[:, self.free].tocsr(), px[:, self.free].tocsr()

    def static(self, pressure_pa: float = 1.0) -> np.ndarray:
        """Free degrees of freedom under a constant probe pressure, in Pa (``K u = p L``)."""
        return _factor(self.stiffness).solve(pressure_pa * self.load)

    def harmonic(self, frequency_hz: float, pressure_pa: complex = 1.0) -> np.ndarray:
        """Complex amplitude of the free degrees of freedom for the probe pressure
        ``Re(p exp(i 2 pi f t))``: ``(K + i w C - w^2 M) U = p L``."""
        w = 2 * np.pi * check_positive("frequency_hz", frequency_hz)
        a = self.stiffness + 1j * w * self.damping - w ** 2 * self.mass
        return _factor(a).solve(pressure_pa * self.load.astype(complex))


class FEMStepper:
    """Advance the continuum in time, returning the displacement on a grid every
    ``output_every`` steps: the 2-D counterpart of :class:`ChainStepper`.

    Parameters
    ----------
    phantom : Phantom
    aperture_m : float
        Width of the probe face, in metres.
    dt_s : float
        Step of the piecewise-constant force, in seconds; at most
        ``1 / (10 params.max_frequency_hz)``.
    output_every : int
        Displacements are returned at steps ``0, q, 2q, ...`` (``q = output_every``): the
        state at ``t = k dt`` before the force sample ``f[k]`` acts.
    grid_depth_m, grid_lateral_m : (n_depths,), (n_lateral,) arrays
        Where the displacement is sampled, in metres (depth below the skin; lateral from the
        middle of the probe).
    params : FEMParams
    force_area_m2 : float or None
        None (default): :meth:`advance` takes the probe pressure in Pa. Given: it takes the
        exciter's total force in N and pushes with ``F / force_area_m2``, as
        :class:`ScanConfig` spreads it.
    n_steps : int or None
        The steps the caller will advance in all: given, steps x unknowns is held against
        the ceiling ``fem_step_unknowns`` before the mesh is built.

    Call :meth:`advance` with consecutive stretches of the load; the state carries over.
    """

    def __init__(self, phantom: Phantom, *, aperture_m: float, dt_s: float, output_every: int,
                 grid_depth_m, grid_lateral_m, params: FEMParams = FEMParams(),
                 force_area_m2: float | None = None, n_steps: int | None = None):
        if not isinstance(params, FEMParams):
            raise TypeError(f"params must be FEMParams, not {type(params).__name__}")
        self.dt_s = dt = check_positive("dt_s", dt_s)
        limit = 1.0 / (MIN_STEPS_PER_PERIOD * params.max_frequency_hz)
        if dt > limit * (1 + 1e-9):
            raise ConfigError(f"dt_s={dt!r} gives {1 / (dt * params.max_frequency_hz):.3g} steps "
                              f"per period at max_frequency_hz={params.max_frequency_hz:g}; "
                              f"need >= {MIN_STEPS_PER_PERIOD} (Newmark phase error): use "
                              f"dt_s <= {limit:.3g} or a lower max_frequency_hz")
        self.q = check_integer("output_every", output_every, minimum=1)
        self.scale = 1.0 if force_area_m2 is None else \
            1.0 / check_positive("force_area_m2", force_area_m2)
        self.model = model = FEMModel(phantom, aperture_m=aperture_m, params=params,
                                      n_steps=n_steps, dt_s=dt)
        self.grid_depth_m = np.atleast_1d(np.asarray(grid_depth_m, float))
        self.grid_lateral_m = np.atleast_1d(np.asarray(grid_lateral_m, float))
        self.pz, self.px = model.grid_operator(self.grid_depth_m, self.grid_lateral_m)
        m, c, k = model.mass, model.damping, model.stiffness
        # (M + dt/2 C + dt^2/4 K) du = [dt M, -dt^2/2 K] [v; u] + dt^2/2 f L
        self._lu = _factor(m + (dt / 2) * c + (dt * dt / 4) * k, fix=FEM_MEMORY_FIX)
        self._rhs = sp.hstack([dt * m, -(dt * dt / 2) * k]).tocsr()
        self._load = (dt * dt / 2) * model.load
        n = model.free.size
        self.state = np.zeros(2 * n)             # [v; u] on the free degrees of freedom
        self.n_free = n

    def _shape(self, flat):
        return flat.reshape(flat.shape[:-1] + (self.grid_depth_m.size, self.grid_lateral_m.size))

    def advance(self, load) -> GridDisplacement:
        """Apply the load samples ``load`` (``(T,)``, Pa, or N with ``force_area_m2``; + into
        the tissue), ``T`` a multiple of ``output_every``; return ``(uz, ux)``, each
        ``(T // output_every, n_depths, n_lateral)``, metres."""
        f = np.asarray(load, dtype=float) * self.scale
        if f.ndim != 1 or not np.all(np.isfinite(f)):
            raise ValueError(f"load of shape {f.shape} must be 1-D (T,) and finite")
        if f.size % self.q:
            raise ValueError(f"{f.size} load samples is not a multiple of "
                             f"output_every={self.q}")
        n, dt, q = self.n_free, self.dt_s, self.q
        s = self.state
        v, u = s[:n], s[n:]                      # views: updated in place
        uz = np.empty((f.size // q, self.pz.shape[0]))
        ux = np.empty_like(uz)
        solve, rhs, load_vec = self._lu.solve, self._rhs, self._load
        for k in range(f.size):
            if k % q == 0:
                uz[k // q] = self.pz @ u
                ux[k // q] = self.px @ u
            du = solve(rhs @ s + f[k] * load_vec)
            v *= -1.0
            v += (2.0 / dt) * du                 # v <- 2 du / dt - v
            u += du
        return GridDisplacement(self._shape(uz), self._shape(ux))

    def static(self, load: float = 1.0) -> GridDisplacement:
        """Grid displacement under a constant load (Pa, or N with ``force_area_m2``)."""
        u = self.model.static(load * self.scale)
        return GridDisplacement(self._shape(self.pz @ u), self._shape(self.px @ u))

    def harmonic(self, frequency_hz: float, load: complex = 1.0) -> GridDisplacement:
        """Complex grid amplitudes for the load ``Re(load exp(i 2 pi f t))``."""
        u = self.model.harmonic(frequency_hz, load * self.scale)
        return GridDisplacement(self._shape(self.pz @ u), self._shape(self.px @ u))
