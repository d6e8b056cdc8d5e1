"""Tracking a whole scan as ``vibroelasto track`` does: :func:`track_scan`, the streamed
tracker (:mod:`~vibroelasto.tracking.track`) and the truth-free quality figures
(:mod:`~vibroelasto.tracking.quality`) in one call."""
from __future__ import annotations

from vibroelasto._util.validate import with_options
from vibroelasto.tracking.params import TrackingParams
from vibroelasto.tracking.quality import measure_quality, quality_tally
from vibroelasto.tracking.result import Displacements
from vibroelasto.tracking.track import (check_rf, collect, iter_track_scan, lateral_for,
                                        scan_tracker, window_depth_m)


def track_scan(scan, params: TrackingParams | None = None, *, progress=None,
               **options) -> Displacements:
    """Track every window of every line of a scan, as ``vibroelasto track`` does.

    The frames are read in blocks of ``params.chunk_frames`` (the RF is never held whole
    in memory); the truth-free quality figures (flagged share, false peaks, the image's
    lateral shift, forward-backward consistency) are measured on the way
    (:func:`~vibroelasto.tracking.quality.measure_quality`).

    Parameters
    ----------
    scan : RFScan
        As :func:`vibroelasto.read_rf` returns it; at least 2 frames.
    params : TrackingParams, optional
        Default: the defaults, with ``options`` applied.
    progress : bool, optional
        A progress bar counting frames (default: when stderr is a terminal).
    **options
        Fields of :class:`TrackingParams` by name (``window_m=2e-3``).

    Returns
    -------
    Displacements
        Displacement, correlation and flags ``(n_frames, n_lines, n_windows)``, with
        ``quality`` and ``lateral_shift_m``.

    Examples
    --------
    >>> import numpy as np
    >>> import vibroelasto as ve
    >>> from vibroelasto.testing import small_scan
    >>> scan = small_scan()                  # frame k: frame 0 shifted by k samples
    >>> d = ve.track(scan)
    >>> d
    <Displacements 8 frames x 4 lines x 25 windows | 0.8-18.8 mm | relative to the probe | flagged 1.1%>
    >>> round(float(np.median(d.displacement_m[7])) / scan.axial_step_m, 2)
    7.0
    >>> d.quality
    <TrackingQuality flagged 1.14%, false peaks 0.00%, forward-backward RMS 0.105 um, lateral shift up to 0.00306 mm>
    """
    params = with_options(TrackingParams() if params is None else params, options,
                          what="tracking (TrackingParams)")
    check_rf(scan.shape)
    tracker = scan_tracker(scan, params)
    shape = (scan.n_lines, tracker.grid.n_windows)
    tally = quality_tally(scan)
    parts = iter_track_scan(scan, params, progress=progress, tracker=tracker)
    disp, corr, out, rep = collect(parts, scan.n_frames, shape, tally)
    quality, shift = measure_quality(scan, params, tally)
    lateral = (lateral_for(scan, disp, tracker.grid, params, float(scan.line_pitch_m))
               if params.lateral else None)
    return Displacements(lateral_displacement_m=lateral, displacement_m=disp, correlation=corr, outlier=out,
                         depth_m=window_depth_m(tracker.grid, scan.start_depth_m),
                         time_s=scan.time_s, lateral_m=scan.lateral_positions_m,
                         frame_rate_hz=float(scan.frame_rate_hz), params=params,
                         probe_displacement_m=scan.probe_displacement_m,
                         probe_acceleration_m_s2=scan.probe_acceleration_m_s2,
                         probe_force_n=scan.probe_force_n, replaced=rep,
                         source=scan.source, quality=quality, lateral_shift_m=shift)
