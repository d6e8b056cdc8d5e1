"""The identification result: :class:`IdentificationResult` and :class:`ProbeChoice`.

Axis order, the same for every array of a result:

- over elements: an image, ``(n_elements, n_lines)`` (depth down the rows, as every image
  of the package is ``(n_depths, n_lines)``), with any further axis last:
  ``(n_elements, n_lines, n_freq)`` for the spectra;
- over frames: the frame first, ``(n_frames, n_lines)``, as the motion is
  ``(n_frames, n_lines, n_windows)``;
- over lines alone: the line first, ``(n_lines,)`` or ``(n_lines, k)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ProbeChoice:
    """The probe model the MSD methods used, and why.

    Attributes
    ----------
    model : "unknown", "external", "rigid-boundary" or "stationary"
        The probe acceleration was estimated at every frame (within ``bands_hz`` where
        given), taken from the probe record, taken from the deepest node as fixed in
        space, or zero.
    reason : str
        One sentence: why this model.
    record : "acceleration", "displacement" or "none"
        The probe record that gave the acceleration (``model="external"``).
    band_source : "given", "detected" or "none"
        Where ``bands_hz`` came from: ``probe_band_hz``, the common-mode spectrum
        (:func:`~vibroelasto.identification.probe_band.detect_probe_band`), or nowhere.
    bands_hz : tuple of (lo, hi)
        The band(s) the unknown probe acceleration was restricted to; empty: free at every
        frame (or not estimated).
    tones_hz : tuple of float
        The strongest frequency of each detected band.
    detection : str
        The detector's one sentence (empty when it did not run).
    evidence : dict
        The detector's evidence (JSON-serialisable; empty when it did not run).
    """
    model: str
    reason: str
    record: str = "none"
    band_source: str = "none"
    bands_hz: tuple = ()
    tones_hz: tuple = ()
    detection: str = ""
    evidence: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        return f"ProbeChoice({self.model!r}: {_cut(self.reason, 120)})"


def _cut(text: str, n: int) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= n else text[:n - 3] + "..."


@dataclass(frozen=True, repr=False)
class IdentificationResult:
    """The identified tissue of every line (and, for ``fem``, the whole image).

    Every per-element array is an image ``(n_elements, n_lines)`` (module docstring,
    "Axis order"); element e joins nodes e and e + 1 and sits at ``element_depth_m[e]``.
    Stored as ``results.h5`` (docs/FORMATS.md, "Results product").

    Attributes
    ----------
    method : str
        ``tf``, ``msd-ls``, ``msd-iv``, ``msd-vp`` or ``fem``.
    params : IdentificationParams
        The frozen parameters the result was identified with.
    relative_stiffness : (n_elements, n_lines)
        Stiffness (``tf``, ``msd-*``) or shear modulus (``fem``) relative to the unit
        ``normalisation`` states; NaN where not identified.
    coherence : (n_elements, n_lines)
        Mean coherence over the band used, in [0, 1], of each element's compression with
        its line's total compression (the MSD methods report the transfer functions' on the
        same motion; ``fem``: of each window's motion with the lines' mean total
        compression).
    element_depth_m, lateral_m : (n_elements,), (n_lines,)
        The image's axes, in metres.
    node_depth_m : (n_elements + 1,)
        Depth of each node, in metres.
    band_hz : (n_lines, 2)
        The band used on each line, in Hz (NaN where none).
    normalisation : str
        What ``relative_stiffness`` (and damping, mass) are relative to.
    converged : bool
        Every line's fit (MSD) or the inversion (``fem``) met its stopping rule; True for
        ``tf``, a closed form.
    n_iterations : int
        Iterations of the slowest line (MSD) or of the inversion (``fem``); 0 for ``tf``.
    message : str
        How the fit ended, in one sentence.
    notes : tuple of str
        What a user should know about this result (a probe model chosen for them, data
        that cannot support a parameter), the sentences ``vibroelasto identify`` prints.
    probe : ProbeChoice or None
        MSD methods: the probe model used and why.
    node_stride : int
        Every ``node_stride``-th tracking window was a node.
    motion_reference : "probe", "node" or "inertial"
        What the identified motion was relative to
        (:data:`~vibroelasto.tracking.result.MOTION_REFERENCES`).
    mass, damping, stiffness : (n_elements, n_lines) or None
        MSD (and ``tf`` with ``fit_viscosity``): relative to the reference stiffness; row
        e of ``mass`` is the mass of node e, the upper node of element e (NaN for node 0).
    relative_se : dict of (n_elements, n_lines) or None
        Relative standard errors of ``mass``, ``damping``, ``stiffness``.
    probe_acceleration : (n_frames, n_lines) or None
        MSD: the probe acceleration used or estimated, in m/s^2 (NaN at the edge frames the
        derivative filter spoils).
    line_converged, line_iterations : (n_lines,) or None
        MSD: each line's convergence and iterations.
    history : dict of (n_lines, max_iter) or None
        MSD: ``delta_m``, ``delta_b``, ``delta_k``, ``cost`` per line and iteration (NaN
        after the last).
    cutoff_hz : float or None
        MSD: the derivative estimator's bandwidth used, in Hz.
    instruments : str or None
        ``msd-iv``: the instruments used.
    frequency_hz : (n_freq,) or None
        ``tf``: the Welch bins; ``fem``: the frequencies of the harmonic fields fitted.
    transfer_magnitude, coherence_spectra : (n_elements, n_lines, n_freq) or None
        ``tf``: each element's transfer-function magnitude and coherence.
    reference_elements : (n_elements, n_lines) bool or None
        ``tf`` with ``reference="region"``: the elements of each line's reference region.
    reference_unreliable_lines : int or None
        ``tf``: lines whose reference region has no well-tracked element.
    misfit : float or None
        ``fem``: the data term at the solution over the number of data (about 1 when the
        model fits within the tracker's noise).
    model_elements : int or None
        ``fem``: triangles in the inversion's mesh.
    pad_m : float or None
        Not used since 0.2 (``fem`` models the image alone); read from older files.
    stiffness_error : (n_elements, n_lines) or None
        fem, model ``image``: the standard error of each element's log modulus from the
        fit's curvature (Gauss-Newton, the edges and viscosities held, inflated by the
        misfit), of the relative modulus where the scale is not identified.
    youngs_modulus_pa, shear_viscosity_pa_s : (n_elements, n_lines) or None
        ``fem``: Young's modulus (``E = 2 (1 + nu) G``) in Pa and shear viscosity in Pa s,
        where the data fix the scale (``scale_source``); None otherwise.
    density_kg_m3 : float or None
        ``fem``: the density the inertia was computed with.
    scale_source : "inertia", "force" or "none"
        ``fem``: what fixed the absolute scale of the moduli ("none": relative only).
    regularization : float or None
        ``fem``: the regularisation the discrepancy principle chose (or the one given).
    scale_error : float or None
        ``fem``: the standard error of log(scale) from the fit's curvature.
    identified_from : str
        The product identified (``displacement.h5`` or ``compensated.h5``), where known.

    Examples
    --------
    >>> import vibroelasto as ve
    >>> from vibroelasto.testing import chain_displacements
    >>> r = ve.identify(ve.compensate(chain_displacements()))
    >>> r
    <IdentificationResult tf | 9 elements x 4 lines | 2.0-34.0 mm | converged>
    >>> r.relative_stiffness.shape, r.coherence.shape, r.transfer_magnitude.shape[:2]
    ((9, 4), (9, 4), (9, 4))
    >>> r.params
    IdentificationParams(method='tf')
    """
    method: str
    params: object
    relative_stiffness: np.ndarray
    coherence: np.ndarray
    element_depth_m: np.ndarray
    lateral_m: np.ndarray
    node_depth_m: np.ndarray
    band_hz: np.ndarray
    normalisation: str
    converged: bool = True
    n_iterations: int = 0
    message: str = ""
    notes: tuple = ()
    probe: ProbeChoice | None = None
    node_stride: int = 1
    motion_reference: str = "probe"
    mass: np.ndarray | None = None
    damping: np.ndarray | None = None
    stiffness: np.ndarray | None = None
    relative_se: dict | None = None
    probe_acceleration: np.ndarray | None = None
    line_converged: np.ndarray | None = None
    line_iterations: np.ndarray | None = None
    history: dict | None = None
    cutoff_hz: float | None = None
    instruments: str | None = None
    frequency_hz: np.ndarray | None = None
    transfer_magnitude: np.ndarray | None = None
    coherence_spectra: np.ndarray | None = None
    reference_elements: np.ndarray | None = None
    reference_unreliable_lines: int | None = None
    misfit: float | None = None
    model_elements: int | None = None
    pad_m: float | None = None
    youngs_modulus_pa: np.ndarray | None = None
    shear_viscosity_pa_s: np.ndarray | None = None
    stiffness_error: np.ndarray | None = None
    density_kg_m3: float | None = None
    scale_source: str | None = None
    regularization: float | None = None
    scale_error: float | None = None
    identified_from: str = ""

    @property
    def n_elements(self) -> int:
        return self.relative_stiffness.shape[0]

    @property
    def n_lines(self) -> int:
        return self.relative_stiffness.shape[1]

    @property
    def probe_model(self) -> str | None:
        """The MSD methods' probe model (``probe.model``); None for the others."""
        return None if self.probe is None else self.probe.model

    @property
    def element_m(self) -> float:
        """The median element length, in metres."""
        d = np.diff(np.asarray(self.node_depth_m, dtype=float))
        return float(np.median(d)) if d.size else float("nan")

    def __repr__(self) -> str:
        z = np.asarray(self.element_depth_m, dtype=float) * 1e3
        depth = f"{z.min():.1f}-{z.max():.1f} mm" if z.size else "no depth"
        state = "converged" if self.converged else "NOT converged"
        return (f"<IdentificationResult {self.method} | {self.n_elements} elements x "
                f"{self.n_lines} lines | {depth} | {state}>")

    def plot(self, ax=None, *, quantity: str = "relative_stiffness", cax=None, title=None,
             **kwargs):
        """Draw an image of the result: the elastogram by default.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Where to draw; default a new figure (pyplot).
        quantity : str
            ``relative_stiffness`` (log colour scale), ``coherence`` (0 to 1), for
            the MSD methods ``stiffness``, ``damping``, ``mass`` (log scale), for ``fem``
            where the scale is identified ``youngs_modulus_pa`` (drawn in kPa) and
            ``shear_viscosity_pa_s``.
        cax : matplotlib Axes, optional
            Where to draw the colour bar; default beside ``ax``.
        title : str, optional
        **kwargs
            Passed to :func:`vibroelasto.plotting.draw_image` (``cmap``, ``vmin``,
            ``vmax``).

        Returns
        -------
        matplotlib Axes
            Depth down and lateral position across, both in mm at true aspect, with a
            colour bar in the quantity's units.

        Examples
        --------
        >>> import vibroelasto as ve
        >>> from vibroelasto.testing import chain_displacements
        >>> r = ve.identify(ve.compensate(chain_displacements()))
        >>> ax = r.plot()
        >>> ax.get_title(), ax.figure.axes[-1].get_ylabel()
        ('relative stiffness (tf)', 'relative stiffness (log scale)')
        """
        from vibroelasto import plotting

        from vibroelasto._util.validate import check_option

        spec = _QUANTITIES[check_option("quantity", quantity, tuple(_QUANTITIES))]
        image = getattr(self, quantity)
        if image is None:
            raise ValueError(f"quantity={quantity!r}: this {self.method} result has none "
                             "(the MSD methods, or tf with fit_viscosity, identify it; fem "
                             "the absolute moduli where the data fix their scale)")
        label, log, cmap = spec
        depth = self.node_depth_m[:-1] if quantity == "mass" else self.element_depth_m
        kw = dict(cmap=cmap, log=log)
        if quantity == "coherence":
            kw.update(vmin=0.0, vmax=1.0)
        if quantity == "stiffness_error":
            kw.update(vmin=0.0)
        kw.update(kwargs)
        return plotting.draw_image(
            image * _SHOWN.get(quantity, 1.0), depth_m=depth, lateral_m=self.lateral_m, ax=ax, cax=cax, label=label,
            title=(f"{_TITLES.get(quantity, quantity.replace('_', ' '))} ({self.method})"
                   if title is None else title),
            **kw)


#: ``quantity`` of :meth:`IdentificationResult.plot`: (colour-bar label, log scale, cmap).
_QUANTITIES = {
    "relative_stiffness": ("relative stiffness (log scale)", True, "viridis"),
    "coherence": ("coherence", False, "magma"),
    "stiffness": ("stiffness relative to the reference (log scale)", True, "viridis"),
    "damping": ("damping relative to the reference stiffness (s, log scale)", True, "plasma"),
    "mass": ("mass relative to the reference stiffness (s^2, log scale)", True, "cividis"),
    "youngs_modulus_pa": ("Young's modulus (kPa, log scale)", True, "viridis"),
    "shear_viscosity_pa_s": ("shear viscosity (Pa s, log scale)", True, "plasma"),
    "stiffness_error": ("standard error of the modulus (%, from the fit's curvature)", False,
                        "magma"),
}
#: Factor from a quantity's stored unit to the one its image shows.
_SHOWN = {"youngs_modulus_pa": 1e-3, "stiffness_error": 100.0}
#: Plot titles of the quantities whose names are not words.
_TITLES = {"youngs_modulus_pa": "Young's modulus", "shear_viscosity_pa_s": "shear viscosity",
           "stiffness_error": "uncertainty of the modulus"}
