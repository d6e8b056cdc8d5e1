"""Method ``tf``: relative stiffness from transfer functions (thesis 5.2; docs/theory.md,
"Transfer-function elasticity"): its options (:class:`TFParams`) and its driver. The
spectral estimators it uses are in :mod:`vibroelasto.identification.tf`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vibroelasto._util.validate import (check_integer, check_option, check_positive,
                                        check_range)
from vibroelasto.errors import ConfigError, InputError
import vibroelasto.identification.tf as _spectra
from vibroelasto.identification.result import IdentificationResult
from vibroelasto.identification.viscosity import fit_frequency_response

REFERENCES = ("region", "element")
NORMALISATION = ("relative to the stiffness of element 0 (nearest the probe; the thesis's "
                 "k_1 = 1): stiffness k_e/k_0, damping b_e/k_0 in s, mass m_e/k_0 in s^2")
NORMALISATION_REGION = (
    "relative to the reference stiffness k_ref of each line, the stiffness whose compliance "
    "is the median of the compliances of its reference region: the n_reference shallowest "
    "elements whose two nodes were flagged by the tracker in at most max_reference_outlier "
    "of the frames (reference_elements marks them): stiffness k_e/k_ref, damping "
    "b_e/k_ref in s, mass m_e/k_ref in s^2")


def check_band(name: str, band) -> None:
    """``band`` is None or ``(lo, hi)`` in Hz with ``0 <= lo < hi``."""
    if band is not None and not (
            isinstance(band, (tuple, list)) and len(band) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                    and np.isfinite(v) for v in band) and 0 <= band[0] < band[1]):
        raise ConfigError(f"{name}={band!r} must be (lo, hi) with 0 <= lo < hi, in Hz")


def check_band_rules(p) -> None:
    """The band and reference-region rules ``tf`` and ``fem`` share."""
    check_integer("n_reference", p.n_reference, minimum=1)
    check_range("max_reference_outlier", p.max_reference_outlier, 0.0, 1.0)
    check_range("min_coherence", p.min_coherence, 0.0, 1.0)
    for name in ("max_band_hz", "segment_s"):
        check_positive(name, getattr(p, name))
    check_band("band_hz", p.band_hz)


@dataclass(frozen=True)
class TFParams:
    """Options of method ``tf`` (section ``[identify.tf]``).

    Parameters
    ----------
    node_stride : int
        Every ``node_stride``-th tracking window is a node of the chain (1: every window).
        Default 4: elements of 4 windows, 3 mm with the default 1.5 mm, 50 % overlap
        windows, which average the jitter that makes one-window elements noisy.
    relative_to_node : int
        The node each node's motion is taken relative to before the spectra,
        ``y_i = x_i - x_r`` (0: nearest the probe). Any node cancels the probe's motion;
        the element compressions do not depend on it.
    reference : "region" or "element"
        The unit of relative stiffness on each line. "region" (default): the median
        compliance of the line's reference region, its ``n_reference`` shallowest
        elements whose two nodes the tracker flagged in at most ``max_reference_outlier``
        of the frames (all elements count as reliable when no flags are given), so that
        one badly tracked element cannot rescale its line; "element": element 0 alone,
        the thesis's ``k_1 = 1``.
    n_reference : int
        ``reference="region"``: elements in the reference region.
    max_reference_outlier : float
        ``reference="region"``: largest fraction of flagged frames (after frame 0) at
        either node of a reference element, in [0, 1].
    band_hz : (lo, hi) or None
        The low band averaged for stiffness, in Hz; None picks the bins up to
        ``max_band_hz`` whose median coherence is at least ``min_coherence``.
    max_band_hz : float
        Band rule: the highest frequency of the bins it may average, in Hz. The default
        10 Hz suits the default excitation, a 5-25 Hz sweep (``vibroelasto simulate``),
        whose transfer functions are coherent from about 5 Hz; 10 Hz is still below the
        first mode of a 4 cm column (about 20 Hz for 10 kPa).
    min_coherence : float
        Band rule: the least median coherence of a bin it averages, in [0, 1].
    segment_s : float
        Welch segment length, in seconds (at most half the record).
    line_average : int
        Lines either side whose spectra are averaged with each line's (a regularisation
        across lines against the 1-D estimates' stripes; docs/identification.md, "On
        continua"). Default 0: each line alone.
    fit_viscosity : bool
        Also fit each line's chain frequency response (damping, mass) where coherent
        (:func:`~vibroelasto.identification.viscosity.fit_frequency_response`).

    Examples
    --------
    >>> from vibroelasto.identification import IdentificationParams, TFParams
    >>> p = IdentificationParams(method="tf", tf=TFParams(band_hz=(4.0, 8.0)))
    >>> p == IdentificationParams(method="tf", band_hz=(4.0, 8.0))   # the keyword form
    True
    >>> TFParams(reference="node")
    Traceback (most recent call last):
    ...
    vibroelasto.errors.ConfigError: reference='node' must be one of region, element
    """
    node_stride: int = 4
    relative_to_node: int = 0
    reference: str = "region"
    n_reference: int = 3
    max_reference_outlier: float = 0.05
    band_hz: tuple | None = None
    max_band_hz: float = 10.0
    min_coherence: float = 0.9
    segment_s: float = 2.0
    line_average: int = 0
    fit_viscosity: bool = False

    def __post_init__(self):
        check_integer("node_stride", self.node_stride, minimum=1)
        check_integer("relative_to_node", self.relative_to_node)
        check_option("reference", self.reference, REFERENCES)
        check_integer("line_average", self.line_average, minimum=0, maximum=64)
        check_band_rules(self)


def check_input(x, fs: float, p) -> None:
    """The frames the Welch transfer functions need, and a band they resolve (``p``: the
    ``tf`` or ``fem`` options)."""
    n_frames = x.shape[0]
    hi = p.band_hz[1] if p.band_hz is not None else 0.0
    if hi > fs / 2:
        raise InputError(f"band_hz upper edge {hi:g} Hz is above the Nyquist frequency "
                         f"{fs / 2:g} Hz of frame_rate_hz={fs:g}: record at least "
                         f"{2 * hi:g} frames/s or lower the band")
    segment = p.setting("segment_s") if hasattr(p, "setting") else p.segment_s   # fem: per model
    nper = _spectra.welch_segment(n_frames, fs, segment)
    if n_frames < 16:
        raise InputError(f"{n_frames} frames are too few for transfer functions: need at "
                         "least 16 (two Welch segments of 8)")
    if p.band_hz is not None:
        f = np.fft.rfftfreq(nper, 1 / fs)
        if not np.any((f >= p.band_hz[0]) & (f <= p.band_hz[1]) & (f > 0)):
            raise InputError(f"band_hz={tuple(p.band_hz)} holds no frequency bin: the Welch "
                             f"segments of {nper} frames resolve {fs / nper:g} Hz; widen "
                             "the band or record longer")


@dataclass(frozen=True)
class Spectra:
    """The transfer functions of one scan and what the band rules made of them."""
    tfs: _spectra.TransferFunctions
    band_edges: np.ndarray          # (n_lines, 2), Hz
    relative_stiffness: np.ndarray  # (n_elements, n_lines)
    coherence: np.ndarray           # (n_elements, n_lines)
    reference: np.ndarray | None    # (n_lines, n_elements) bool


def spectra(x, fs: float, p: TFParams, *, reliable=None, nodes: bool = False,
            line_average: int = 0) -> Spectra:
    """Transfer functions of ``x`` (n_frames, n_lines, n_nodes), the band of each line and
    the relative stiffness and coherence over it (the MSD methods report this coherence
    too)."""
    n_nodes = x.shape[2]
    if not 0 <= p.relative_to_node < n_nodes:
        raise ConfigError(f"relative_to_node={p.relative_to_node} is outside the {n_nodes} "
                          "nodes of each line")
    tfs = _spectra.transfer_functions(x, fs, reference_node=p.relative_to_node,
                                      segment_s=p.segment_s, nodes=nodes,
                                      line_average=line_average)
    band = _spectra.select_band(tfs, band_hz=p.band_hz, max_band_hz=p.max_band_hz,
                                min_coherence=p.min_coherence)
    ref_mask = None
    if p.reference == "region":
        ref_mask = _spectra.reference_elements(x.shape[1], n_nodes - 1, reliable=reliable,
                                               n_reference=p.n_reference)
    k_img, coh_img = _spectra.relative_stiffness(tfs, band, reference=ref_mask)
    f = tfs.frequency_hz
    edges = np.array([[f[b].min(), f[b].max()] if b.any() else [np.nan, np.nan]
                      for b in band])
    return Spectra(tfs, edges, k_img, coh_img, ref_mask)


def _image(a):
    """``(n_lines, n_elements, ...)`` -> the result's ``(n_elements, n_lines, ...)``."""
    return None if a is None else np.ascontiguousarray(np.swapaxes(a, 0, 1))


def identify(m, params) -> IdentificationResult:
    """Method ``tf`` on the prepared motion ``m`` (:class:`~vibroelasto.identification.
    api.Motion`) with ``params`` (an :class:`~vibroelasto.identification.
    IdentificationParams`)."""
    p = params.tf
    s = spectra(m.x, m.frame_rate_hz, p, reliable=m.reliable, nodes=p.fit_viscosity,
                line_average=p.line_average)
    extra = {}
    notes = []
    unreliable = None
    if s.reference is not None:
        unreliable = int(0 if m.reliable is None else (~m.reliable.any(axis=1)).sum())
        if unreliable:
            notes.append(f"on {unreliable} of {m.x.shape[1]} lines no element near the probe "
                         "was well tracked: their unit is the shallowest elements whatever "
                         "their quality (reference_elements)")
    if p.fit_viscosity:
        fit = fit_frequency_response(s.tfs, min_coherence=p.min_coherence)
        scale = 1.0
        if s.reference is not None:               # k_0 / k_ref = k_e/k_ref at e = 0
            k0 = s.relative_stiffness[0]
            scale = np.where(np.isfinite(k0), k0, np.nan)[:, None]
        extra.update(mass=_image(fit.mass * scale), damping=_image(fit.damping * scale),
                     stiffness=_image(fit.stiffness * scale),
                     relative_se={k: _image(v) for k, v in fit.relative_se.items()})
    tfs = s.tfs
    return IdentificationResult(
        method="tf", params=params, relative_stiffness=s.relative_stiffness,
        coherence=s.coherence, element_depth_m=m.element_depth_m, lateral_m=m.lateral_m,
        node_depth_m=m.node_depth_m, band_hz=s.band_edges,
        normalisation=NORMALISATION if s.reference is None else NORMALISATION_REGION,
        converged=True, n_iterations=0,
        message="closed form: Welch transfer functions averaged over each line's band",
        notes=tuple(notes), node_stride=m.node_stride, motion_reference=m.motion_reference,
        frequency_hz=tfs.frequency_hz,
        transfer_magnitude=_image(np.abs(tfs.element_transfer).astype(np.float32)),
        coherence_spectra=_image(tfs.element_coherence.astype(np.float32)),
        reference_elements=_image(s.reference), reference_unreliable_lines=unreliable,
        **extra)
