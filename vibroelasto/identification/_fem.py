"""Method ``fem``: the 2-D model-based inversion of the whole image (docs/theory.md,
"2-D inversion"; docs/identification.md, "2-D inversion"): its options
(:class:`InversionParams`) and its driver. The model, the harmonic fields and the fit are in
:mod:`vibroelasto.identification.inversion`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vibroelasto._util.limits import check_ceiling
from vibroelasto._util.validate import check_integer, check_option, check_range
from vibroelasto.errors import InputError, SchemaError
from vibroelasto.identification._tf import check_band_rules
from vibroelasto.identification.result import IdentificationResult

BOTTOMS = ("fixed", "slip")
NORMALISATION = ("relative modulus G/G_ref of the 2-D inversion (method fem), G_ref the "
                 "median modulus over the n_reference shallowest element rows of every line")


@dataclass(frozen=True)
class InversionParams:
    """Options of method ``fem``, the 2-D inversion (section ``[identify.fem]``).

    It reads every tracking window (a node stride of 1).

    Parameters
    ----------
    element_m : float
        Leg of the mesh's right triangles, in metres (one modulus per triangle).
    regularization : float
        Weight of the penalty on the differences of log modulus between neighbouring
        elements, relative to the misfit a homogeneous tissue leaves (larger: smoother).
    pad_m : float or None
        Tissue modelled beyond each side of the image, in metres (the elements there are
        fitted with the rest; their top is free skin). None: the image's depth.
    bottom : "fixed" or "slip"
        The image's deepest row, across the whole model: its axial motion from the data,
        and its lateral motion held ("fixed", default: deep tissue that does not move
        sideways, or a rigid base) or free ("slip").
    max_iter : int
        Most L-BFGS iterations.
    band_hz : (lo, hi) or None
        The frequencies whose harmonic fields are fitted, in Hz; None picks the Welch bins
        up to ``max_band_hz`` whose median coherence is at least ``min_coherence``.
    max_band_hz : float
        Band rule: the highest frequency it may pick, in Hz.
    min_coherence : float
        Band rule: the least median coherence of a frequency it picks, in [0, 1].
    segment_s : float
        Welch segment length of the harmonic fields, in seconds (at most half the record).
    n_reference : int
        The shallowest element rows of every line whose median modulus is the unit of
        ``relative_stiffness``.
    max_reference_outlier : float
        A window flagged by the tracker in more than this fraction of the frames (after
        frame 0) is left out of the fit, in [0, 1].

    Examples
    --------
    >>> from vibroelasto.identification import IdentificationParams
    >>> IdentificationParams(method="fem", element_m=2e-3).fem.element_m
    0.002
    >>> IdentificationParams(method="fem", element_m=1.0)
    Traceback (most recent call last):
    ...
    vibroelasto.errors.ConfigError: element_m=1.0 must be in [0.0001, 0.02] m; a few tracking windows: 0.5-2 mm
    """
    element_m: float = 1e-3
    regularization: float = 1e-3
    pad_m: float | None = None
    bottom: str = "fixed"
    max_iter: int = 300
    band_hz: tuple | None = None
    max_band_hz: float = 10.0
    min_coherence: float = 0.9
    segment_s: float = 2.0
    n_reference: int = 3
    max_reference_outlier: float = 0.05

    def __post_init__(self):
        check_option("bottom", self.bottom, BOTTOMS)
        check_integer("max_iter", self.max_iter, minimum=1)
        check_ceiling("max_iter", self.max_iter, "identify_iterations")
        check_range("element_m", self.element_m, 1e-4, 0.02, unit="m",
                    fix="a few tracking windows: 0.5-2 mm")
        check_range("regularization", self.regularization, 0.0, 1e3)
        if self.pad_m is not None:
            check_range("pad_m", self.pad_m, 0.0, 0.25, unit="m")
        check_band_rules(self)


def check_motion(m) -> None:
    """What the inversion needs of the motion ``m`` beyond the transfer functions' frames:
    at least 3 lines at known, increasing positions (motion relative to a node of each
    line is refused before this: :func:`~vibroelasto.identification.api.motion_rule_error`)."""
    if m.given_lateral_m is None:
        raise SchemaError("method='fem' needs the lines' lateral positions in metres "
                          "(lateral_m)")
    n_lines = m.x.shape[1]
    lateral = m.given_lateral_m
    if n_lines < 3 or lateral.shape != (n_lines,) or not np.all(np.diff(lateral) > 0):
        raise InputError(f"method='fem' needs at least 3 lines at increasing lateral "
                         f"positions; this scan has {n_lines} (lateral_m {lateral.shape}): "
                         "use a per-line method (tf, msd-*) for a single line")
    if not np.all(np.diff(m.node_depth_m) > 0):
        raise SchemaError("method='fem' needs the windows' depths increasing (depth_m)")


def identify(m, params) -> IdentificationResult:
    """Method ``fem`` on the prepared motion ``m`` (:class:`~vibroelasto.identification.
    api.Motion`)."""
    from vibroelasto.identification import inversion

    p = params.fem
    check_motion(m)
    node_depth, lateral = m.node_depth_m, m.given_lateral_m
    data = inversion.harmonic_field(m.x, m.frame_rate_hz, segment_s=p.segment_s,
                                    band_hz=p.band_hz, max_band_hz=p.max_band_hz,
                                    min_coherence=p.min_coherence,
                                    unreliable=None if m.good is None else ~m.good)
    pad = float(node_depth[-1] - node_depth[0]) if p.pad_m is None else p.pad_m
    fit = inversion.invert(data, node_depth, lateral, element_m=p.element_m,
                           regularization=p.regularization, max_iter=p.max_iter, pad_m=pad,
                           bottom_lateral=p.bottom == "fixed")
    el_depth = m.element_depth_m
    g = np.exp(fit.model.element_values(fit.log_modulus, el_depth, lateral))
    n_ref = int(min(p.n_reference, el_depth.size))
    k_img = g / np.median(g[:n_ref])                              # (n_elements, n_lines)
    coh = 0.5 * (data.coherence[:-1] + data.coherence[1:])
    f = data.frequency_hz
    n_lines = m.x.shape[1]
    notes = () if fit.converged else (
        f"the inversion stopped after {fit.n_iterations} of at most {p.max_iter} iterations "
        "before it converged: raise identify.fem.max_iter, or the regularization",)
    return IdentificationResult(
        method="fem", params=params, relative_stiffness=k_img, coherence=coh,
        element_depth_m=el_depth, lateral_m=lateral, node_depth_m=node_depth,
        band_hz=np.tile([f.min(), f.max()], (n_lines, 1)), normalisation=NORMALISATION,
        converged=fit.converged, n_iterations=fit.n_iterations, message=fit.message,
        notes=notes, node_stride=m.node_stride, motion_reference=m.motion_reference,
        frequency_hz=f, misfit=fit.misfit, model_elements=fit.model.n_elements, pad_m=pad)
