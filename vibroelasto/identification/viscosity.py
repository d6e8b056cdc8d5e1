"""Viscosity and density from the transfer functions (thesis 6.2, future work there).

The node transfer functions ``T_i(w) = Y_i / S`` (node i relative to the reference node,
per unit of total compression) obey, at every interior node and frequency,

    -w^2 m_i (T_i + G) + (k_{i-1} + i w b_{i-1})(T_i - T_{i-1})
                       + (k_i + i w b_i)(T_i - T_{i+1}) = 0,

with ``G(w)`` the reference node's unknown absolute motion per unit of S. That is the
time-domain MSD problem with ``x -> T``, ``v -> i w T``, ``a -> -w^2 T`` and the probe
acceleration replaced by ``-w^2 G`` (free per frequency); real and imaginary parts are
two observations. :func:`~vibroelasto.identification.msd.solve_vp` fits it, each bin
weighted by ``C / (1 - C)`` (the inverse variance of a Welch estimate, C the coherence).
The fit's relative standard errors say where the data support the values; a parameter
whose error exceeds ``max_relative_se`` is flagged unsupported (and reported as NaN).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vibroelasto.identification.msd import solve_vp
from vibroelasto.identification.tf import TransferFunctions


@dataclass(frozen=True)
class FrequencyFit:
    """Per-line chain parameters fitted to the transfer functions, relative to k_0 = 1."""
    mass: np.ndarray            # (n_lines, n_elements): column e = node e's mass, NaN if unfitted
    damping: np.ndarray         # (n_lines, n_elements)
    stiffness: np.ndarray       # (n_lines, n_elements)
    relative_se: dict           # same keys, same shapes
    supported: dict             # same keys, bool
    n_bins: np.ndarray          # (n_lines,) bins used


def fit_frequency_response(tf: TransferFunctions, *, min_coherence: float = 0.9,
                           max_band_hz: float | None = None,
                           max_relative_se: float = 0.1) -> FrequencyFit:
    """Fit the chain's frequency response to the node transfer functions of every line."""
    f = tf.frequency_hz
    n_lines, n_nodes, _ = tf.node_transfer.shape
    n_el = n_nodes - 1
    out = {key: np.full((n_lines, n_el), np.nan) for key in ("mass", "damping", "stiffness")}
    rse = {key: np.full((n_lines, n_el), np.inf) for key in out}
    n_bins = np.zeros(n_lines, dtype=int)
    for line in range(n_lines):
        coh = np.median(tf.element_coherence[line], axis=0)
        use = (f > 0) & (coh >= min_coherence)
        if max_band_hz is not None:
            use &= f <= max_band_hz
        n_bins[line] = int(use.sum())
        if 2 * use.sum() * (n_nodes - 3) < 3 * n_nodes - 5 or n_nodes < 4:
            continue
        w = 2 * np.pi * f[use]
        T = tf.node_transfer[line][:, use].T                     # (n_bins, n_nodes)
        x = np.concatenate([T.real, T.imag])
        v = np.concatenate([(-w[:, None] * T.imag), (w[:, None] * T.real)])   # i w T
        a = np.concatenate([-(w ** 2)[:, None] * T.real, -(w ** 2)[:, None] * T.imag])
        cw = np.clip(coh[use], 0, 1 - 1e-6)
        weights = np.tile(cw / (1 - cw), 2)
        fit = solve_vp(x, v, a, weights=weights / weights.max())
        out["mass"][line, 1:n_nodes - 1] = fit.mass
        out["damping"][line] = fit.damping
        out["stiffness"][line] = fit.stiffness
        rse["mass"][line, 1:n_nodes - 1] = fit.relative_se["mass"]
        rse["damping"][line] = fit.relative_se["damping"]
        rse["stiffness"][line] = fit.relative_se["stiffness"]
    supported = {key: np.isfinite(out[key]) & (rse[key] <= max_relative_se) for key in out}
    values = {key: np.where(supported[key], out[key], np.nan) for key in out}
    return FrequencyFit(values["mass"], values["damping"], values["stiffness"], rse, supported,
                        n_bins)
