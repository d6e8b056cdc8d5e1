"""The identification stage: parameters, result, and the array- and container-level entry points.

Nodes and elements: every ``node_stride``-th tracking window (from the first) is a node
of the chain; element e joins nodes e and e+1 and sits at the mid-depth between them.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vibroelasto._util.limits import check_ceiling
from vibroelasto._util.validate import (check_all_finite, check_integer, check_option,
                                        check_positive, check_range)
from vibroelasto.errors import ConfigError, InputError, SchemaError
import vibroelasto.identification.msd as _msd
import vibroelasto.identification.tf as _tf
from vibroelasto.identification.derivatives import (ESTIMATORS, GAUSSIAN_RATE,
                                                    default_cutoff_hz, make_estimator)
from vibroelasto.identification.probe_band import detect_probe_band
from vibroelasto.identification.viscosity import fit_frequency_response
from vibroelasto.io.container import PROBE_RECORD_FIELDS, check_probe_record
from vibroelasto.tracking.result import MOTION_REFERENCES

METHODS = ("tf", "msd-ls", "msd-iv", "msd-vp", "fem")
FEM_BOTTOMS = ("fixed", "slip")
PROBES = ("auto", "unknown", "external", "rigid-boundary", "stationary")
MASS_MODELS = _msd.MASS_MODELS
TF_NODE_STRIDE = 4
REFERENCES = ("region", "element")
NORMALISATION = ("relative to the stiffness of element 0 (nearest the probe; the thesis's "
                 "k_1 = 1): stiffness k_e/k_0, damping b_e/k_0 in s, mass m_e/k_0 in s^2")
NORMALISATION_REGION = (
    "relative to the reference stiffness k_ref of each line, the stiffness whose compliance "
    "is the median of the compliances of its reference region: the n_reference shallowest "
    "elements whose two nodes were flagged by the tracker in at most max_reference_outlier "
    "of the frames (param_reference_elements lists them per line): stiffness k_e/k_ref, "
    "damping b_e/k_ref in s, mass m_e/k_ref in s^2")
NORMALISATION_FEM = (
    "relative modulus G/G_ref of the 2-D inversion (method fem), G_ref the median modulus "
    "over the n_reference shallowest element rows of every line")


@dataclass(frozen=True)
class IdentificationParams:
    """How to identify the tissue chain of every line.

    Parameters
    ----------
    method : "tf", "msd-ls", "msd-iv", "msd-vp" or "fem"
        Transfer functions (5.2); the thesis iteration (5.1.3.1) with least squares or
        instrumental variables; our ratio-form Levenberg-Marquardt solver; the 2-D
        model-based inversion of the whole image with the continuum's finite elements
        (:mod:`~vibroelasto.identification.inversion`; docs/identification.md, "2-D
        inversion"), which reads every tracking window (``node_stride`` 1) and uses the
        TF band rules (``band_hz``, ``max_band_hz``, ``min_coherence``, ``segment_s``) and
        the reference rows (``n_reference``, ``max_reference_outlier``).
    node_stride : int or None
        Every ``node_stride``-th tracking window is a chain node (1: every window). None
        (default): 4 for ``tf`` (elements of 4 windows, 3 mm with the default 1.5 mm, 50 %
        overlap windows, which average the jitter that makes one-window elements noisy);
        for the MSD methods the smallest stride whose elements are at least
        ``msd_element_m`` long (the inertial and viscous terms that MSD needs grow with the
        element while the tracking error of its two nodes does not; see
        docs/identification.md).
    msd_element_m : float
        MSD, ``node_stride=None``: the shortest element, in metres.
    reference_node : int
        TF: the node motion is taken relative to (0: nearest the probe).
    reference : "region" or "element"
        TF: the unit of relative stiffness on each line. "region" (default): the median
        compliance of the line's reference region, its ``n_reference`` shallowest elements
        whose two nodes the tracker flagged in at most ``max_reference_outlier`` of the
        frames (all elements count as reliable when no flags are given), so that one
        badly tracked element cannot rescale its line; "element": element 0 alone, the
        thesis's ``k_1 = 1``.
    n_reference : int
        TF, ``reference="region"``: elements in the reference region.
    max_reference_outlier : float
        TF, ``reference="region"``: largest fraction of flagged frames (after frame 0) at
        either node of a reference element, in [0, 1].
    band_hz : (lo, hi) or None
        TF: the low band averaged for stiffness; None picks the bins up to
        ``max_band_hz`` whose median coherence is at least ``min_coherence``.
    max_band_hz : float
        TF band rule: the highest frequency of the bins it may average, in Hz. The
        default 10 Hz suits the default excitation, a 5-25 Hz sweep (``vibroelasto
        simulate``), whose transfer functions are coherent from about 5 Hz; 10 Hz is still
        below the first mode of a 4 cm column (about 20 Hz for 10 kPa).
    min_coherence : float
        TF band rule: the least median coherence of a bin it averages, in [0, 1].
    segment_s : float
        TF: Welch segment length, in seconds (at most half the record).
    line_average : int
        TF: lines either side whose spectra are averaged with each line's (a regularisation
        across lines against the 1-D estimates' stripes; docs/identification.md, "On
        continua"). Default 0: each line alone.
    fem_element_m : float
        fem: leg of the mesh's right triangles, in metres (one modulus per triangle).
    fem_regularization : float
        fem: weight of the penalty on the differences of log modulus between neighbouring
        elements, relative to the misfit a homogeneous tissue leaves (larger: smoother).
    fem_pad_m : float or None
        fem: tissue modelled beyond each side of the image, in metres (the elements there
        are fitted with the rest; their top is free skin). None: the image's depth.
    fem_bottom : "fixed" or "slip"
        fem: the image's deepest row, across the whole model: its axial motion from the
        data, and its lateral motion held ("fixed", default: deep tissue that does not
        move sideways, or a rigid base) or free ("slip").
    fem_max_iter : int
        fem: most L-BFGS iterations.
    fit_viscosity : bool
        TF: also fit the chain's frequency response (damping, mass) where coherent.
    derivative : "bandpass", "kalman", "consistent" or "thesis"
        MSD: derivative estimator (docs/identification.md): ``bandpass`` (default), one
        zero-phase band-pass on every signal of the equation with exact derivatives, so
        the equation still holds and a tracker's drift is gone.
    cutoff_hz : float or None
        MSD: the derivative estimator's bandwidth, in Hz; None: for ``bandpass``, 1.2 x the
        upper edge of the band the tissue moves in (where the spectrum of the lines' total
        compressions falls to 20 dB above its high-frequency floor; :func:`signal_band_hz`),
        between 10 Hz and an eighth of the frame rate; for the others their default
        (kalman 20 Hz, consistent 30, thesis 15).
    highpass_hz : float
        MSD, ``derivative="bandpass"``: its high-pass corner, in Hz.
    mass_model : "averaged", "consistent" or "lumped"
        MSD: how each node's inertia is spread over its two elements
        (:class:`~vibroelasto.identification.msd.Layout`): the mean of the consistent and
        lumped mass matrices (default; exact to 0.1 % for elements spanning 1 to 8 masses
        of a chain, where the other two are off by up to 4 % in opposite directions), the
        consistent mass matrix of bar elements, or the thesis's masses lumped at the nodes.
    probe : "auto", "unknown", "external", "rigid-boundary" or "stationary"
        MSD: the probe acceleration is unknown (estimated per frame), taken from the
        file's probe record (the accelerometer's ``/probe_acceleration_m_s2`` as it is,
        else ``/probe_displacement_m`` differentiated by the derivative estimator), from
        the deepest node taken as fixed in space, or zero ("stationary"); "auto"
        (default) is "stationary" for motion already relative to a reference fixed in
        space, "unknown" for motion relative to a tissue node (reference-node
        compensation), "external" when a probe record is present, else "unknown" with the
        probe's band(s) found from the common-mode spectrum of the nodes' motion
        (:func:`~vibroelasto.identification.probe_band.detect_probe_band`) when the
        evidence is strong, "stationary" when the spectrum shows no common-mode motion
        above the noise at all, free at every frame otherwise; the decision and evidence
        are in ``parameters`` (``probe_band_source``, ``probe_band_detected_hz``,
        ``probe_band_reason``, ``probe_band_evidence``).
    probe_band_hz : (lo, hi) or None
        MSD, unknown probe: restrict the probe acceleration to this band (where the
        probe is known to move); None leaves it free at every frame, as the thesis
        (or, with ``probe="auto"``, restricts it to the detected band(s)).
    tol : float or None
        MSD stopping rule on delta_m, delta_b, delta_k (thesis eq. 5.12); None: 4.5e-3
        for the thesis iteration (the thesis's tolerance), 1e-5 for msd-vp.
    max_iter : int
        MSD: most iterations per line.
    iv_far_nodes : int
        msd-iv: how many of the nodes at least 2 away from each equation give its
        instruments (the nearest on each side first; :func:`~vibroelasto.identification.
        msd.spatial_instruments`).
    iv_lag_s : float
        msd-iv: the instruments also shifted by +- this, in seconds (0: unshifted only).
        With a probe record, the record's span (its filtered acceleration shifted by
        multiples of 2 ms up to +-16 ms) is projected out of the instruments: a tracker's
        error that grows with the motion relative to the probe reaches every node through
        the probe's part of that motion (docs/identification.md); not where that leaves
        the instruments weak (a probe that moves with the tissue).
    """
    method: str = "tf"
    node_stride: int | None = None
    msd_element_m: float = 7.5e-3
    reference_node: int = 0
    reference: str = "region"
    n_reference: int = 3
    max_reference_outlier: float = 0.05
    band_hz: tuple | None = None
    max_band_hz: float = 10.0
    min_coherence: float = 0.9
    segment_s: float = 2.0
    line_average: int = 0
    fem_element_m: float = 1e-3
    fem_regularization: float = 1e-3
    fem_pad_m: float | None = None
    fem_bottom: str = "fixed"
    fem_max_iter: int = 300
    fit_viscosity: bool = False
    derivative: str = "bandpass"
    cutoff_hz: float | None = None
    highpass_hz: float = 2.0
    mass_model: str = "averaged"
    probe: str = "auto"
    probe_band_hz: tuple | None = None
    tol: float | None = None
    max_iter: int = 50
    iv_far_nodes: int = 3
    iv_lag_s: float = 0.01

    def __post_init__(self):
        check_option("method", self.method, METHODS)
        check_option("derivative", self.derivative, ESTIMATORS)
        check_option("probe", self.probe, PROBES)
        check_option("reference", self.reference, REFERENCES)
        check_integer("n_reference", self.n_reference, minimum=1)
        check_range("max_reference_outlier", self.max_reference_outlier, 0.0, 1.0)
        if self.node_stride is not None:
            check_integer("node_stride", self.node_stride, minimum=1)
        check_option("mass_model", self.mass_model, MASS_MODELS)
        check_integer("reference_node", self.reference_node)
        check_integer("line_average", self.line_average, minimum=0, maximum=64)
        check_integer("max_iter", self.max_iter, minimum=1)
        check_ceiling("max_iter", self.max_iter, "identify_iterations")
        check_option("fem_bottom", self.fem_bottom, FEM_BOTTOMS)
        check_integer("fem_max_iter", self.fem_max_iter, minimum=1)
        check_ceiling("fem_max_iter", self.fem_max_iter, "identify_iterations")
        check_range("fem_element_m", self.fem_element_m, 1e-4, 0.02, unit="m",
                    fix="a few tracking windows: 0.5-2 mm")
        check_range("fem_regularization", self.fem_regularization, 0.0, 1e3)
        if self.fem_pad_m is not None:
            check_range("fem_pad_m", self.fem_pad_m, 0.0, 0.25, unit="m")
        check_integer("iv_far_nodes", self.iv_far_nodes, minimum=1)
        check_range("iv_lag_s", self.iv_lag_s, 0.0, 1.0)
        check_range("min_coherence", self.min_coherence, 0.0, 1.0)
        if self.tol is not None:
            check_range("tol", self.tol, 1e-14, 1.0, fix="a relative tolerance (below 1e-14 "
                        "no double-precision fit can meet it)")
        for name in ("max_band_hz", "segment_s", "highpass_hz", "msd_element_m"):
            check_positive(name, getattr(self, name))
        # the filters' lengths grow as 1 / frequency: below these a filter is longer than
        # any scan (and its allocation unbounded); vibro-elastography's band is 5-25 Hz
        check_range("highpass_hz", self.highpass_hz, 0.1, 1e4, unit="Hz")
        if self.cutoff_hz is not None:
            check_range("cutoff_hz", self.cutoff_hz, 1.0, 1e5, unit="Hz",
                        fix="the derivative's low-pass corner, above the tissue's band")
        for name in ("band_hz", "probe_band_hz"):
            b = getattr(self, name)
            if b is not None and not (
                    isinstance(b, (tuple, list)) and len(b) == 2
                    and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                            and np.isfinite(v) for v in b) and 0 <= b[0] < b[1]):
                raise ConfigError(f"{name}={b!r} must be (lo, hi) with 0 <= lo < hi, in Hz")
        if self.derivative == "bandpass" and self.cutoff_hz is not None and \
                self.highpass_hz >= self.cutoff_hz:
            raise ConfigError(f"highpass_hz={self.highpass_hz:g} must be below "
                              f"cutoff_hz={self.cutoff_hz:g}")

    @property
    def msd(self) -> bool:
        return self.method.startswith("msd")

    def cutoff_for(self, frame_rate_hz: float, motion=None) -> float:
        """The derivative estimator's bandwidth at ``frame_rate_hz``, in Hz (from the
        ``motion``'s band when it is given and the rule needs it)."""
        if self.cutoff_hz is not None:
            return float(self.cutoff_hz)
        c = default_cutoff_hz(self.derivative, frame_rate_hz)
        if self.derivative == "bandpass" and motion is not None:
            top = signal_band_hz(motion, frame_rate_hz)
            if np.isfinite(top):
                c = min(max(1.2 * top, 10.0), frame_rate_hz / GAUSSIAN_RATE)
        return float(c)

    def node_stride_for(self, window_step_m: float) -> int:
        """The node stride used on windows ``window_step_m`` apart."""
        if self.method == "fem":
            return 1
        if self.node_stride is not None:
            return int(self.node_stride)
        if not self.msd:
            return TF_NODE_STRIDE
        return max(1, int(np.ceil(self.msd_element_m / window_step_m - 1e-6)))


@dataclass(frozen=True)
class IdentificationResult:
    """Identified chain of every line (see docs/FORMATS.md, results.h5).

    ``relative_stiffness`` and ``coherence`` are images ``(n_elements, n_lines)``;
    ``mass``, ``damping``, ``stiffness`` are ``(n_lines, n_elements)`` relative to k_0
    (column e of mass: node e, the upper node of element e; NaN where not identified).
    """
    method: str
    relative_stiffness: np.ndarray
    coherence: np.ndarray
    element_depth_m: np.ndarray
    lateral_m: np.ndarray
    node_depth_m: np.ndarray
    mass: np.ndarray | None = None
    damping: np.ndarray | None = None
    stiffness: np.ndarray | None = None
    probe_acceleration: np.ndarray | None = None
    history: dict | None = None
    converged: np.ndarray | None = None
    n_iterations: np.ndarray | None = None
    relative_se: dict | None = None
    frequency_hz: np.ndarray | None = None
    transfer_magnitude: np.ndarray | None = None
    coherence_spectra: np.ndarray | None = None
    band_hz: np.ndarray | None = None
    normalisation: str = NORMALISATION
    parameters: dict = field(default_factory=dict)

    @property
    def n_elements(self) -> int:
        return self.relative_stiffness.shape[0]

    @property
    def n_lines(self) -> int:
        return self.relative_stiffness.shape[1]


def signal_band_hz(x, frame_rate_hz: float, *, snr_db: float = 20.0) -> float:
    """The upper edge of the band the tissue moves in, in Hz (NaN when none stands out).

    The total compression of each line, ``x_0 - x_{n-1}`` (which holds no probe motion),
    pooled over lines: Welch spectrum with 1 s segments (at most a quarter of the record);
    the floor is its median above a quarter of the frame rate (tracking jitter); the edge
    is the highest frequency below that whose power is ``snr_db`` above the floor.
    """
    from scipy import signal

    d = np.asarray(x[:, :, 0] - x[:, :, -1], dtype=float)
    n = d.shape[0]
    nper = int(min(max(16, round(frame_rate_hz)), max(16, n // 4)))
    if n < 2 * nper:
        return float("nan")
    f, p = signal.welch(d - d.mean(axis=0), fs=frame_rate_hz, nperseg=nper, axis=0)
    p = p.mean(axis=1)
    hi = f >= frame_rate_hz / 4
    floor = float(np.median(p[hi])) if hi.any() else 0.0
    above = np.nonzero((p > floor * 10 ** (snr_db / 10)) & ~hi & (f > 0))[0]
    return float(f[above[-1]]) if above.size and floor > 0 else float("nan")


def _check_input(x, frame_rate_hz, params):
    """The checks of :func:`identify_array`'s input; ``(frame rate, the MSD methods'
    derivative estimator or None)``."""
    if x.ndim != 3:
        raise SchemaError(f"displacement_m has shape {x.shape}, expected (n_frames, n_lines, "
                          "n_windows)")
    check_all_finite("displacement_m", x)
    fs = check_positive("frame_rate_hz", frame_rate_hz)
    n_frames, _, n_nodes = x.shape
    if x.size and not np.any(x[1:] != x[:1]):
        raise InputError("the tracked motion does not change from frame to frame (a still or "
                         "constant scan): there is nothing to identify; scan while the "
                         "exciter vibrates the tissue")
    if n_nodes < 3:
        raise InputError(f"each line has {n_nodes} node(s), i.e. {max(n_nodes - 1, 0)} "
                         "element(s); relative stiffness needs at least 2 elements (3 tracking "
                         "windows after node_stride): track with more, smaller windows or a "
                         "smaller node_stride")
    if params.method in ("tf", "fem"):
        lo = params.band_hz[1] if params.band_hz is not None else 0.0
        if lo > fs / 2:
            raise InputError(f"band_hz upper edge {lo:g} Hz is above the Nyquist frequency "
                             f"{fs / 2:g} Hz of frame_rate_hz={fs:g}: record at least "
                             f"{2 * lo:g} frames/s or lower the band")
        nper = _tf.welch_segment(n_frames, fs, params.segment_s)
        if n_frames < 16:
            raise InputError(f"{n_frames} frames are too few for transfer functions: need at "
                             "least 16 (two Welch segments of 8)")
        if params.band_hz is not None:
            f = np.fft.rfftfreq(nper, 1 / fs)
            if not np.any((f >= params.band_hz[0]) & (f <= params.band_hz[1]) & (f > 0)):
                raise InputError(f"band_hz={tuple(params.band_hz)} holds no frequency bin: "
                                 f"the Welch segments of {nper} frames resolve "
                                 f"{fs / nper:g} Hz; widen the band or record longer")
    else:
        if params.probe_band_hz is not None and params.probe_band_hz[1] > fs / 2:
            raise InputError(f"probe_band_hz upper edge {params.probe_band_hz[1]:g} Hz is above "
                             f"the Nyquist frequency {fs / 2:g} Hz of frame_rate_hz={fs:g}")
        cutoff = params.cutoff_for(fs, x)          # the tissue's band: one Welch pass
        limit = fs / GAUSSIAN_RATE if params.derivative in ("bandpass", "consistent") else fs / 2
        if cutoff > limit or cutoff >= fs / 2:
            raise InputError(f"cutoff_hz={cutoff:g} of the {params.derivative} derivative "
                             f"estimator is above {limit:g} Hz, the most it allows at "
                             f"{fs:g} frames/s: lower cutoff_hz or record faster")
        if params.derivative == "bandpass" and params.highpass_hz >= cutoff:
            raise InputError(f"highpass_hz={params.highpass_hz:g} is not below the band-pass's "
                             f"upper corner {cutoff:g} Hz at {fs:g} frames/s: lower "
                             "highpass_hz or record faster")
        est = make_estimator(params.derivative, cutoff, highpass_hz=params.highpass_hz)
        if params.derivative == "bandpass":
            edge = est.edge_frames(1 / fs)
            if n_frames <= 4 * edge:
                raise InputError(f"{n_frames} frames ({n_frames / fs:.3g} s) are too few for "
                                 f"the band-pass's {params.highpass_hz:g} Hz high-pass, which "
                                 f"spoils {edge} frames ({edge / fs:.3g} s) at each end: "
                                 f"record more than {4 * edge / fs:.3g} s, or raise "
                                 "highpass_hz (identify.highpass_hz)")
        return fs, est
    return fs, None


def identify_array(displacement_m, *, frame_rate_hz: float, depth_m, lateral_m=None,
                   params: IdentificationParams = IdentificationParams(),
                   probe_displacement_m=None, probe_acceleration_m_s2=None, outlier=None,
                   motion_reference: str = "probe", reference_node: int = 0
                   ) -> IdentificationResult:
    """Identify every line of ``displacement_m`` (n_frames, n_lines, n_windows).

    Parameters
    ----------
    displacement_m : array
        Tissue motion, metres, + away from the probe, relative to ``motion_reference``.
    frame_rate_hz : float
    depth_m : (n_windows,) window depths, metres.
    lateral_m : (n_lines,) or None
    probe_displacement_m, probe_acceleration_m_s2 : (n_frames,) or None
        External probe records (``probe="external"``; the acceleration is used when both
        are given), + into the tissue.
    outlier : (n_frames, n_lines, n_windows) bool or None
        The tracker's flags (``Displacements.outlier``), which choose the TF reference
        region (``reference="region"``); None: every node counts as reliable.
    motion_reference : "probe", "node" or "inertial"
        What the motion is relative to: the probe (tracked motion), one node of each line
        (``reference_node``, reference-node compensation) or a reference fixed in space
        (external or rigid-boundary compensation). It decides which MSD probe models are
        valid (docs/identification.md, "Which motion, which probe model").
    """
    x_all = np.asarray(displacement_m, dtype=float)
    depth_all = np.asarray(depth_m, dtype=float)
    check_option("motion_reference", motion_reference, MOTION_REFERENCES)
    if x_all.ndim == 3 and depth_all.shape != (x_all.shape[2],):
        raise SchemaError(f"depth_m has shape {depth_all.shape}, expected ({x_all.shape[2]},), "
                          "one depth per window")
    step = float(np.median(np.diff(depth_all))) if depth_all.size > 1 else 1.0
    stride = params.node_stride_for(step) if step > 0 else 1
    x = x_all[:, :, ::stride] if x_all.ndim == 3 else x_all
    node_depth = depth_all[::stride]
    if params.msd and params.node_stride is None and x_all.ndim == 3 and x.shape[2] < 5 <= \
            x_all.shape[2]:
        # a short column: the longest elements that still leave 3 interior nodes
        stride = max(1, (x_all.shape[2] - 1) // 4)
        x = x_all[:, :, ::stride]
        node_depth = depth_all[::stride]
    fs, est = _check_input(x, frame_rate_hz, params)
    n_frames, n_lines, n_nodes = x.shape
    lateral = (np.arange(n_lines, dtype=float) if lateral_m is None
               else np.asarray(lateral_m, dtype=float))
    el_depth = 0.5 * (node_depth[:-1] + node_depth[1:])
    if not 0 <= params.reference_node < n_nodes:
        raise ConfigError(f"reference_node={params.reference_node} is outside the {n_nodes} "
                          "nodes of each line")
    reliable = good = None
    if outlier is not None:
        flags = np.asarray(outlier, dtype=bool)
        if flags.shape != x_all.shape:
            raise SchemaError(f"outlier has shape {flags.shape}, expected the shape "
                              f"{x_all.shape} of displacement_m")
        frac = flags[1:, :, ::stride].mean(axis=0) if flags.shape[0] > 1 else \
            np.zeros(x.shape[1:])                                  # (n_lines, n_nodes)
        good = frac <= params.max_reference_outlier
        reliable = good[:, :-1] & good[:, 1:]                       # both nodes of e
    if params.method == "fem":
        return _identify_fem(x, fs, node_depth, lateral_m, params, good, motion_reference,
                             dict(_param_attrs(params), node_stride_used=stride,
                                  motion_reference=motion_reference))
    tfs = _tf.transfer_functions(x, fs, reference_node=params.reference_node,
                                 segment_s=params.segment_s,
                                 nodes=params.method == "tf" and params.fit_viscosity,
                                 line_average=params.line_average if params.method == "tf"
                                 else 0)
    band = _tf.select_band(tfs, band_hz=params.band_hz, max_band_hz=params.max_band_hz,
                           min_coherence=params.min_coherence)
    ref_mask = None
    if params.reference == "region":
        ref_mask = _tf.reference_elements(n_lines, n_nodes - 1, reliable=reliable,
                                          n_reference=params.n_reference)
    k_img, coh_img = _tf.relative_stiffness(tfs, band, reference=ref_mask)
    f = tfs.frequency_hz
    band_edges = np.array([[f[b].min(), f[b].max()] if b.any() else [np.nan, np.nan]
                           for b in band])
    common = dict(coherence=coh_img, element_depth_m=el_depth, lateral_m=lateral,
                  node_depth_m=node_depth, band_hz=band_edges,
                  parameters=dict(_param_attrs(params), node_stride_used=stride,
                                  motion_reference=motion_reference))
    if params.method == "tf":
        extra = {}
        if ref_mask is not None:
            extra["normalisation"] = NORMALISATION_REGION
            common["parameters"] = dict(
                common["parameters"],
                reference_elements=[np.nonzero(m)[0].tolist() for m in ref_mask],
                reference_unreliable_lines=int(0 if reliable is None
                                               else (~reliable.any(axis=1)).sum()))
        if params.fit_viscosity:
            fit = fit_frequency_response(tfs, min_coherence=params.min_coherence)
            scale = 1.0
            if ref_mask is not None:                  # k_0 / k_ref = k_e/k_ref at e = 0
                scale = np.where(np.isfinite(k_img[0]), k_img[0], np.nan)[:, None]
            extra.update(mass=fit.mass * scale, damping=fit.damping * scale,
                         stiffness=fit.stiffness * scale, relative_se=fit.relative_se)
        return IdentificationResult(
            method="tf", relative_stiffness=k_img, frequency_hz=f,
            transfer_magnitude=np.abs(tfs.element_transfer).astype(np.float32),
            coherence_spectra=tfs.element_coherence.astype(np.float32), **common, **extra)
    records = _probe_records(n_frames, probe_displacement_m, probe_acceleration_m_s2)
    return _identify_msd(x, fs, est, params, records, motion_reference, reference_node,
                         common)


def _identify_fem(x, fs, node_depth, lateral_m, params, good, motion_reference, parameters):
    """The 2-D inversion of :func:`identify_array` (``method="fem"``)."""
    from vibroelasto.identification import inversion

    n_lines = x.shape[1]
    if motion_reference == "node":
        raise ConfigError(
            "method='fem' fits one 2-D field, but this motion is relative to a node of each "
            "line (reference-node compensation), a different translation per line: identify "
            "the tracked motion (displacement.h5) or an externally compensated one instead")
    if lateral_m is None:
        raise SchemaError("method='fem' needs the lines' lateral positions in metres "
                          "(lateral_m)")
    lateral = np.asarray(lateral_m, dtype=float)
    if n_lines < 3 or lateral.shape != (n_lines,) or not np.all(np.diff(lateral) > 0):
        raise InputError(f"method='fem' needs at least 3 lines at increasing lateral "
                         f"positions; this scan has {n_lines} (lateral_m {lateral.shape}): "
                         "use a per-line method (tf, msd-*) for a single line")
    if not np.all(np.diff(node_depth) > 0):
        raise SchemaError("method='fem' needs the windows' depths increasing (depth_m)")
    data = inversion.harmonic_field(x, fs, segment_s=params.segment_s, band_hz=params.band_hz,
                                    max_band_hz=params.max_band_hz,
                                    min_coherence=params.min_coherence,
                                    unreliable=None if good is None else ~good)
    pad = float(node_depth[-1] - node_depth[0]) if params.fem_pad_m is None \
        else params.fem_pad_m
    fit = inversion.invert(data, node_depth, lateral, element_m=params.fem_element_m,
                           regularization=params.fem_regularization,
                           max_iter=params.fem_max_iter, pad_m=pad,
                           bottom_lateral=params.fem_bottom == "fixed")
    el_depth = 0.5 * (node_depth[:-1] + node_depth[1:])
    g = np.exp(fit.model.element_values(fit.log_modulus, el_depth, lateral))
    n_ref = int(min(params.n_reference, el_depth.size))
    k_img = g / np.median(g[:n_ref])                              # (n_elements, n_lines)
    coh = 0.5 * (data.coherence[:-1] + data.coherence[1:])
    f = data.frequency_hz
    parameters = dict(parameters, fem_pad_used_m=pad,
                      fem_misfit=fit.misfit, fem_iterations=fit.n_iterations,
                      fem_converged=fit.converged, fem_message=fit.message,
                      fem_elements=fit.model.n_elements,
                      fem_frequencies_hz=[float(v) for v in f])
    return IdentificationResult(
        method="fem", relative_stiffness=k_img, coherence=coh, element_depth_m=el_depth,
        lateral_m=lateral, node_depth_m=node_depth,
        band_hz=np.tile([f.min(), f.max()], (n_lines, 1)),
        normalisation=NORMALISATION_FEM, parameters=parameters)


def _probe_records(n_frames, displacement, acceleration) -> dict:
    """The probe records given, checked as the RF readers check them (one finite value
    per frame, in plausible units)."""
    return {name: check_probe_record(name, rec, n_frames)
            for name, rec in zip(PROBE_RECORD_FIELDS, (displacement, acceleration))
            if rec is not None}


def _choose_probe(params, motion_reference, reference_node, records, x, fs):
    """(probe model, why, band info, bands, tones) for the MSD methods."""
    mode = params.probe
    bands = None if params.probe_band_hz is None else (tuple(params.probe_band_hz),)
    tones = ()
    band_info = {"probe_band_source": "given" if bands else "none"}
    has_record = bool(records)
    kind = ("the accelerometer record /probe_acceleration_m_s2"
            if "probe_acceleration_m_s2" in records else
            "the probe displacement record /probe_displacement_m")
    if mode == "auto":
        if motion_reference == "inertial":
            return ("stationary", "the motion is relative to a reference fixed in space "
                    "(external or rigid-boundary compensation)", band_info, None, ())
        if motion_reference == "node":
            why = ("the motion is relative to a tissue node (reference-node compensation), "
                   "whose acceleration is unknown")
            mode = "unknown"
        elif has_record:
            return "external", f"the file carries {kind}", band_info, None, ()
        else:
            why = "the file carries no probe record"
            mode = "unknown"
        if bands is None and x.shape[2] >= 4:
            dec = detect_probe_band(x, fs, max_hz=fs / 2)
            band_info = {"probe_band_source": "detected" if dec.claimed else "none",
                         "probe_band_detected_hz": [list(b) for b in dec.bands_hz],
                         "probe_band_reason": dec.reason,
                         "probe_band_evidence": dec.evidence}
            if dec.claimed:
                bands, tones = dec.bands_hz, dec.tones_hz
                why += "; its motion was found in the band(s) " + ", ".join(
                    f"{lo:g}-{hi:g} Hz" for lo, hi in dec.bands_hz)
            elif "peaks" in dec.evidence and not dec.evidence["peaks"] and \
                    motion_reference == "probe":
                # no common-mode motion beyond the noise anywhere: the probe is taken as
                # stationary (its motion coherent with the force, if any, is invisible
                # to the spectrum and is then read as tissue; see docs/identification.md)
                return ("stationary", why + "; the common-mode spectrum of the nodes shows no "
                        "probe motion above the noise", band_info, None, ())
            else:
                why += "; free at every frame (" + dec.reason + ")"
        return mode, why, band_info, bands, tones
    if motion_reference == "node" and mode in ("external", "stationary"):
        raise ConfigError(
            f"probe={mode!r} takes the reference of the motion as the probe, but this motion "
            f"is relative to node {reference_node} of each line (reference-node "
            "compensation), which accelerates with the tissue: the inertial terms would be "
            "wrong. Identify the tracked motion (displacement.h5) instead, or use "
            "probe='unknown' or 'rigid-boundary'")
    if motion_reference == "inertial" and mode == "external":
        raise ConfigError("probe='external' adds the probe's acceleration, but this motion is "
                          "already relative to a reference fixed in space (external or "
                          "rigid-boundary compensation): use probe='stationary', or identify "
                          "the tracked motion (displacement.h5)")
    if mode == "external" and not has_record:
        raise SchemaError("probe='external' needs a probe record, and the displacement file has "
                          "neither /probe_acceleration_m_s2 nor /probe_displacement_m: use "
                          "probe='unknown' or 'rigid-boundary'")
    why = {"external": f"probe='external': {kind}",
           "stationary": "probe='stationary': taken as not moving",
           "rigid-boundary": "probe='rigid-boundary': the deepest node is taken as fixed in "
                             "space",
           "unknown": "probe='unknown': estimated at every frame"}[mode]
    if mode == "unknown" and bands is not None:
        why += f", within {bands[0][0]:g}-{bands[0][1]:g} Hz"
    if mode != "unknown":
        band_info = {"probe_band_source": "none"}
    return mode, why, band_info, bands, tones


def _record_span(signal, fs):
    """``signal`` shifted by multiples of 2 ms up to +-16 ms, (n_obs, n_shifts)."""
    step = max(1, int(round(0.002 * fs)))
    reach = max(step, int(round(0.016 * fs)))
    return np.stack([_msd._shift(signal[:, None], L)[:, 0]
                     for L in range(-reach, reach + 1, step)], axis=1)


def _identify_msd(x, fs, est, params, records, motion_reference, reference_node, common):
    n_frames, n_lines, n_nodes = x.shape
    dt = 1.0 / fs
    cutoff = est.cutoff_hz
    kin = est(x, dt)
    tr = kin.trim
    sl = slice(tr, n_frames - tr)
    probe_mode, why, band_info, bands, tones = _choose_probe(params, motion_reference,
                                                             reference_node, records, x, fs)
    acs = acs_lines = None
    record_used = "none"
    exclude = None
    if probe_mode == "external":
        if "probe_acceleration_m_s2" in records:
            acs = est.smooth(records["probe_acceleration_m_s2"], dt)[sl]
            record_used = "acceleration"
        else:
            acs = est(records["probe_displacement_m"][:, None], dt).a[sl, 0]
            record_used = "displacement"
        if params.method == "msd-iv":
            # a tracker's error grows with the motion relative to the probe, whose probe
            # part is common to every node and so reaches the instruments; with the probe
            # known, that part is projected out of them
            exclude = _record_span(acs, fs)
    elif probe_mode == "stationary":
        acs = np.zeros(n_frames - 2 * tr)
    elif probe_mode == "rigid-boundary":
        acs_lines = -kin.a[sl, :, -1]                            # a_cs = -a_{boundary, r}
    n_used = n_frames - 2 * tr
    mass_model = params.mass_model
    lay = _msd.Layout(n_nodes, mass_model)
    known = probe_mode != "unknown"
    solver = "iv" if params.method == "msd-iv" else "ls"
    lag = int(round(params.iv_lag_s * fs))
    iv = {"n_far": params.iv_far_nodes, "lags": (0, lag, -lag) if lag else (0,),
          "exclude": exclude}
    common = dict(common, parameters=dict(
        common["parameters"], probe_used=probe_mode, probe_reason=why,
        probe_record_used=record_used,
        cutoff_hz_used=cutoff,
        element_m=float(np.median(np.diff(common["node_depth_m"]))),
        instruments=(f"x, v, a of the {params.iv_far_nodes} nearest nodes at least 2 away "
                     f"from each row, shifted by 0 and +-{lag} frames"
                     + ("; the probe record's span projected out of them where they keep "
                        "10 % of the regressors' variance" if exclude is not None
                        else "") if solver == "iv" else "none"), **band_info))
    if not known and n_nodes < 4:
        raise InputError(f"each line has {n_nodes} nodes; with the probe acceleration unknown "
                         "the MSD methods need at least 4 (2 interior equations per frame): "
                         "use more windows, a smaller node_stride, probe='external', or "
                         "method='tf'")
    if solver == "iv" and n_nodes < 4:
        raise InputError(f"each line has {n_nodes} nodes; msd-iv needs at least 4 (its "
                         "instruments are nodes 2 or more away from each equation): use more "
                         "windows, a smaller node_stride, or method='msd-ls'")
    basis = None
    if not known and bands is not None:
        basis = _msd.probe_basis(n_used, dt, bands, tones_hz=tones)
    n_c = 0 if known else (n_used if basis is None else basis.shape[1])
    n_eq = n_used * lay.nr
    n_unknown = lay.n_params + n_c
    if n_eq < n_unknown + 1:
        raise InputError(f"too few frames: {n_frames} frames ({n_used} after the derivative "
                         f"filter's {tr} edge frames each side) give {n_eq} equations for "
                         f"{n_unknown} unknowns ({lay.n_params} chain parameters + {n_c} probe "
                         "accelerations); record more frames")
    tol = params.tol if params.tol is not None else (1e-5 if params.method == "msd-vp"
                                                     else 4.5e-3)
    n_el = n_nodes - 1
    mass = np.full((n_lines, n_el), np.nan)
    mcols = slice(1, n_nodes - 1)
    damping = np.empty((n_lines, n_el))
    stiffness = np.empty((n_lines, n_el))
    probe_acc = np.full((n_lines, n_frames), np.nan)
    rse = {key: np.full((n_lines, n_el), np.nan) for key in ("mass", "damping", "stiffness")}
    hist = {key: np.full((n_lines, params.max_iter), np.nan)
            for key in ("delta_m", "delta_b", "delta_k", "cost")}
    converged = np.zeros(n_lines, dtype=bool)
    n_it = np.zeros(n_lines, dtype=int)
    # the residual's samples are correlated over about 1 / (2 x bandwidth): the standard
    # errors of the fits (which count every sample) scaled to the independent ones
    band = cutoff - (params.highpass_hz if params.derivative == "bandpass" else 0.0)
    se_scale = float(np.sqrt(max(1.0, fs / (2.0 * band))))
    for line in range(n_lines):
        X, V, A = kin.x[sl, line], kin.v[sl, line], kin.a[sl, line]
        a_known = None if not known else (acs if acs is not None else acs_lines[:, line])
        if params.method == "msd-vp":
            fit = _msd.solve_vp(X, V, A, tol=tol, max_iter=params.max_iter,
                                probe_acceleration=a_known, probe_basis=basis,
                                mass_model=mass_model)
        elif known:
            fit = _msd.solve_known(X, V, A, a_known, solver=solver, mass_model=mass_model,
                                   iv=iv)
        else:
            fit = _msd.solve_thesis(X, V, A, solver=solver, tol=tol, max_iter=params.max_iter,
                                    probe_basis=basis, mass_model=mass_model, iv=iv)
        mass[line, mcols] = fit.mass
        damping[line] = fit.damping
        stiffness[line] = fit.stiffness
        probe_acc[line, sl] = fit.probe_acceleration
        rse["mass"][line, mcols] = se_scale * fit.relative_se["mass"]
        rse["damping"][line] = se_scale * fit.relative_se["damping"]
        rse["stiffness"][line] = se_scale * fit.relative_se["stiffness"]
        for key in hist:
            h = fit.history[key][:params.max_iter]
            hist[key][line, :len(h)] = h
        converged[line] = fit.converged
        n_it[line] = fit.n_iterations
    return IdentificationResult(
        method=params.method, relative_stiffness=stiffness.T.copy(), mass=mass,
        damping=damping, stiffness=stiffness, probe_acceleration=probe_acc, history=hist,
        converged=converged, n_iterations=n_it, relative_se=rse, **common)


def _param_attrs(params) -> dict:
    out = {}
    for k, v in params.__dict__.items():
        out[k] = "none" if v is None else (list(v) if isinstance(v, tuple) else v)
    return out


def identify(disp, params: IdentificationParams = IdentificationParams()) -> IdentificationResult:
    """The :class:`~vibroelasto.tracking.Displacements` twin of :func:`identify_array`."""
    return identify_array(disp.displacement_m, frame_rate_hz=disp.frame_rate_hz,
                          depth_m=disp.depth_m, lateral_m=disp.lateral_m, params=params,
                          probe_displacement_m=disp.probe_displacement_m,
                          probe_acceleration_m_s2=disp.probe_acceleration_m_s2,
                          outlier=disp.outlier, motion_reference=disp.motion_reference,
                          reference_node=disp.reference_node)
