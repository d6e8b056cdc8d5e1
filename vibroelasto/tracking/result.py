"""The tracking product: :class:`Displacements`."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vibroelasto.tracking.params import TrackingParams

#: What a displacement's motion is relative to (``Displacements.motion_reference``, the
#: attribute ``motion_reference`` of a product): the probe (tracked), a node of each line
#: (reference-node compensation) or a reference fixed in space (external or rigid-boundary
#: compensation).
MOTION_REFERENCES = ("probe", "node", "inertial")


@dataclass(frozen=True)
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
    replaced : (n_frames, n_lines, n_windows) bool or None
        Estimates replaced from their neighbours (``params.replace_outliers``).
    source : str, the RF file tracked.
    motion_reference : "probe", "node" or "inertial"
        What ``displacement_m`` is relative to: the probe (as tracked), node
        ``reference_node`` of each line (reference-node compensation) or a reference fixed
        in space (external or rigid-boundary compensation).
    reference_node : int
        The window index of the reference node (``motion_reference="node"``).
    quality : dict
        Truth-free quality figures of the tracking run (``quality_<name>`` attributes of
        displacement.h5; :class:`~vibroelasto.tracking.quality.QualityTally`), empty when
        not recorded.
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
    replaced: np.ndarray | None = None
    source: str = ""
    motion_reference: str = "probe"
    reference_node: int = 0
    quality: dict = field(default_factory=dict)

    def __post_init__(self):
        shape = np.shape(self.displacement_m)
        if len(shape) != 3:
            raise ValueError(f"displacement_m has shape {shape}, expected (n_frames, n_lines, "
                             "n_windows)")
        for name in ("correlation", "outlier"):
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
