"""2-D model-based inversion of the tracked axial field (``method = "fem"``).

The per-line methods read each A-line as a 1-D chain. In a continuum the stress spreads
below the probe and bends around an inclusion, so their relative stiffness is biased with
depth and striped across lines (docs/identification.md, "On continua"). This method fits
the whole image at once with the finite elements of the continuum simulator
(:mod:`vibroelasto.data.fem`, through :mod:`vibroelasto.mechanics`: plane strain, nearly incompressible, P2 displacement with the
element pressures eliminated).

Data. For each pixel (tracking window ``i`` of line ``l``) the transfer function from one
reference signal ``r(t)`` to the pixel's axial motion relative to the probe,
``H_il(f) = S_{r u_il}(f) / S_rr(f)`` (Welch, as the TF method), with ``r`` the mean over
lines of the total compressions. One force drives the tissue, so ``H(f)`` is the field per
unit of ``r``: an image of phasors at each frequency of the low band. Its noise variance,
``(S_uu - |S_ru|^2 / S_rr) / (S_rr n_avg)`` (the power of ``u`` that ``r`` does not
explain, over the number of averages), weights the pixel; pixels the tracker flagged in
more than ``max_reference_outlier`` of the frames get no weight.

Model. Quasi-static plane strain::

    div sigma(u) = 0,   sigma = 2 G eps(u) + lambda tr(eps(u)) I,   lambda = G 2 nu / (1 - 2 nu)

on the depths the windows span (first to last window) and laterally the lines' span plus
``pad`` on each side (tissue beyond the image, whose moduli are fitted with the rest, with
no data: the penalty below carries the image's values out). Boundaries, one field for the
real and one for the imaginary part of ``H`` at every bin of the band:

- top under the image: the axial motion of the shallowest windows (bilinear between
  lines), the lateral free (no shear traction: the probe face is frictionless);
- top beyond the image: free skin;
- the deepest row, across the whole width: the axial motion of the deepest windows
  (beyond the image, the edge line's value), the lateral held (``fem_bottom="fixed"``:
  deep tissue moves little sideways, a rigid base not at all) or free (``"slip"``);
- the outer sides: free.

The tissue beyond the image matters: the image's own sides, free of normal traction, let
the tissue under the probe bulge out, and on the inclusion phantom's static field the true
moduli then fit the data worse than a homogeneous medium (1.30 times the misfit); with an
image's depth of tissue either side and the bottom held laterally, 0.05 times. A uniform
axial translation of the data translates the solution, so motion relative to the probe
serves as well as absolute motion; multiplying ``G`` everywhere leaves ``u`` unchanged, so
only relative modulus is identified, as by the per-line methods. Quasi-static: the band's
shear wavelengths are several times the image (36 cm at 5 Hz in 10 kPa), and on the
inclusion phantom's noiseless harmonic field the inversion reads 2.99 at the 3x
inclusion's centre from the static field, 2.97 at 5 Hz and 2.91 at 10 Hz.

Unknowns: ``theta_e = log G_e``, one per element. Objective::

    J(theta) = sum_k sum_p w_p (u_k(p) - d_k(p))^2 / J_0
               + (alpha / 2) sum_{e ~ e'} (theta_e - theta_e')^2

over the fields ``k`` and pixels ``p``, ``J_0`` the data term of the homogeneous medium
(so that ``alpha`` is relative to the misfit a uniform tissue leaves, whatever the scan's
amplitude or noise), the penalty over the pairs of elements that share an edge (first
differences, independent of the element size for a smooth field). The gradient is the
adjoint's: with ``K(theta) = sum_e exp(theta_e) K_e``, ``dJ/dtheta_e = -exp(theta_e)
sum_k lambda_k^T K_e u_k`` where ``K_ff lambda_k = P_f^T W r_k``: one factorisation per
evaluation serves every field. Minimised by L-BFGS-B (scipy) within a factor of 100
either way of the homogeneous start.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy import optimize, signal

from vibroelasto.errors import InputError
from vibroelasto.mechanics import PROBE_CHUNK

#: Poisson's ratio of the model (the continuum simulator's default: soft tissue is nearly
#: incompressible; G within 0.34 % of E/3).
POISSON_RATIO = 0.495
#: Bounds of log(G / G_start): a factor of 100 either way.
LOG_BOUND = np.log(100.0)
#: Growth of the elements' lateral size from one to the next beyond the image's sides.
PAD_GROWTH = 1.3
#: Share of the fields' energy (weighted) that the principal fields keep.
FIELD_ENERGY = 1e-4
#: Pixel weights are capped at this multiple of their median (a few near-noiseless pixels
#: must not carry the fit).
WEIGHT_CAP = 10.0


@dataclass(frozen=True)
class HarmonicField:
    """Transfer functions of every pixel from the reference signal, in the band.

    ``field`` (n_fields, n_depths, n_lines) real: the real and imaginary parts at each
    bin; ``weight`` (n_depths, n_lines) the pixels' inverse noise variance relative to the
    median (0: not used); ``coherence`` (n_depths, n_lines) in-band mean;
    ``frequency_hz`` the bins used.
    """
    field: np.ndarray
    weight: np.ndarray
    coherence: np.ndarray
    frequency_hz: np.ndarray


@dataclass(frozen=True)
class ReferenceSpectra:
    """Welch spectra of the motion ``x`` (n_frames, n_lines, n_depths) against the mean
    over lines of the total compressions ``r``: ``f``, ``prr`` (n_freq,), ``pru``, ``puu``
    and ``coherence`` (n_freq, n_depths, n_lines), the segment ``nper`` in frames and the
    Welch keywords ``kw`` (for further spectra against ``r``)."""
    f: np.ndarray
    prr: np.ndarray
    pru: np.ndarray
    puu: np.ndarray
    coherence: np.ndarray
    nper: int
    r: np.ndarray
    kw: dict


def reference_spectra(x, frame_rate_hz: float, segment_s: float) -> ReferenceSpectra:
    """The spectra both 2-D models read (:class:`ReferenceSpectra`)."""
    from vibroelasto.identification.tf import welch_segment

    r = (x[:, :, 0] - x[:, :, -1]).mean(axis=1)                 # total compression, mean
    nper = welch_segment(x.shape[0], frame_rate_hz, segment_s)
    kw = dict(fs=frame_rate_hz, nperseg=nper, axis=0, detrend="constant")
    u = x.transpose(0, 2, 1)                                    # (n_frames, n_depths, n_lines)
    f, prr = signal.welch(r, **kw)
    _, pru = signal.csd(r[:, None, None], u, **kw)              # (n_freq, n_depths, n_lines)
    _, puu = signal.welch(u, **kw)
    tiny = np.finfo(float).tiny
    prr_ = np.maximum(prr, tiny)[:, None, None]
    coh = np.clip(np.abs(pru) ** 2 / np.maximum(prr_ * puu, tiny), 0.0, 1.0)
    return ReferenceSpectra(f, prr, pru, puu, coh, nper, r, kw)


def harmonic_field(x, frame_rate_hz: float, *, segment_s: float, band_hz=None,
                   max_band_hz: float = 10.0, min_coherence: float = 0.9,
                   unreliable=None) -> HarmonicField:
    """The data of the inversion from the motion ``x`` (n_frames, n_lines, n_depths).

    The band: ``band_hz`` as given, else the bins above 0 and up to ``max_band_hz`` whose
    median coherence over the pixels is at least ``min_coherence``. ``unreliable``
    (n_lines, n_depths) bool: pixels that get no weight.
    """
    x = np.asarray(x, dtype=float)
    n_frames = x.shape[0]
    sp_ = reference_spectra(x, frame_rate_hz, segment_s)
    f, prr, pru, puu, coh, nper = sp_.f, sp_.prr, sp_.pru, sp_.puu, sp_.coherence, sp_.nper
    tiny = np.finfo(float).tiny
    prr_ = np.maximum(prr, tiny)[:, None, None]
    h = pru / prr_
    if band_hz is not None:
        band = (f >= band_hz[0]) & (f <= band_hz[1]) & (f > 0)
    else:
        med = np.median(coh.reshape(coh.shape[0], -1), axis=1)
        band = (f > 0) & (f <= max_band_hz) & (med >= min_coherence)
    if not band.any():
        raise InputError(
            f"no frequency bin up to {max_band_hz:g} Hz has a median coherence of at least "
            f"{min_coherence:g} between the pixels and the lines' total compression: the "
            "scan shows no motion the force drives coherently; check the exciter, record "
            "longer, or lower identify.fem.min_coherence")
    n_avg = max(1.0, 2.0 * n_frames / nper - 1.0)               # Welch, 50 % overlap
    noise = np.maximum(puu - np.abs(pru) ** 2 / prr_, 0.0) / (prr_ * n_avg)
    var = noise[band].mean(axis=0)                              # (n_depths, n_lines)
    fields = np.concatenate([h[band].real, h[band].imag], axis=0)
    w = 1.0 / np.maximum(var, tiny)
    if unreliable is not None:
        w[np.asarray(unreliable, dtype=bool).T] = 0.0
    used = w > 0
    if not used.any():
        raise InputError("every pixel was flagged by the tracker in too many frames: nothing "
                         "to fit; raise identify.fem.max_reference_outlier or track again")
    w = np.minimum(w / np.median(w[used]), WEIGHT_CAP)
    return HarmonicField(fields, w, coh[band].mean(axis=0), f[band])


class RectangleModel:
    """The quasi-static continuum on the rectangle ``depth_m x lateral_m`` (see the module
    docstring), with one modulus per element.

    Parameters
    ----------
    depth_m, lateral_m : (n_depths,), (n_lines,) increasing
        The pixels' grid, metres; the rectangle spans it.
    element_m : float
        Leg of the mesh's right triangles under the image (rounded so that they tile it).
    pad_m : float
        Tissue modelled beyond each side of the image, metres, in elements growing by
        ``PAD_GROWTH`` from one to the next; 0: the image alone, its sides prescribed
        axially and free of normal traction.
    bottom_lateral : bool
        Hold the deepest row's lateral motion (else it is free of shear traction).
    """

    def __init__(self, depth_m, lateral_m, *, element_m: float, pad_m: float = 0.0,
                 bottom_lateral: bool = True):
        import skfem as fem

        from vibroelasto.mechanics import QUADRATURE_ORDER, forms, vector_probes

        z = np.asarray(depth_m, dtype=float)
        xl = np.asarray(lateral_m, dtype=float)
        nz = max(2, int(np.ceil((z[-1] - z[0]) / element_m - 1e-9)))
        nx = max(2, int(np.ceil((xl[-1] - xl[0]) / element_m - 1e-9)))
        xn = np.linspace(xl[0], xl[-1], nx + 1)
        h = xn[1] - xn[0]
        steps, reach = [], 0.0
        while reach < pad_m * (1 - 1e-9):
            h *= PAD_GROWTH
            reach += h
            steps.append(reach)
        if steps:
            s = np.asarray(steps)
            xn = np.concatenate([xl[0] - s[::-1], xn, xl[-1] + s])
        mesh = fem.MeshTri.init_tensor(xn, np.linspace(z[0], z[-1], nz + 1))
        basis = fem.Basis(mesh, fem.ElementVector(fem.ElementTriP2()), intorder=QUADRATURE_ORDER)
        basis0 = basis.with_element(fem.ElementTriP0())
        shear, _, pressure_div, _ = forms()
        lam_over_g = 2 * POISSON_RATIO / (1 - 2 * POISSON_RATIO)
        # unit-modulus element matrices: 2 eps:eps and the eliminated pressure,
        # lambda/G b b^T / |e| with b = int_e div(phi) (B-bar, as data.fem)
        k_loc = shear.elemental(basis, g=1.0).tolocal()           # (n_el, 12, 12)
        b_loc = pressure_div.elemental(basis0, basis).tolocal()   # (n_el, 12, 1)
        b_loc = b_loc.reshape(k_loc.shape[0], -1)
        area = np.asarray(basis0.dx).sum(axis=1)                  # (n_el,)
        k_loc = k_loc + lam_over_g * b_loc[:, :, None] * b_loc[:, None, :] / area[:, None, None]
        self.k_loc = k_loc
        self.edofs = np.asarray(basis.element_dofs).T             # (n_el, 12)
        ne, nl = self.edofs.shape
        self._rows = np.repeat(self.edofs, nl, axis=1).ravel()
        self._cols = np.tile(self.edofs, (1, nl)).ravel()
        self.n_dofs = basis.N
        self.mesh, self.basis = mesh, basis
        self.n_elements = ne
        # prescribed: the axial displacement on the image's top, the whole bottom (and the
        # image's sides without a pad), the bottom's lateral displacement (held), and one
        # lateral dof (the rigid lateral translation) at the node nearest the top's middle
        eps = 1e-9 * (z[-1] - z[0])
        inside = lambda x: (x[0] >= xl[0] - eps) & (x[0] <= xl[-1] + eps)    # noqa: E731
        bottom = mesh.facets_satisfying(lambda x: np.abs(x[1] - z[-1]) < eps)
        edges = [mesh.facets_satisfying(lambda x: inside(x) & (np.abs(x[1] - z[0]) < eps)),
                 bottom]
        if pad_m == 0:                                            # the image's sides
            edges.append(mesh.facets_satisfying(
                lambda x: (np.abs(x[0] - xl[0]) < eps) | (np.abs(x[0] - xl[-1]) < eps)))
        axial = np.unique(np.concatenate([np.asarray(basis.get_dofs(e).all("u^2"))
                                          for e in edges]))
        held = [np.asarray(basis.get_dofs(bottom).all("u^1"))] if bottom_lateral else []
        top_nodes = np.flatnonzero(np.isclose(mesh.p[1], z[0]))
        pin = top_nodes[np.argmin(np.abs(mesh.p[0, top_nodes] - 0.5 * (xl[0] + xl[-1])))]
        #: the prescribed dofs: first the axial ones (from the data), then those held at 0
        self.bc_dofs = np.concatenate([axial] + held + [basis.nodal_dofs[0, [pin]]])
        self.n_axial_bc = axial.size
        self.free = np.setdiff1d(np.arange(basis.N), self.bc_dofs)
        self.axial_bc_xz = np.asarray(basis.doflocs)[:, axial]   # (2, n_axial): (x, z)
        zz, xx = np.meshgrid(z, xl, indexing="ij")
        self.data_op = vector_probes(basis, np.vstack([xx.ravel(), zz.ravel()]))[1]
        f2t = np.asarray(mesh.f2t)
        pairs = f2t[:, (f2t >= 0).all(axis=0)]                    # elements sharing an edge
        n = pairs.shape[1]
        d = sp.csr_matrix((np.r_[np.ones(n), -np.ones(n)],
                           (np.r_[np.arange(n), np.arange(n)], np.r_[pairs[0], pairs[1]])),
                          shape=(n, ne))
        self.laplacian = (d.T @ d).tocsr()                        # sum of squared differences
        self.depth_m, self.lateral_m = z, xl

    def stiffness(self, g):
        """The global matrix for element moduli ``g`` (n_elements,)."""
        data = (self.k_loc * g[:, None, None]).ravel()
        return sp.csr_matrix((data, (self._rows, self._cols)), shape=(self.n_dofs,) * 2)

    def boundary_values(self, fields):
        """Values at the prescribed dofs ``bc_dofs``, (n_bc, n_fields), from the fields
        (n_fields, n_depths, n_lines): the axial ones by bilinear interpolation (beyond the
        image, the edge line's), the held ones 0."""
        from scipy.interpolate import RegularGridInterpolator

        interp = RegularGridInterpolator((self.depth_m, self.lateral_m),
                                         np.moveaxis(fields, 0, -1))
        x, z = self.axial_bc_xz
        out = np.zeros((self.bc_dofs.size, fields.shape[0]))
        out[:self.n_axial_bc] = interp(np.column_stack([
            np.clip(z, self.depth_m[0], self.depth_m[-1]),
            np.clip(x, self.lateral_m[0], self.lateral_m[-1])]))
        return out

    def solve(self, g, bc_values):
        """Full displacement vectors (n_dofs, n_fields) for moduli ``g`` and the boundary
        data, and the factorised free block."""
        from vibroelasto.mechanics import factor

        kf = self.stiffness(g)[self.free]                         # the free rows
        u = np.zeros((self.n_dofs, bc_values.shape[1]))
        u[self.bc_dofs] = bc_values
        lu = factor(kf[:, self.free])
        u[self.free] = lu.solve(-(kf[:, self.bc_dofs] @ bc_values))
        return u, lu

    def element_values(self, values, depth_m, lateral_m):
        """``values`` (n_elements,) at the points ``depth_m x lateral_m`` (their element's)."""
        zz, xx = np.meshgrid(depth_m, lateral_m, indexing="ij")
        z = np.clip(zz.ravel(), self.depth_m[0], self.depth_m[-1])
        x = np.clip(xx.ravel(), self.lateral_m[0], self.lateral_m[-1])
        find = self.mesh.element_finder()
        e = np.concatenate([find(x[i:i + PROBE_CHUNK], z[i:i + PROBE_CHUNK])
                            for i in range(0, x.size, PROBE_CHUNK)])   # bounded memory
        return values[e].reshape(zz.shape)


@dataclass(frozen=True)
class InversionFit:
    """The fitted moduli and how the fit went."""
    model: RectangleModel
    log_modulus: np.ndarray       # (n_elements,), mean 0 over the elements
    misfit: float                 # data term relative to the homogeneous medium's
    n_iterations: int
    converged: bool
    message: str


def principal_fields(data: HarmonicField, *, energy: float = FIELD_ENERGY) -> np.ndarray:
    """The fields rotated onto their principal components in the weighted norm, down to
    those that leave at most ``energy`` of the total out.

    The solution is linear in each field's boundary data and the misfit is a sum over
    fields of weighted squares, so replacing the fields ``F`` (n_fields x n_pixels) by
    ``Q F`` with ``Q`` orthogonal leaves the misfit unchanged; with ``Q = U^T`` from the
    SVD ``F W^1/2 = U S V^T`` the rows come in decreasing energy, and dropping those
    beyond ``1 - energy`` of it drops what is noise (one force drives the tissue: a
    quasi-static field per unit force has one shape, a viscous one two; measured: 1-2
    components carry 1 - 1e-4 of the fields of 2 to 16 bins) at a fraction of the
    solves."""
    f = data.field.reshape(data.field.shape[0], -1)               # (n_fields, n_pixels)
    sw = np.sqrt(data.weight.ravel())
    u, sv, _ = np.linalg.svd(f * sw, full_matrices=False)
    share = np.cumsum(sv ** 2) / max(float(np.sum(sv ** 2)), np.finfo(float).tiny)
    r = min(int(np.searchsorted(share, 1.0 - energy) + 1), sv.size)
    return (u[:, :r].T @ f).reshape((r,) + data.field.shape[1:])   # Q F, Q = U^T orthogonal


def objective(model: RectangleModel, data: HarmonicField, regularization: float):
    """``J(theta)`` and its gradient (see the module docstring), as a function of
    ``theta`` (n_elements,) returning ``(J, dJ/dtheta)``."""
    fields = principal_fields(data)
    d = fields.reshape(fields.shape[0], -1).T                     # (n_pixels, n_fields)
    w = data.weight.ravel()[:, None]
    bc = model.boundary_values(fields)
    p_op, p_opT = model.data_op, model.data_op.T.tocsr()
    free, lap = model.free, model.laplacian
    k_loc, edofs = model.k_loc, model.edofs

    def data_term(theta):
        u, lu = model.solve(np.exp(theta), bc)
        r = p_op @ u - d
        return 0.5 * float(np.sum(w * r * r)), u, lu, r

    j0 = data_term(np.zeros(model.n_elements))[0]
    scale = 1.0 / max(j0, np.finfo(float).tiny)

    def total(theta):
        jd, u, lu, r = data_term(theta)
        lam = np.zeros_like(u)
        lam[free] = lu.solve((p_opT @ (w * r))[free])             # K_ff lambda = P_f^T W r
        ul, ll = u[edofs], lam[edofs]                             # (n_el, 12, n_fields)
        grad_d = -np.exp(theta) * np.sum(ll * (k_loc @ ul), axis=(1, 2))
        lt = lap @ theta
        j = scale * jd + 0.5 * regularization * float(theta @ lt)
        return j, scale * grad_d + regularization * lt

    return total


def invert(data: HarmonicField, depth_m, lateral_m, *, element_m: float,
           regularization: float, max_iter: int, tol: float = 1e-7, **model_kw) -> InversionFit:
    """Fit ``log G`` per element to the harmonic field (see the module docstring);
    ``model_kw`` go to :class:`RectangleModel`."""
    model = RectangleModel(depth_m, lateral_m, element_m=element_m, **model_kw)
    total = objective(model, data, regularization)
    bounds = [(-LOG_BOUND, LOG_BOUND)] * model.n_elements
    res = optimize.minimize(total, np.zeros(model.n_elements), jac=True,
                            method="L-BFGS-B", bounds=bounds,
                            options=dict(maxiter=int(max_iter), ftol=tol, gtol=1e-9))
    # the data term at the solution is J less the penalty; neither changes when a constant
    # is taken off theta (the field is scale-free, the penalty sees differences only)
    theta = res.x - res.x.mean()
    misfit = float(res.fun) - 0.5 * regularization * float(theta @ (model.laplacian @ theta))
    return InversionFit(model, theta, misfit, int(res.nit), bool(res.success),
                        str(res.message))
