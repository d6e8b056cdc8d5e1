"""2-D dynamic viscoelastic inversion of the tracked axial field (``method = "fem"``).

The per-line methods read each A-line as a 1-D chain. In a continuum the stress spreads
below the probe and bends around an inclusion (the axial strain inside a 3x inclusion is
about half the background's, Eshelby, not the third that springs in series predict), and
under a bonded face nearly incompressible tissue cannot expand sideways, so its strain
grows with depth. This method fits the whole image at once, frequency by frequency, with
the equations of motion of the continuum, inertia included.

Data. For each pixel (tracking window ``i`` of line ``l``) its axial motion relative to
the probe at each of a few frequencies the excitation carries (:func:`harmonic_field`):
an excitation of tones read at the tones' own frequencies, each pixel's phasor in metres
by least squares over the whole record (:func:`tone_field`); any other excitation (a
chirp, noise) as Welch transfer functions ``S_{r u_il}(f) / S_rr(f)`` from ``r``, the mean
over lines of the total compressions, at its strongest coherent bins (:func:`welch_field`).
Each pixel's error (:func:`pixel_noise`, from the field's second differences along depth,
over a patch about the pixel) weights it; pixels the tracker flagged in more than
``max_reference_outlier`` of the frames get no weight. (A temporal residual is no estimate
of the error that matters: on the independent continuum of benchmarks/continuum_rf.py the
error that stays the same in every frame is 30-100 times the tracker's jitter; on the
project's FEM scans the Welch residual counted motion other sources drive, a thousand
times the jitter.)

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

Regularisation from the data (the L-curve's corner): ``alpha`` decreases from
``REG_START`` by ``REG_STEP`` (each fit warm-started from the last) until a step lowers
the data term by less than ``REG_GAIN`` (or ``REG_MIN``), and the fit at that ``alpha`` is
taken to convergence; ``alpha_eta`` is ``ETA_REG`` times ``alpha`` (the viscosity is the
weaker part of the field). Why not the discrepancy principle (stop where the data term
reaches the noise level): the noise estimate is good to 15-60 % (``pixel_noise``), and on
benchmarks/continuum_rf.py's three layers the data term reached the estimated noise level
at ``alpha = 0.025`` with the 3x layer at 2.0; the corner rule went on to 4e-4, where it
reads 3.0.

Scale. Multiplying ``G*`` everywhere by ``s`` changes the field only through inertia, by
``w^2 rho L^2 / |G*|``. The moduli are reported in Pa (``scale_source = "inertia"``) only
where the data term, frequency by frequency, fixes ``log s`` consistently
(:func:`check_scale`), and stay relative (``"none"``) otherwise, with the reason.

"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy import optimize, signal

from vibroelasto.errors import InputError

#: The least power of the reference at a picked frequency, relative to the strongest.
MIN_POWER = 1e-2
#: The patch (depths, lines) over which each pixel's error is averaged (pixel_noise).
NOISE_PATCH = (5, 9)
#: The excitation is read as tones when least-squares sinusoids at its periodogram's peaks
#: leave at most this fraction of the reference's variance in the band.
TONE_RESIDUAL = 0.02
#: Bounds of log(G / G_start) and log(eta / eta_start): a factor of 100 either way.
LOG_BOUND = np.log(100.0)
#: The regularisation's choice: first, factor between steps, smallest.
REG_START, REG_STEP, REG_MIN = 2.5e-2, 0.25, 3e-4
#: The steps stop at the first that lowers the data term by less than this fraction (the
#: L-curve's corner, approached from the smooth side: below it the fit buys little misfit
#: with a lot of structure).
REG_GAIN = 0.02
#: Iterations of each step of the choice (each warm-starts the next).
STEP_ITER = 20
#: Viscosity penalty relative to the modulus penalty.
ETA_REG = 10.0
#: Largest relative error (2 standard errors, on log scale) at which the scale is reported.
SCALE_TOLERANCE = np.log(1.15)
#: Growth of the cells' lateral size from one to the next beyond the image's sides.
PAD_GROWTH = 1.3
#: Prior standard deviation of the corrections to the lateral motion on the edges that
#: incompressibility implies, relative to that motion's RMS.
LATERAL_PRIOR = 0.02
#: The same for the corrections on the top edge, under the probe face (None: as the rest)
TOP_PRIOR = 0.3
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
    unit reference, + into the tissue, or None where it was not recorded; ``estimate``
    how the fields were read (``"tones"``: least squares at the excitation's tones;
    ``"welch"``: transfer functions at Welch bins).
    """
    field: np.ndarray
    weight: np.ndarray
    coherence: np.ndarray
    frequency_hz: np.ndarray
    probe: np.ndarray | None = None
    estimate: str = "welch"


def pixel_noise(field):
    """The variance of each pixel's error in a harmonic field (n_depths, n_lines) complex
    (an array of that shape), from the field's second differences along depth, which take
    out the smooth field the tissue moves with and leave 6 times the variance of an error
    uncorrelated from window to window: their mean square over ``NOISE_PATCH`` pixels
    about each pixel, over 6.

    What it measures is spatial: the tracker's jitter, and the error that stays the same in
    every frame (a window's echoes weight its scatterers' motion unevenly, so each window
    reads the motion a little off its centre: on the independent continuum of
    benchmarks/continuum_rf.py, 30-100 times the jitter at 5-25 Hz), which no temporal
    residual sees. Along depth only: neighbouring lines share their beam's scatterers (their
    errors correlate by 0.6-0.7 there, 0.1 between neighbouring windows of a line), and a
    Laplacian across lines read 3 to 6 times too little error. Local, not one figure per
    field: the error is heavy-tailed and uneven (2-3 times the mean on the outermost lines
    at 18-25 Hz), and a median over the field read 1.4-2.7 times too little."""
    from scipy.ndimage import uniform_filter

    field = np.asarray(field)
    if field.shape[0] < 3:
        return np.full(field.shape, float(np.mean(np.abs(field) ** 2)) * 1e-4)
    d2 = np.abs(field[:-2] - 2 * field[1:-1] + field[2:]) ** 2 / 6.0
    d2 = np.concatenate([d2[:1], d2, d2[-1:]])                  # the edge rows: their neighbour's
    local = uniform_filter(d2, size=NOISE_PATCH, mode="nearest")
    # never below a quarter of the field's typical error (a patch that happens to be smooth
    # is not a pixel many times better than its neighbours)
    return np.maximum(local, 0.25 * float(np.median(d2)) / np.log(2.0))


def harmonic_field(x, frame_rate_hz: float, *, segment_s: float, band_hz=None,
                   max_band_hz: float = 30.0, min_coherence: float = 0.9,
                   max_frequencies: int = 6, unreliable=None,
                   probe_displacement_m=None) -> HarmonicField:
    """The data of the inversion from the motion ``x`` (n_frames, n_lines, n_depths),
    relative to the probe.

    An excitation of a few tones (a line spectrum: :func:`find_tones`) is read at the
    tones' own frequencies (:func:`tone_field`); any other (a chirp, noise) by Welch
    transfer functions at its bins (:func:`welch_field`). The frequencies: at most
    ``max_frequencies`` (the strongest, spread over the band when there are more) in
    ``band_hz`` if given, else above 0 and up to ``max_band_hz``, whose median coherence
    over the pixels is at least ``min_coherence``. ``unreliable`` (n_lines, n_depths)
    bool: pixels that get no weight. ``probe_displacement_m`` (n_frames,): the probe's
    recorded motion, + into the tissue.
    """
    x = np.asarray(x, dtype=float)
    lo, hi = (0.0, max_band_hz) if band_hz is None else band_hz
    n_lines, n_depths = x.shape[1:]
    pick = np.ix_(np.arange(x.shape[0]), np.unique(np.linspace(0, n_lines - 1, 16).astype(int)),
                  np.unique(np.linspace(0, n_depths - 1, 16).astype(int)))
    tones = find_tones(x[pick].reshape(x.shape[0], -1), frame_rate_hz, band_hz=(lo, hi))
    kw = dict(segment_s=segment_s, band_hz=(lo, hi), min_coherence=min_coherence,
              max_frequencies=max_frequencies, probe_displacement_m=probe_displacement_m)
    if tones is not None:
        data = tone_field(x, frame_rate_hz, tones, **kw)
    else:
        data = welch_field(x, frame_rate_hz, **kw)
    if unreliable is not None:
        w = data.weight.copy()
        w[:, np.asarray(unreliable, dtype=bool).T] = 0.0
        data = dataclasses.replace(data, weight=w)
    if not (data.weight > 0).any():
        raise InputError("every pixel was flagged by the tracker in too many frames: nothing "
                         "to fit; raise identify.fem.max_reference_outlier or track again")
    return data


def _no_band(lo, hi, min_coherence):
    return InputError(
        f"no frequency in {lo:g}-{hi:g} Hz has a median coherence of at least "
        f"{min_coherence:g} between the pixels and the lines' total compression: the "
        "scan shows no motion the force drives coherently; check the exciter, record "
        "longer, or lower identify.fem.min_coherence")


def _spread(order_by_power, freqs, k):
    """At most ``k`` of the candidates ``order_by_power`` (indices, strongest first): all
    when there are ``k`` or fewer, else ``k`` evenly spread in frequency over them."""
    if len(order_by_power) <= k:
        return np.sort(np.asarray(order_by_power, dtype=int))
    by_f = np.asarray(order_by_power)[np.argsort(freqs[order_by_power])]
    return np.sort(by_f[np.round(np.linspace(0, by_f.size - 1, k)).astype(int)])


def welch_field(x, frame_rate_hz, *, segment_s, band_hz, min_coherence, max_frequencies,
                probe_displacement_m=None) -> HarmonicField:
    """Welch transfer functions from the reference at its strongest coherent bins, at
    least two apart, the noise of each from its field's Laplacian (:func:`pixel_noise`)."""
    from vibroelasto.identification.inversion import reference_spectra

    sp_ = reference_spectra(x, frame_rate_hz, segment_s)
    f, prr, pru, coh, r, kw = sp_.f, sp_.prr, sp_.pru, sp_.coherence, sp_.r, sp_.kw
    tiny = np.finfo(float).tiny
    med = np.median(coh.reshape(coh.shape[0], -1), axis=1)
    lo, hi = band_hz
    ok = np.flatnonzero((f > 0) & (f >= lo) & (f <= hi) & (med >= min_coherence))
    if ok.size:                   # the excitation's, not leakage: within 1/MIN_POWER of the peak
        ok = ok[prr[ok] >= MIN_POWER * prr[ok].max()]
    chosen = []
    for i in ok[np.argsort(prr[ok])[::-1]]:
        if all(abs(int(i) - j) >= 2 for j in chosen):
            chosen.append(int(i))
    if not chosen:
        raise _no_band(lo, hi, min_coherence)
    bins = _spread(chosen, f, max_frequencies)
    h = pru[bins] / np.maximum(prr, tiny)[bins, None, None]
    w = 1.0 / np.maximum(np.array([pixel_noise(hk) for hk in h]), tiny)
    probe = None
    if probe_displacement_m is not None:
        _, pra = signal.csd(r, np.asarray(probe_displacement_m, dtype=float), **kw)
        probe = pra[bins] / prr[bins]
    return HarmonicField(h, w, coh[bins].mean(axis=0), f[bins], probe, "welch")


def find_tones(u, frame_rate_hz, *, band_hz, max_tones: int = 16):
    """The frequencies (Hz) of the tones the motion ``u`` (n_frames, n_series) is made of,
    or None where it is not a line spectrum.

    Peaks of the series' summed Hann periodogram (zero-padded 8 times: each peak at the
    maximum of its lobe to a sixteenth of a resolution) in ``band_hz`` within
    ``1 / MIN_POWER`` of the strongest, at least two resolutions (2 / duration) apart
    (a tone may vanish from one series, the total compression at a resonance say, never
    from all); the motion is made of tones when least-squares sinusoids at those
    frequencies (with a mean and a trend) leave at most ``TONE_RESIDUAL`` of its power in
    the band."""
    u = np.asarray(u, dtype=float)
    n = u.shape[0]
    dur = n / frame_rate_hz
    t = np.arange(n) / frame_rate_hz
    pad = 8 * int(2 ** np.ceil(np.log2(n)))
    win = np.hanning(n)[:, None]
    f = np.fft.rfftfreq(pad, 1.0 / frame_rate_hz)
    lo, hi = band_hz
    inband = (f > max(lo, 1.5 / dur)) & (f <= hi)

    def band(v):
        return float(np.sum(np.abs(np.fft.rfft((v - v.mean(axis=0)) * win, pad,
                                               axis=0)[inband]) ** 2))

    spec = np.sum(np.abs(np.fft.rfft((u - u.mean(axis=0)) * win, pad, axis=0)) ** 2, axis=1)
    if not inband.any() or spec[inband].max() <= 0:
        return None
    peaks, _ = signal.find_peaks(np.where(inband, spec, 0.0))
    peaks = peaks[spec[peaks] >= MIN_POWER * spec[inband].max()]
    chosen = []
    for i in peaks[np.argsort(spec[peaks])[::-1]]:
        if all(abs(f[i] - f[j]) >= 2.0 / dur for j in chosen):
            chosen.append(int(i))
        if len(chosen) == max_tones:
            break
    if not chosen:
        return None
    # the peak of each lobe between its samples: a parabola through the log powers (the
    # Hann lobe is nearly Gaussian, so this is accurate to a small part of a sample)
    ls = np.log(np.maximum(spec, np.finfo(float).tiny))
    i = np.asarray(chosen)
    den = ls[i - 1] - 2 * ls[i] + ls[i + 1]
    off = np.where(den < 0, 0.5 * (ls[i - 1] - ls[i + 1]) / np.where(den < 0, den, -1.0), 0.0)
    freqs = np.sort(f[i] + np.clip(off, -0.5, 0.5) * (f[1] - f[0]))
    a = _tone_basis(t, freqs)
    coef, *_ = np.linalg.lstsq(a, u, rcond=None)
    # the power within the band (the drift and hand motion below it are not the excitation)
    if band(u - a @ coef) > TONE_RESIDUAL * band(u):
        return None
    return freqs


def _tone_basis(t, freqs):
    """Columns 1, t, cos(w_k t), sin(w_k t) for each tone."""
    w = 2 * np.pi * np.asarray(freqs)[None, :]
    tt = (t - t.mean())[:, None]
    return np.hstack([np.ones_like(tt), tt / max(float(np.ptp(t)), 1e-300),
                      np.cos(w * t[:, None]), np.sin(w * t[:, None])])


def tone_field(x, frame_rate_hz, tones, *, segment_s, band_hz, min_coherence,
               max_frequencies, probe_displacement_m=None) -> HarmonicField:
    """Every pixel's phasor (metres) at each tone of ``tones`` (Hz), by least squares over
    the whole record (all tones, a mean and a trend at once). No reference divides it (a
    tone's field is linear in its own edges and probe motion, read in the same units; a
    reference can vanish at a tone, as the total compression does at a resonance).

    The noise of a pixel's phasor at a tone is its residual's own: the residual's Welch
    density ``S`` (one-sided, segments of ``segment_s``) about the tone (the bins within
    two Welch resolutions), so that ``var = 2 S fs / n`` for ``n`` frames: the tracker's
    jitter, at that pixel and that frequency. The coherence of a tone at a pixel is its
    power over its power plus the residual's in one Welch bin, as the Welch coherence of a
    segment would be. The strongest tone (summed over the pixels) sets ``MIN_POWER``."""
    n = x.shape[0]
    t = np.arange(n) / frame_rate_hz
    a = _tone_basis(t, tones)
    k = len(tones)
    u = x.transpose(0, 2, 1).reshape(n, -1)                     # (n_frames, n_pix)
    pinv = np.linalg.pinv(a)
    cu = pinv @ u                                               # (2 + 2k, n_pix)
    phasor = lambda c: c[2:2 + k] - 1j * c[2 + k:]              # noqa: E731  a cos + b sin
    ru = phasor(cu)                                             # (k, n_pix)
    resid = u - a @ cu
    from vibroelasto.identification.tf import welch_segment

    nper = welch_segment(n, frame_rate_hz, segment_s)
    fw, s_res = signal.welch(resid, fs=frame_rate_hz, nperseg=nper, axis=0,
                             detrend="constant")                # (n_bins, n_pix)
    df = fw[1] - fw[0]
    tiny = np.finfo(float).tiny
    s_at = np.stack([np.mean(s_res[np.abs(fw - f0) <= 2 * df + 1e-9], axis=0)
                     for f0 in tones])                          # (k, n_pix)
    h = ru
    var = 2.0 * s_at * frame_rate_hz / n
    power = np.abs(ru) ** 2 / 2.0
    coh = power / np.maximum(power + s_at * df, tiny)           # (k, n_pix)
    med = np.median(coh, axis=1)
    strength = np.sum(np.abs(ru) ** 2, axis=1)
    ok = np.flatnonzero((med >= min_coherence) & (strength >= MIN_POWER * strength.max()))
    if ok.size == 0:
        raise _no_band(*band_hz, min_coherence)
    sel = _spread(ok[np.argsort(strength[ok])[::-1]], np.asarray(tones), max_frequencies)
    shape = (sel.size, x.shape[2], x.shape[1])
    # each pixel's error: the field's spatial error (pixel_noise, which the temporal
    # residual cannot see), or the pixel's own jitter where that is larger
    spatial = np.array([pixel_noise(hk) for hk in h[sel].reshape(shape)])
    v = np.maximum(var[sel].reshape(shape), spatial)
    w = 1.0 / np.maximum(v, tiny)
    probe = None
    if probe_displacement_m is not None:
        probe = phasor(pinv @ np.asarray(probe_displacement_m, dtype=float))[sel]
    return HarmonicField(h[sel].reshape(shape), w.reshape(shape),
                         coh[sel].mean(axis=0).reshape(shape[1:]),
                         np.asarray(tones, dtype=float)[sel], probe, "tones")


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
        #: the correction knots (columns of corr) that carry the top edge (None: padded)
        on_top = np.abs(lz - z[0]) < 1e-9 * max(z[-1] - z[0], 1e-300)
        self.top_knots = (None if pad_m > 0 or lateral_edges == "fitted" else
                          np.flatnonzero(np.abs(corr[on_top]).sum(axis=0) > 0))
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
    k = max(5, int(round(kernel_m / step)) | 1)
    if depth_m.size >= k and np.allclose(np.diff(depth_m), step, rtol=1e-6):
        # the slope of a local quadratic, at each window's own depth, the first and last
        # windows' from the quadratic through the first and last k (a straight line's
        # slope there is the strain half a kernel inside: under a bonded face the strain
        # grows from 0 at the face, and the implied lateral motion on the image's top
        # edge came out 1.9 times the truth's on benchmarks/continuum_rf.py's layers, the
        # top row of cells 1.6-1.9 times too stiff; with the truth's lateral motion there,
        # 1.02)
        e = np.stack([signal.savgol_filter(part, k, 2, deriv=1, delta=step, axis=0,
                                           mode="interp")
                      for part in (field.real, field.imag)])    # (2, n_depths, n_lines)
    else:
        k = min(max(3, int(round(kernel_m / step)) | 1), depth_m.size)
        e = np.stack([axial_strain(part.T, depth_m, n_windows=k).T
                      for part in (field.real, field.imag)])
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
    chi2_by_frequency: tuple = ()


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
                top = model.top_knots
                if top is not None and TOP_PRIOR is not None:
                    p[model.n_free_knots + top] = 1.0 / (TOP_PRIOR * rms) ** 2
                if CENTRE_PRIOR is not None:          # the middle line's own motion: small
                    p[:model.n_free_knots] = 1.0 / (CENTRE_PRIOR * rms) ** 2
            self.prior.append(p)
        self.omega = 2 * np.pi * np.asarray(data.frequency_hz, dtype=float)

    def _frequency_fit(self, k, g, eta):
        """The field of frequency ``k`` for element moduli ``g`` and viscosities ``eta``
        with the edges' unknowns eliminated: ``(lu, u, r, c, au)``, the factorised
        free-free block, the full displacement, the residual at the pixels, the eliminated
        unknowns and their weighted columns at the pixels."""
        m = self.model
        w = self.omega[k]
        hats = m.lateral_knots
        a_ff, a_fp = m.blocks(g + 1j * w * eta, w)
        # complex and indefinite: partial pivoting (4 times faster than symmetric mode)
        lu = spla.splu(a_ff.tocsc(), permc_spec="MMD_AT_PLUS_A")
        # columns: the data's axial edges, each lateral knot, the probe (if unknown)
        pre0 = np.concatenate([self.bc[k], self.lat[k]])
        rhs = [-(a_fp @ pre0)]
        pre_cols = np.zeros((m.prescribed.size, hats.shape[1]))
        pre_cols[m.axial_bc.size:] = hats
        rhs.append(-(a_fp @ pre_cols))
        probe = None if self.data.probe is None else self.data.probe[k]
        body = (w ** 2) * m.mass_ones                             # per unit probe motion
        if probe is None:
            rhs.append(body[:, None])
        else:
            rhs[0] = rhs[0] + body * probe
        rhs = np.column_stack([rhs[0][:, None]] + rhs[1:])
        sol = lu.solve(rhs)
        pred = m.data_op_free @ sol                               # (n_pix, 1 + n_c)
        pred[:, 0] += m.data_op_pre @ pre0
        pred[:, 1:1 + hats.shape[1]] += m.data_op_pre @ pre_cols
        sw = np.sqrt(self.w[k])
        au = sw[:, None] * pred[:, 1:]
        c = _weighted_lstsq(au, sw * (self.d[k] - pred[:, 0]), self.prior[k])
        r = pred[:, 0] + pred[:, 1:] @ c - self.d[k]
        u = np.zeros(m.n_dofs, dtype=complex)
        u[m.free] = sol[:, 0] + sol[:, 1:] @ c
        u[m.prescribed] = pre0 + pre_cols @ c[:hats.shape[1]]
        return lu, u, r, c, au

    def evaluate(self, theta, phi, *, gradient=True) -> Evaluation:
        m = self.model
        g, eta = np.exp(theta)[m.cell], np.exp(phi)[m.cell]
        chi2 = 0.0
        gt = np.zeros(m.n_cells)
        gp = np.zeros(m.n_cells)
        by_f = []
        for k, w in enumerate(self.omega):
            lu, u, r, c, _ = self._frequency_fit(k, g, eta)
            wk = self.w[k]
            # the prior on the corrections is part of the eliminated objective, so that
            # the partial gradient below is its gradient (variable projection)
            ck = float(np.sum(wk * np.abs(r) ** 2) + np.sum(self.prior[k] * np.abs(c) ** 2))
            chi2 += ck
            by_f.append(ck)
            if not gradient:
                continue
            mu = np.zeros(m.n_dofs, dtype=complex)
            mu[m.free] = lu.solve(m.data_op_free.T @ (wk * np.conj(r)))
            ue, me = u[m.edofs], mu[m.edofs]                      # (n_el, 12)
            z = np.einsum("ei,eij,ej->e", me, m.k_loc, ue)
            dg = -2.0 * z.real                                    # dchi2 / dG_e
            de = 2.0 * w * z.imag                                 # dchi2 / deta_e
            gt += np.bincount(m.cell, g * dg, minlength=m.n_cells)
            gp += np.bincount(m.cell, eta * de, minlength=m.n_cells)
        return Evaluation(chi2, gt, gp, self.n_data, tuple(by_f))

    def modulus_precision(self, theta, phi) -> np.ndarray:
        """The Gauss-Newton precision of the cells' log G and log eta (2 n_cells square):
        ``2 Re(D^H W D)`` summed over the frequencies (the data term's Hessian; its noise,
        complex with the weights' inverse variances, has the log-likelihood ``-chi2``), ``D``
        the pixels' sensitivities to each cell's log G and log eta at the fit with the
        edges' unknowns eliminated as the fit eliminates them (their weighted least-squares
        projection taken out of ``D``, the variable projection's Jacobian)."""
        m = self.model
        g, eta = np.exp(theta)[m.cell], np.exp(phi)[m.cell]
        pos = np.full(m.n_dofs, -1)
        pos[m.free] = np.arange(m.free.size)
        n = m.n_cells
        out = np.zeros((2 * n, 2 * n))
        rows = pos[m.edofs]
        keep = rows >= 0
        cells = np.broadcast_to(m.cell[:, None], rows.shape)[keep]
        for k, w in enumerate(self.omega):
            lu, u, _, _, au = self._frequency_fit(k, g, eta)
            # dA/dlog G_e u = G_e K_e u_e, dA/dlog eta_e u = i w eta_e K_e u_e, on the free
            # rows, summed into the element's cell
            ku = np.einsum("eij,ej->ei", m.k_loc, u[m.edofs])              # (n_el, 12)
            cols = []
            for scale in (g, 1j * w * eta):
                v = scale[:, None] * ku
                b = sp.csr_matrix((v[keep], (rows[keep], cells)), shape=(m.free.size, n))
                cols.append(m.data_op_free @ lu.solve(-b.toarray()))         # (n_pix, n)
            dw = np.sqrt(self.w[k])[:, None] * np.hstack(cols)
            ah = au.conj().T
            dw = dw - au @ np.linalg.solve(_normal_matrix(au, self.prior[k]), ah @ dw)
            out += 2.0 * (dw.conj().T @ dw).real
        return out


def _weighted_lstsq(a, b, prior):
    """Least squares with a ridge: ``prior`` (n_columns,) the inverse prior variances of
    the unknowns (0: free), plus a faint one (the knots' columns may be nearly dependent)."""
    return np.linalg.solve(_normal_matrix(a, prior), a.conj().T @ b)


def _normal_matrix(a, prior):
    """``a^H a`` with the ridge of :func:`_weighted_lstsq` on its diagonal."""
    n = a.conj().T @ a
    ridge = 1e-10 * max(float(np.real(np.trace(n))) / max(n.shape[0], 1), 1e-300)
    return n + np.diag(ridge + prior)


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
    scale_reason: str = ""         # why the scale is not identified ("" when it is)
    viscosity_identified: bool = False   # the viscosity's own scale too (check_scale)
    viscosity_reason: str = ""
    log_modulus_error: np.ndarray | None = None   # (n_cells,) standard error of log G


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


@dataclass(frozen=True)
class ScaleCheck:
    """Whether the fit fixes the moduli's absolute scale (:func:`check_scale`)."""
    error: float                   # standard error of log(scale)
    identified: bool
    by_frequency: tuple            # (frequency Hz, optimum of log(scale), its error) each
    reason: str                    # why not identified ("" when identified)


def check_scale(problem, theta, phi, step=0.1, *, viscosity_only: bool = False
                ) -> ScaleCheck:
    """Whether the data fix the scale of ``G*`` (multiplied everywhere, the structure held).

    From the data term's second difference along ``log s`` each frequency gives its own
    optimum and standard error (in units of the noise), and all together one. The scale is
    identified when every frequency's curvature is positive, every frequency's optimum
    agrees with the joint one within ``SCALE_TOLERANCE`` plus two of its errors, the
    joint optimum is within ``SCALE_TOLERANCE`` of the fit's scale, and twice the error,
    inflated by the misfit's square root, is within ``SCALE_TOLERANCE``. The structure
    held fixed makes the curvature alone overconfident: on the independent continuum
    (benchmarks/continuum_rf.py, a 3x inclusion at 10 kPa) a fit at 7.7 times the true
    scale had a curvature error of 0.06, while its 25 Hz data term curved downwards and
    the others pointed away by 0.1-1.0; the true structure's frequencies agreed (18 and
    25 Hz within 0.01 of each other, 5 and 12 Hz within their errors).

    ``viscosity_only``: the same test of ``eta`` alone scaled (``G`` held), which the
    viscosity must pass besides: it is the field's weaker part, and on the same scan's
    fit it read 4.3 times the truth with the common scale within 16 %."""
    shift = 0.0 if viscosity_only else 1.0
    c = np.array([problem.evaluate(theta + shift * s, phi + s, gradient=False).chi2_by_frequency
                  for s in (-step, 0.0, step)])                  # (3, n_freq)
    freqs = problem.data.frequency_hz

    def opt(e):
        curv = (e[0] + e[2] - 2 * e[1]) / step ** 2
        if curv <= 0:
            return np.nan, np.inf
        return float(-(e[2] - e[0]) / (2 * step) / curv), float(np.sqrt(2.0 / curv))

    per = [opt(c[:, k]) for k in range(c.shape[1])]
    s_all, e_all = opt(c.sum(axis=1))
    misfit = float(c[1].sum()) / problem.n_data
    err = e_all * np.sqrt(max(misfit, 1.0))
    by_f = tuple((float(f), s_k, e_k) for f, (s_k, e_k) in zip(freqs, per))
    reason = ""
    bad = [f for f, s_k, _ in by_f if not np.isfinite(s_k)]
    if not np.isfinite(s_all):
        reason = "the data term does not curve upwards along the scale"
    elif bad:
        reason = (f"the data term at {', '.join(f'{f:.3g}' for f in bad)} Hz does not curve "
                  "upwards along the scale")
    else:
        off = [(f, s_k) for f, s_k, e_k in by_f
               if abs(s_k - s_all) > SCALE_TOLERANCE + 2 * e_k]
        if off:
            reason = ("the frequencies disagree on the scale (optimum of log scale "
                      + ", ".join(f"{s_k:+.2f} at {f:.3g} Hz" for f, s_k, _ in by_f) + ")")
        elif abs(s_all) > SCALE_TOLERANCE:
            reason = f"the fit's scale is {s_all:+.2f} in log from the data term's optimum"
        elif 2 * err > SCALE_TOLERANCE:
            reason = (f"its standard error from inertia is {err:.2g} in log, over "
                      f"{SCALE_TOLERANCE / 2:.2g}")
    return ScaleCheck(float(err), not reason, by_f, reason)


def modulus_error(problem, theta, phi, alpha, *, relative: bool) -> np.ndarray:
    """Standard error of each cell's log G (n_cells,): the Gauss-Newton covariance of the
    objective at the fit (:meth:`Problem.modulus_precision`, log G and log eta together,
    plus the regularisation's precision ``N alpha L`` and ``N ETA_REG alpha L``: ``N J`` is
    the negative log-posterior), its log G block, inflated by the misfit's square root
    where it is over 1 (model error), and, for ``relative`` moduli, of log G less its mean
    over the cells (the common scale, which the data do not fix, left out)."""
    n_data = problem.n_data
    lap = problem.model.laplacian.toarray()
    n = lap.shape[0]
    prec = problem.modulus_precision(theta, phi)
    prec[:n, :n] += n_data * alpha * lap
    prec[n:, n:] += n_data * ETA_REG * alpha * lap
    cov = np.linalg.pinv(prec, hermitian=True, rcond=1e-12)[:n, :n]
    if relative:              # the common mode has no precision but the data's: project it out
        q = np.eye(n) - 1.0 / n
        cov = q @ cov @ q
    misfit = problem.evaluate(theta, phi, gradient=False).chi2 / n_data
    return np.sqrt(np.clip(np.diag(cov), 0.0, None) * max(misfit, 1.0))


def invert(data: HarmonicField, depth_m, lateral_m, *, element_m: float, knot_m: float,
           density_kg_m3: float, regularization: float | None, max_iter: int,
           tol: float = 1e-4, progress=None, **model_kw) -> InversionFit:
    """Fit ``log G`` and ``log eta`` per cell to the harmonic fields (see the module
    docstring). ``regularization`` None: chosen from the data (the L-curve's corner).
    ``progress(step, n_steps)`` is called after each fit.

    With one BLAS thread (:func:`~vibroelasto._util.blas.single_blas_thread`): its
    products are small (SuperLU's supernodes, the 51-column eliminations), and OpenBLAS's
    threads waited on each other for most of the time: the 3x inclusion of
    benchmarks/continuum_rf.py took 71.5 s with the default threads, 20.6 s with one, on
    this 2-core machine."""
    from vibroelasto._util.blas import single_blas_thread

    with single_blas_thread():
        return _invert(data, depth_m, lateral_m, element_m=element_m, knot_m=knot_m,
                       density_kg_m3=density_kg_m3, regularization=regularization,
                       max_iter=max_iter, tol=tol, progress=progress, **model_kw)


def _invert(data, depth_m, lateral_m, *, element_m, knot_m, density_kg_m3, regularization,
            max_iter, tol, progress, **model_kw) -> InversionFit:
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
    history, nit = [], 0
    # the steps of the choice, each warm-started from the last, STEP_ITER iterations each;
    # then the one chosen fitted to convergence
    for i, a in enumerate(alphas if regularization is None else ()):
        res = _fit(problem, x, a, bounds, STEP_ITER, tol)
        x, nit = (_rescaled(problem, res.x, bounds) if i == 0 else res.x), nit + int(res.nit)
        chi = problem.evaluate(x[:n], x[n:], gradient=False).chi2 / problem.n_data
        history.append((a, chi))
        if progress is not None:
            progress(i + 1, len(alphas) + 1)
        if len(history) > 1 and chi > (1.0 - REG_GAIN) * history[-2][1]:
            break
    chosen = history[-1][0] if regularization is None else alphas[0]
    res = _fit(problem, x, chosen, bounds, max_iter, 0.1 * tol)
    x, nit = res.x, nit + int(res.nit)
    chi = problem.evaluate(x[:n], x[n:], gradient=False).chi2 / problem.n_data
    history.append((chosen, chi))
    if progress is not None:
        progress(len(alphas) + 1, len(alphas) + 1)
    theta, phi = x[:n], x[n:]
    scale = check_scale(problem, theta, phi)
    visc = check_scale(problem, theta, phi, viscosity_only=True) if scale.identified else scale
    error = modulus_error(problem, theta, phi, chosen, relative=not scale.identified)
    return InversionFit(model, theta, phi, history[-1][1], history[-1][0], scale.error,
                        scale.identified, nit, bool(res.success), str(res.message),
                        tuple(history), scale.reason, visc.identified,
                        visc.reason, error)
