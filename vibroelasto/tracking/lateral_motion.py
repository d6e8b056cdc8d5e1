"""Lateral displacement of every window, to a fraction of the line pitch.

Neighbouring A-lines see overlapping beams, so the RF of a window correlates with the
lines beside it and the peak of that correlation across lines sits where the tissue slid.
For each window of each line and frame pair, the RF block of ``LINES`` lines around the
line (the window's samples, placed where the axial tracker put its tissue) is compared
by zero-mean NCC with the blocks of the next frame ``-MAX_LAG .. MAX_LAG`` lines across,
each at the best of ``+-AXIAL_SLACK`` samples about the tracked axial increment; a
parabola through the best lateral lag and its neighbours gives the sub-pitch estimate.
Frame-to-frame increments are summed from frame 0, as the axial ones are.

Accuracy on speckle slid by known fractions of the pitch (``tests/tracking``; 0.2 mm
pitch, 0.3 mm beam): see docs/tracking.md.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

#: Lines in the block around a window (odd).
LINES = 3
#: Largest lateral lag searched, in lines, per frame pair.
MAX_LAG = 2
#: Axial lags either side of the tracked increment, samples.
AXIAL_SLACK = 1


@nb.njit(cache=True, fastmath=True)
def _block_ncc(pre, post, l0, l1, shift, s, d, w):
    """NCC of pre[l0:l1, s:s+w] with post[l0+shift:l1+shift, s+d:s+d+w] (zero-mean over
    the block), the block narrowed to the lines both frames have at this shift; -2 where
    none is left or the window leaves the line."""
    n_lines, n = pre.shape
    l0 = max(l0, -shift)
    l1 = min(l1, n_lines - shift)
    if l1 <= l0 or s < 0 or s + w > n or s + d < 0 or s + d + w > n:
        return -2.0
    m = (l1 - l0) * w
    sa = 0.0
    sb = 0.0
    for q in range(l0, l1):
        for i in range(w):
            sa += pre[q, s + i]
            sb += post[q + shift, s + d + i]
    ma, mb = sa / m, sb / m
    num = 0.0
    ea = 0.0
    eb = 0.0
    for q in range(l0, l1):
        for i in range(w):
            a = pre[q, s + i] - ma
            b = post[q + shift, s + d + i] - mb
            num += a * b
            ea += a * a
            eb += b * b
    if ea <= 0.0 or eb <= 0.0:
        return -2.0
    return num / math.sqrt(ea * eb)


@nb.njit(cache=True)
def pair_lateral(pre, post, starts, axial, w, half_lines, max_lag, slack, out):
    """Lateral increment (lines) of every window from ``pre`` to ``post`` (``(n_lines,
    n_samples)`` float32): ``starts`` ``(n_lines, n_windows)`` the windows' starts in
    ``pre``, ``axial`` the same shape the axial increments (samples); into ``out``
    (NaN where no lag has a neighbour on both sides)."""
    n_lines = pre.shape[0]
    n_win = starts.shape[1]
    r = np.empty(2 * max_lag + 1)
    for li in range(n_lines):
        l0 = max(0, li - half_lines)
        l1 = min(n_lines, li + half_lines + 1)
        for j in range(n_win):
            s = starts[li, j]
            d0 = int(round(axial[li, j]))
            for k in range(2 * max_lag + 1):
                best = -2.0
                for dd in range(d0 - slack, d0 + slack + 1):
                    v = _block_ncc(pre, post, l0, l1, k - max_lag, s, dd, w)
                    if v > best:
                        best = v
                r[k] = best
            kb = 0
            for k in range(2 * max_lag + 1):
                if r[k] > r[kb]:
                    kb = k
            if kb == 0 or kb == 2 * max_lag or r[kb - 1] < -1.5 or r[kb + 1] < -1.5:
                out[li, j] = np.nan
                continue
            den = r[kb - 1] - 2.0 * r[kb] + r[kb + 1]
            frac = 0.0
            if den < 0.0:
                frac = min(max(0.5 * (r[kb - 1] - r[kb + 1]) / den, -0.5), 0.5)
            out[li, j] = kb - max_lag + frac


def lateral_displacement(rf, displacement_m, *, starts, window: int, axial_step_m: float,
                         line_pitch_m: float, mode: str = "accumulate") -> np.ndarray:
    """The lateral displacement ``(n_frames, n_lines, n_windows)`` of every window from
    frame 0, in metres (+ towards larger line index), from the RF ``(n_frames, n_lines,
    n_samples)`` (an array, or an RFScan: read frame by frame) and the tracked axial
    ``displacement_m`` (the shape of the result).

    ``starts``: the windows' starts in frame 0 (``SampleGrid.starts``); ``mode``: the
    tracking mode (``"accumulate"``: frame to frame, windows where their tissue is;
    ``"reference"``: every frame against frame 0). A window whose increment cannot be
    estimated (its best lag the last one searched) takes the median increment of its
    line, or 0. :class:`LateralStream` gives the same numbers block by block of frames.

    Measured on speckle slid by known fractions of the pitch:
    ``tests/tracking/test_lateral_motion.py``.
    """
    stream = LateralStream(rf, starts=starts, window=window, axial_step_m=axial_step_m,
                           line_pitch_m=line_pitch_m, mode=mode)
    return stream.block(0, displacement_m)


class LateralStream:
    """:func:`lateral_displacement` block by block of frames, in order: ``block(first,
    displacement_m)`` takes the axial displacement of frames ``first : first + len(..)``
    (the blocks the tracker yields) and returns their lateral displacement, in metres;
    it keeps the previous frame and its displacement between blocks, so the RF is read
    once more, frame by frame, and memory stays that of one block."""

    def __init__(self, rf, *, starts, window: int, axial_step_m: float,
                 line_pitch_m: float, mode: str = "accumulate"):
        self._frame = ((lambda k: np.ascontiguousarray(rf.frames(k, k + 1)[0], np.float32))
                       if hasattr(rf, "frames") else
                       (lambda k: np.ascontiguousarray(np.asarray(rf[k]), np.float32)))
        self.starts = np.asarray(starts, np.int64)
        self.window, self.mode = int(window), mode
        self.axial_step_m, self.line_pitch_m = float(axial_step_m), float(line_pitch_m)
        self._next = 0            # the next frame expected
        self._ref = self._pre = None
        self._disp_prev = None    # samples, frame _next - 1
        self._out_prev = None     # lines, frame _next - 1

    def block(self, first: int, displacement_m) -> np.ndarray:
        if first != self._next:
            raise ValueError(f"block at frame {first}: LateralStream takes the frames in "
                             f"order, frame {self._next} next")
        disp = np.asarray(displacement_m, np.float64) / self.axial_step_m       # samples
        n, n_lines, _ = disp.shape
        base = np.broadcast_to(self.starts, (n_lines, len(self.starts)))
        out = np.zeros(disp.shape)
        inc = np.empty(disp.shape[1:])
        for i in range(n):
            k = first + i
            if k == 0:
                self._ref = self._pre = self._frame(0)
                self._disp_prev, self._out_prev = disp[0], out[0]
                continue
            post = self._frame(k)
            ns = post.shape[1]
            if self.mode == "accumulate":
                pre = self._pre
                pos = base + np.rint(self._disp_prev).astype(np.int64)
                axial = disp[i] - self._disp_prev
            else:
                pre, pos, axial = self._ref, base.copy(), disp[i]
            pos = np.clip(pos, 0, ns - self.window)
            pair_lateral(pre, post, np.ascontiguousarray(pos), np.ascontiguousarray(axial),
                         self.window, LINES // 2, MAX_LAG, AXIAL_SLACK, inc)
            bad = ~np.isfinite(inc)
            if bad.any():
                med = np.nanmedian(np.where(bad.all(axis=1, keepdims=True), 0.0, inc), axis=1)
                inc = np.where(bad, med[:, None], inc)
            out[i] = (self._out_prev if self.mode == "accumulate" else 0.0) + inc
            self._pre, self._disp_prev, self._out_prev = post, disp[i], out[i]
        self._next = first + n
        return (out * self.line_pitch_m).astype(np.float32)
