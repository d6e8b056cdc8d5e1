"""Method ``fem``: the 2-D model-based inversion of the whole image (docs/theory.md,
"2-D inversion"; docs/identification.md, "2-D inversion"): its options
(:class:`InversionParams`) and its drivers, one per model: ``model="image"`` (default),
the dynamic viscoelastic continuum of the image alone, its edges from the measured motion,
in Pa where inertia fixes the scale (:mod:`vibroelasto.identification.continuum`), and
``model="margins"``, the quasi-static continuum with modelled margins
(:mod:`vibroelasto.identification.inversion`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from vibroelasto._util.limits import check_ceiling
from vibroelasto._util.validate import check_integer, check_option, check_range
from vibroelasto.errors import ConfigError, InputError, SchemaError
from vibroelasto.identification._tf import check_band_rules
from vibroelasto.identification.result import IdentificationResult

BOTTOMS = ("fixed", "slip")
MODELS = ("auto", "image", "margins")
#: ``model="auto"``: ``image`` where the image is at least this wide for its depth, else
#: ``margins``. Measured: a 3x inclusion 12 mm across at 20 mm depth, on the project's FEM
#: scan 9.6 mm wide and 40 mm deep (0.24), read -66 % by ``image`` (what crosses the edges
#: is in the prescribed motion, not in the fit) and 3.04 by ``margins``; 38 mm wide and 40 mm
#: deep (0.95), 3.08 by ``image`` on RF from an independent generator.
IMAGE_MIN_ASPECT = 0.5
#: ``model="auto"``: ``image`` needs at least this many coherent frequencies, else
#: ``margins``. Measured: the project's FEM three-layer scan (`simulate --tissue fem
#: --phantom three-layer --absorber pi --duration 2 --frame-rate 200 --lines 128`: its sweep
#: coherent at 5 Hz alone) read 3x layer -37 % by ``image`` and -16 % by ``margins``; on four
#: tones of ten, ``image`` read every layer within 6 % (benchmarks/continuum_rf.py).
IMAGE_MIN_FREQUENCIES = 2
LATERAL_EDGES = ("incompressible", "fitted")
NORMALISATION = ("relative modulus G/G_ref of the 2-D inversion (method fem), G_ref the "
                 "median modulus over the n_reference shallowest element rows of every line")
NORMALISATION_IMAGE = ("relative modulus G/G_ref of the 2-D inversion (method fem, model "
                       "image), G_ref the median modulus over the image")
#: The defaults of the options each model reads differently (None in InversionParams).
MODEL_DEFAULTS = {
    "margins": dict(element_m=1e-3, regularization=1e-3, max_iter=300, max_band_hz=10.0,
                    segment_s=2.0),
    "image": dict(element_m=2e-3, regularization=None, max_iter=220, max_band_hz=30.0,
                  segment_s=1.0),
}
MODEL_DEFAULTS["auto"] = MODEL_DEFAULTS["image"]      # checked as image; resolved per scan


@dataclass(frozen=True)
class InversionParams:
    """Options of method ``fem``, the 2-D inversion (section ``[identify.fem]``).

    It reads every tracking window (a node stride of 1). Options left None take the
    model's default (``MODEL_DEFAULTS``).

    Parameters
    ----------
    model : "auto", "image" or "margins"
        ``auto`` (default): ``image`` where the image is at least ``IMAGE_MIN_ASPECT`` (0.5)
        times as wide as it is deep and the motion carries at least
        ``IMAGE_MIN_FREQUENCIES`` (2) coherent frequencies, else ``margins`` (said in the
        result's notes).
        ``image``: dynamic (inertia, Kelvin-Voigt viscosity) on the image alone,
        its edges from the measured motion; Young's modulus in Pa and shear viscosity in
        Pa s where inertia fixes the scale. ``margins``: quasi-static, the image plus
        modelled tissue beyond its sides and a held bottom; relative moduli (it reads an
        image narrower than the structures in it better: docs/identification.md, "2-D
        inversion").
    element_m : float or None
        Size of the cells with one modulus each, in metres (margins: legs of right
        triangles, 1 mm; image: squares, 2 mm).
    regularization : float or None
        Weight of the penalty on the differences of log modulus between neighbouring
        cells (larger: smoother); margins: relative to the misfit a homogeneous tissue
        leaves (1e-3); image: relative to the data term at the noise level, None choosing
        it per scan at the L-curve's corner.
    pad_m : float or None
        margins: tissue modelled beyond each side of the image, in metres (the elements
        there are fitted with the rest; their top is free skin). None: the image's depth.
    bottom : "fixed" or "slip"
        margins: the image's deepest row, across the whole model: its axial motion from the
        data, and its lateral motion held ("fixed") or free ("slip").
    knot_m : float
        image: spacing of the knots of the lateral motion on the image's edges, metres.
    lateral_edges : "incompressible" or "fitted"
        image: the lateral motion on the edges, from the axial motion by
        incompressibility with fitted corrections (default), or fitted freely.
    density_kg_m3 : float
        image: density of the tissue, kg/m^3 (the inertia's scale).
    poisson_ratio : float
        image: Poisson's ratio of the model (tissue: nearly 0.5; the simulator's: 0.495).
    max_frequencies : int
        image: the most frequencies fitted (the strongest coherent bins).
    max_iter : int or None
        Most L-BFGS iterations (image: of the last fit of the regularisation's choice).
    band_hz : (lo, hi) or None
        The frequencies whose harmonic fields are fitted, in Hz; None picks the Welch bins
        up to ``max_band_hz`` whose median coherence is at least ``min_coherence``.
    max_band_hz : float or None
        Band rule: the highest frequency it may pick, in Hz (margins 10, image 30).
    min_coherence : float
        Band rule: the least median coherence of a frequency it picks, in [0, 1].
    segment_s : float or None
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
    >>> IdentificationParams(method="fem", model="image").fem.setting("element_m")
    0.002
    >>> IdentificationParams(method="fem", element_m=1.0)
    Traceback (most recent call last):
    ...
    vibroelasto.errors.ConfigError: element_m=1.0 must be in [0.0001, 0.02] m; a few tracking windows: 0.5-2 mm
    """
    model: str = "auto"
    element_m: float | None = None
    regularization: float | None = None
    pad_m: float | None = None
    bottom: str = "fixed"
    knot_m: float = 4e-3
    lateral_edges: str = "incompressible"
    density_kg_m3: float = 1000.0
    poisson_ratio: float = 0.4999
    max_frequencies: int = 4
    max_iter: int | None = None
    band_hz: tuple | None = None
    max_band_hz: float | None = None
    min_coherence: float = 0.9
    segment_s: float | None = None
    n_reference: int = 3
    max_reference_outlier: float = 0.05

    def setting(self, name: str):
        """The option ``name`` in effect: as given, or the model's default where None."""
        value = getattr(self, name)
        return MODEL_DEFAULTS[self.model].get(name) if value is None else value

    def __post_init__(self):
        check_option("model", self.model, MODELS)
        check_option("bottom", self.bottom, BOTTOMS)
        check_option("lateral_edges", self.lateral_edges, LATERAL_EDGES)
        check_integer("max_iter", self.setting("max_iter"), minimum=1)
        check_ceiling("max_iter", self.setting("max_iter"), "identify_iterations")
        check_integer("max_frequencies", self.max_frequencies, minimum=1)
        check_range("max_frequencies", self.max_frequencies, 1, 16)
        check_range("element_m", self.setting("element_m"), 1e-4, 0.02, unit="m",
                    fix="a few tracking windows: 0.5-2 mm")
        if self.regularization is not None:
            check_range("regularization", self.regularization, 0.0, 1e3)
        if self.pad_m is not None:
            check_range("pad_m", self.pad_m, 0.0, 0.25, unit="m")
        check_range("knot_m", self.knot_m, 1e-3, 0.05, unit="m")
        check_range("density_kg_m3", self.density_kg_m3, 500.0, 2000.0, unit="kg/m^3",
                    fix="tissue is about 1000 kg/m^3")
        check_range("poisson_ratio", self.poisson_ratio, 0.45, 0.49999)
        check_band_rules(_Resolved(self))


class _Resolved:
    """``p`` with its model's defaults in place of None (for the shared band checks)."""

    def __init__(self, p):
        self._p = p

    def __getattr__(self, name):
        return self._p.setting(name)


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
        if n_lines < 3:       # the setting is wrong for this scan, not the file
            raise ConfigError(f"identify.method='fem' needs at least 3 lines (a 2-D image); "
                              f"this scan has {n_lines}: set identify.method to 'auto' or a "
                              "per-line method (tf, msd-*)")
        raise InputError(f"method='fem' needs the lines at increasing lateral positions; "
                         f"lateral_m has shape {lateral.shape} for {n_lines} lines, or "
                         "does not increase")
    if not np.all(np.diff(m.node_depth_m) > 0):
        raise SchemaError("method='fem' needs the windows' depths increasing (depth_m)")


def identify(m, params, progress=None) -> IdentificationResult:
    """Method ``fem`` on the prepared motion ``m`` (:class:`~vibroelasto.identification.
    api.Motion`), by the model ``params.fem.model``; ``progress(step, n_steps)`` as the
    dynamic model's fits go on."""
    note = ()
    data = None
    if params.fem.model == "auto":
        check_motion(m)
        width = float(np.ptp(m.given_lateral_m))
        depth = float(np.ptp(m.node_depth_m))
        model = "image" if width >= IMAGE_MIN_ASPECT * depth else "margins"
        why = (f"the image is {width * 1e3:.3g} mm wide and {depth * 1e3:.3g} mm deep "
               f"({'at least' if model == 'image' else 'under'} {IMAGE_MIN_ASPECT:g} times "
               "as wide as deep)")
        if model == "image":
            data = _image_data(m, params.fem)
            if data.frequency_hz.size < IMAGE_MIN_FREQUENCIES:
                model = "margins"
                why = (f"the motion carries one coherent frequency "
                       f"({data.frequency_hz[0]:.3g} Hz), and the dynamic model needs "
                       f"{IMAGE_MIN_FREQUENCIES} or more")
                data = None
        params = dataclasses.replace(params, fem=dataclasses.replace(params.fem, model=model))
        note = (f"fem model 'auto' chose {model}: {why}; identify.fem.model sets it",)
    res = (_identify_image(m, params, progress, data) if params.fem.model == "image"
           else _identify_margins(m, params))
    if note:
        res = dataclasses.replace(res, notes=note + res.notes)
    return res


def _identify_margins(m, params) -> IdentificationResult:
    """``model="margins"`` on the prepared motion ``m``."""
    from vibroelasto.identification import inversion

    p = params.fem
    check_motion(m)
    node_depth, lateral = m.node_depth_m, m.given_lateral_m
    data = inversion.harmonic_field(m.x, m.frame_rate_hz, segment_s=p.setting("segment_s"),
                                    band_hz=p.band_hz,
                                    max_band_hz=p.setting("max_band_hz"),
                                    min_coherence=p.min_coherence,
                                    unreliable=None if m.good is None else ~m.good)
    pad = float(node_depth[-1] - node_depth[0]) if p.pad_m is None else p.pad_m
    fit = inversion.invert(data, node_depth, lateral, element_m=p.setting("element_m"),
                           regularization=p.setting("regularization"),
                           max_iter=p.setting("max_iter"), pad_m=pad,
                           bottom_lateral=p.bottom == "fixed")
    el_depth = m.element_depth_m
    g = np.exp(fit.model.element_values(fit.log_modulus, el_depth, lateral))
    n_ref = int(min(p.n_reference, el_depth.size))
    k_img = g / np.median(g[:n_ref])                              # (n_elements, n_lines)
    coh = 0.5 * (data.coherence[:-1] + data.coherence[1:])
    f = data.frequency_hz
    n_lines = m.x.shape[1]
    notes = () if fit.converged else (
        f"the inversion stopped after {fit.n_iterations} of at most {p.setting('max_iter')} "
        "iterations "
        "before it converged: raise identify.fem.max_iter, or the regularization",)
    return IdentificationResult(
        method="fem", params=params, relative_stiffness=k_img, coherence=coh,
        element_depth_m=el_depth, lateral_m=lateral, node_depth_m=node_depth,
        band_hz=np.tile([f.min(), f.max()], (n_lines, 1)), normalisation=NORMALISATION,
        converged=fit.converged, n_iterations=fit.n_iterations, message=fit.message,
        notes=notes, node_stride=m.node_stride, motion_reference=m.motion_reference,
        frequency_hz=f, misfit=fit.misfit, model_elements=fit.model.n_elements, pad_m=pad)


def _image_data(m, p):
    """The harmonic fields ``model="image"`` fits (its options ``p``) from the motion ``m``."""
    from vibroelasto.identification import continuum as inversion

    return inversion.harmonic_field(m.x, m.frame_rate_hz, segment_s=p.setting("segment_s"),
                                    band_hz=p.band_hz, max_band_hz=p.setting("max_band_hz"),
                                    min_coherence=p.min_coherence,
                                    max_frequencies=p.max_frequencies,
                                    unreliable=None if m.good is None else ~m.good,
                                    probe_displacement_m=_probe_displacement(m))


def _identify_image(m, params, progress=None, data=None) -> IdentificationResult:
    """``model="image"`` on the prepared motion ``m`` (``data``: its harmonic fields, when
    already read); ``progress(step, n_steps)`` after each fit of the regularisation's
    choice."""
    from vibroelasto.identification import continuum as inversion

    p = params.fem
    check_motion(m)
    node_depth, lateral = m.node_depth_m, m.given_lateral_m
    data = _image_data(m, p) if data is None else data
    fit = inversion.invert(data, node_depth, lateral, element_m=p.setting("element_m"),
                           knot_m=p.knot_m, density_kg_m3=p.density_kg_m3,
                           regularization=p.setting("regularization"),
                           max_iter=p.setting("max_iter"),
                           lateral_edges=p.lateral_edges, poisson_ratio=p.poisson_ratio,
                           progress=progress)
    el_depth = m.element_depth_m
    g = np.exp(fit.model.cell_values(fit.log_modulus, el_depth, lateral))
    eta = np.exp(fit.model.cell_values(fit.log_viscosity, el_depth, lateral))
    err = (None if fit.log_modulus_error is None else
           fit.model.cell_values(fit.log_modulus_error, el_depth, lateral))
    # the unit: the image's median (its shallowest rows, the margins model's unit, are
    # the edge the measured motion prescribes, where the cells are least constrained)
    k_img = g / np.median(g)                                      # (n_elements, n_lines)
    coh = 0.5 * (data.coherence[:-1] + data.coherence[1:])
    f = data.frequency_hz
    n_lines = m.x.shape[1]
    notes = []
    if not fit.converged:
        notes.append(f"the inversion stopped after {fit.n_iterations} iterations before it "
                     "converged: raise identify.fem.max_iter, or the regularization")
    scale = "inertia" if fit.scale_identified else "none"
    if scale == "none":
        notes.append(
            f"the absolute scale is not identified ({fit.scale_reason}): the moduli are "
            "relative only; a scan with more of the band's high frequencies, or deeper, "
            "carries more inertia")
    youngs = 2 * (1 + p.poisson_ratio) * g if scale != "none" else None
    viscous = scale != "none" and fit.viscosity_identified
    if scale != "none" and not viscous:
        notes.append(f"the shear viscosity is not written: its own scale is not identified "
                     f"({fit.viscosity_reason}); Young's modulus is")
    return IdentificationResult(
        method="fem", params=params, relative_stiffness=k_img, coherence=coh,
        element_depth_m=el_depth, lateral_m=lateral, node_depth_m=node_depth,
        band_hz=np.tile([f.min(), f.max()], (n_lines, 1)), normalisation=NORMALISATION_IMAGE,
        converged=fit.converged, n_iterations=fit.n_iterations, message=fit.message,
        notes=tuple(notes), node_stride=m.node_stride, motion_reference=m.motion_reference,
        frequency_hz=f, misfit=fit.misfit, model_elements=int(fit.model.edofs.shape[0]),
        youngs_modulus_pa=youngs, shear_viscosity_pa_s=eta if viscous else None,
        stiffness_error=err,
        density_kg_m3=p.density_kg_m3, scale_source=scale,
        regularization=fit.regularization, scale_error=fit.scale_error)


def _probe_displacement(m):
    """The probe's displacement record (+ into the tissue) where one was given: the
    displacement, or the acceleration integrated twice in the frequency domain."""
    rec = m.records
    if "probe_displacement_m" in rec:
        return rec["probe_displacement_m"]
    if "probe_acceleration_m_s2" in rec:
        a = np.asarray(rec["probe_acceleration_m_s2"], dtype=float)
        spec = np.fft.rfft(a - a.mean())
        w = 2 * np.pi * np.fft.rfftfreq(a.size, 1.0 / m.frame_rate_hz)
        w[0] = np.inf
        return np.fft.irfft(-spec / w ** 2, n=a.size)
    return None
