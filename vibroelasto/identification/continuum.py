"""2-D dynamic viscoelastic inversion of the tracked axial field (``method = "fem"``).

The per-line methods read each A-line as a 1-D chain. In a continuum the stress spreads
below the probe and bends around an inclusion (the axial strain inside a 3x inclusion is
about half the background's, Eshelby, not the third that springs in series predict), and
under a bonded face nearly incompressible tissue cannot expand sideways, so its strain
grows with depth. This method fits the whole image at once, frequency by frequency, with
the equations of motion of the continuum, inertia included.

Data. For each pixel (tracking window ``i`` of line ``l``) the transfer function from one
reference signal ``r(t)`` to the pixel's axial motion relative to the probe,
``d_il(f) = S_{r u_il}(f) / S_rr(f)`` (Welch), ``r`` the mean over lines of the total
compressions, at the frequencies the data carry (:func:`harmonic_field`: the strongest
coherent bins up to ``max_band_hz``). Each frequency's pixel noise (:func:`pixel_noise`,
from the field's 5-point Laplacian) weights its pixels; pixels the tracker flagged in more
than ``max_reference_outlier`` of the frames get no weight. (The Welch residual,
``S_uu - |S_ru|^2 / S_rr``, is no noise estimate here: on the project's FEM scans it
counted the motion other sources drive as noise, a thousand times the tracker's jitter.)

Model, at each angular frequency ``w``: plane strain, nearly incompressible (Poisson's
ratio ``poisson_ratio``, default 0.4999: it must be the tissue's, see docs/identification.md),
Kelvin-Voigt::

    -w^2 rho (u + a e_z) - div sigma(u) = 0,
    sigma = 2 G* eps(u) + lambda* tr(eps(u)) I,   G* = G + i w eta,
    lambda* = G* 2 nu / (1 - 2 nu)

with ``u`` the motion relative to the probe and ``a`` the probe's own displacement (its
acceleration is a body force on the motion relative to it), ``G`` and ``eta`` one value
each per cell of the parameter grid, ``rho`` the stated density. Quadratic triangles with
the element pressure eliminated (:mod:`vibroelasto.mechanics`, as the simulator).

Boundaries: the domain is the image itself (first to last window, first to last line)
and nothing is assumed of the tissue outside it (as MRE's subzone inversions do): the
axial motion on all four edges is the measured motion (bilinear between pixels). The
lateral motion on the edges, which the tracker does not measure, is the one
incompressibility implies (:func:`lateral_from_axial`: ``du_x/dx = -du_z/dz``, integrated
from the middle line), plus the middle line's own lateral motion (linear between knots
every ``knot_m`` of depth) and corrections along the perimeter (knots every ``knot_m``),
both unknown, with Gaussian priors of ``CENTRE_PRIOR`` and ``LATERAL_PRIOR`` times the
implied motion's RMS; so is ``a`` where the probe's motion was not recorded. For given
moduli the field is linear in those unknowns, so they are eliminated by (ridge) weighted
least squares at each evaluation (variable projection: the gradient with respect to the
moduli at the eliminated optimum is the partial one, the prior being part of the
eliminated objective). ``lateral_edges="fitted"`` frees the lateral motion on the edges
altogether; ``pad_m`` replaces the measured sides by modelled tissue (free outer sides
and skin) with the top and bottom still measured.

Why the priors: the lateral edges are the weak point. With the exact lateral motion on
the edges a three-layer block (1 / 3 / 1, tests/identification/_q1_continuum.py) is
recovered (1.15 / 3.08 / 0.99); with it free, or with the middle line's motion free, a
near-flat medium fits the same data as well as the truth (its data term 1.067 per datum
against the truth's 1.10) and the layer is lost (1 / 1.2 / 1); with both priors at 5 %,
0.98 / 2.74 / 0.77. Sideways motion of the whole image beyond those priors (a probe
sliding while it vibrates) is what the model cannot follow.

Why not the quasi-static model with modelled margins (``model="margins"``, the default):
on the same continuum at 5 Hz it reads the three layers 1 / 0.91 / 0.16 and the left half
of each at half the right, because its held bottom and free margins are not the tissue's;
with the measured edges nothing has to be assumed about the outside. Measured-edge models
cannot see what crosses the edges: on a 9.6 mm wide image of a 12 mm inclusion the
inclusion is in the prescribed motion, not in the fit; there the margins model wins.

Unknowns: ``theta_c = log G_c`` and ``phi_c = log eta_c``. Objective::

    J = sum_w sum_p w_p |u_w(p) - d_w(p)|^2 / N
        + (alpha / 2) sum_{c ~ c'} (theta_c - theta_c')^2
        + (alpha_eta / 2) sum_{c ~ c'} (phi_c - phi_c')^2

``N`` the number of weighted data, so that the data term of a model within the noise is
about 1 (the weights are inverse noise variances); the penalties on first differences
between neighbouring cells. The gradient is the adjoint's: ``dJ/dG_e = -2 Re(mu_e^T K_e
u_e) / N`` with ``A_ff mu = P_f^T W conj(r)`` (``A`` complex symmetric): one factorisation
per frequency per evaluation serves the solution, the eliminated unknowns and the adjoint.
Minimised by L-BFGS-B in log space.

Regularisation from the data (discrepancy principle): ``alpha`` decreases from
``REG_START`` by ``REG_STEP`` (each fit warm-started from the last) until the data term
reaches the noise level (1, within ``DISCREPANCY``) or ``REG_MIN``; ``alpha_eta`` is
``ETA_REG`` times ``alpha`` (the viscosity is the weaker part of the field).

Scale. Multiplying ``G*`` everywhere by ``s`` changes the field only through inertia, by
``w^2 rho L^2 / |G*|``. The fit's curvature along ``log s`` (the data term's second
difference, in units of the noise) gives the standard error of the scale; the moduli are
reported in Pa (``scale_source = "inertia"``) when twice that error is below
``SCALE_TOLERANCE``, and stay relative (``"none"``) otherwise.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy import optimize, signal

from vibroelasto.errors import InputError

#: The least power of the reference at a picked frequency, relative to the strongest.
MIN_POWER = 1e-2
#: Bounds of log(G / G_start) and log(eta / eta_start): a factor of 100 either way.
LOG_BOUND = np.log(100.0)
#: Discrepancy principle: first regularisation, factor between steps, smallest.
REG_START, REG_STEP, REG_MIN = 1e-1, 0.25, 1e-4
#: The data term is at the noise level when it is within this many of its standard
#: deviations (sqrt(2 / N) for N complex data of unit variance) of 1; the steps also stop
#: when one lowers it by less than ``REG_GAIN`` (the rest is model error, not signal).
DISCREPANCY_SD, REG_GAIN = 3.0, 0.01
#: Most iterations of each step before the last (each warm-starts the next).
STEP_ITER = 30
#: Viscosity penalty relative to the modulus penalty.
ETA_REG = 10.0
#: Largest relative error (2 standard errors, on log scale) at which the scale is reported.
SCALE_TOLERANCE = np.log(1.15)
#: Growth of the cells' lateral size from one to the next beyond the image's sides.
PAD_GROWTH = 1.3
#: Prior standard deviation of the corrections to the lateral motion on the edges that
#: incompressibility implies, relative to that motion's RMS.
LATERAL_PRIOR = 0.02
#: Prior standard deviation of the middle line's lateral motion (relative to the same RMS;
#: None: free).
CENTRE_PRIOR = 0.02
#: Bounds of log(eta / Pa s): tissue's shear viscosity is of order 0.1-10 Pa s.
VISCOSITY_BOUNDS = (np.log(1e-3), np.log(1e3))
#: Starting moduli of the homogeneous search (G, Pa) and its loss tangent at 15 Hz.
START_MODULI_PA = (300.0, 1e3, 3e3, 1e4, 3e4, 1e5)
START_LOSS = 0.1


@dataclass(frozen=True)
class HarmonicField:
    """Transfer functions of every pixel from the reference signal, at the frequencies used.

    ``field`` (n_freq, n_depths, n_lines) complex: the axial motion relative to the probe
    per unit reference; ``weight`` (n_freq, n_depths, n_lines) the inverse noise
    variance (0: not used); ``coherence`` (n_depths, n_lines) mean over the frequencies;
    ``frequency_hz`` (n_freq,); ``probe`` (n_freq,) complex the probe's displacement per
    unit reference, + into the tissue, or None where it was not recorded.
    """
    field: np.ndarray
    weight: np.ndarray
    coherence: np.ndarray
    frequency_hz: np.ndarray
    probe: np.ndarray | None = None


def pixel_noise(field) -> float:
    """The variance of one pixel's noise in a harmonic field (n_depths, n_lines) complex,
    from the 5-point Laplacian, which takes out the smooth field the tissue moves with and
    leaves 20 times the variance of white noise; robustly, from the median of its squared
    magnitude (exponential for complex Gaussian noise: median = mean ln 2). It measures
    the tracker's jitter, not motion the reference does not explain (which a Welch
    residual would count as noise)."""
    lap = (field[1:-1, 1:-1] * 4 - field[:-2, 1:-1] - field[2:, 1:-1]
           - field[1:-1, :-2] - field[1:-1, 2:])
    if lap.size == 0:
        return float(np.mean(np.abs(field) ** 2)) * 1e-4
    # |lap|^2 of complex white noise (variance s2 = E|n|^2) is exponential with mean 20 s2:
    # its median is 20 s2 ln 2
    return float(np.median(np.abs(lap) ** 2) / (20.0 * np.log(2.0)))


def _pick_bins(f, prr, med_coh, *, max_band_hz, min_coherence, max_frequencies):
    """The strongest coherent bins, at least two apart (distinct tones), lowest first."""
    ok = np.flatnonzero((f > 0) & (f <= max_band_hz) & (med_coh >= min_coherence))
    if ok.size:                   # the excitation's, not leakage: within 1/MIN_POWER of the peak
        ok = ok[prr[ok] >= MIN_POWER * prr[ok].max()]
    chosen = []
    for i in ok[np.argsort(prr[ok])[::-1]]:
        if all(abs(int(i) - j) >= 2 for j in chosen):
            chosen.append(int(i))
        if len(chosen) == max_frequencies:
            break
    return np.sort(np.asarray(chosen, dtype=int))


def harmonic_field(x, frame_rate_hz: float, *, segment_s: float, band_hz=None,
                   max_band_hz: float = 30.0, min_coherence: float = 0.9,
                   max_frequencies: int = 6, unreliable=None,
                   probe_displacement_m=None) -> HarmonicField:
    """The data of the inversion from the motion ``x`` (n_frames, n_lines, n_depths),
    relative to the probe.

    The frequencies: the ``max_frequencies`` strongest bins (of the reference's power) in
    ``band_hz`` if given, else above 0 and up to ``max_band_hz``, whose median coherence
    over the pixels is at least ``min_coherence``. ``unreliable`` (n_lines, n_depths)
    bool: pixels that get no weight. ``probe_displacement_m`` (n_frames,): the probe's
    recorded motion, + into the tissue.
    """
    from vibroelasto.identification.inversion import reference_spectra

    x = np.asarray(x, dtype=float)
    sp_ = reference_spectra(x, frame_rate_hz, segment_s)
    f, prr, pru, coh, r, kw = sp_.f, sp_.prr, sp_.pru, sp_.coherence, sp_.r, sp_.kw
    tiny = np.finfo(float).tiny
    prr_ = np.maximum(prr, tiny)[:, None, None]
    med = np.median(coh.reshape(coh.shape[0], -1), axis=1)
    lo, hi = (0.0, max_band_hz) if band_hz is None else band_hz
    bins = _pick_bins(np.where(f >= lo, f, -1.0), prr, med, max_band_hz=hi,
                      min_coherence=min_coherence, max_frequencies=max_frequencies)
    if bins.size == 0:
        raise InputError(
            f"no frequency bin in {lo:g}-{hi:g} Hz has a median coherence of at least "
            f"{min_coherence:g} between the pixels and the lines' total compression: the "
            "scan shows no motion the force drives coherently; check the exciter, record "
            "longer, or lower identify.fem.min_coherence")
    h = pru[bins] / prr_[bins]
    var = np.array([pixel_noise(hk) for hk in h])               # (n_freq,)
    w = np.broadcast_to((1.0 / np.maximum(var, tiny))[:, None, None], h.shape).copy()
    if unreliable is not None:
        w[:, np.asarray(unreliable, dtype=bool).T] = 0.0
    if not (w > 0).any():
        raise InputError("every pixel was flagged by the tracker in too many frames: nothing "
                         "to fit; raise identify.fem.max_reference_outlier or track again")
    probe = None
    if probe_displacement_m is not None:
        _, pra = signal.csd(r, np.asarray(probe_displacement_m, dtype=float), **kw)
        probe = pra[bins] / prr[bins]
    return HarmonicField(h, w, coh[bins].mean(axis=0), f[bins], probe)


class ContinuumModel:
    """The dynamic continuum on the image's rectangle (see the module docstring).

    Parameters
    ----------
    depth_m, lateral_m : (n_depths,), (n_lines,) increasing
        The pixels' grid, metres; the rectangle spans it.
    element_m : float
        Side of the parameter cells (each two right triangles), rounded to tile the image.
    knot_m : float
        Spacing of the knots of the unknown lateral motion along the perimeter.
    density_kg_m3 : float
        The tissue's density.
    """

    def __init__(self, depth_m, lateral_m, *, element_m: float, knot_m: float,
                 density_kg_m3: float, lateral_edges: str = "incompressible",
                 poisson_ratio: float = 0.4999, pad_m: float = 0.0):
        import skfem as fem

        from vibroelasto.mechanics import QUADRATURE_ORDER, forms, vector_probes

        z = np.asarray(depth_m, dtype=float)
        xl = np.asarray(lateral_m, dtype=float)
        nz = max(2, int(round((z[-1] - z[0]) / element_m)))
        nx = max(2, int(round((xl[-1] - xl[0]) / element_m)))
        xn, zn = np.linspace(xl[0], xl[-1], nx + 1), np.linspace(z[0], z[-1], nz + 1)
        if pad_m > 0:             # tissue beside the image, in cells growing outwards
            h, reach, steps = xn[1] - xn[0], 0.0, []
            while reach < pad_m * (1 - 1e-9):
                h *= PAD_GROWTH
                reach += h
                steps.append(reach)
            st = np.asarray(steps)
            xn = np.concatenate([xl[0] - st[::-1], xn, xl[-1] + st])
            nx = xn.size - 1
        self.pad_m = float(pad_m)
        mesh = fem.MeshTri.init_tensor(xn, zn)
        basis = fem.Basis(mesh, fem.ElementVector(fem.ElementTriP2()), intorder=QUADRATURE_ORDER)
        basis0 = basis.with_element(fem.ElementTriP0())
        shear, inertia, pressure_div, _ = forms()
        lam_over_g = 2 * poisson_ratio / (1 - 2 * poisson_ratio)
        k_loc = shear.elemental(basis, g=1.0).tolocal()           # (n_el, 12, 12)
        b_loc = pressure_div.elemental(basis0, basis).tolocal()
        b_loc = b_loc.reshape(k_loc.shape[0], -1)
        area = np.asarray(basis0.dx).sum(axis=1)
        self.k_loc = k_loc + lam_over_g * b_loc[:, :, None] * b_loc[:, None, :] \
            / area[:, None, None]
        self.m_loc = density_kg_m3 * inertia.elemental(basis, rho=1.0).tolocal()
        self.edofs = np.asarray(basis.element_dofs).T             # (n_el, 12)
        self.n_dofs = basis.N
        self.mesh, self.basis = mesh, basis
        self.density_kg_m3 = float(density_kg_m3)
        self.knot_m = float(knot_m)
        centroid = mesh.p[:, mesh.t].mean(axis=1)                 # (2, n_el)
        ci = np.clip(np.searchsorted(xn, centroid[0]) - 1, 0, nx - 1)
        cj = np.clip(np.searchsorted(zn, centroid[1]) - 1, 0, nz - 1)
        self.cell = cj * nx + ci                                  # (n_el,)
        self.shape = (nz, nx)
        self.n_cells = nz * nx
        self.cell_depth_m = 0.5 * (zn[1:] + zn[:-1])
        self.cell_lateral_m = 0.5 * (xn[1:] + xn[:-1])
        # boundaries: without a pad every edge prescribed, axial from the data, lateral
        # from knots; with one the image's top and the whole bottom (the pads' top is free
        # skin, their outer sides free)
        if pad_m > 0:
            tol = 1e-9 * (z[-1] - z[0])
            edge = mesh.facets_satisfying(
                lambda p: ((np.abs(p[1] - z[0]) < tol) & (p[0] >= xl[0] - tol)
                           & (p[0] <= xl[-1] + tol)) | (np.abs(p[1] - z[-1]) < tol))
        else:
            edge = mesh.boundary_facets()
        axial = np.asarray(basis.get_dofs(edge).all("u^2"))
        lateral = np.asarray(basis.get_dofs(edge).all("u^1"))
        self.axial_bc, self.lateral_bc = axial, lateral
        self.prescribed = np.concatenate([axial, lateral])
        self.free = np.setdiff1d(np.arange(basis.N), self.prescribed)
        locs = np.asarray(basis.doflocs)
        self.axial_bc_xz = locs[:, axial]
        self.lateral_bc_xz = locs[:, lateral]
        self.lateral_edges = lateral_edges
        lx, lz = locs[:, lateral]
        if pad_m > 0:             # top and bottom: a constant each (free), corrections in x
            on_top = np.abs(lz - z[0]) < 0.5 * (z[-1] - z[0])
            bottom = _hats(lx, xn[0], xn[-1], knot_m) * (~on_top)[:, None]
            knots = np.linspace(xn[0], xn[-1], bottom.shape[1])
            beside = (knots < xl[0]) | (knots > xl[-1])   # under the pads: nothing implied
            free_cols = np.hstack([np.column_stack([on_top, ~on_top]).astype(float),
                                   bottom[:, beside]])
            corr = np.hstack([_hats(lx, xl[0], xl[-1], knot_m) * on_top[:, None],
                              bottom[:, ~beside]])
            if lateral_edges == "fitted":
                free_cols, corr = np.hstack([free_cols, corr]), corr[:, :0]
        elif lateral_edges == "fitted":
            free_cols = _perimeter_hats(locs[:, lateral], xl[0], xl[-1], z[0], z[-1], knot_m)
            corr = free_cols[:, :0]
        else:       # the centre line's motion, free; corrections along the perimeter
            free_cols = _hats(lz, z[0], z[-1], knot_m)
            corr = _perimeter_hats(locs[:, lateral], xl[0], xl[-1], z[0], z[-1], knot_m)
        self.lateral_knots = np.hstack([free_cols, corr])
        #: columns of lateral_knots that are free (the rest: corrections, with a prior)
        self.n_free_knots = free_cols.shape[1]
        zz, xx = np.meshgrid(z, xl, indexing="ij")
        self.data_op = vector_probes(basis, np.vstack([xx.ravel(), zz.ravel()]))[1]
        self.data_op_free = self.data_op[:, self.free].tocsr()
        self.data_op_pre = self.data_op[:, self.prescribed].tocsr()
        ones_z = np.zeros(basis.N)
        ones_z[np.asarray(basis.nodal_dofs[1])] = 1.0
        ones_z[np.asarray(basis.facet_dofs[1])] = 1.0        # P2: the edges' midpoints
        self._ones_z = ones_z
        self._assembly()
        # first differences between cells that share a side
        idx = np.arange(self.n_cells).reshape(nz, nx)
        pairs = np.concatenate([np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()]),
                                np.stack([idx[:-1].ravel(), idx[1:].ravel()])], axis=1)
        n = pairs.shape[1]
        d = sp.csr_matrix((np.r_[np.ones(n), -np.ones(n)],
                           (np.r_[np.arange(n), np.arange(n)], np.r_[pairs[0], pairs[1]])),
                          shape=(n, self.n_cells))
        self.laplacian = (d.T @ d).tocsr()
        self.depth_m, self.lateral_m = z, xl

    def _assembly(self):
        """Maps from the element entries to the free-free and free-prescribed blocks."""
        ne, nl = self.edofs.shape
        rows = np.repeat(self.edofs, nl, axis=1).ravel()
        cols = np.tile(self.edofs, (1, nl)).ravel()
        pos = np.full(self.n_dofs, -1)
        pos[self.free] = np.arange(self.free.size)
        ppos = np.full(self.n_dofs, -1)
        ppos[self.prescribed] = np.arange(self.prescribed.size)
        nf, npre = self.free.size, self.prescribed.size
        self._blocks = []
        for sel, cpos, ncol in ((pos[cols] >= 0, pos, nf), (ppos[cols] >= 0, ppos, npre)):
            keep = (pos[rows] >= 0) & sel
            r, c = pos[rows[keep]], cpos[cols[keep]]
            lin = r.astype(np.int64) * ncol + c
            uniq, inv = np.unique(lin, return_inverse=True)
            gather = sp.csr_matrix((np.ones(inv.size), (inv, np.flatnonzero(keep))),
                                   shape=(uniq.size, rows.size))
            ur, uc = uniq // ncol, uniq % ncol
            indptr = np.searchsorted(ur, np.arange(nf + 1))
            self._blocks.append((gather, uc.astype(np.int32), indptr, (nf, ncol)))
        m_full = sp.csr_matrix((self.m_loc.ravel(), (rows, cols)),
                               shape=(self.n_dofs, self.n_dofs))
        self.mass_ones = (m_full @ self._ones_z)[self.free]       # M e_z on the free rows

    def blocks(self, gstar, w):
        """``(A_ff, A_fp)`` for complex element moduli ``gstar`` (n_el,) at ``w`` rad/s."""
        entries = ((gstar[:, None, None] * self.k_loc) - w ** 2 * self.m_loc).ravel()
        out = []
        for gather, indices, indptr, shape in self._blocks:
            out.append(sp.csr_matrix((gather @ entries, indices, indptr), shape=shape))
        return out

    def solve(self, g, eta, w, axial, lateral, probe=0.0):
        """The full displacement (n_dofs,) complex for cell moduli ``g``, viscosities ``eta``
        (n_cells,) at ``w`` rad/s, with the edges' axial and lateral values (as
        ``axial_bc_xz``, ``lateral_bc_xz``) and the probe's displacement ``probe``."""
        gstar = (np.asarray(g) + 1j * w * np.asarray(eta))[self.cell]
        a_ff, a_fp = self.blocks(gstar, w)
        pre = np.concatenate([axial, lateral]).astype(complex)
        u = np.zeros(self.n_dofs, dtype=complex)
        u[self.prescribed] = pre
        u[self.free] = spla.spsolve(a_ff.tocsc(), w ** 2 * self.mass_ones * probe - a_fp @ pre)
        return u

    def boundary_values(self, field):
        """The axial values on the edges (n_axial_bc,) from one field (n_depths, n_lines)."""
        from scipy.interpolate import RegularGridInterpolator

        pts = np.column_stack([np.clip(self.axial_bc_xz[1], self.depth_m[0], self.depth_m[-1]),
                               np.clip(self.axial_bc_xz[0], self.lateral_m[0],
                                       self.lateral_m[-1])])
        re = RegularGridInterpolator((self.depth_m, self.lateral_m), field.real)(pts)
        im = RegularGridInterpolator((self.depth_m, self.lateral_m), field.imag)(pts)
        return re + 1j * im

    def cell_values(self, values, depth_m, lateral_m):
        """``values`` (n_cells,) at the points ``depth_m x lateral_m`` (their cell's)."""
        nz, nx = self.shape
        zc = np.clip(np.searchsorted(self.cell_depth_m, depth_m) - 1, 0, nz - 1)
        xc = np.clip(np.searchsorted(self.cell_lateral_m, lateral_m) - 1, 0, nx - 1)
        # nearest cell centre
        zc = np.where(np.abs(np.asarray(depth_m) - self.cell_depth_m[np.minimum(zc + 1, nz - 1)])
                      < np.abs(np.asarray(depth_m) - self.cell_depth_m[zc]),
                      np.minimum(zc + 1, nz - 1), zc)
        xc = np.where(np.abs(np.asarray(lateral_m) - self.cell_lateral_m[np.minimum(xc + 1, nx - 1)])
                      < np.abs(np.asarray(lateral_m) - self.cell_lateral_m[xc]),
                      np.minimum(xc + 1, nx - 1), xc)
        return np.asarray(values).reshape(nz, nx)[np.ix_(zc, xc)]


def _perimeter_hats(xz, x0, x1, z0, z1, knot_m):
    """Linear hat functions at knots every ``knot_m`` along the rectangle's perimeter
    (periodic), evaluated at the points ``xz`` (2, n) on it: (n, n_knots)."""
    w, h = x1 - x0, z1 - z0
    x, z = xz
    tol = 1e-9 * max(w, h)
    s = np.where(np.abs(z - z0) < tol, x - x0,                               # top
                 np.where(np.abs(x - x1) < tol, w + (z - z0),                 # right
                          np.where(np.abs(z - z1) < tol, w + h + (x1 - x),    # bottom
                                   2 * w + h + (z1 - z))))                    # left
    per = 2 * (w + h)
    n = max(4, int(round(per / knot_m)))
    t = s / per * n
    k0 = np.floor(t).astype(int) % n
    frac = t - np.floor(t)
    out = np.zeros((s.size, n))
    out[np.arange(s.size), k0] += 1.0 - frac
    out[np.arange(s.size), (k0 + 1) % n] += frac
    return out


def _hats(z, z0, z1, knot_m):
    """Linear hat functions of one coordinate (depth or lateral position) at knots every
    ``knot_m`` (at least 2) from ``z0`` to ``z1``, evaluated at ``z``: (n, n_knots)."""
    n = max(2, int(round((z1 - z0) / knot_m)) + 1)
    t = np.clip((np.asarray(z) - z0) / (z1 - z0), 0.0, 1.0) * (n - 1)
    k0 = np.minimum(np.floor(t).astype(int), n - 2)
    frac = t - k0
    out = np.zeros((t.size, n))
    out[np.arange(t.size), k0] = 1.0 - frac
    out[np.arange(t.size), k0 + 1] += frac
    return out


def lateral_from_axial(field, depth_m, lateral_m, xz, *, kernel_m):
    """The lateral motion at the points ``xz`` (2, n) that nearly incompressible tissue
    implies from its axial motion ``field`` (n_depths, n_lines), relative to the motion of
    the image's middle line: ``du_x/dx = -du_z/dz`` (div u = 0), so
    ``u_x(x, z) - u_x(x_mid, z) = -int_{x_mid}^x e_zz(z, x') dx'``, with the axial strain
    ``e_zz`` the least-squares slope over ``kernel_m`` of depth."""
    from scipy.interpolate import RegularGridInterpolator
    from scipy.integrate import cumulative_trapezoid

    from vibroelasto.tracking.strain import axial_strain

    step = float(np.median(np.diff(depth_m)))
    k = max(3, int(round(kernel_m / step)) | 1)
    k = min(k, depth_m.size)
    e = np.stack([axial_strain(part.T, depth_m, n_windows=k).T
                  for part in (field.real, field.imag)])        # (2, n_depths, n_lines)
    mid = 0.5 * (lateral_m[0] + lateral_m[-1])
    integral = cumulative_trapezoid(e, lateral_m, axis=2, initial=0.0)
    at_mid = np.stack([[np.interp(mid, lateral_m, row) for row in part] for part in integral])
    integral = integral - at_mid[:, :, None]
    pts = np.column_stack([np.clip(xz[1], depth_m[0], depth_m[-1]),
                           np.clip(xz[0], lateral_m[0], lateral_m[-1])])
    re, im = (RegularGridInterpolator((depth_m, lateral_m), -part)(pts) for part in integral)
    return re + 1j * im


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of the data term: its value (sum of weighted squares), gradient with
    respect to the cells' log G and log eta, and the count of weighted data."""
    chi2: float
    grad_theta: np.ndarray
    grad_phi: np.ndarray
    n_data: int


class Problem:
    """The data term of the fit of ``model`` to ``data`` (see the module docstring)."""

    def __init__(self, model: ContinuumModel, data: HarmonicField):
        self.model, self.data = model, data
        self.bc = [model.boundary_values(f) for f in data.field]
        self.lat = [np.zeros(model.lateral_bc.size, dtype=complex) if
                    model.lateral_edges == "fitted" else
                    lateral_from_axial(f, model.depth_m, model.lateral_m, model.lateral_bc_xz,
                                       kernel_m=model.knot_m / 2) for f in data.field]
        self.d = [f.ravel() for f in data.field]
        self.w = [wk.ravel() for wk in data.weight]
        self.n_data = int(sum(np.count_nonzero(wk) for wk in self.w))
        # the corrections to the lateral motion incompressibility implies: a prior standard
        # deviation of LATERAL_PRIOR of that motion's RMS
        n_c = model.lateral_knots.shape[1] + (1 if data.probe is None else 0)
        self.prior = []
        for lat in self.lat:
            p = np.zeros(n_c)
            if model.lateral_edges != "fitted":
                rms = max(float(np.sqrt(np.mean(np.abs(lat) ** 2))), 1e-300)
                p[model.n_free_knots:model.lateral_knots.shape[1]] = \
                    1.0 / (LATERAL_PRIOR * rms) ** 2
                if CENTRE_PRIOR is not None:          # the middle line's own motion: small
                    p[:model.n_free_knots] = 1.0 / (CENTRE_PRIOR * rms) ** 2
            self.prior.append(p)
        self.omega = 2 * np.pi * np.asarray(data.frequency_hz, dtype=float)

    def evaluate(self, theta, phi, *, gradient=True) -> Evaluation:
        m = self.model
        g, eta = np.exp(theta)[m.cell], np.exp(phi)[m.cell]
        chi2 = 0.0
        gt = np.zeros(m.n_cells)
        gp = np.zeros(m.n_cells)
        hats = m.lateral_knots
        for k, w in enumerate(self.omega):
            gstar = g + 1j * w * eta
            a_ff, a_fp = m.blocks(gstar, w)
            # complex and indefinite: partial pivoting (4 times faster than symmetric mode)
            lu = spla.splu(a_ff.tocsc(), permc_spec="MMD_AT_PLUS_A")
            # columns: the data's axial edges, each lateral knot, the probe (if unknown)
            pre0 = np.concatenate([self.bc[k], self.lat[k]])
            rhs = [-(a_fp @ pre0)]
            pre_cols = np.zeros((m.prescribed.size, hats.shape[1]))
            pre_cols[m.axial_bc.size:] = hats
            rhs.append(-(a_fp @ pre_cols))
            probe = None if self.data.probe is None else self.data.probe[k]
            body = (w ** 2) * m.mass_ones                         # per unit probe motion
            if probe is None:
                rhs.append(body[:, None])
            else:
                rhs[0] = rhs[0] + body * probe
            rhs = np.column_stack([rhs[0][:, None]] + rhs[1:])
            sol = lu.solve(rhs)
            pred = m.data_op_free @ sol                           # (n_pix, 1 + n_c)
            pred[:, 0] += m.data_op_pre @ pre0
            pred[:, 1:1 + hats.shape[1]] += m.data_op_pre @ pre_cols
            wk = self.w[k]
            sw = np.sqrt(wk)
            c = _weighted_lstsq(sw[:, None] * pred[:, 1:], sw * (self.d[k] - pred[:, 0]),
                                self.prior[k])
            r = pred[:, 0] + pred[:, 1:] @ c - self.d[k]
            # the prior on the corrections is part of the eliminated objective, so that
            # the partial gradient below is its gradient (variable projection)
            chi2 += float(np.sum(wk * np.abs(r) ** 2) + np.sum(self.prior[k] * np.abs(c) ** 2))
            if not gradient:
                continue
            u = np.zeros(m.n_dofs, dtype=complex)
            u[m.free] = sol[:, 0] + sol[:, 1:] @ c
            u[m.prescribed] = pre0 + pre_cols @ c[:hats.shape[1]]
            mu = np.zeros(m.n_dofs, dtype=complex)
            mu[m.free] = lu.solve(m.data_op_free.T @ (wk * np.conj(r)))
            ue, me = u[m.edofs], mu[m.edofs]                      # (n_el, 12)
            z = np.einsum("ei,eij,ej->e", me, m.k_loc, ue)
            dg = -2.0 * z.real                                    # dchi2 / dG_e
            de = 2.0 * w * z.imag                                 # dchi2 / deta_e
            gt += np.bincount(m.cell, g * dg, minlength=m.n_cells)
            gp += np.bincount(m.cell, eta * de, minlength=m.n_cells)
        return Evaluation(chi2, gt, gp, self.n_data)


def _weighted_lstsq(a, b, prior):
    """Least squares with a ridge: ``prior`` (n_columns,) the inverse prior variances of
    the unknowns (0: free), plus a faint one (the knots' columns may be nearly dependent)."""
    ah = a.conj().T
    n = ah @ a
    ridge = 1e-10 * max(float(np.real(np.trace(n))) / max(n.shape[0], 1), 1e-300)
    return np.linalg.solve(n + np.diag(ridge + prior), ah @ b)


@dataclass(frozen=True)
class InversionFit:
    """The fitted moduli and how the fit went."""
    model: ContinuumModel
    log_modulus: np.ndarray        # (n_cells,) log G, Pa (meaningful up to a constant
    log_viscosity: np.ndarray      # unless scale_identified); log eta, Pa s
    misfit: float                  # the data term over its count: ~1 at the noise level
    regularization: float          # the alpha the discrepancy principle chose
    scale_error: float             # standard error of log(scale) from the curvature
    scale_identified: bool
    n_iterations: int
    converged: bool
    message: str
    alphas: tuple = ()             # (alpha, misfit) of each step of the choice


def _fit(problem, x0, alpha, bounds, max_iter, tol):
    n = problem.model.n_cells
    lap = problem.model.laplacian

    def total(x):
        th, ph = x[:n], x[n:]
        ev = problem.evaluate(th, ph)
        lt, lp = lap @ th, lap @ ph
        j = ev.chi2 / ev.n_data + 0.5 * alpha * float(th @ lt) \
            + 0.5 * ETA_REG * alpha * float(ph @ lp)
        grad = np.concatenate([ev.grad_theta / ev.n_data + alpha * lt,
                               ev.grad_phi / ev.n_data + ETA_REG * alpha * lp])
        return j, grad

    return optimize.minimize(total, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                             options=dict(maxiter=int(max_iter), ftol=tol, gtol=1e-10))


def homogeneous_start(problem) -> float:
    """``log G`` of the homogeneous medium that fits best, at the viscosity of loss
    tangent ``START_LOSS`` at 15 Hz: the best of a grid of moduli, refined by a bounded
    scalar search between its neighbours."""
    n = problem.model.n_cells

    def chi2(t):
        p = t + np.log(START_LOSS / (2 * np.pi * 15.0))
        return problem.evaluate(np.full(n, t), np.full(n, p), gradient=False).chi2

    grid = np.log(START_MODULI_PA)
    c = [chi2(t) for t in grid]
    i = int(np.argmin(c))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    res = optimize.minimize_scalar(chi2, bounds=(lo, hi), method="bounded",
                                   options=dict(xatol=0.02, maxiter=20))
    return float(res.x) if res.fun < c[i] else float(grid[i])


def _rescaled(problem, x, bounds):
    """``x`` with its log moduli shifted by the constant that fits best (within a factor of
    3): the scale is the fit's flattest direction, which L-BFGS crosses slowest; the
    structure found at one scale is searched at the others."""
    n = problem.model.n_cells
    lo = np.array([b[0] for b in bounds[:n]])
    hi = np.array([b[1] for b in bounds[:n]])

    def chi2(c):
        return problem.evaluate(np.clip(x[:n] + c, lo, hi), x[n:], gradient=False).chi2

    res = optimize.minimize_scalar(chi2, bounds=(-np.log(3.0), np.log(3.0)), method="bounded",
                                   options=dict(xatol=0.01, maxiter=12))
    if res.fun < chi2(0.0):
        return np.r_[np.clip(x[:n] + res.x, lo, hi), x[n:]]
    return x


def scale_error(problem, theta, phi, step=0.05) -> float:
    """Standard error of log(scale) (G* multiplied everywhere) from the curvature of the
    data term (in units of the noise: a sum of weighted squares)."""
    c = [problem.evaluate(theta + s, phi + s, gradient=False).chi2 for s in (-step, 0.0, step)]
    curv = (c[0] + c[2] - 2 * c[1]) / step ** 2
    return float(np.sqrt(2.0 / curv)) if curv > 0 else float("inf")


def invert(data: HarmonicField, depth_m, lateral_m, *, element_m: float, knot_m: float,
           density_kg_m3: float, regularization: float | None, max_iter: int,
           tol: float = 1e-6, progress=None, **model_kw) -> InversionFit:
    """Fit ``log G`` and ``log eta`` per cell to the harmonic fields (see the module
    docstring). ``regularization`` None: chosen by the discrepancy principle.
    ``progress(step, n_steps)`` is called after each fit."""
    model = ContinuumModel(depth_m, lateral_m, element_m=element_m, knot_m=knot_m,
                           density_kg_m3=density_kg_m3, **model_kw)
    problem = Problem(model, data)
    t0 = homogeneous_start(problem)
    p0 = t0 + np.log(START_LOSS / (2 * np.pi * 15.0))
    n = model.n_cells
    x = np.r_[np.full(n, t0), np.full(n, p0)]
    bounds = [(t0 - LOG_BOUND, t0 + LOG_BOUND)] * n + [VISCOSITY_BOUNDS] * n
    if regularization is None:
        alphas = []
        a = REG_START
        while a >= REG_MIN * (1 - 1e-9):
            alphas.append(a)
            a *= REG_STEP
    else:
        alphas = [float(regularization)]
    history, nit, res = [], 0, None
    for i, a in enumerate(alphas):
        last = i == len(alphas) - 1
        res = _fit(problem, x, a, bounds, max_iter if last else STEP_ITER, tol)
        x, nit = _rescaled(problem, res.x, bounds), nit + int(res.nit)
        chi = problem.evaluate(x[:n], x[n:], gradient=False).chi2 / problem.n_data
        history.append((a, chi))
        if progress is not None:
            progress(i + 1, len(alphas))
        if chi <= 1.0 + DISCREPANCY_SD * np.sqrt(2.0 / problem.n_data) or (
                len(history) > 1 and chi > (1.0 - REG_GAIN) * history[-2][1]):
            break
    theta, phi = x[:n], x[n:]
    err = scale_error(problem, theta, phi)
    return InversionFit(model, theta, phi, history[-1][1], history[-1][0], err,
                        bool(2 * err <= SCALE_TOLERANCE), nit, bool(res.success),
                        str(res.message), tuple(history))
