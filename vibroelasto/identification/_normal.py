"""Normal equations of the chain's stacked equations, built from their sparsity.

Each equation (interior node i, observation j) touches a handful of parameters (its
"slots": the node's mass and the two elements on either side) plus one unknown per
observation, the probe acceleration ``c_j``, whose coefficient on row i is ``col_i``.
Eliminating ``c_j`` analytically (least squares per observation) leaves, for the
parameters, the projected normal equations

    G = sum_j Phi_j' P Phi_j,   P = I - col col' / (col' col),

with ``Phi_j`` the (n_rows, n_params) block of observation j. ``Phi_j' Phi_j`` is a sum
of small per-row blocks; the projection adds the dense rank-one terms ``w_j w_j'`` with
``w_j = Phi_j' col`` (each observation couples all rows through ``c_j``), so
``G = sum_i (per-row blocks) - W' W / (col' col)``: no dense (n_rows n_obs) matrix is
ever formed.
"""
from __future__ import annotations

import numpy as np


def fold_known(vals, idx, offset):
    """Move slots whose index is -1 (known coefficient 1, such as k_1) into ``offset``."""
    known = idx < 0
    if known.any():
        offset = offset + np.einsum("jis,is->ji", vals, known.astype(vals.dtype))
        vals = np.where(known[None], 0.0, vals)
        idx = np.where(known, 0, idx)
    return vals, idx, offset


def gram(vals, idx, offset, n_params, *, col=None, weights=None, zvals=None, zoffset=None,
         basis=None):
    """Projected (cross-)Gram matrix ``sum_j Z_j' P [Phi_j, o_j]`` of size (p+1, p+1).

    Parameters
    ----------
    vals : (n_obs, n_rows, n_slots)
        Regressor values of each slot; ``idx`` (n_rows, n_slots) gives each slot's
        parameter index (no -1 left: call :func:`fold_known` first).
    offset : (n_obs, n_rows)
        Known terms (the column that multiplies a fixed 1).
    col : (n_rows,) or None
        Coefficients of the per-observation unknown; None means no such unknown.
    weights : (n_obs,) or None
        Observation weights.
    zvals, zoffset : like vals, offset, or None
        Instruments (same sparsity); None gives the ordinary Gram matrix.
    basis : (n_obs, n_basis) or None
        Orthonormal columns: the per-observation unknowns are restricted to
        ``c = basis @ beta`` (a band-limited probe model); None leaves them free.

    Returns
    -------
    G : (p+1, p+1) ndarray; the last row/column belongs to the offset.
    """
    p = n_params
    n_obs, n_rows, n_slots = vals.shape
    aug_idx = np.concatenate([idx, np.full((n_rows, 1), p)], axis=1)
    phi = np.concatenate([vals, offset[:, :, None]], axis=2)
    z = phi if zvals is None else np.concatenate([zvals, zoffset[:, :, None]], axis=2)
    zw = z if weights is None else z * weights[:, None, None]
    G = np.zeros((p + 1, p + 1))
    blocks = np.einsum("jia,jib->iab", zw, phi, optimize=True)   # sum_j z_ija phi_ijb
    np.add.at(G, (aug_idx[:, :, None], aug_idx[:, None, :]), blocks)
    if col is not None:
        col = np.asarray(col, dtype=float)
        wz = _project_rows(zw, aug_idx, col, p)                     # (n_obs, p+1) z_j' col
        wp = wz if zvals is None and weights is None else _project_rows(phi, aug_idx, col, p)
        if basis is not None:                                       # c = U beta, U'U = I
            wz, wp = basis.T @ wz, basis.T @ wp
        G -= wz.T @ wp / float(col @ col)                           # - W_z' W_phi / col'col
    return G


def _project_rows(vals, aug_idx, col, p):
    """``W[j] = sum_i col_i Phi_ij`` scattered into parameter space: (n_obs, p+1).

    The scatter is a sparse 0/1 matrix ``S`` (row (i, s) -> column ``aug_idx[i, s]``), so
    ``W = (vals * col) S``, one sparse-dense product.
    """
    from scipy import sparse

    n_obs, n_rows, n_slots = vals.shape
    S = sparse.csr_matrix((np.ones(n_rows * n_slots), (np.arange(n_rows * n_slots),
                                                       aug_idx.reshape(-1))),
                          shape=(n_rows * n_slots, p + 1))
    M = (vals * col[None, :, None]).reshape(n_obs, n_rows * n_slots)
    return np.asarray((S.T @ M.T).T)


def solve_normal(G, *, damping: float = 0.0):
    """Solve ``G[:p,:p] theta = -G[:p, p]`` with Jacobi scaling (and LM damping)."""
    A = G[:-1, :-1]
    rhs = -G[:-1, -1]
    d = np.sqrt(np.abs(np.diag(A)))
    d[d == 0] = 1.0
    As = A / d[:, None] / d[None, :]
    if damping:
        As = As + damping * np.eye(len(d))
    try:
        sol = np.linalg.solve(As, rhs / d)
    except np.linalg.LinAlgError:
        sol = np.linalg.lstsq(As, rhs / d, rcond=None)[0]
    return sol / d


def projected_residual(vals, idx, offset, theta, *, col=None, basis=None):
    """Residual rows ``r_j = P (Phi_j theta + o_j)`` (n_obs, n_rows) and ``c_j``."""
    r = offset + np.einsum("jis,is->ji", vals, theta[idx])
    if col is None:
        return r, None
    c = -(r @ col) / float(col @ col)
    if basis is not None:
        c = basis @ (basis.T @ c)
    return r + c[:, None] * col[None, :], c
