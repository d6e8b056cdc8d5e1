"""The identification stage's entry points: :func:`identify` (a
:class:`~vibroelasto.tracking.Displacements`) and :func:`identify_array` (arrays), each a
short dispatch to the method's private module (``_tf``, ``_msd``, ``_fem``).

Nodes and elements: every ``node_stride``-th tracking window (from the first) is a node
of the chain; element e joins nodes e and e + 1 and sits at the mid-depth between them.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from vibroelasto._util.validate import check_all_finite, check_option, check_positive
from vibroelasto.errors import ConfigError, InputError, SchemaError
from vibroelasto.identification import _fem, _msd, _tf
from vibroelasto.identification.params import AUTO_MIN_LINES, IdentificationParams, section_of
from vibroelasto.identification.result import IdentificationResult
from vibroelasto.io.container import PROBE_RECORD_FIELDS, check_probe_record
from vibroelasto.tracking.result import MOTION_REFERENCES


@dataclass(frozen=True)
class Motion:
    """The motion a method identifies, prepared once: nodes taken, checked, flags reduced.

    ``x`` ``(n_frames, n_lines, n_nodes)`` float64 metres; ``good`` ``(n_lines, n_nodes)``
    and ``reliable`` ``(n_lines, n_elements)`` bool from the tracker's flags (None
    without flags); ``records`` the probe records given, checked, by their name in the
    RF file (``probe_displacement_m``, ``probe_acceleration_m_s2``, ``probe_force_n``:
    :data:`~vibroelasto.io.container.PROBE_RECORD_FIELDS`); ``lateral_m`` the
    lines' positions (0, 1, ... when not given, ``given_lateral_m`` None).
    """
    x: np.ndarray
    frame_rate_hz: float
    node_depth_m: np.ndarray
    lateral_m: np.ndarray
    given_lateral_m: np.ndarray | None
    good: np.ndarray | None
    reliable: np.ndarray | None
    records: dict
    motion_reference: str
    node_stride: int

    @property
    def element_depth_m(self) -> np.ndarray:
        return 0.5 * (self.node_depth_m[:-1] + self.node_depth_m[1:])


def as_params(params: IdentificationParams | None, method: str | None, options: dict
              ) -> IdentificationParams:
    """``params`` (default: the defaults) with ``method`` and keyword ``options`` applied."""
    if params is None:
        return IdentificationParams(method=method or "auto", **options)
    if not isinstance(params, IdentificationParams):
        raise ConfigError(f"params must be an IdentificationParams, not "
                          f"{type(params).__name__}")
    if method is None and not options:
        return params
    return IdentificationParams(method=method or params.method, tf=params.tf,
                                msd=params.msd, fem=params.fem, **options)


def needs_tracked_motion(params: IdentificationParams) -> bool:
    """The method identifies the motion relative to the probe, as tracked
    (``displacement.h5``), not motion compensated to a node of each line: the MSD methods
    (their inertial terms need the probe's part of the motion, and its records) and the 2-D
    inversion (one field common to every line). ``tf`` reads any."""
    return params.method != "tf"


def motion_rule_error(method: str, node: int) -> ConfigError:
    """The refusal of motion relative to tissue node ``node`` of each line for ``method``
    (the same words from the library and from ``vibroelasto identify``)."""
    why = ("fits one 2-D field common to every line" if method == "fem" else
           "needs the motion relative to the probe, with its records (its inertial terms "
           "see the probe's acceleration)")
    return ConfigError(
        f"method={method!r} {why}, but this motion is relative to node {node} of each line "
        "(reference-node compensation), which moves with the tissue: identify the tracked "
        "motion (displacement.h5, or the Displacements that track returned), as "
        "`vibroelasto run` does")


def _stride(params: IdentificationParams, depth_m: np.ndarray, n_windows: int) -> int:
    """The node stride of ``params``'s method on windows at ``depth_m``."""
    name = section_of(params.method)
    step = float(np.median(np.diff(depth_m))) if depth_m.size > 1 else 1.0
    if name == "fem" or not step > 0:
        return 1
    if name == "tf":
        return int(params.tf.node_stride)
    stride = params.msd.node_stride_for(step)
    if params.msd.node_stride is None and len(range(0, n_windows, stride)) < 5 <= n_windows:
        # a short column: the longest elements that still leave 3 interior nodes
        stride = max(1, (n_windows - 1) // 4)
    return stride


def _check_motion(x, frame_rate_hz) -> float:
    """The checks every method makes of the motion (after the nodes are taken)."""
    if x.ndim != 3:
        raise SchemaError(f"displacement_m has shape {x.shape}, expected (n_frames, n_lines, "
                          "n_windows)")
    check_all_finite("displacement_m", x)
    fs = check_positive("frame_rate_hz", frame_rate_hz)
    n_nodes = x.shape[2]
    if x.size and not np.any(x[1:] != x[:1]):
        raise InputError("the tracked motion does not change from frame to frame (a still or "
                         "constant scan): there is nothing to identify; scan while the "
                         "exciter vibrates the tissue")
    if n_nodes < 3:
        raise InputError(f"each line has {n_nodes} node(s), i.e. {max(n_nodes - 1, 0)} "
                         "element(s); relative stiffness needs at least 2 elements (3 tracking "
                         "windows after node_stride): track with more, smaller windows or a "
                         "smaller node_stride")
    return fs


def identify_array(displacement_m, *, frame_rate_hz: float, depth_m, lateral_m=None,
                   params: IdentificationParams | None = None, method: str | None = None,
                   probe_displacement_m=None, probe_acceleration_m_s2=None,
                   probe_force_n=None, outlier=None,
                   motion_reference: str = "probe", motion_reference_node: int = 0,
                   progress=None, **options) -> IdentificationResult:
    """Identify every line of ``displacement_m`` ``(n_frames, n_lines, n_windows)``.

    Parameters
    ----------
    displacement_m : (n_frames, n_lines, n_windows) array
        Tissue motion, in metres, + away from the probe, relative to
        ``motion_reference``.
    frame_rate_hz : float
        Frames per second, in Hz.
    depth_m : (n_windows,) array
        Depth of each window, in metres.
    lateral_m : (n_lines,) array, optional
        Lateral position of each line, in metres (needed by ``fem``).
    params : IdentificationParams, optional
        Default: the defaults, with ``method`` and ``options`` applied.
    method : str, optional
        The method (``tf``, ``msd-ls``, ``msd-iv``, ``msd-vp``, ``fem``).
    probe_displacement_m, probe_acceleration_m_s2 : (n_frames,) arrays, optional
        External probe records (the MSD methods' ``probe="external"``; the acceleration
        is used when both are given), + into the tissue.
    probe_force_n : (n_frames,) array, optional
        The force sensor's record, the total force of the probe face on the tissue, N, +
        pushing into the tissue; checked and handed to the method in ``Motion.records``
        (no method uses it yet; it is not a record of the probe's motion).
    outlier : (n_frames, n_lines, n_windows) bool array, optional
        The tracker's flags (``Displacements.outlier``): they choose the ``tf`` reference
        region and leave windows out of the ``fem`` fit; None: every window is reliable.
    motion_reference : "probe", "node" or "inertial"
        What the motion is relative to: the probe (tracked motion), node
        ``motion_reference_node`` of each line (reference-node compensation), or a
        reference fixed in space (external or rigid-boundary compensation). The MSD
        methods and ``fem`` refuse "node" (:func:`motion_rule_error`).
    motion_reference_node : int
        The window the motion is relative to (``motion_reference="node"``).
    progress : callable, optional
        ``progress(step, n_steps)``, called as a long method (``fem``) goes on.
    **options
        Options of the method by name (:class:`IdentificationParams`).

    Returns
    -------
    IdentificationResult

    Examples
    --------
    The exact motion of a three-layer chain (1 / 3 / 1, the 3x layer from 13 to 27 mm) with
    its probe record, every fourth window a node:

    >>> import numpy as np
    >>> from vibroelasto.identification import identify_array
    >>> from vibroelasto.testing import chain_displacements
    >>> d = chain_displacements()
    >>> r = identify_array(d.displacement_m, frame_rate_hz=d.frame_rate_hz, depth_m=d.depth_m,
    ...                    method="msd-iv", node_stride=4,
    ...                    probe_displacement_m=d.probe_displacement_m)
    >>> r.probe_model, np.round(np.median(r.stiffness, axis=1), 1)
    ('external', array([1., 1., 1., 2., 3., 3., 2., 1., 1.]))
    """
    params = as_params(params, method, options)
    x_shape = np.shape(displacement_m)
    auto = params.method == "auto"
    if auto:
        params = params.for_scan(x_shape[1] if len(x_shape) == 3 else 1)
    check_option("motion_reference", motion_reference, MOTION_REFERENCES)
    if motion_reference == "node" and needs_tracked_motion(params):
        raise motion_rule_error(params.method, motion_reference_node)
    x_all = np.asarray(displacement_m, dtype=float)
    depth_all = np.asarray(depth_m, dtype=float)
    if x_all.ndim == 3 and depth_all.shape != (x_all.shape[2],):
        raise SchemaError(f"depth_m has shape {depth_all.shape}, expected ({x_all.shape[2]},), "
                          "one depth per window")
    stride = _stride(params, depth_all, x_all.shape[2]) if x_all.ndim == 3 else 1
    x = x_all[:, :, ::stride] if x_all.ndim == 3 else x_all
    node_depth = depth_all[::stride]
    fs = _check_motion(x, frame_rate_hz)
    sec = params.section
    est = _msd.check_input(x, fs, sec) if params.msd_method else _tf.check_input(x, fs, sec)
    n_frames, n_lines, _ = x.shape
    given = None if lateral_m is None else np.asarray(lateral_m, dtype=float)
    good = reliable = None
    if outlier is not None:
        flags = np.asarray(outlier, dtype=bool)
        if flags.shape != x_all.shape:
            raise SchemaError(f"outlier has shape {flags.shape}, expected the shape "
                              f"{x_all.shape} of displacement_m")
        if not params.msd_method:
            frac = flags[1:, :, ::stride].mean(axis=0) if flags.shape[0] > 1 else \
                np.zeros(x.shape[1:])                              # (n_lines, n_nodes)
            good = frac <= sec.max_reference_outlier
            reliable = good[:, :-1] & good[:, 1:]                  # both nodes of e
    records = {name: check_probe_record(name, rec, n_frames)
               for name, rec in zip(PROBE_RECORD_FIELDS,
                                    (probe_displacement_m, probe_acceleration_m_s2,
                                     probe_force_n))
               if rec is not None}
    m = Motion(x=x, frame_rate_hz=fs, node_depth_m=node_depth,
               lateral_m=np.arange(n_lines, dtype=float) if given is None else given,
               given_lateral_m=given, good=good, reliable=reliable, records=records,
               motion_reference=motion_reference, node_stride=stride)
    if params.method == "fem":
        res = _fem.identify(m, params, progress=progress)
    elif params.method == "tf":
        res = _tf.identify(m, params)
    else:
        res = _msd.identify(m, params, est)
    if auto:
        res = dataclasses.replace(res, notes=(auto_note(params.method, n_lines),) + res.notes)
    return res


def auto_note(method: str, n_lines: int) -> str:
    """What ``method="auto"`` picked for a scan of ``n_lines`` lines, and why."""
    if method == "fem":
        return (f"method 'auto' chose fem, the 2-D inversion: {n_lines} lines (at least "
                f"{AUTO_MIN_LINES}) image a continuum; identify.method=\"tf\" reads each "
                "line as a 1-D chain instead")
    return (f"method 'auto' chose tf: {n_lines} line(s), fewer than the {AUTO_MIN_LINES} a "
            "2-D inversion needs; each line is read as a 1-D chain")


def identify(disp, params: IdentificationParams | None = None, *, method: str | None = None,
             progress=None, **options) -> IdentificationResult:
    """Identify the tissue from tracked (or compensated) motion.

    Parameters
    ----------
    disp : Displacements
        What :func:`vibroelasto.track` returns, or its compensated twin
        (:func:`vibroelasto.compensate`).
    params : IdentificationParams, optional
        Default: the defaults (method ``tf``), with ``method`` and ``options`` applied.
    method : str, optional
        ``tf``, ``msd-ls``, ``msd-iv``, ``msd-vp`` or ``fem``.
    progress : callable, optional
        ``progress(step, n_steps)``, called as a long method (``fem``) goes on.
    **options
        Options of the method by name (``probe="external"``, ``band_hz=(4, 10)``); an
        option of another method is refused, naming it.

    Returns
    -------
    IdentificationResult
        Per-element images ``(n_elements, n_lines)``, the method's diagnostics
        (``converged``, ``message``, ``notes``, ``probe``) and ``.plot()``.

    Notes
    -----
    The MSD methods and ``fem`` identify the motion relative to the probe. Given motion
    compensated to a node of each line that still carries the motion it was compensated
    from (``compensate`` keeps it as ``tracked``), they identify that, as ``vibroelasto
    run`` does, and say so in ``notes``; without it they refuse (:func:`motion_rule_error`).

    Examples
    --------
    >>> import numpy as np
    >>> import vibroelasto as ve
    >>> from vibroelasto.testing import chain_displacements
    >>> d = chain_displacements()          # a simulated 3-layer chain's tracked motion
    >>> r = ve.identify(ve.compensate(d))
    >>> r
    <IdentificationResult tf | 9 elements x 4 lines | 2.0-34.0 mm | converged>
    >>> r.relative_stiffness.shape          # (n_elements, n_lines)
    (9, 4)
    >>> np.round(np.median(r.relative_stiffness, axis=1), 1)   # the 3x layer: 13-27 mm
    array([1. , 1. , 1. , 1.9, 2.8, 2.8, 1.8, 0.9, 0.9])
    """
    params = as_params(params, method, options)
    notes = ()
    if params.method == "auto":
        n_lines = disp.displacement_m.shape[1]
        params = params.for_scan(n_lines)
        notes = (auto_note(params.method, n_lines),)
    if disp.motion_reference == "node" and needs_tracked_motion(params):
        tracked = getattr(disp, "tracked", None)
        if tracked is None:
            raise motion_rule_error(params.method, disp.motion_reference_node)
        disp = tracked
        notes += (f"identified the tracked motion relative to the probe (the motion this "
                 f"compensated one came from), as `vibroelasto run` does: {params.method} "
                 "needs the probe's part of the motion",)
    res = identify_array(disp.displacement_m, frame_rate_hz=disp.frame_rate_hz,
                         depth_m=disp.depth_m, lateral_m=disp.lateral_m, params=params,
                         probe_displacement_m=disp.probe_displacement_m,
                         probe_acceleration_m_s2=disp.probe_acceleration_m_s2,
                         probe_force_n=disp.probe_force_n,
                         outlier=disp.outlier, motion_reference=disp.motion_reference,
                         motion_reference_node=disp.motion_reference_node,
                         progress=progress)
    if notes:
        res = dataclasses.replace(res, notes=notes + res.notes)
    return res
