"""Tracking parameters (physical units) and their conversion to samples."""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vibroelasto._util.limits import check_ceiling
from vibroelasto._util.validate import check_integer, check_option, check_positive, check_range
from vibroelasto.errors import ConfigError

if TYPE_CHECKING:
    from vibroelasto.tracking._kernels import TrackSettings

# The kernel's own constants, restated so that parameters (and every command's --help)
# load without Numba; tests/tracking/test_params.py holds them equal to the kernel's.
# (They are not imported into the kernel from here: Numba's cache of a kernel goes stale
# only when the kernel's own file changes.)
#: The sub-sample estimators, in the order of the kernel's codes (``_kernels.ESTIMATORS``).
ESTIMATORS = ("none", "parabolic", "cosine", "sinc")
#: Half-width in lags of the band-limited estimator (``_kernels.SINC_HALF``).
SINC_HALF = 3

MODES = ("accumulate", "reference")
#: When the regularised estimator (``tracking._regularised``) redoes a line and frame.
REGULARISATIONS = ("auto", "always", "off")
#: Samples left free at each end of a line (the band-limited estimator's half-width + 1).
EDGE_SAMPLES = SINC_HALF + 1


@dataclass(frozen=True)
class TrackingParams:
    """Windowed normalized cross-correlation along A-lines.

    Parameters
    ----------
    window_m : float
        Axial length of the correlation window, in metres (1.5 mm is 78 samples at
        40 MHz and 1540 m/s, about five wavelengths at 5 MHz).
    overlap : float
        Fraction of a window shared with the next one, in [0, 1).
    search_m : float
        Half-range of the full search, in metres, around the predicted displacement
        (the previous frame's estimate of the same window). > 0.
    max_search_m : float
        Largest half-range the full search widens to (doubling) while its peak sits on
        the edge of the range, in metres; the search follows motion larger than
        ``search_m``. >= ``search_m``.
    guided : bool
        Prior-guided search: each window after the first of a line searches only
        ``guided_m`` either side of the estimate of the window above; a full search
        recovers wherever the guided peak is below ``recovery_correlation`` or on the
        edge of its range.
    guided_m : float
        Half-range of the guided search, in metres (60 um = 3 samples at 40 MHz).
    recovery_correlation : float
        Peak NCC below which a guided estimate is redone with a full search, in [0, 1].
    subsample : str
        Sub-sample estimator: ``"sinc"`` (band-limited interpolation of the correlation,
        maximised; the least biased), ``"cosine"`` (cosine fit of three points),
        ``"parabolic"`` (parabola through three points; biased towards integer lags) or
        ``"none"``.
    mode : str
        ``"accumulate"``: frame-to-frame tracking of windows that follow the tissue,
        summed from frame 0; ``"reference"``: every frame against frame 0.
    min_correlation : float
        An estimate whose peak NCC is below this is flagged as an outlier, in [0, 1].
    jump_m : float
        An estimate further than this, in metres, from the median of its two neighbours
        either side on the line (the frame-to-frame increment in accumulate mode) is
        flagged as an outlier (a break of continuity).
    replace_outliers : bool
        Replace flagged estimates by linear interpolation of their unflagged neighbours on
        the line (they stay flagged in ``Displacements.outlier`` and are recorded in
        ``Displacements.replaced``). On by default: a window the tracker flags (lost near
        the moving probe face, a false peak) would otherwise enter the element
        compressions, whose sum is the transfer functions' reference signal, and one lost
        window spoils the coherence of its whole line. False keeps them as measured.
    chunk_frames : int
        Frames read from the file per block when streaming.
    regularisation : str
        The regularised estimator for large strain (dynamic programming along the line over
        displacement and local stretch, :mod:`~vibroelasto.tracking._regularised`):
        ``"auto"`` redoes a line and frame with it where the search flags more than 10 %
        of its windows, and keeps it where it flags at most half as many windows;
        ``"always"`` does so on every line and frame (slow); ``"off"``: the search alone.
    lateral : bool
        Also estimate the lateral displacement of every window (sub-pitch, by NCC of the
        window over its neighbouring lines; :mod:`~vibroelasto.tracking.lateral_motion`),
        ``Displacements.lateral_displacement_m``. Off by default (its cost).

    Examples
    --------
    >>> from vibroelasto.tracking import TrackingParams
    >>> TrackingParams(window_m=2e-3).window_m
    0.002
    >>> TrackingParams(overlap=1.0)
    Traceback (most recent call last):
    ...
    vibroelasto.errors.ConfigError: overlap=1.0 must be in [0, 1)
    """
    window_m: float = 1.5e-3
    overlap: float = 0.5
    search_m: float = 0.3e-3
    max_search_m: float = 1.5e-3
    guided: bool = True
    guided_m: float = 60e-6
    recovery_correlation: float = 0.75
    subsample: str = "sinc"
    mode: str = "accumulate"
    min_correlation: float = 0.5
    jump_m: float = 50e-6
    replace_outliers: bool = True
    chunk_frames: int = 16
    regularisation: str = "auto"
    lateral: bool = False

    def __post_init__(self):
        for name in ("window_m", "search_m", "max_search_m", "guided_m", "jump_m"):
            check_positive(name, getattr(self, name), fix="a length in metres"
                           + (" (a zero search range cannot follow any motion)"
                              if "search" in name or name == "guided_m" else ""))
            check_ceiling(name, getattr(self, name), "track_length_m",
                          fix="a length in metres")
        check_range("overlap", self.overlap, 0.0, 1.0, hi_open=True)
        if self.max_search_m < self.search_m:
            raise ConfigError(f"max_search_m={self.max_search_m!r} must be >= "
                              f"search_m={self.search_m!r}")
        if self.guided and self.guided_m > self.max_search_m:
            raise ConfigError(f"guided_m={self.guided_m!r} must be <= max_search_m="
                              f"{self.max_search_m!r}: the guided search is the narrow one "
                              "(60 um by default); widen max_search_m or narrow guided_m")
        for name in ("recovery_correlation", "min_correlation"):
            check_range(name, getattr(self, name), 0.0, 1.0)
        for name in ("guided", "replace_outliers", "lateral"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ConfigError(f"{name}={getattr(self, name)!r} must be true or false")
        check_option("subsample", self.subsample, ESTIMATORS)
        check_option("mode", self.mode, MODES)
        check_option("regularisation", self.regularisation, REGULARISATIONS)
        check_integer("chunk_frames", self.chunk_frames, minimum=1)
        check_ceiling("chunk_frames", self.chunk_frames, "track_chunk_frames")

    def attrs(self) -> dict:
        """The parameters as HDF5 attributes (``tracking_<name>``)."""
        return {f"tracking_{k}": v for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class SampleGrid:
    """The parameters in samples for one RF geometry."""
    window: int
    step: int
    n_windows: int
    starts: object            # (n_windows,) int64, window starts on the line
    half: int                 # full-search half-range
    max_half: int
    guided_half: int          # 0 when the guided search is off
    jump: float               # samples
    axial_step_m: float

    def kernel_settings(self, params: TrackingParams) -> TrackSettings:
        """The tracking kernel's scalars for this grid and ``params``, each of the type
        its field states (so that every tracker uses the one compiled kernel)."""
        from vibroelasto.tracking._kernels import ESTIMATORS as CODES, TrackSettings

        return TrackSettings(
            window=int(self.window), half=int(self.half), max_half=int(self.max_half),
            guided_half=int(self.guided_half),
            recovery_rho=float(params.recovery_correlation),
            min_rho=float(params.min_correlation), jump=float(self.jump),
            axial_step_m=float(self.axial_step_m), estimator=int(CODES[params.subsample]),
            accumulate=params.mode == "accumulate", replace=bool(params.replace_outliers))


def data_extent(frame) -> tuple[int, int]:
    """``(start, stop)``: the samples of a frame ``(n_lines, n_samples)`` between its first
    and last sample that is not exactly zero on some line. Scanners pad a line beyond the
    depth they acquired (and some blank its start) with zeros: no tissue is there to
    track, and a window straddling the edge of the data correlates its few echoes with
    nothing. The whole line where the frame is all zeros."""
    frame = np.asarray(frame)
    live = np.flatnonzero(np.any(frame != 0, axis=0))
    if live.size == 0:
        return 0, frame.shape[-1]
    return int(live[0]), int(live[-1]) + 1


def sample_grid(params: TrackingParams, n_samples: int, *, sampling_frequency_hz: float,
                speed_of_sound_m_s: float, extent: tuple[int, int] | None = None
                ) -> SampleGrid:
    """Convert ``params`` to samples for lines of ``n_samples`` samples.

    ``extent``: the samples ``(start, stop)`` that hold data (:func:`data_extent` of the
    first frame); windows are placed inside it, where it is at least a window and the
    edge margins long (else over the whole line)."""
    dz = speed_of_sound_m_s / (2.0 * sampling_frequency_hz)   # axial sample spacing c / (2 fs)
    w = int(round(params.window_m / dz))
    if w < 4:
        raise ValueError(f"window_m={params.window_m!r} is {w} samples at {dz * 1e6:.3g} um "
                         "per sample; use a window of at least 4 samples")
    if w > n_samples:
        raise ValueError(f"window_m={params.window_m!r} is {w} samples, longer than the line "
                         f"({n_samples} samples = {n_samples * dz * 1e3:.3g} mm); use a "
                         "shorter window")
    step = max(1, int(round(w * (1.0 - params.overlap))))
    first, stop = (0, n_samples) if extent is None else (int(extent[0]), int(extent[1]))
    if stop - first < w + 2 * EDGE_SAMPLES:
        first, stop = 0, n_samples
    span = stop - first
    # the first window starts EDGE_SAMPLES into the data (and the last ends as far from
    # its end), so that a window at rest still has the neighbouring lags the sub-sample
    # estimators need
    margin = EDGE_SAMPLES if span - w >= 2 * EDGE_SAMPLES else 0
    n_win = (span - w - 2 * margin) // step + 1
    half = int(round(params.search_m / dz))
    if half < 1:
        raise ValueError(f"search_m={params.search_m!r} is less than half a sample "
                         f"({dz * 1e6:.3g} um); the search range would be zero")
    max_half = max(half, int(round(params.max_search_m / dz)))
    guided_half = max(1, int(round(params.guided_m / dz))) if params.guided else 0
    return SampleGrid(window=w, step=step, n_windows=n_win,
                      starts=first + margin + np.arange(n_win, dtype=np.int64) * step,
                      half=half,
                      max_half=max_half, guided_half=guided_half,
                      jump=params.jump_m / dz, axial_step_m=dz)
