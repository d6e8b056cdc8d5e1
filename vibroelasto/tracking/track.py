"""The tracker: :class:`FrameTracker` (streaming state), :func:`track` (an array) and
:func:`iter_track_scan` (a file-backed scan, streamed in blocks of frames); the scan-level
function with the quality figures is :func:`vibroelasto.tracking.scan.track_scan`."""
from __future__ import annotations

import concurrent.futures
import functools
from typing import Iterable, Iterator

import numpy as np

from vibroelasto.tracking.params import (SampleGrid, TrackingParams, data_extent,
                                         sample_grid)
from vibroelasto.tracking.result import Displacements

# Numba and the kernels (``_kernels``, ``_regularised``) are imported where a tracker first
# runs them, so that importing this package (a command's --help, a notebook reading a
# product) loads neither.


@functools.cache
def _table() -> np.ndarray:
    """The band-limited estimator's interpolation table (``_kernels.sinc_table``)."""
    import vibroelasto.tracking._kernels as K

    return K.sinc_table()


class FrameTracker:
    """Streaming state: feed frames in order, get each frame's displacement from frame 0.

    In ``accumulate`` mode each window follows the tissue: it is placed in the previous
    frame where its tissue is now (start + rounded accumulated displacement), tracked to
    the next frame, and the increment added. In ``reference`` mode every frame is tracked
    against frame 0 with the windows fixed there. In both, the full search is centred on
    the previous estimate of the same window (the search follows the motion seen).
    """

    def __init__(self, params: TrackingParams, n_lines: int, n_samples: int, *,
                 sampling_frequency_hz: float, speed_of_sound_m_s: float,
                 extent: tuple[int, int] | None = None):
        self.params = params
        self.grid: SampleGrid = sample_grid(params, n_samples,
                                            sampling_frequency_hz=sampling_frequency_hz,
                                            speed_of_sound_m_s=speed_of_sound_m_s,
                                            extent=extent)
        shape = (n_lines, self.grid.n_windows)
        self.shape = shape
        self.n_lines, self.n_samples = n_lines, n_samples
        self.total = np.zeros(shape)          # samples, from frame 0
        self.prior = np.zeros(shape)          # last estimate: centre of the next search
        self._settings = self.grid.kernel_settings(params)
        import vibroelasto.tracking._kernels as K

        self._counts = np.zeros((n_lines, len(K.COUNTS)), np.int64)
        self._wait = np.zeros(n_lines, np.int64)   # frames before a line's next companding try
        self.regularised = 0        # line-frames whose regularised estimates were kept
        self.prev = None
        self.ref = None

    @property
    def counts(self) -> dict:
        """Totals so far: estimates, recovered (guided search redone in full), expanded
        (search range widened), edge, zero_variance, outliers; regularised (line-frames
        whose regularised estimates replaced the search's)."""
        import vibroelasto.tracking._kernels as K

        out = dict(zip(K.COUNTS, (int(v) for v in self._counts.sum(axis=0))))
        out["regularised"] = self.regularised
        return out

    def start(self, frame0: np.ndarray) -> None:
        self.prev = np.ascontiguousarray(frame0, dtype=np.float32)
        self.ref = self.prev

    def step(self, frame: np.ndarray):
        """Track one more frame; returns its (displacement_m from frame 0 (float32),
        correlation, outlier, replaced), each (n_lines, n_windows)."""
        out = self.new_outputs(1)
        self.step_block(np.asarray(frame)[None], *out)
        return tuple(o[0] for o in out)

    def new_outputs(self, n_frames: int):
        """Empty (displacement_m, correlation, outlier, replaced) for ``n_frames``."""
        shape = (n_frames,) + self.shape
        return (np.empty(shape, np.float32), np.empty(shape, np.float32),
                np.empty(shape, np.bool_), np.empty(shape, np.bool_))

    def step_block(self, block: np.ndarray, disp_out, rho_out, outlier_out,
                   replaced_out) -> None:
        """Track the frames of ``block`` (n, n_lines, n_samples), the next ones in order,
        into the given (n, n_lines, n_windows) arrays. int16 blocks are converted line by
        line inside the kernel; other types are converted to float32 first."""
        block = np.asarray(block)
        if len(block) == 0:
            return
        import vibroelasto.tracking._regularised as R

        how = self.params.regularisation
        saved = (self.total.copy(), self.prior.copy(), self._wait.copy(),
                 self._counts.copy(), self.prev)
        self._search(block, disp_out, rho_out, outlier_out, replaced_out)
        if how == "off" or not (how == "always" or any(
                R.needs_regularising(o).any() for o in outlier_out)):
            return
        # lines to redo: the search again frame by frame from the block's start (in
        # accumulate mode a frame's windows sit where the frames before put them), each
        # frame's lines that need it redone before the next frame
        (self.total, self.prior, self._wait, self._counts, self.prev) = saved
        for k in range(len(block)):
            before, pre = self.total.copy(), (self.prev if self.params.mode == "accumulate"
                                               else self.ref)
            outs = (disp_out[k:k + 1], rho_out[k:k + 1], outlier_out[k:k + 1],
                    replaced_out[k:k + 1])
            self._search(block[k:k + 1], *outs)
            need = (np.ones(self.n_lines, bool) if how == "always" else
                    R.needs_regularising(outlier_out[k]))
            for li in np.flatnonzero(need):
                self._regularise(li, pre, np.asarray(block[k], np.float32), before,
                                 *(o[0] for o in outs))

    def _search(self, block, disp_out, rho_out, outlier_out, replaced_out) -> None:
        """The NCC search (the Numba kernel) over ``block``; ``self.prev`` its last frame."""
        import numba

        import vibroelasto.tracking._kernels as K

        block16, block = _kernel_blocks(block, self.shape[0], self.n_samples)
        # as many kernel threads as Numba threads (numba.set_num_threads)
        K.track_block(self._settings, numba.get_num_threads(), prev=self.prev,
                      block=block, block16=block16, ref=self.ref, base=self.grid.starts,
                      total=self.total, prior=self.prior, table=_table(), disp_out=disp_out,
                      rho_out=rho_out, outlier_out=outlier_out, replaced_out=replaced_out,
                      counts=self._counts, wait=self._wait)
        last = block16[-1] if len(block16) else block[-1]
        self.prev = np.array(last, np.float32)

    def _increment(self, disp_frame, before):
        """The frame's estimates in samples: increments from the previous frame
        (accumulate) or displacements from frame 0 (reference)."""
        d = np.asarray(disp_frame, np.float64) / self.grid.axial_step_m
        return d - before if self.params.mode == "accumulate" else d

    def _regularise(self, li, pre, post, before, disp, rho, outlier, replaced) -> None:
        """Line ``li`` of one frame by the regularised estimator (``pre`` the frame it is
        tracked from, ``post`` the frame, ``before`` the totals before the frame, the
        other arguments the frame's outputs); kept where it flags at most ``R.KEEP_GAIN``
        of the windows the search flagged (the strain explains the failure; a patch of
        noise, which no path repairs, keeps the search's estimates)."""
        import vibroelasto.tracking._kernels as K
        import vibroelasto.tracking._regularised as R

        g, p = self.grid, self.params
        acc = p.mode == "accumulate"
        if acc:
            pos = g.starts + np.rint(before[li]).astype(np.int64)
            starts = np.clip(pos, 0, self.n_samples - g.window)
        else:
            pos = starts = g.starts
        inc = self._increment(disp[li], before[li])
        lines = slice(max(0, li - 1), li + 2)
        # the first window's band: the search's estimate there +- the full search's range
        shift, r, bad = R.regularise_line(pre[lines], post[lines], starts, window=g.window,
                                          step=g.step, centre=inc[0], half=g.half,
                                          min_rho=p.min_correlation, jump=g.jump,
                                          centre_line=li - lines.start)
        bad |= pos != starts                      # the window's tissue has left the line
        if bad.sum() > R.KEEP_GAIN * outlier[li].sum():
            return
        if p.replace_outliers and bad.any():
            good = np.flatnonzero(~bad)
            if good.size:
                shift[bad] = np.interp(np.flatnonzero(bad), good, shift[good])
            else:
                shift[bad] = (self.total[li] - before[li] if acc else self.total[li])[bad]
        self._counts[li, K.COUNTS.index("outliers")] += int(bad.sum()) - int(outlier[li].sum())
        self.regularised += 1
        self.total[li] = before[li] + shift if acc else shift
        self.prior[li] = shift
        disp[li] = (self.total[li] * g.axial_step_m).astype(np.float32)
        rho[li] = r
        outlier[li] = bad
        replaced[li] = p.replace_outliers & bad


def _kernel_blocks(block, n_lines, n_samples):
    """(int16 block, float32 block) for the kernel: the block in the one that fits it
    (native-order int16 as it is, anything else converted to float32), the other empty."""
    block = np.asarray(block)
    if block.dtype == np.int16:
        return (np.ascontiguousarray(block),
                np.empty((0, n_lines, n_samples), np.float32))
    return (np.empty((0, n_lines, n_samples), np.int16),
            np.ascontiguousarray(block, dtype=np.float32))


def iter_track(blocks: Iterable[tuple[int, np.ndarray]], tracker: FrameTracker
               ) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]]:
    """Track blocks ``(first_frame, frames)`` in order; yield per block
    ``(first_frame, displacement_m, correlation, outlier, replaced)``, each
    ``(len(block), n_lines, n_windows)`` (``replaced`` None unless
    ``params.replace_outliers``)."""
    replace = tracker.params.replace_outliers
    for first, block in blocks:
        block = np.asarray(block)
        disp, corr, out, rep = tracker.new_outputs(len(block))
        if first == 0:
            tracker.start(block[0])
            disp[0], corr[0], out[0], rep[0] = 0.0, 1.0, False, False
            tracker.step_block(block[1:], disp[1:], corr[1:], out[1:], rep[1:])
        else:
            tracker.step_block(block, disp, corr, out, rep)
        yield first, disp, corr, out, (rep if replace else None)


def check_rf(shape):
    """Refuse RF that is not ``(n_frames, n_lines, n_samples)`` with 2 frames or more."""
    if len(shape) != 3:
        raise ValueError(f"rf has shape {shape}, expected (n_frames, n_lines, n_samples)")
    if shape[0] < 2:
        raise ValueError(f"rf has {shape[0]} frame(s); tracking needs at least 2 frames")


def collect(parts, n_frames, shape, tally=None):
    """The blocks ``parts`` of :func:`iter_track` gathered into whole arrays (each block
    added to ``tally`` on the way)."""
    disp = np.empty((n_frames,) + shape, np.float32)
    corr = np.empty((n_frames,) + shape, np.float32)
    out = np.empty((n_frames,) + shape, np.bool_)
    rep = None
    for first, d, c, o, r in parts:
        if tally is not None:
            tally.update(first, d, c, o)
        sl = slice(first, first + len(d))
        disp[sl], corr[sl], out[sl] = d, c, o
        if r is not None:
            rep = np.zeros((n_frames,) + shape, np.bool_) if rep is None else rep
            rep[sl] = r
    return disp, corr, out, rep


def track(rf, *, sampling_frequency_hz: float, speed_of_sound_m_s: float,
          params: TrackingParams = TrackingParams(),
          start_depth_m: float = 0.0, frame_rate_hz: float = 1.0, lateral_m=None,
          probe_displacement_m=None, probe_acceleration_m_s2=None, probe_force_n=None,
          line_pitch_m: float | None = None) -> Displacements:
    """Track the axial displacement of every window of every A-line.

    Parameters
    ----------
    rf : (n_frames, n_lines, n_samples) array
        Beamformed RF, real; at least 2 frames.
    sampling_frequency_hz : float
        Axial sampling frequency, in Hz.
    speed_of_sound_m_s : float
        Speed of sound, in m/s (axial sample spacing ``c / (2 fs)``).
    params : TrackingParams
    start_depth_m : float
        Depth of sample 0, in metres.
    frame_rate_hz : float
        Frames per second (for ``time_s``).
    lateral_m : (n_lines,) array, optional
        Lateral line positions, metres; default 0, 1, 2, ... x nothing (zeros).
    probe_displacement_m, probe_acceleration_m_s2, probe_force_n : (n_frames,) arrays, optional
        The scan's external probe records (metres; m/s^2; newtons), carried into the
        result.
    line_pitch_m : float, optional
        Distance between neighbouring lines, in metres, for ``params.lateral`` (default:
        the spacing of ``lateral_m``).

    Returns
    -------
    Displacements
        Without the scan-level quality figures (``quality`` None), which need the scan's
        metadata: :func:`~vibroelasto.tracking.track_scan` measures them.

    Examples
    --------
    A shift of 3 samples imposed between two frames is found (construction):

    >>> import numpy as np
    >>> from vibroelasto.testing import example_rf
    >>> from vibroelasto.tracking import track
    >>> rf = example_rf(n_frames=4, n_lines=2, n_samples=1024)   # frame k: shifted by k
    >>> d = track(rf, sampling_frequency_hz=40e6, speed_of_sound_m_s=1540.0)
    >>> step = 1540.0 / (2 * 40e6)                                 # one sample, in metres
    >>> round(float(np.median(d.displacement_m[3])) / step, 2)
    3.0
    """
    rf = np.asarray(rf)
    check_rf(rf.shape)
    if not np.all(np.isfinite(rf)):
        raise ValueError("rf holds NaN or infinite samples; they must be finite")
    n_frames, n_lines, n_samples = rf.shape
    tracker = FrameTracker(params, n_lines, n_samples,
                           sampling_frequency_hz=sampling_frequency_hz,
                           speed_of_sound_m_s=speed_of_sound_m_s, extent=data_extent(rf[0]))
    blocks = ((i, rf[i:i + params.chunk_frames]) for i in range(0, n_frames,
                                                                params.chunk_frames))
    shape = (n_lines, tracker.grid.n_windows)
    disp, corr, out, rep = collect(iter_track(blocks, tracker), n_frames, shape)
    lat = np.zeros(n_lines) if lateral_m is None else np.asarray(lateral_m, float)
    lateral = None
    if params.lateral:
        if line_pitch_m is None:
            steps = np.diff(lat)
            if n_lines < 2 or not np.all(steps > 0):
                raise ValueError("lateral=True needs the line pitch: pass line_pitch_m "
                                 "(metres) or lateral_m (increasing line positions)")
            line_pitch_m = float(np.median(steps))
        lateral = lateral_for(rf, disp, tracker.grid, params, line_pitch_m)
    return Displacements(displacement_m=disp, correlation=corr, outlier=out,
                         lateral_displacement_m=lateral,
                         depth_m=window_depth_m(tracker.grid, start_depth_m),
                         time_s=np.arange(n_frames) / float(frame_rate_hz), lateral_m=lat,
                         frame_rate_hz=float(frame_rate_hz), params=params,
                         probe_displacement_m=probe_displacement_m,
                         probe_acceleration_m_s2=probe_acceleration_m_s2,
                         probe_force_n=probe_force_n, replaced=rep)


def lateral_for(rf, displacement_m, grid: SampleGrid, params: TrackingParams,
                line_pitch_m: float) -> np.ndarray:
    """The lateral displacement of the windows tracked into ``displacement_m`` (``rf`` an
    array or an RFScan), :func:`~vibroelasto.tracking.lateral_motion.lateral_displacement`."""
    from vibroelasto.tracking.lateral_motion import lateral_displacement

    return lateral_displacement(rf, displacement_m, starts=grid.starts, window=grid.window,
                                axial_step_m=grid.axial_step_m, line_pitch_m=line_pitch_m,
                                mode=params.mode)


def lateral_stream(rf, grid: SampleGrid, params: TrackingParams, line_pitch_m: float):
    """:func:`lateral_for` block by block of the tracked frames
    (:class:`~vibroelasto.tracking.lateral_motion.LateralStream`), for a streamed scan."""
    from vibroelasto.tracking.lateral_motion import LateralStream

    return LateralStream(rf, starts=grid.starts, window=grid.window,
                         axial_step_m=grid.axial_step_m, line_pitch_m=line_pitch_m,
                         mode=params.mode)


def window_depth_m(grid: SampleGrid, start_depth_m: float) -> np.ndarray:
    """Depth of each window centre in frame 0, in metres."""
    # centre of window j: start_depth + (start_j + (W - 1) / 2) c / (2 fs)
    return start_depth_m + (grid.starts + (grid.window - 1) / 2.0) * grid.axial_step_m


def prefetch(chunks: Iterator):
    """Iterate ``chunks`` with the next item read in a background thread."""
    def read(it):
        # a block that is neither int16 nor float32 is converted to float32 here, in the
        # reader thread (the kernel converts int16 line by line itself)
        item = next(it, None)
        if item is None or item[1].dtype in (np.int16, np.float32):
            return item
        return item[0], np.asarray(item[1], np.float32)

    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        it = iter(chunks)
        nxt = pool.submit(read, it)
        while True:
            item = nxt.result()
            if item is None:
                return
            nxt = pool.submit(read, it)
            yield item


def scan_tracker(scan, params: TrackingParams) -> FrameTracker:
    """The tracker of ``scan``, its windows inside the samples its first frame holds
    (:func:`~vibroelasto.tracking.params.data_extent`)."""
    return FrameTracker(params, scan.n_lines, scan.n_samples,
                        sampling_frequency_hz=scan.sampling_frequency_hz,
                        speed_of_sound_m_s=scan.speed_of_sound_m_s,
                        extent=data_extent(scan.frames(0, 1)[0]))


def iter_track_scan(scan, params: TrackingParams = TrackingParams(), *, progress=None,
                    tracker: FrameTracker | None = None):
    """Stream ``scan`` (an RFScan) through the tracker block by block (see
    :func:`iter_track`), reading the next block while the current one is tracked; a
    progress bar counts frames (``progress``: None = when stderr is a terminal)."""
    from vibroelasto._util.progress import progress_bar

    tracker = scan_tracker(scan, params) if tracker is None else tracker
    with progress_bar(total=scan.n_frames, desc="track", unit="frame",
                      enabled=progress) as bar:
        for item in iter_track(prefetch(scan.iter_chunks(params.chunk_frames)), tracker):
            bar.update(len(item[1]))
            yield item


def warm_up() -> None:
    """Load the compiled tracking kernel (compiled once on the first run after an install,
    then read from Numba's on-disk cache), so that a timed run measures tracking alone."""
    import vibroelasto.tracking._kernels as K

    K.warm_up()
