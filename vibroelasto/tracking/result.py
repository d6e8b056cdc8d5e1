"""The tracking product: :class:`Displacements`."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from vibroelasto.tracking.params import TrackingParams

#: What a displacement's motion is relative to (``Displacements.motion_reference``, the
#: attribute ``motion_reference`` of a product): the probe (tracked), a node of each line
#: (reference-node compensation) or a reference fixed in space (external or rigid-boundary
#: compensation).
MOTION_REFERENCES = ("probe", "node", "inertial")


@dataclass(frozen=True)
class TrackingQuality:
    """Truth-free quality figures of a tracking run (the ``quality_<name>`` attributes of
    ``displacement.h5``); a figure the run could not measure is None.

    Attributes
    ----------
    flagged_fraction : float
        Share of the estimates (frame 0 excluded) the tracker flagged.
    false_peak_fraction : float
        Share of the unflagged estimates further than ``false_peak_threshold_m`` from the
        median of the five windows around them along the line (:func:`~vibroelasto.tracking.quality.false_peak_mask`).
    unflagged_mean_correlation : float
        Mean peak correlation of the unflagged estimates.
    false_peak_threshold_m : float
        A quarter wavelength, ``quality.FALSE_PEAK_WAVELENGTHS * c / f0``, in metres.
    lateral_shift_max_m : float
        Largest lateral shift of the image from frame 0, in metres
        (:func:`~vibroelasto.tracking.lateral.lateral_shift`).
    lateral_correlation_min : float
        Lowest phase-correlation peak of the lateral-shift estimates.
    lateral_stride_frames : int
        Frames between the lateral-shift estimates.
    forward_backward_rms_m, forward_backward_inconsistent_fraction, \
warped_correlation_mean, consistency_pairs
        Forward-backward consistency on frame pairs (:func:`~vibroelasto.tracking.quality.consistency`).
    """
    flagged_fraction: float | None = None
    false_peak_fraction: float | None = None
    unflagged_mean_correlation: float | None = None
    false_peak_threshold_m: float | None = None
    lateral_shift_max_m: float | None = None
    lateral_correlation_min: float | None = None
    lateral_stride_frames: int | None = None
    forward_backward_rms_m: float | None = None
    forward_backward_inconsistent_fraction: float | None = None
    warped_correlation_mean: float | None = None
    consistency_pairs: int | None = None

    def as_dict(self) -> dict:
        """The figures measured, ``{name: value}``."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) is not None}

    @classmethod
    def from_dict(cls, figures: dict) -> "TrackingQuality":
        """The figures of ``figures`` this class names (others are ignored)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in figures.items() if k in names})

    def __repr__(self) -> str:
        parts = []
        if self.flagged_fraction is not None:
            parts.append(f"flagged {self.flagged_fraction:.2%}")
        if self.false_peak_fraction is not None:
            parts.append(f"false peaks {self.false_peak_fraction:.2%}")
        if self.forward_backward_rms_m is not None:
            parts.append(f"forward-backward RMS {self.forward_backward_rms_m * 1e6:.3g} um")
        if self.lateral_shift_max_m is not None:
            parts.append(f"lateral shift up to {self.lateral_shift_max_m * 1e3:.3g} mm")
        return f"<TrackingQuality {', '.join(parts) or 'not measured'}>"


@dataclass(frozen=True, repr=False)
class Displacements:
    """Axial displacement of every window of every line, accumulated from frame 0.

    Attributes
    ----------
    displacement_m : (n_frames, n_lines, n_windows) float32
        Axial displacement of the tissue in each window relative to frame 0 (frame 0 is
        all zeros), in metres, positive away from the probe: the motion of the tissue
        relative to the probe.
    correlation : (n_frames, n_lines, n_windows) float32
        Peak normalized correlation of each estimate (frame 0: 1; a zero-variance
        window: 0).
    outlier : (n_frames, n_lines, n_windows) bool
        Flagged estimates (low correlation, no variance, a break of continuity, a peak on
        the edge of the search).
    depth_m : (n_windows,) depth of each window centre in frame 0, in metres.
    time_s : (n_frames,) time of each frame, in seconds.
    lateral_m : (n_lines,) lateral position of each line, in metres.
    frame_rate_hz : float, frames per second.
    params : TrackingParams used.
    probe_displacement_m : (n_frames,) or None, the probe motion record of the RF file.
    probe_acceleration_m_s2 : (n_frames,) or None, the accelerometer record of the RF file,
        m/s^2, + into the tissue.
    probe_force_n : (n_frames,) or None, the force-sensor record of the RF file, N, +
        pushing into the tissue.
    replaced : (n_frames, n_lines, n_windows) bool or None
        Estimates replaced from their neighbours (``params.replace_outliers``).
    source : str, the RF file tracked.
    motion_reference : "probe", "node" or "inertial"
        What ``displacement_m`` is relative to: the probe (as tracked), node
        ``motion_reference_node`` of each line (reference-node compensation) or a
        reference fixed in space (external or rigid-boundary compensation).
    motion_reference_node : int
        The window index of the reference node (``motion_reference="node"``).
    quality : TrackingQuality or None
        Truth-free quality figures of the tracking run
        (:class:`~vibroelasto.tracking.quality.TrackingQuality`; the ``quality_<name>``
        attributes of displacement.h5); None when not measured (the array-level
        :func:`~vibroelasto.tracking.track`).
    lateral_shift_m : (n_frames,) or None
        The image's lateral shift from frame 0, in metres
        (:func:`~vibroelasto.tracking.lateral.lateral_shift`), where measured.
    lateral_displacement_m : (n_frames, n_lines, n_windows) float32 or None
        Lateral displacement of the tissue in each window from frame 0, in metres, + towards
        larger line index (sub-pitch NCC across lines,
        :mod:`~vibroelasto.tracking.lateral_motion`), where ``params.lateral`` asked for it.
    tracked : Displacements or None
        For motion compensated in memory (:func:`vibroelasto.compensate`), the tracked
        motion it came from (relative to the probe), which the MSD methods and ``fem``
        identify; None otherwise.

    Examples
    --------
    >>> from vibroelasto.testing import chain_displacements
    >>> d = chain_displacements()           # a three-layer chain's exact motion
    >>> d
    <Displacements 600 frames x 4 lines x 40 windows | 0.0-39.0 mm | relative to the probe | flagged 0.0%>
    >>> d.peak_frame(), d.strain().shape    # (n_windows, n_lines): an image
    (..., (40, 4))
    """
    displacement_m: np.ndarray
    correlation: np.ndarray
    outlier: np.ndarray
    depth_m: np.ndarray
    time_s: np.ndarray
    lateral_m: np.ndarray
    frame_rate_hz: float
    params: TrackingParams
    probe_displacement_m: np.ndarray | None = None
    probe_acceleration_m_s2: np.ndarray | None = None
    probe_force_n: np.ndarray | None = None
    replaced: np.ndarray | None = None
    source: str = ""
    motion_reference: str = "probe"
    motion_reference_node: int = 0
    quality: TrackingQuality | None = None
    lateral_shift_m: np.ndarray | None = None
    tracked: "Displacements | None" = None
    lateral_displacement_m: np.ndarray | None = None

    def __post_init__(self):
        shape = np.shape(self.displacement_m)
        if len(shape) != 3:
            raise ValueError(f"displacement_m has shape {shape}, expected (n_frames, n_lines, "
                             "n_windows)")
        for name in ("correlation", "outlier", "lateral_displacement_m"):
            if name == "lateral_displacement_m" and self.lateral_displacement_m is None:
                continue
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"{name} has shape {np.shape(getattr(self, name))}, expected "
                                 f"{shape} like displacement_m")
        for name, n in (("depth_m", shape[2]), ("time_s", shape[0]), ("lateral_m", shape[1])):
            if np.shape(getattr(self, name)) != (n,):
                raise ValueError(f"{name} has shape {np.shape(getattr(self, name))}, "
                                 f"expected ({n},)")

    @property
    def n_frames(self) -> int:
        return self.displacement_m.shape[0]

    @property
    def n_lines(self) -> int:
        return self.displacement_m.shape[1]

    @property
    def n_windows(self) -> int:
        return self.displacement_m.shape[2]

    @property
    def reference_node(self) -> int:
        """Deprecated (read until vibroelasto 0.3): :attr:`motion_reference_node`."""
        import warnings

        warnings.warn("Displacements.reference_node is now motion_reference_node; the old "
                      "name is read until vibroelasto 0.3", FutureWarning, stacklevel=2)
        return self.motion_reference_node

    @property
    def relative_to(self) -> str:
        """What :attr:`displacement_m` is relative to, in words, as every image caption says
        it: ``"relative to the probe"`` (tracked), ``"relative to the window at 4.6 mm"``
        (reference-node compensation: that window's depth in frame 0, in mm) or
        ``"relative to a reference fixed in space"`` (rigid-boundary or external
        compensation)."""
        if self.motion_reference == "node":
            node = int(self.motion_reference_node)
            if 0 <= node < self.n_windows:
                return f"relative to the window at {float(self.depth_m[node]) * 1e3:.1f} mm"
            return f"relative to window {node}"
        return {"probe": "relative to the probe",
                "inertial": "relative to a reference fixed in space"}.get(
                    self.motion_reference, f"relative to {self.motion_reference}")

    def __repr__(self) -> str:
        z = np.asarray(self.depth_m, dtype=float) * 1e3
        depth = f"{z.min():.1f}-{z.max():.1f} mm" if z.size else "no depth"
        ref = {"probe": "relative to the probe",
               "node": f"relative to node {self.motion_reference_node}",
               "inertial": "relative to a fixed reference"}.get(self.motion_reference,
                                                               self.motion_reference)
        o = np.asarray(self.outlier)
        flagged = float(o[1:].mean()) if o.shape[0] > 1 else 0.0
        return (f"<Displacements {self.n_frames} frames x {self.n_lines} lines x "
                f"{self.n_windows} windows | {depth} | {ref} | flagged {flagged:.1%}>")

    def strain(self, frame: int | None = None, *, n_windows: int = 5,
               reference: int = 0) -> np.ndarray:
        """Axial strain from frame ``reference`` to ``frame``, an image
        ``(n_windows, n_lines)``, dimensionless, compression negative
        (:data:`vibroelasto.plotting.STRAIN_SIGN`): the least-squares slope over
        ``n_windows`` windows (:func:`~vibroelasto.tracking.axial_strain`) of the
        displacement of ``frame`` less that of ``reference`` (both accumulated from frame 0,
        on frame 0's depths). Default ``frame``: the frame of largest overall deformation
        from ``reference`` (:meth:`peak_frame`)."""
        from vibroelasto.tracking.strain import axial_strain

        r = self._frame(reference)
        k = self.peak_frame(reference=r) if frame is None else self._frame(frame)
        u = self.displacement_m[k] - self.displacement_m[r]       # (n_lines, n_windows)
        return np.asarray(axial_strain(u[None], self.depth_m, n_windows=n_windows))[0].T

    def peak_frame(self, *, reference: int = 0) -> int:
        """The frame of largest overall deformation from frame ``reference``: the largest
        |median over lines of (deepest - shallowest window displacement)|, each less its
        value at ``reference`` (compression or extension)."""
        total = np.median(self.displacement_m[:, :, -1] - self.displacement_m[:, :, 0],
                          axis=1)
        r = self._frame(reference)
        return int(np.argmax(np.abs(total - total[r])))

    def _frame(self, frame: int) -> int:
        n = self.n_frames
        if not isinstance(frame, (int, np.integer)) or not -n <= frame < n:
            raise IndexError(f"frame={frame!r} is outside the {n} frames (0 to {n - 1}, or "
                             "negative from the end)")
        return int(frame) % n

    def plot(self, ax=None, *, frame: int | None = None, quantity: str = "strain",
             n_windows: int = 5, reference: int = 0, cax=None, title=None, **kwargs):
        """Draw the motion from one frame to another as an image.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Where to draw; default a new figure (pyplot).
        frame : int, optional
            The frame (negative from the end); default the frame of largest overall
            deformation from ``reference`` (:meth:`peak_frame`).
        quantity : "strain" or "displacement"
            Axial strain from ``reference`` to ``frame`` (:meth:`strain`, in %,
            compression negative), or the axial displacement from ``reference`` to
            ``frame`` (in um, + away from the probe; the title says what it is relative
            to, :attr:`relative_to`); both on a colour range symmetric about 0 unless
            ``vmin``, ``vmax`` are given.
        n_windows : int
            ``strain``: windows in each least-squares slope.
        reference : int
            The frame the motion is measured from (default 0).
        cax : matplotlib Axes, optional
            Where to draw the colour bar; default beside ``ax``.
        title : str, optional
        **kwargs
            Passed to :func:`vibroelasto.plotting.draw_image` (``cmap``, ``vmin``,
            ``vmax``, ``edge_rows``).

        Returns
        -------
        matplotlib Axes
            Depth down and lateral position across, in mm at true aspect, with a colour
            bar.

        Examples
        --------
        >>> from vibroelasto.testing import chain_displacements
        >>> ax = chain_displacements().plot(frame=100)
        >>> " ".join(ax.get_title().split())      # wrapped to the figure's width
        'axial strain from frame 0 to frame 100 (t = 0 to 0.5 s)'
        """
        from vibroelasto import plotting

        r = self._frame(reference)
        k = self.peak_frame(reference=r) if frame is None else self._frame(frame)
        t = (f"from frame {r} to frame {k} (t = {self.time_s[r]:.3g} to "
             f"{self.time_s[k]:.3g} s)")
        if quantity == "strain":
            image = self.strain(k, n_windows=n_windows, reference=r) * 100.0
            kw = dict(cmap="RdBu_r", symmetric=True, edge_rows=n_windows // 2,
                      label=f"axial strain (%), {plotting.STRAIN_SIGN}")
            name = "axial strain"
        elif quantity == "displacement":
            image = (np.asarray(self.displacement_m[k], dtype=float)
                     - np.asarray(self.displacement_m[r], dtype=float)).T * 1e6
            kw = dict(cmap="RdBu_r", symmetric=True,
                      label=f"axial displacement (um), {plotting.DISPLACEMENT_SIGN}")
            name = f"axial displacement {self.relative_to},"
        else:
            raise ValueError(f"quantity={quantity!r} must be 'strain' or 'displacement'")
        kw.update(kwargs)
        return plotting.draw_image(image, depth_m=self.depth_m, lateral_m=self.lateral_m,
                                   ax=ax, cax=cax, title=f"{name} {t}" if title is None
                                   else title, **kw)
