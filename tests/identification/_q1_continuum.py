"""An independent continuum for the 2-D inversion's tests: plane-strain harmonic motion of a
nearly incompressible Kelvin-Voigt block under a moving probe, on bilinear quadrilaterals.

Nothing here is shared with :mod:`vibroelasto.data.fem`, :mod:`vibroelasto.mechanics` or the
inversion (which use quadratic triangles through scikit-fem): the elements are Q1 with one
mean dilatation per element (Q1-P0, the volumetric term ``lambda (int div u)(int div v) /
|e|``), integrated by 2 x 2 Gauss points, assembled here with numpy, and the Poisson's ratio
is 0.4995 (the inversion's is 0.495). For each angular frequency ``w`` it solves::

    -w^2 rho u - div sigma(u) = 0,  sigma = 2 G* eps(u) + lambda* tr(eps(u)) I,
    G* = G + i w eta,  lambda* = G* 2 nu / (1 - 2 nu)

on ``|x| <= half_width``, ``0 <= z <= depth`` (``z`` + away from the probe). The probe face,
``|x| <= aperture / 2`` at ``z = 0``, moves axially by 1 (the probe's displacement, + into
the tissue) and is bonded (``u_x = 0``) or slips (``u_x`` free, no shear traction); the
rest of the top is free skin; the sides are free; the bottom is fixed. The motion returned
is relative to the probe, ``u_z - 1``, as a tracker reports it.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

NU = 0.4995
GAUSS = np.array([-1.0, 1.0]) / np.sqrt(3.0)


def _unit_matrices(hx, hz):
    """Element matrices of a hx x hz rectangle (dofs: ux0, uz0, ux1, uz1, ... at the corners
    (-,-), (+,-), (+,+), (-,+)): ``2 eps:eps``, the mean-dilatation ``b b^T / |e|`` and the
    unit-density mass."""
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)
    ks = np.zeros((8, 8))
    m = np.zeros((8, 8))
    b = np.zeros(8)
    jac = hx * hz / 4.0
    for xi in GAUSS:
        for et in GAUSS:
            n = 0.25 * (1 + corners[:, 0] * xi) * (1 + corners[:, 1] * et)
            dndx = 0.25 * corners[:, 0] * (1 + corners[:, 1] * et) * 2 / hx
            dndz = 0.25 * corners[:, 1] * (1 + corners[:, 0] * xi) * 2 / hz
            bm = np.zeros((3, 8))                              # exx, ezz, 2 exz
            bm[0, 0::2] = dndx
            bm[1, 1::2] = dndz
            bm[2, 0::2] = dndz
            bm[2, 1::2] = dndx
            d = np.diag([2.0, 2.0, 1.0])                       # 2 eps:eps in Voigt form
            ks += bm.T @ d @ bm * jac
            nn = np.zeros((2, 8))
            nn[0, 0::2] = n
            nn[1, 1::2] = n
            m += nn.T @ nn * jac
            b += (bm[0] + bm[1]) * jac
    return ks, np.outer(b, b) / (hx * hz), m


def solve(modulus, frequencies_hz, *, half_width_m=0.05, depth_m=0.07, h_m=1e-3,
          aperture_m=0.038, bonded=True, density=1000.0, lateral=False):
    """Harmonic fields ``(n_freq, n_z + 1, n_x + 1)`` complex (motion relative to the probe)
    on the nodes ``(z, x)``, for ``modulus(x, z) -> (G, eta)`` (arrays at the elements'
    centres)."""
    nx, nz = int(round(2 * half_width_m / h_m)), int(round(depth_m / h_m))
    x = np.linspace(-half_width_m, half_width_m, nx + 1)
    z = np.linspace(0.0, depth_m, nz + 1)
    hx, hz = x[1] - x[0], z[1] - z[0]
    ks, kv, m = _unit_matrices(hx, hz)
    cx, cz = np.meshgrid(0.5 * (x[1:] + x[:-1]), 0.5 * (z[1:] + z[:-1]))    # (nz, nx)
    g, eta = (np.broadcast_to(v, cx.shape).ravel() for v in modulus(cx, cz))
    node = lambda i, j: j * (nx + 1) + i                                     # noqa: E731
    ii, jj = np.meshgrid(np.arange(nx), np.arange(nz))
    ii, jj = ii.ravel(), jj.ravel()
    corners = np.stack([node(ii, jj), node(ii + 1, jj), node(ii + 1, jj + 1),
                        node(ii, jj + 1)], axis=1)
    dofs = np.stack([2 * corners, 2 * corners + 1], axis=2).reshape(-1, 8)
    rows = np.repeat(dofs, 8, axis=1).ravel()
    cols = np.tile(dofs, (1, 8)).ravel()
    n_dofs = 2 * (nx + 1) * (nz + 1)
    top = node(np.arange(nx + 1), 0)
    face = top[np.abs(x) <= aperture_m / 2 + 1e-12]
    bottom = node(np.arange(nx + 1), nz)
    fixed = np.concatenate([2 * face + 1] + ([2 * face] if bonded else []) +
                           [2 * bottom, 2 * bottom + 1])
    value = np.zeros(fixed.size)
    value[:face.size] = 1.0                                                 # u_z = 1
    free = np.setdiff1d(np.arange(n_dofs), fixed)
    out = []
    for f in np.atleast_1d(frequencies_hz):
        w = 2 * np.pi * f
        gs = g + 1j * w * eta
        lam = gs * 2 * NU / (1 - 2 * NU)
        data = (gs[:, None, None] * ks + lam[:, None, None] * kv
                - w ** 2 * density * m).ravel()
        a = sp.csr_matrix((data, (rows, cols)), shape=(n_dofs, n_dofs))
        u = np.zeros(n_dofs, dtype=complex)
        u[fixed] = value
        u[free] = spla.spsolve(a[free][:, free].tocsc(), -(a[free][:, fixed] @ value))
        uz = u[1::2].reshape(nz + 1, nx + 1) - 1.0                          # relative
        out.append(np.stack([u[0::2].reshape(nz + 1, nx + 1), uz]) if lateral else uz)
    return np.array(out), z, x


def sample(fields, z, x, depth_m, lateral_m):
    """Bilinear values (exact for Q1) of ``fields`` (n, n_z, n_x) at ``depth_m x lateral_m``."""
    from scipy.interpolate import RegularGridInterpolator

    zz, xx = np.meshgrid(depth_m, lateral_m, indexing="ij")
    pts = np.column_stack([zz.ravel(), xx.ravel()])
    out = []
    for f in fields:
        re = RegularGridInterpolator((z, x), f.real)(pts)
        im = RegularGridInterpolator((z, x), f.imag)(pts)
        out.append((re + 1j * im).reshape(zz.shape))
    return np.array(out)


def inclusion(g_bg=10e3 / 3, eta_bg=2.0, ratio=3.0, radius=6e-3, centre_z=0.02):
    """``modulus`` of a circular inclusion ``ratio`` times the background (both G and eta)."""
    def modulus(cx, cz):
        inside = (cx ** 2 + (cz - centre_z) ** 2) <= radius ** 2
        k = np.where(inside, ratio, 1.0)
        return g_bg * k, eta_bg * k
    return modulus


def layers(g_bg=10e3 / 3, eta_bg=2.0, ratio=3.0, top=0.013, bottom=0.027):
    """``modulus`` of a layer ``ratio`` times the background between ``top`` and ``bottom``."""
    def modulus(cx, cz):
        k = np.where((cz >= top) & (cz < bottom), ratio, 1.0)
        return g_bg * k + 0 * cx, eta_bg * k + 0 * cx
    return modulus
