"""Motion of many MSD chains at once, exact for piecewise-constant force.

Each chain (docs/theory.md section 2) obeys ``M a + B v + K x = u``,
``u = [f(t), 0, ..., 0]`` (the force pushes node 1, at the skin; the last element is tied to
a fixed boundary).
With the state ``s = [x, v]``::

    s' = A s + b f,   A = [[0, I], [-M^-1 K, -M^-1 B]],   b = [0; M^-1 e_1]

and ``f`` held constant over each step ``dt``, the exact discrete model is
``s[k+1] = Ad s[k] + bd f[k]`` with ``[[Ad, bd], [0, 1]] = expm([[A, b], [0, 0]] dt)``
(van Loan). All lines advance together in blocks of ``N`` steps (a block recursion):

    s[k0 + j] = Ad^j s[k0] + sum_{i<j} Ad^(j-1-i) bd f[k0 + i]

so that one block of every line costs two batched matrix products, and only one small
batched product per block is sequential. Nothing loops over the samples of a line in Python.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from vibroelasto._util.blas import single_blas_thread
from vibroelasto._util.validate import check_positive


def chain_matrices(mass_kg, damping_n_s_per_m, stiffness_n_per_m):
    """``M``, ``B``, ``K`` of chains, each ``(..., n, n)`` (docs/theory.md section 2)."""
    m = np.asarray(mass_kg, float)
    b = np.asarray(damping_n_s_per_m, float)
    k = np.asarray(stiffness_n_per_m, float)
    if not (m.shape == b.shape == k.shape) or m.ndim < 1:
        raise ValueError(f"mass, damping and stiffness must have the same shape (..., n), got "
                         f"{m.shape}, {b.shape}, {k.shape}")
    for name, a in (("mass_kg", m), ("damping_n_s_per_m", b), ("stiffness_n_per_m", k)):
        if not np.all(np.isfinite(a)) or np.any(a < 0) or (name != "damping_n_s_per_m"
                                                           and np.any(a <= 0)):
            raise ValueError(f"{name} must be finite and > 0 (damping >= 0)")

    def tridiag(c):
        n = c.shape[-1]
        out = np.zeros(c.shape + (n,))
        idx = np.arange(n)
        diag = c.copy()                         # element i below node i ...
        diag[..., 1:] += c[..., :-1]            # ... and element i-1 above it
        out[..., idx, idx] = diag
        out[..., idx[:-1], idx[1:]] = -c[..., :-1]
        out[..., idx[1:], idx[:-1]] = -c[..., :-1]
        return out

    n = m.shape[-1]
    mm = np.zeros(m.shape + (n,))
    mm[..., np.arange(n), np.arange(n)] = m
    return mm, tridiag(b), tridiag(k)


def discretize(mass_kg, damping_n_s_per_m, stiffness_n_per_m, dt_s: float):
    """Exact zero-order-hold model of each chain: ``Ad (L, 2n, 2n)``, ``bd (L, 2n)``."""
    dt = check_positive("dt_s", dt_s)
    m = np.atleast_2d(np.asarray(mass_kg, float))
    mm, bb, kk = chain_matrices(m, np.atleast_2d(damping_n_s_per_m),
                                np.atleast_2d(stiffness_n_per_m))
    n_lines, n = m.shape
    s = 2 * n
    # one small expm per distinct chain (a layered phantom's lines are all one chain, an
    # inclusion's a few dozen), each line then a copy of its chain's: the same numbers as
    # one expm per line, since equal inputs give equal outputs
    rows = np.concatenate([m, np.atleast_2d(np.asarray(damping_n_s_per_m, float)),
                           np.atleast_2d(np.asarray(stiffness_n_per_m, float))], axis=1)
    _, first, chain_of = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    ad = np.empty((first.size, s, s))
    bd = np.empty((first.size, s))
    with single_blas_thread():   # small products: threads only wait on each other
        for j, i in enumerate(first):
            big = np.zeros((s + 1, s + 1))
            big[:n, n:s] = np.eye(n)
            big[n:s, :n] = -kk[i] / m[i][:, None]
            big[n:s, n:s] = -bb[i] / m[i][:, None]
            big[n, s] = 1.0 / m[i, 0]
            e = scipy.linalg.expm(big * dt)
            ad[j] = e[:s, :s]
            bd[j] = e[:s, s]
    chain_of = chain_of.reshape(n_lines)
    return ad[chain_of], bd[chain_of]


class ChainStepper:
    """Advance many chains together, returning node positions every ``output_every`` steps.

    Parameters
    ----------
    mass_kg, damping_n_s_per_m, stiffness_n_per_m : (n_lines, n) arrays
    dt_s : float
        Step of the piecewise-constant force, in seconds.
    output_every : int
        Positions are returned at steps ``0, q, 2q, ...`` (``q = output_every``): the state
        at ``t = k dt`` before the force sample ``f[k]`` acts.

    Call :meth:`advance` with consecutive stretches of the force; the state carries over.
    """

    def __init__(self, mass_kg, damping_n_s_per_m, stiffness_n_per_m, dt_s: float, *,
                 output_every: int = 1):
        ad, bd = discretize(mass_kg, damping_n_s_per_m, stiffness_n_per_m, dt_s)
        q = int(output_every)
        if q < 1:
            raise ValueError(f"{output_every=} must be >= 1")
        self.dt_s = float(dt_s)
        self.q = q
        n_lines, s = bd.shape
        n = s // 2
        self.n_lines, self.n_nodes = n_lines, n
        r = max(1, 48 // q)           # outputs per block
        big = n_lines * r * n * q * r * 8
        while r > 1 and big > 32e6:   # keep the block operators under ~32 MB
            r -= 1
            big = n_lines * r * n * q * r * 8
        self.r = r
        self.block = nb = q * r
        # h[m] = Ad^m bd for m = 0..nb-1 ; powers Ad^j at the output steps j = 0, q, ...
        h = np.empty((nb, n_lines, s))
        p_out = np.empty((r, n_lines, n, s))
        power = np.broadcast_to(np.eye(s), (n_lines, s, s)).copy()
        for m in range(nb):
            if m % q == 0:
                p_out[m // q] = power[:, :n, :]
            h[m] = np.einsum("lij,lj->li", power, bd)
            power = power @ ad
        self.ad_block = power                                   # Ad^N
        # forced part at the output steps: g_out[l, jj, node, i] = (Ad^(j-1-i) bd)[node], i < j
        g_out = np.zeros((n_lines, r, n, nb))
        for jj in range(r):
            j = jj * q
            for i in range(j):
                g_out[:, jj, :, i] = h[j - 1 - i][:, :n]
        self.g_out = g_out.reshape(n_lines, r * n, nb)
        self.g_end = np.ascontiguousarray(h[::-1].transpose(1, 2, 0))  # (L, s, nb): Ad^(N-1-i) bd
        self.p_out = np.ascontiguousarray(p_out.transpose(1, 0, 2, 3)).reshape(n_lines, r * n, s)
        self.state = np.zeros((n_lines, s))
        self._finished = False

    def advance(self, force) -> np.ndarray:
        """Apply the force samples ``force`` and return positions ``(T // q, n_lines, n)``.

        ``force`` is ``(T,)`` (the same force on every line) or ``(n_lines, T)``, in N, with
        ``T`` a multiple of ``output_every``. A stretch that is not a whole number of
        blocks must be the last one.
        """
        if self._finished:
            raise RuntimeError("the previous stretch was not a whole number of blocks; "
                               "it must have been the last")
        f = np.asarray(force, dtype=float)
        t = f.shape[-1]
        if t % self.q:
            raise ValueError(f"{t} force samples is not a multiple of output_every={self.q}")
        if f.ndim == 2 and f.shape[0] != self.n_lines:
            raise ValueError(f"force of shape {f.shape} does not match {self.n_lines} lines")
        n_out = t // self.q
        nb = self.block
        n_blocks = -(-t // nb)
        pad = n_blocks * nb - t
        if pad:
            f = np.concatenate([f, np.zeros(f.shape[:-1] + (pad,))], axis=-1)
            self._finished = True
        u = f.reshape(f.shape[:-1] + (n_blocks, nb))
        u = np.swapaxes(u, -1, -2)                                # (..., nb, n_blocks)
        forced_end = np.matmul(self.g_end, u)                     # (L, s, n_blocks)
        starts = np.empty((self.n_lines, 2 * self.n_nodes, n_blocks))
        x = self.state
        for b in range(n_blocks):                                 # s[k0+N] = Ad^N s[k0] + ...
            starts[:, :, b] = x
            x = np.einsum("lij,lj->li", self.ad_block, x) + forced_end[:, :, b]
        self.state = x
        y = np.matmul(self.p_out, starts) + np.matmul(self.g_out, u)   # (L, r*n, n_blocks)
        y = y.reshape(self.n_lines, self.r, self.n_nodes, n_blocks)
        y = y.transpose(3, 1, 0, 2).reshape(n_blocks * self.r, self.n_lines, self.n_nodes)
        return y[:n_out]


@dataclass(frozen=True)
class ChainResponse:
    """Node positions of every chain.

    Attributes
    ----------
    time_s : (n_out,) instants, in seconds.
    node_displacement_m : (n_out, n_lines, n_nodes) displacement from rest, in metres,
        + away from the skin (deeper).
    """
    time_s: np.ndarray
    node_displacement_m: np.ndarray


def simulate_chain(mass_kg, damping_n_s_per_m, stiffness_n_per_m, force_n, dt_s: float, *,
                   output_every: int = 1) -> ChainResponse:
    """Response of chains at rest at ``t = 0`` to a piecewise-constant force on node 1.

    Parameters
    ----------
    mass_kg, damping_n_s_per_m, stiffness_n_per_m : (n,) or (n_lines, n) arrays
    force_n : (T,) or (n_lines, T) array
        Force on the skin node over each step, in N; ``T`` a multiple of ``output_every``.
    dt_s : float
        Step, in seconds.
    output_every : int
        Decimation of the output (positions at steps ``0, q, 2q, ...``).
    """
    stepper = ChainStepper(np.atleast_2d(mass_kg), np.atleast_2d(damping_n_s_per_m),
                           np.atleast_2d(stiffness_n_per_m), dt_s, output_every=output_every)
    x = stepper.advance(force_n)
    return ChainResponse(time_s=np.arange(x.shape[0]) * output_every * stepper.dt_s,
                         node_displacement_m=x)


def displacement_at_depth(node_displacement_m, node_depth_m, boundary_depth_m: float,
                          depth_m) -> np.ndarray:
    """Displacement at arbitrary depths by linear interpolation between nodes.

    The fixed boundary at ``boundary_depth_m`` does not move; above the first node the
    first node's displacement holds. ``node_displacement_m`` is ``(..., n_nodes)``; the
    result is ``(..., n_depths)``.
    """
    u = np.asarray(node_displacement_m, float)
    zn = np.append(np.asarray(node_depth_m, float), float(boundary_depth_m))
    un = np.concatenate([u, np.zeros(u.shape[:-1] + (1,))], axis=-1)
    z = np.clip(np.asarray(depth_m, float), zn[0], zn[-1])
    i = np.clip(np.searchsorted(zn, z, side="right") - 1, 0, len(zn) - 2)
    w = (z - zn[i]) / (zn[i + 1] - zn[i])
    return un[..., i] * (1 - w) + un[..., i + 1] * w
