"""The compensate stage: tracked motion made relative to the reference the user chooses
(thesis 5.2.1; docs/theory.md, "Motion from a moving reference").

Tracking measures every window relative to the probe, which moves. Three references:

- ``"reference-node"``: relative to one node (window) of the same line, by default the
  one nearest the probe, where the image is best: ``y_i = x_i - x_r``. The probe's
  motion cancels exactly (thesis 5.2.1.2).
- ``"rigid-boundary"``: a node that does not move in space (bone, the tank floor of a
  phantom): ``x_i - x_b`` is then the absolute motion ``x_i^abs`` (since both carry the
  same ``-x_cs``).
- ``"external"``: an external record of the probe displacement ``x_cs``
  (positive into the tissue, the same axis): ``x_i^abs = x_ir + x_cs``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from vibroelasto._util.validate import (check_all_finite, check_integer, check_option,
                                        with_options)
from vibroelasto.errors import SchemaError

MODES = ("reference-node", "rigid-boundary", "external")


@dataclass(frozen=True)
class CompensationParams:
    """Which reference the motion is written relative to.

    Parameters
    ----------
    mode : "reference-node", "rigid-boundary" or "external"
    node : int
        The reference node (``reference-node``, default 0: nearest the probe) or the
        boundary node (``rigid-boundary``, default -1: the deepest), an index into the
        windows.
    probe_displacement_m : (n_frames,) array or None
        For ``external``: the probe record; None takes the one the displacement file
        carries.

    Examples
    --------
    >>> from vibroelasto.compensation import CompensationParams
    >>> CompensationParams(mode="rigid-boundary").node_index     # the deepest window
    -1
    >>> CompensationParams(mode="bone")
    Traceback (most recent call last):
    ...
    vibroelasto.errors.ConfigError: mode='bone' must be one of reference-node, rigid-boundary, external
    """
    mode: str = "reference-node"
    node: int | None = None
    probe_displacement_m: np.ndarray | None = None

    def __post_init__(self):
        check_option("mode", self.mode, MODES)
        if self.node is not None:
            check_integer("node", self.node)

    @property
    def node_index(self) -> int:
        if self.node is not None:
            return int(self.node)
        return 0 if self.mode == "reference-node" else -1


def external_record(params: CompensationParams, probe_displacement_m, n_frames: int):
    """The probe record ``external`` compensation adds: ``params``'s own, else the one the
    displacement product carries; checked to hold one finite value per frame."""
    rec = params.probe_displacement_m if params.probe_displacement_m is not None \
        else probe_displacement_m
    if rec is None:
        raise SchemaError("mode='external' needs a probe displacement record: the "
                          "displacement file has no /probe_displacement_m and none was "
                          "given; use mode='reference-node' instead")
    rec = np.asarray(rec, dtype=float)
    if rec.shape != (n_frames,):
        raise ValueError(f"probe_displacement_m has shape {rec.shape}, expected "
                         f"({n_frames},), one value per frame")
    check_all_finite("probe_displacement_m", rec)
    return rec


def compensate_array(displacement_m, params: CompensationParams = CompensationParams(), *,
                     probe_displacement_m=None) -> np.ndarray:
    """Array-level compensation of ``(n_frames, n_lines, n_nodes)`` relative motion.

    Frame by frame, so a block of frames is compensated alone (streaming) when
    ``probe_displacement_m`` (and ``params.probe_displacement_m``) cover that block."""
    x = np.asarray(displacement_m, dtype=float)
    if x.ndim != 3:
        raise ValueError(f"displacement_m has shape {x.shape}, expected (n_frames, n_lines, "
                         "n_nodes)")
    check_all_finite("displacement_m", x)
    if params.mode == "external":
        rec = external_record(params, probe_displacement_m, x.shape[0])
        return x + rec[:, None, None]                        # x_abs = x_r + x_cs
    i = params.node_index
    if not -x.shape[2] <= i < x.shape[2]:
        raise ValueError(f"node={i} is outside the {x.shape[2]} nodes of each line")
    i %= x.shape[2]
    return x - x[:, :, i:i + 1]                              # x_i - x_ref


def motion_reference(params: CompensationParams, n_windows: int) -> tuple[str, int]:
    """``(motion_reference, motion_reference_node)`` of motion compensated with ``params``: a
    node of each line for ``reference-node``, a reference fixed in space otherwise."""
    if params.mode != "reference-node":
        return "inertial", 0
    return "node", params.node_index % max(int(n_windows), 1)


def compensate(disp, params: CompensationParams | None = None, **options):
    """Tracked motion made relative to a chosen reference.

    Parameters
    ----------
    disp : Displacements
        Tracked motion (relative to the probe), as :func:`vibroelasto.track` returns it.
    params : CompensationParams, optional
        Default: the node nearest the probe (``mode="reference-node"``).
    **options
        Fields of :class:`CompensationParams` by name (``mode="rigid-boundary"``),
        applied to ``params``.

    Returns
    -------
    Displacements
        A copy whose ``displacement_m`` (float32) is relative to the chosen reference,
        said by ``motion_reference`` and ``motion_reference_node``; the probe records and
        every other field are kept, and ``tracked`` is ``disp`` (the MSD methods and
        ``fem`` identify that).

    Examples
    --------
    >>> import vibroelasto as ve
    >>> from vibroelasto.testing import chain_displacements
    >>> c = ve.compensate(chain_displacements())
    >>> c.motion_reference, float(abs(c.displacement_m[:, :, 0]).max())
    ('node', 0.0)
    """
    params = with_options(CompensationParams() if params is None else params, options,
                          what="compensation (CompensationParams)")
    if disp.motion_reference != "probe":
        raise SchemaError(f"this motion is already compensated (relative to the "
                          f"{disp.motion_reference}); compensate the tracked motion "
                          "(displacement.h5)")
    out = compensate_array(disp.displacement_m, params,
                           probe_displacement_m=disp.probe_displacement_m)
    ref, node = motion_reference(params, disp.displacement_m.shape[2])
    return dataclasses.replace(disp, displacement_m=out.astype(np.float32),
                               motion_reference=ref, motion_reference_node=node, tracked=disp)
