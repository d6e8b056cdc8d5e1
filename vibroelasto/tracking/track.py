"""Tracking stages: :func:`track` (an array) and :func:`track_scan` (a file-backed scan,
streamed in blocks of frames)."""
from __future__ import annotations

import concurrent.futures
from typing import Iterable, Iterator

import numpy as np

from vibroelasto.tracking import _kernels as K
from vibroelasto.tracking.params import SampleGrid, TrackingParams, sample_grid
from vibroelasto.tracking.quality import flag_outliers, replace_outliers
from vibroelasto.tracking.result import Displacements

_TABLE = K.sinc_table()


class FrameTracker:
    """Streaming state: feed frames in order, get each frame's displacement from frame 0.

    In ``accumulate`` mode each window follows the tissue: it is placed in the previous
    frame where its tissue is now (start + rounded accumulated displacement), tracked to
    the next frame, and the increment added. In ``reference`` mode every frame is tracked
    against frame 0 with the windows fixed there. In both, the full search is centred on
    the previous estimate of the same window (the search follows the motion seen).
    """

    def __init__(self, params: TrackingParams, n_lines: int, n_samples: int, *,
                 fs_hz: float, c_m_per_s: float):
        self.params = params
        self.grid: SampleGrid = sample_grid(params, n_samples, fs_hz=fs_hz,
                                            c_m_per_s=c_m_per_s)
        g = self.grid
        shape = (n_lines, g.n_windows)
        self.n_lines, self.n_samples = n_lines, n_samples
        self.total = np.zeros(shape)          # samples, from frame 0
        self.prior = np.zeros(shape)          # predicted lag of the next search
        self.shift = np.empty(shape)
        self.rho = np.empty(shape, np.float32)
        self.flags = np.empty(shape, np.uint8)
        self.outlier = np.empty(shape, np.bool_)
        self.estimator = K.ESTIMATORS[params.subsample]
        self.prev = None
        self.ref = None
        self.counts = {"estimates": 0, "recovered": 0, "expanded": 0, "edge": 0,
                       "zero_variance": 0, "outliers": 0}

    def start(self, frame0: np.ndarray) -> None:
        self.prev = np.ascontiguousarray(frame0, dtype=np.float32)
        self.ref = self.prev

    def step(self, frame: np.ndarray):
        """Track one more frame; returns (displacement_m, correlation, outlier, replaced)
        of that frame, each (n_lines, n_windows)."""
        p, g = self.params, self.grid
        post = np.ascontiguousarray(frame, dtype=np.float32)
        if p.mode == "accumulate":
            pos = g.starts[None, :] + np.rint(self.total).astype(np.int64)
            starts = np.clip(pos, 0, self.n_samples - g.window)
            pre = self.prev
        else:
            starts = np.broadcast_to(g.starts, self.total.shape).copy()
            pre = self.ref
        K.track_pair(pre, post, starts, self.prior, g.window, g.half, g.max_half,
                     g.guided_half, float(p.recovery_correlation), self.estimator, _TABLE,
                     self.shift, self.rho, self.flags)
        if p.mode == "accumulate":
            # a window whose tissue has left the line cannot follow it: flag it
            self.flags[pos != starts] |= K.FLAG_EDGE
        flag_outliers(self.shift, self.rho, self.flags, float(p.min_correlation), g.jump,
                      self.outlier)
        replaced = None
        if p.replace_outliers and self.outlier.any():
            replace_outliers(self.shift, self.outlier, self.prior)
            replaced = self.outlier.copy()
        if p.mode == "accumulate":
            self.total += self.shift
            self.prev = post
        else:
            self.total[...] = self.shift
        self.prior[...] = self.shift
        self._count()
        disp = (self.total * g.axial_step_m).astype(np.float32)
        return disp, self.rho.copy(), self.outlier.copy(), replaced

    def _count(self):
        f, c = self.flags, self.counts
        c["estimates"] += f.size
        c["recovered"] += int(np.count_nonzero(f & K.FLAG_RECOVERED))
        c["expanded"] += int(np.count_nonzero(f & K.FLAG_EXPANDED))
        c["edge"] += int(np.count_nonzero(f & K.FLAG_EDGE))
        c["zero_variance"] += int(np.count_nonzero(f & K.FLAG_ZERO_VARIANCE))
        c["outliers"] += int(np.count_nonzero(self.outlier))


def iter_track(blocks: Iterable[tuple[int, np.ndarray]], tracker: FrameTracker
               ) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]]:
    """Track blocks ``(first_frame, frames)`` in order; yield per block
    ``(first_frame, displacement_m, correlation, outlier, replaced)``, each
    ``(len(block), n_lines, n_windows)`` (``replaced`` None when nothing was)."""
    shape = (tracker.n_lines, tracker.grid.n_windows)
    for first, block in blocks:
        n = len(block)
        disp = np.empty((n,) + shape, np.float32)
        corr = np.empty((n,) + shape, np.float32)
        out = np.empty((n,) + shape, np.bool_)
        rep = None
        for i in range(n):
            if first + i == 0:
                tracker.start(block[0])
                disp[0], corr[0], out[0] = 0.0, 1.0, False
                continue
            disp[i], corr[i], out[i], r = tracker.step(block[i])
            if r is not None:
                rep = np.zeros((n,) + shape, np.bool_) if rep is None else rep
                rep[i] = r
        yield first, disp, corr, out, rep


def _check_rf(shape):
    if len(shape) != 3:
        raise ValueError(f"rf has shape {shape}, expected (n_frames, n_lines, n_samples)")
    if shape[0] < 2:
        raise ValueError(f"rf has {shape[0]} frame(s); tracking needs at least 2 frames")


def _collect(parts, n_frames, shape):
    disp = np.empty((n_frames,) + shape, np.float32)
    corr = np.empty((n_frames,) + shape, np.float32)
    out = np.empty((n_frames,) + shape, np.bool_)
    rep = None
    for first, d, c, o, r in parts:
        sl = slice(first, first + len(d))
        disp[sl], corr[sl], out[sl] = d, c, o
        if r is not None:
            rep = np.zeros((n_frames,) + shape, np.bool_) if rep is None else rep
            rep[sl] = r
    return disp, corr, out, rep


def track(rf, *, fs_hz: float, c_m_per_s: float, params: TrackingParams = TrackingParams(),
          start_depth_m: float = 0.0, frame_rate_hz: float = 1.0, lateral_m=None,
          probe_displacement_m=None) -> Displacements:
    """Track the axial displacement of every window of every A-line.

    Parameters
    ----------
    rf : (n_frames, n_lines, n_samples) array
        Beamformed RF, real; at least 2 frames.
    fs_hz : float
        Axial sampling frequency, in Hz.
    c_m_per_s : float
        Speed of sound, in m/s (axial sample spacing ``c / (2 fs)``).
    params : TrackingParams
    start_depth_m : float
        Depth of sample 0, in metres.
    frame_rate_hz : float
        Frames per second (for ``time_s``).
    lateral_m : (n_lines,) array, optional
        Lateral line positions, metres; default 0, 1, 2, ... x nothing (zeros).

    Returns
    -------
    Displacements
    """
    rf = np.asarray(rf)
    _check_rf(rf.shape)
    if not np.all(np.isfinite(rf)):
        raise ValueError("rf holds NaN or infinite samples; they must be finite")
    n_frames, n_lines, n_samples = rf.shape
    tracker = FrameTracker(params, n_lines, n_samples, fs_hz=fs_hz, c_m_per_s=c_m_per_s)
    blocks = ((i, rf[i:i + params.chunk_frames]) for i in range(0, n_frames,
                                                                params.chunk_frames))
    shape = (n_lines, tracker.grid.n_windows)
    disp, corr, out, rep = _collect(iter_track(blocks, tracker), n_frames, shape)
    lat = np.zeros(n_lines) if lateral_m is None else np.asarray(lateral_m, float)
    return Displacements(displacement_m=disp, correlation=corr, outlier=out,
                         depth_m=_depth(tracker.grid, start_depth_m),
                         time_s=np.arange(n_frames) / float(frame_rate_hz), lateral_m=lat,
                         frame_rate_hz=float(frame_rate_hz), params=params,
                         probe_displacement_m=probe_displacement_m, replaced=rep)


def _depth(grid: SampleGrid, start_depth_m: float) -> np.ndarray:
    # centre of window j: start_depth + (start_j + (W - 1) / 2) c / (2 fs)
    return start_depth_m + (grid.starts + (grid.window - 1) / 2.0) * grid.axial_step_m


def prefetch(chunks: Iterator):
    """Iterate ``chunks`` with the next item read in a background thread."""
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        it = iter(chunks)
        nxt = pool.submit(next, it, None)
        while True:
            item = nxt.result()
            if item is None:
                return
            nxt = pool.submit(next, it, None)
            yield item


def scan_tracker(scan, params: TrackingParams) -> FrameTracker:
    return FrameTracker(params, scan.n_lines, scan.n_samples,
                        fs_hz=scan.sampling_frequency_hz, c_m_per_s=scan.speed_of_sound_m_s)


def iter_track_scan(scan, params: TrackingParams = TrackingParams(), *, progress=None,
                    tracker: FrameTracker | None = None):
    """Stream ``scan`` (an RFScan) through the tracker block by block (see
    :func:`iter_track`), reading the next block while the current one is tracked; a
    progress bar counts frames (``progress``: None = when stderr is a terminal)."""
    from vibroelasto.io.progress import progress_bar

    tracker = scan_tracker(scan, params) if tracker is None else tracker
    with progress_bar(total=scan.n_frames, desc="track", unit="frame",
                      enabled=progress) as bar:
        for item in iter_track(prefetch(scan.iter_chunks(params.chunk_frames)), tracker):
            bar.update(len(item[1]))
            yield item


def track_scan(scan, params: TrackingParams = TrackingParams(), *,
               progress=None) -> Displacements:
    """Track an :class:`~vibroelasto.io.container.RFScan`, reading its frames in blocks of
    ``params.chunk_frames`` (the RF is never held whole in memory)."""
    _check_rf(scan.shape)
    tracker = scan_tracker(scan, params)
    shape = (scan.n_lines, tracker.grid.n_windows)
    parts = iter_track_scan(scan, params, progress=progress, tracker=tracker)
    disp, corr, out, rep = _collect(parts, scan.n_frames, shape)
    return Displacements(displacement_m=disp, correlation=corr, outlier=out,
                         depth_m=_depth(tracker.grid, scan.start_depth_m),
                         time_s=scan.time_s, lateral_m=scan.lateral_positions_m,
                         frame_rate_hz=float(scan.frame_rate_hz), params=params,
                         probe_displacement_m=scan.probe_displacement_m, replaced=rep,
                         source=scan.source)
