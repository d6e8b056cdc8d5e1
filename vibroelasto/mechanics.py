"""The continuum's finite elements, shared by the simulator (:mod:`vibroelasto.data.fem`)
and the 2-D inversion (:mod:`vibroelasto.identification.inversion`): the weak forms, the
quadrature and the sparse factorisation (the model itself is described in data.fem).
"""
from __future__ import annotations

import contextlib
import functools
import logging
import os
import tempfile

import scipy.sparse as sp
import scipy.sparse.linalg as spla

#: Quadrature order of the element integrals (6 points per triangle).
QUADRATURE_ORDER = 4
#: Points located at a time by :func:`vector_probes` (bounds the memory of the location).
PROBE_CHUNK = 256


@functools.lru_cache(maxsize=None)
def forms():
    """The weak forms of the continuum (data.fem's docstring), ``(shear, inertia,
    pressure_div, compliance)``: ``2 G eps(u):eps(v)`` (``w.g``), ``rho u.v`` (``w.rho``),
    ``p div v`` and ``p q / lambda`` (``w.inv = 1 / lambda``)."""
    import skfem as fem
    from skfem.helpers import ddot, div, dot, sym_grad

    @fem.BilinearForm
    def shear(u, v, w):                                           # 2 G eps(u):eps(v)
        return 2.0 * w.g * ddot(sym_grad(u), sym_grad(v))

    @fem.BilinearForm
    def inertia(u, v, w):                                         # rho u.v
        return w.rho * dot(u, v)

    @fem.BilinearForm
    def pressure_div(p, v, w):                                    # p div v
        return p * div(v)

    @fem.BilinearForm
    def compliance(p, q, w):                                      # p q / lambda
        return p * q * w.inv

    return shear, inertia, pressure_div, compliance


@contextlib.contextmanager
def c_library_quiet():
    """What C libraries print to file descriptor 2 (SuperLU's "malloc fails for local
    dworkptr[]."), and scikit-fem's logged warnings ("Unable to calculate global DOF
    locations.", which it logs when an allocation fails and goes on), kept from the user:
    descriptor 2 points at a temporary file meanwhile; the failure itself is raised."""
    log = logging.getLogger("skfem")
    level, log.level = log.level, logging.CRITICAL
    try:
        with tempfile.TemporaryFile() as sink:
            saved = os.dup(2)
            try:
                os.dup2(sink.fileno(), 2)
                yield
            finally:
                os.dup2(saved, 2)
                os.close(saved)
    finally:
        log.setLevel(level)


def out_of_memory(what: str, n_unknowns: int, fix: str):
    """The one line for a continuum computation that ran out of memory."""
    from vibroelasto.errors import OutOfMemoryError

    return OutOfMemoryError(f"{what} over {n_unknowns:,} unknowns needs more memory than "
                            f"this machine has: {fix}")


def factor(a, *, fix: str = "use fewer elements"):
    """Sparse LU of the symmetric ``a``: minimum degree on ``A^T + A`` with the diagonal
    pivots kept unless they are small (always, for the positive definite Newmark and
    static matrices). On these meshes it has half the fill of scipy's default. Nothing
    SuperLU prints reaches the user; running out of memory is one
    :class:`~vibroelasto.errors.OutOfMemoryError` saying ``fix``."""
    a = a.tocsc()
    try:
        with c_library_quiet():
            return spla.splu(a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.1,
                             options=dict(SymmetricMode=True))
    except MemoryError:
        raise out_of_memory("the sparse factorisation", a.shape[0], fix) from None
    except RuntimeError as exc:
        if "malloc" not in str(exc) and "memory" not in str(exc):
            raise
        raise out_of_memory("the sparse factorisation", a.shape[0], fix) from None


def vector_probes(basis, points):
    """``(px, pz)``, each ``(n_points, n_dofs)`` CSR: the lateral and axial displacement
    of a P2 vector basis at ``points`` (2, n_points) in ``(x, z)``. In chunks: skfem's
    point location tries every point against the elements near any of them, (points x
    candidates) at once (6656 points at once: 440 MB)."""
    px, pz = [], []
    for i in range(0, points.shape[1], PROBE_CHUNK):
        p = basis.probes(points[:, i:i + PROBE_CHUNK]).tocsr()
        n = p.shape[0] // 2                                     # rows: u_x, then u_z
        px.append(p[:n])
        pz.append(p[n:])
    return sp.vstack(px).tocsr(), sp.vstack(pz).tocsr()
