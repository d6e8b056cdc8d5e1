"""Mass-spring-damper identification from a moving reference (thesis 5.1.3).

One chain per line: nodes 0..n-1 down the line (node 0 nearest the probe), element e
joining nodes e and e+1. The probe (the reference every displacement is measured from)
accelerates by an unknown ``c_j`` at every observation j. For each interior node
i = 1..n-2 (docs/theory.md section 4, 0-based):

    m_i (a_ir + c_j) + b_{i-1}(v_i - v_{i-1}) + b_i (v_i - v_{i+1})
                     + k_{i-1}(x_i - x_{i-1}) + k_i (x_i - x_{i+1}) = 0,

identified relative to ``k_0 = 1`` (the thesis's ``k_1 = 1``). Unknowns: masses of the
interior nodes, dampings of every observed element, stiffnesses of elements 1..n-2, and
``c_j``. Solvers (all eliminate ``c_j`` per observation analytically, see ``_normal``):

- :func:`solve_thesis`: the thesis iteration (5.1.3.1): guess the masses, put them into
  the columns that multiply ``c_j``, solve the linear system by least squares or
  instrumental variables, take the new masses, repeat until ``delta_m`` (and
  ``delta_b``, ``delta_k``) fall below ``tol``.
- :func:`solve_vp` (ours): divide each equation by its mass,
  ``a_ir + c_j + q_i F_i(b, k) = 0`` with ``q_i = 1 / m_i``, so that ``c_j`` enters every
  equation with coefficient 1, its elimination is a fixed centering across rows, and the
  noisiest signal (acceleration) appears only as the dependent variable. A linear
  re-parameterisation (4 free ratios per row) gives the start; Levenberg-Marquardt /
  Gauss-Newton on the bilinear problem in ``(q, b, k)`` finishes.
- With the probe acceleration known (external record, rigid boundary) the thesis form
  is linear: :func:`solve_known` solves it directly.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vibroelasto.identification._normal import (fold_known, gram, projected_residual,
                                                solve_normal)


@dataclass(frozen=True)
class ChainFit:
    """One line's identified chain, relative to ``k_0 = 1``.

    Attributes
    ----------
    mass : (n_nodes - 2,) masses of the interior nodes 1..n-2, in s^2 (kg per N/m of k_0)
    damping : (n_nodes - 1,) element dampings, in s (N s/m per N/m of k_0)
    stiffness : (n_nodes - 1,) element stiffnesses, k_0 = 1
    probe_acceleration : (n_obs,) estimated (or given) probe acceleration, m/s^2
    history : dict of 1-D arrays ``delta_m``, ``delta_b``, ``delta_k``, ``cost`` per iteration
    converged : bool
    n_iterations : int
    relative_se : dict ``mass``, ``damping``, ``stiffness`` of relative standard errors
        (NaN where not computed)
    """
    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    probe_acceleration: np.ndarray
    history: dict
    converged: bool
    n_iterations: int
    relative_se: dict = field(default_factory=dict)


MASS_MODELS = ("averaged", "consistent", "lumped")


class Layout:
    """Parameter indices of an n-node chain: [masses | dampings | stiffnesses 1..n-2].

    One mass per interior node (the mass of the half elements either side of it), its
    inertial term ``m_i w a`` with the accelerations ``a_{i-1}, a_i, a_{i+1}`` weighted
    by ``w`` (:data:`WEIGHTS`): ``mass_model="lumped"`` (the thesis) ``w = (0, 1, 0)``;
    ``"consistent"`` ``w = (1, 4, 1) / 6``, the consistent mass matrix
    ``(m_e / 6) [[2, 1], [1, 2]]`` of the two bar elements either side of the node
    assembled with equal masses, so that an element spanning several of the tissue's
    masses (a continuum, or a chain finer than the elements) keeps its inertia
    distributed along it instead of at its nodes; ``"averaged"`` their mean,
    ``w = (1, 10, 1) / 12``, whose leading dispersion errors cancel. (Element masses of
    their own would leave each row with two mass unknowns whose alternating pattern the
    data barely see.) The weights sum to one, so the unknown probe acceleration enters
    row i with coefficient ``m_i`` in every model.
    """

    WEIGHTS = {"lumped": (0.0, 1.0, 0.0), "consistent": (1 / 6, 4 / 6, 1 / 6),
               "averaged": (1 / 12, 10 / 12, 1 / 12)}

    def __init__(self, n_nodes: int, mass_model: str = "lumped"):
        n = int(n_nodes)
        self.n = n
        self.nr = n - 2                       # rows = interior nodes = masses
        self.weights = self.WEIGHTS[mass_model]
        self.n_params = self.nr + (n - 1) + (n - 2)
        i = np.arange(1, n - 1)
        nm = self.nr
        self.mass_idx = (i - 1)[:, None]
        ib = lambda e: nm + e                                       # noqa: E731
        ik = lambda e: np.where(e == 0, -1, nm + (n - 1) + e - 1)   # noqa: E731
        # force slots of row i: b_{i-1}, b_i, k_{i-1}, k_i (k_0 known: index -1)
        self.force_idx = np.stack([ib(i - 1), ib(i), ik(i - 1), ik(i)], axis=1)

    def mass_vals(self, a):
        """(n_obs, n_rows, 1) inertial regressors of absolute accelerations ``a``
        (n_obs, n_nodes)."""
        w0, w1, w2 = self.weights
        if w0 == w2 == 0.0:                    # lumped: the node's own, unscaled
            return a[:, 1:-1, None]
        return (w0 * a[:, :-2] + w1 * a[:, 1:-1] + w2 * a[:, 2:])[:, :, None]

    def force_vals(self, x, v):
        """(n_obs, n_rows, 4): v_i - v_{i-1}, v_i - v_{i+1}, x_i - x_{i-1}, x_i - x_{i+1}."""
        return np.stack([v[:, 1:-1] - v[:, :-2], v[:, 1:-1] - v[:, 2:],
                         x[:, 1:-1] - x[:, :-2], x[:, 1:-1] - x[:, 2:]], axis=2)

    def split(self, theta):
        """(masses, dampings, stiffnesses with k_0 = 1)."""
        nm, n = self.nr, self.n
        return (theta[:nm], theta[nm:nm + n - 1],
                np.concatenate([[1.0], theta[nm + n - 1:]]))


def _delta(new, old):
    den = np.linalg.norm(old)
    return float(np.linalg.norm(new - old) / den) if den > 0 else float("inf")


def _thesis_system(lay, x, v, a):
    """Slots of the thesis form: the mass slots + the four force slots; k_0's term folded."""
    vals = np.concatenate([lay.mass_vals(a), lay.force_vals(x, v)], axis=2)
    idx = np.concatenate([lay.mass_idx, lay.force_idx], axis=1)
    return fold_known(vals, idx, np.zeros(vals.shape[:2]))


def spatial_instruments(x, v, a, vals, *, gap: int = 2, n_far: int = 2, lags=(0, 5, -5),
                        exclude=None, min_relevance: float = 0.1):
    """Instruments of every slot: its projection on the motion of nodes far from the row.

    Row i's equation holds the tracking errors of nodes i-1, i, i+1 only. The motion
    (x, v, a) of the ``n_far`` nearest nodes at least ``gap`` away (the nearest on each
    side first), each also shifted by the ``lags`` (in observations), is correlated with
    the true regressors (the whole column moves with one force) and, when the tracker's
    errors of windows that do not overlap are independent, not with that row's errors:
    projecting each slot's regressor on their span (two-stage least squares, per row)
    gives valid instruments. Jitter and drift of the row's own nodes then no longer bias
    the fit towards zero (errors in variables), whatever the probe model. More
    instruments (``n_far``, ``lags``) lower the variance and move the estimate towards
    least squares; the default lags are 10 ms at 500 frames/s (the identification
    passes its ``iv_lag_s`` in frames).

    ``exclude`` (n_obs, q) or None: signals projected out of the instruments first (the
    probe record: a tracker's error that grows with the motion relative to the probe
    would otherwise reach the instruments through the probe's motion common to every
    node), unless that leaves them weak: less than ``min_relevance`` of the force slots'
    variance explained (median over slots), as when the probe moves with the tissue
    (no absorber: 0.003 against 0.43 with the PI absorber on the project's scans).

    Returns ``zvals`` shaped like ``vals`` (n_obs, n_rows, n_slots).
    """
    n_obs, n_nodes = x.shape
    n_rows = vals.shape[1]
    picks = []
    for r in range(n_rows):
        i = r + 1
        far = sorted((j for j in range(n_nodes) if abs(j - i) >= gap),
                     key=lambda j: (abs(j - i), j))
        if not far:
            raise ValueError(f"a chain of {n_nodes} nodes has no node {gap} or more away from "
                             f"node {i}: instrumental variables need at least {gap + 2} nodes")
        first = [j for j in far if j > i][:1] + [j for j in far if j < i][:1]
        picks.append((first + [j for j in far if j not in first])[:n_far])
    lags = [int(L) for L in lags]
    q = 3 * len(lags) * max(len(pk) for pk in picks)
    Z = np.zeros((n_rows, n_obs, q))
    for r, pk in enumerate(picks):
        base = np.concatenate([x[:, pk], v[:, pk], a[:, pk]], axis=1)
        cols = np.concatenate([_shift(base, L) for L in lags], axis=1)
        scale = np.sqrt(np.mean(cols * cols, axis=0))
        Z[r, :, :cols.shape[1]] = cols / np.where(scale > 0, scale, 1.0)
    if exclude is not None:
        E = np.linalg.qr(np.asarray(exclude, dtype=float).reshape(n_obs, -1))[0]
        Zx = Z - np.einsum("tq,rqs->rts", E, np.einsum("tq,rts->rqs", E, Z))
        kept = _project(Zx, vals)
        force = vals[:, :, -4:]
        total = np.sum(force * force, axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            share = np.sum(kept[:, :, -4:] ** 2, axis=0) / total
        if np.nanmedian(np.where(total > 0, share, np.nan)) >= min_relevance:
            return kept
    return _project(Z, vals)


def _project(Z, vals):
    """Each row's slots projected on the span of its instruments ``Z[r]``."""
    n_obs = Z.shape[1]
    Q, R = np.linalg.qr(Z)                                        # (n_rows, n_obs, q)
    keep = np.abs(np.diagonal(R, axis1=1, axis2=2)) > 1e-9 * np.sqrt(n_obs)
    Q = Q * keep[:, None, :]
    coef = np.einsum("rtq,trs->rqs", Q, vals, optimize=True)
    return np.einsum("rtq,rqs->trs", Q, coef, optimize=True)


def _shift(y, lag):
    """``y`` delayed by ``lag`` observations along axis 0 (advanced when negative), the
    edges filled with zeros."""
    if lag == 0:
        return y
    out = np.zeros_like(y)
    if lag > 0:
        out[lag:] = y[:-lag]
    else:
        out[:lag] = y[-lag:]
    return out


def _instruments(solver, x, v, a, vals, off, iv):
    """``(zvals, zoffset)`` for ``gram``: none for least squares."""
    if solver == "ls":
        return None, None
    return spatial_instruments(x, v, a, vals, **(iv or {})), np.zeros_like(off)


def _no_se(lay):
    return {key: np.full(n, np.nan) for key, n in
            (("mass", lay.nr), ("damping", lay.n - 1), ("stiffness", lay.n - 1))}


def solve_known(x, v, a, probe_acceleration, *, solver: str = "ls", weights=None,
                mass_model: str = "lumped", iv=None) -> ChainFit:
    """The thesis form when the probe acceleration is known: linear, one solve by least
    squares (``solver="ls"``) or instrumental variables (``"iv"``, see
    :func:`spatial_instruments`, whose keywords ``iv`` gives)."""
    lay = Layout(x.shape[1], mass_model)
    acs = np.asarray(probe_acceleration, dtype=float)
    vals, idx, off = _thesis_system(lay, x, v, a + acs[:, None])
    zvals, zoff = _instruments(solver, x, v, a, vals, off, iv)
    G = gram(vals, idx, off, lay.n_params, weights=weights, zvals=zvals, zoffset=zoff)
    theta = solve_normal(G)
    m, b, k = lay.split(theta)
    hist = {key: np.zeros(0) for key in ("delta_m", "delta_b", "delta_k", "cost")}
    r, _ = projected_residual(vals, idx, off, theta)
    rse = _linear_se(G if zvals is None else gram(vals, idx, off, lay.n_params,
                                                   weights=weights),
                     float(np.sum(r * r)), r.size - lay.n_params, theta, lay)
    return ChainFit(m, b, k, acs.copy(), hist, True, 1, rse)


def _linear_se(G, cost, dof, theta, lay):
    """Relative standard errors of a linear fit, ``s^2 (Phi' Phi)^-1`` (the least-squares
    form, also quoted for instrumental variables as its optimistic bound)."""
    if dof <= 0:
        return _no_se(lay)
    try:
        cov = np.linalg.inv(G[:-1, :-1]) * (cost / dof)
    except np.linalg.LinAlgError:
        return _no_se(lay)
    rse = np.sqrt(np.abs(np.diag(cov))) / np.abs(theta)
    m_, b_, k_ = lay.split(rse)
    k_ = k_.copy()
    k_[0] = 0.0
    return {"mass": m_, "damping": b_, "stiffness": k_}


def solve_thesis(x, v, a, *, solver: str = "ls", tol: float = 4.5e-3, max_iter: int = 50,
                 mass_guess=None, weights=None, probe_basis=None,
                 mass_model: str = "lumped", iv=None) -> ChainFit:
    """The thesis iteration (5.1.3.1) with least squares or instrumental variables.

    Parameters
    ----------
    x, v, a : (n_obs, n_nodes)
        Relative displacement, velocity, acceleration of one line.
    solver : "ls" or "iv"
        Instrumental variables: each slot's regressor projected on the motion of nodes
        far from its row (:func:`spatial_instruments`, whose keywords ``iv`` gives).
    tol : float
        Stop when ``delta_m``, ``delta_b`` and ``delta_k`` (thesis eq. 5.12) are all below it.
    mass_guess : (n_nodes - 2,) or None
        Start; uniform by default. Only its direction matters (``c_j`` absorbs the scale).
    probe_basis : (n_obs, n_basis) or None
        Orthonormal basis the probe acceleration is restricted to (see
        :func:`probe_basis`); None leaves it free at every observation (the thesis).
    mass_model : "lumped" (the thesis) or "consistent" (see :class:`Layout`)
    """
    lay = Layout(x.shape[1], mass_model)
    vals, idx, off = _thesis_system(lay, x, v, a)
    zvals, zoff = _instruments(solver, x, v, a, vals, off, iv)
    w = weights
    basis = probe_basis
    m = np.ones(lay.nr) if mass_guess is None else np.asarray(mass_guess, dtype=float)
    b = k = None
    hist = {key: [] for key in ("delta_m", "delta_b", "delta_k", "cost")}
    converged = False
    for it in range(1, max_iter + 1):
        # the probe acceleration enters row i with the current mass guess m_i
        G = gram(vals, idx, off, lay.n_params, col=m, weights=w, zvals=zvals, zoffset=zoff,
                 basis=basis)
        theta = solve_normal(G)
        m_new, b_new, k_new = lay.split(theta)
        r, _ = projected_residual(vals, idx, off, theta, col=m, basis=basis)
        hist["cost"].append(float(np.sum(r * r)))
        dm = _delta(m_new, m)
        db = _delta(b_new, b) if b is not None else float("inf")
        dk = _delta(k_new[1:], k[1:]) if k is not None and lay.n > 2 else float("inf")
        hist["delta_m"].append(dm)
        hist["delta_b"].append(db)
        hist["delta_k"].append(dk)
        m, b, k = m_new, b_new, k_new
        if max(dm, db, dk if lay.n > 2 else 0.0) < tol:
            converged = True
            break
    # the probe acceleration from the last solve, on every observation
    theta = np.concatenate([m, b, k[1:]])
    r, c = projected_residual(vals, idx, off, theta, col=m, basis=basis)
    n_c = r.shape[0] if basis is None else basis.shape[1]
    G_ls = gram(vals, idx, off, lay.n_params, col=m, weights=w, basis=basis)
    rse = _linear_se(G_ls, float(np.sum(r * r)), r.size - lay.n_params - n_c, theta, lay)
    return ChainFit(m, b, k, c, {key: np.asarray(val) for key, val in hist.items()},
                    converged, it, rse)


def _ratio_start(lay, x, v, a, weights, col, basis=None):
    """Linear re-parameterisation: per row, 4 free ratios q_i [b_{i-1}, b_i, k_{i-1}, k_i]."""
    fv = lay.force_vals(x, v)
    idx = np.arange(4 * lay.nr).reshape(lay.nr, 4)
    beta = solve_normal(gram(fv, idx, a[:, 1:-1], 4 * lay.nr, col=col, weights=weights,
                             basis=basis))
    beta = beta.reshape(lay.nr, 4)
    q = np.empty(lay.nr)
    k = np.empty(lay.n - 1)
    k[0] = 1.0
    for r in range(lay.nr):                      # row r is node i = r + 1
        q[r] = beta[r, 2] / k[r]                 # q_i k_{i-1}
        k[r + 1] = beta[r, 3] / q[r]             # q_i k_i
    b = np.zeros(lay.n - 1)
    cnt = np.zeros(lay.n - 1)
    for r in range(lay.nr):
        b[r] += beta[r, 0] / q[r]
        b[r + 1] += beta[r, 1] / q[r]
        cnt[r] += 1
        cnt[r + 1] += 1
    b /= cnt
    ok = np.all(np.isfinite(q)) and np.all(q > 0) and np.all(k > 0) and np.all(b > 0)
    return (q, b, k) if ok else None


def _ratio_residual(lay, fv, a, q, b, k, known_acs=None):
    theta_f = np.concatenate([b, k[1:]])
    fidx = lay.force_idx - lay.nr                         # force parameters only
    F = np.einsum("jis,is->ji", fv, np.where(fidx >= 0, theta_f[np.maximum(fidx, 0)], 1.0))
    e = a[:, 1:-1] + q[None, :] * F
    if known_acs is not None:
        e = e + known_acs[:, None]
    return e, F


def solve_vp(x, v, a, *, tol: float = 1e-6, max_iter: int = 30, weights=None,
             probe_acceleration=None, probe_basis=None,
             mass_model: str = "lumped") -> ChainFit:
    """Our solver: ratio form, linear start, Levenberg-Marquardt on ``(q, b, k)``.

    ``probe_acceleration`` given (n_obs,) makes it a known-reference fit (no elimination);
    ``probe_basis`` restricts the unknown probe acceleration to its span. The mass
    model's weights sum to one, so its weighted accelerations replace a node's own and the
    probe acceleration still enters every row with coefficient one.
    """
    lay = Layout(x.shape[1], mass_model)
    a_nodes = a
    a = a.copy()
    a[:, 1:-1] = lay.mass_vals(a_nodes)[:, :, 0]
    fv = lay.force_vals(x, v)
    col = None if probe_acceleration is not None else np.ones(lay.nr)
    acs = None if probe_acceleration is None else np.asarray(probe_acceleration, float)
    aa = a if acs is None else a + acs[:, None]
    basis = probe_basis if acs is None else None
    start = _ratio_start(lay, x, v, aa, weights, col, basis)
    if start is None:                                     # fall back on the thesis's LS
        t = (solve_known(x, v, a_nodes, acs, mass_model=mass_model) if acs is not None
             else solve_thesis(x, v, a_nodes, max_iter=3, probe_basis=basis,
                               mass_model=mass_model))
        start = (1.0 / np.abs(t.mass), np.abs(t.damping), np.abs(t.stiffness))
    q, b, k = start
    jidx = np.concatenate([lay.mass_idx, lay.force_idx], axis=1)
    w = weights

    def cost_of(q, b, k):
        e, F = _ratio_residual(lay, fv, a, q, b, k, acs)
        r = e if col is None else e + _common(e, basis)[:, None]
        rw = r if w is None else r * np.sqrt(w)[:, None]
        return float(np.sum(rw * rw)), e, F

    cost, e, F = cost_of(q, b, k)
    hist = {key: [] for key in ("delta_m", "delta_b", "delta_k", "cost")}
    lam = 1e-6
    converged = False
    it = 0
    G = None
    for it in range(1, max_iter + 1):
        vals = np.concatenate([F[:, :, None], fv * q[None, :, None]], axis=2)
        vals, idx, off = fold_known(vals, jidx.copy(), e)
        # the k_0 slot is known: its value must not be added to the offset again
        off = e
        G = gram(vals, idx, off, lay.n_params, col=col, weights=w, basis=basis)
        accepted = False
        for _ in range(12):
            step = solve_normal(G, damping=lam)
            qn = q + step[:lay.nr]
            bn = b + step[lay.nr:lay.nr + lay.n - 1]
            kn = np.concatenate([[1.0], k[1:] + step[lay.nr + lay.n - 1:]])
            if np.all(qn > 0):
                cn, en, Fn = cost_of(qn, bn, kn)
                if cn <= cost:
                    accepted = True
                    break
            lam *= 10.0
        if not accepted:
            hist["delta_m"].append(0.0)
            hist["delta_b"].append(0.0)
            hist["delta_k"].append(0.0)
            hist["cost"].append(cost)
            converged = True          # no descent direction left: a (local) minimum
            break
        lam = max(lam / 10.0, 1e-12)
        dm = _delta(1.0 / qn, 1.0 / q)
        db = _delta(bn, b)
        dk = _delta(kn[1:], k[1:]) if lay.n > 2 else 0.0
        q, b, k, cost, e, F = qn, bn, kn, cn, en, Fn
        hist["delta_m"].append(dm)
        hist["delta_b"].append(db)
        hist["delta_k"].append(dk)
        hist["cost"].append(cost)
        if max(dm, db, dk) < tol:
            converged = True
            break
    c = _common(e, basis) if acs is None else acs.copy()
    rse = _relative_se(lay, G, cost, e.size - lay.n_params - (0 if acs is not None else len(e)),
                       q, b, k)
    return ChainFit(1.0 / q, b, k, c, {key: np.asarray(val) for key, val in hist.items()},
                    converged, it, rse)


def _common(e, basis):
    """The probe acceleration that best cancels the ratio-form residual rows."""
    c = -e.mean(axis=1)
    return c if basis is None else basis @ (basis.T @ c)


def _orth(B):
    return np.linalg.qr(B)[0]


def probe_basis(n_obs: int, dt_s: float, band_hz, *, tones_hz=()) -> np.ndarray:
    """Orthonormal Fourier basis of the probe acceleration within ``band_hz = (lo, hi)``
    (or a sequence of such bands: the union of their frequencies).

    ``tones_hz`` adds, for each tone frequency, the four Slepian (DPSS, ``NW = 2``)
    sequences modulated by its cosine and sine: a tone *between* the record's Fourier
    frequencies ``k / T`` (12.3 Hz in 4 s) is then in the span, where the Fourier basis
    alone would leak part of it (-35 dB 5 Hz away for a rectangular window) outside the
    band, and a 1 mm tone's leak is far above the tracking noise.

    Restricting the unknown probe acceleration to the band where the probe actually
    moves (a tone from the vibrator, the absorber's residual) removes the near
    degeneracy between it and the excitation force (see docs/identification.md).
    """
    bands = ([band_hz] if np.ndim(band_hz) == 1 else list(band_hz))
    t = np.arange(n_obs) * dt_s
    T = n_obs * dt_s
    idx = set()
    dc = False
    for band in bands:
        lo, hi = (float(band[0]), float(band[1]))
        idx.update(range(int(np.ceil(lo * T)), int(np.floor(hi * T)) + 1))
        dc = dc or lo <= 0
    freqs = np.array(sorted(i for i in idx if i > 0), dtype=float) / T
    if freqs.size == 0:
        raise ValueError(f"probe band {band_hz} Hz holds no frequency resolvable in "
                         f"{T:g} s; widen it to at least 1/T = {1 / T:g} Hz")
    cols = [np.cos(2 * np.pi * f * t) for f in freqs] + [np.sin(2 * np.pi * f * t) for f in freqs]
    if dc:
        cols.append(np.ones(n_obs))
    if len(tones_hz):
        from scipy.signal.windows import dpss

        tapers = dpss(n_obs, 2.0, Kmax=4)
        for f0 in tones_hz:
            cols += [w * np.cos(2 * np.pi * f0 * t) for w in tapers]
            cols += [w * np.sin(2 * np.pi * f0 * t) for w in tapers]
    B = np.stack(cols, axis=1)
    if not len(tones_hz):
        return _orth(B)
    u, sv, _ = np.linalg.svd(B, full_matrices=False)            # union of the spans
    return u[:, sv > sv[0] * 1e-8]


def _relative_se(lay, G, cost, dof, q, b, k):
    """Relative standard errors from ``s^2 (J' P J)^-1``; m = 1/q has rse(m) = rse(q)."""
    nan = _no_se(lay)
    if G is None or dof <= 0:
        return nan
    try:
        cov = np.linalg.inv(G[:-1, :-1]) * (cost / dof)
    except np.linalg.LinAlgError:
        return nan
    se = np.sqrt(np.abs(np.diag(cov)))
    theta = np.concatenate([q, b, k[1:]])
    rse = se / np.abs(theta)
    m_, b_, k_ = lay.split(rse)
    k_ = k_.copy()
    k_[0] = 0.0
    return {"mass": m_, "damping": b_, "stiffness": k_}
