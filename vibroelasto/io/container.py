"""The one RF container every reader returns: :class:`RFScan`.

RF is ``(n_frames, n_lines, n_samples)``: beamformed A-lines, axial samples contiguous.
The array may live in a file (an HDF5 dataset, a memory map): it is read in blocks of
frames on demand, so opening a multi-GB scan costs almost nothing. Every block read
through :meth:`RFScan.frames` is checked to hold finite samples.
"""
from __future__ import annotations

import contextlib
import contextvars
import dataclasses
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from vibroelasto._util.validate import check_all_finite, check_positive, check_range
from vibroelasto.errors import (ConfigError, CorruptFileError, InputError, PhysicalRangeError,
                                SchemaError)
from vibroelasto.io.guard import PROGRAMMING_ERRORS, input_error
from vibroelasto.io.limits import check_array_bytes

#: Sample types an RF container accepts (real integers and floats).
RF_DTYPE_KINDS = "iuf"
SPEED_OF_SOUND_RANGE_M_S = (1000.0, 2000.0)
#: Plausible axial sampling frequencies: 100 kHz (an axial step of 7.7 mm, coarser than any
#: RF) to 10 GHz (beyond any ultrasound acquisition, acoustic microscopes included). A value
#: outside is a unit or file error, refused at read time rather than blamed on a window.
SAMPLING_FREQUENCY_RANGE_HZ = (1e5, 1e10)
#: Plausible frame rates, Hz: from a frame every 1000 s to plane-wave imaging's fastest
#: (the identification's filters and spectra grow with the rate or its inverse).
FRAME_RATE_RANGE_HZ = (1e-3, 1e5)
#: Plausible distances between neighbouring lines, metres: 1 um (a microscope's) to 1 cm
#: (an array's whole aperture is a few centimetres). Beyond, the value is in other units.
LINE_PITCH_RANGE_M = (1e-6, 1e-2)
#: Largest |sample| accepted: squared and summed over a window in float32 (largest finite
#: 3.4e38) a sample of 1e15 still leaves room for windows of 3e8 samples, while 4e34, a
#: finite float32, overflows to inf and then NaN. No acquisition writes such values.
RF_SAMPLE_LIMIT = 1e15
#: Largest plausible |value| of the external probe records: a hand-held probe moves by
#: millimetres (5 cm is already an arm's swing), its accelerometer sees well under
#: 2000 m/s^2 (200 g, a drop onto a hard floor), and a hand presses it onto the skin with
#: newtons, tens at most (200 N is the weight of 20 kg). Beyond these the record is in
#: other units.
PROBE_DISPLACEMENT_LIMIT_M = 0.05
PROBE_ACCELERATION_LIMIT_M_S2 = 2000.0
PROBE_FORCE_LIMIT_N = 200.0
#: The records of the probe's motion (the MSD methods' ``probe="external"``).
PROBE_MOTION_RECORD_FIELDS = ("probe_displacement_m", "probe_acceleration_m_s2")
#: The external probe records an RF scan may carry, ``(n_frames,)`` each, + into the tissue:
#: the motion records and the force sensor's ``probe_force_n`` (the total force the probe
#: face applies to the tissue, newtons).
PROBE_RECORD_FIELDS = PROBE_MOTION_RECORD_FIELDS + ("probe_force_n",)
#: Each record's plausible range: (limit, unit, the fix the error names).
_PROBE_RECORD_RULES = {
    "probe_displacement_m": (PROBE_DISPLACEMENT_LIMIT_M, "m", "metres-sized motion: is "
                             "the record in mm or um? the format wants metres"),
    "probe_acceleration_m_s2": (PROBE_ACCELERATION_LIMIT_M_S2, "m/s^2", "is the record in "
                                "mm/s^2 or um/s^2? the format wants m/s^2"),
    "probe_force_n": (PROBE_FORCE_LIMIT_N, "N", "is the record in mN, or in grams-force? "
                      "the format wants newtons"),
}


class FrameSource:
    """Frames of a 3-D array read on demand.

    Parameters
    ----------
    data
        Anything with ``shape``, ``dtype`` and numpy slicing along the first axis:
        an ndarray, a ``np.memmap``, an ``h5py.Dataset``.
    transform : callable, optional
        Applied to every block read (``block -> block``), for readers whose file holds
        the samples in another layout (IQ to RF, axis order). Must keep the first axis.
    shape, dtype : optional
        The shape and dtype *after* ``transform``; default: those of ``data``.
    close : callable, optional
        Releases the file behind ``data``.
    where : optional
        The file behind ``data``: a read that fails with ``OSError`` (a damaged chunk, a
        failed checksum, a truncated file) raises :class:`CorruptFileError` naming it.
    """

    def __init__(self, data, *, transform: Callable | None = None, shape=None, dtype=None,
                 close: Callable | None = None, where=None):
        self._data = data
        self._where = where
        self._transform = transform
        self.shape = tuple(int(n) for n in (data.shape if shape is None else shape))
        self.dtype = np.dtype(data.dtype if dtype is None else dtype)
        self._close = close

    def __len__(self) -> int:
        return self.shape[0]

    def __repr__(self) -> str:
        where = f" of {self._where}" if self._where else ""
        return f"<FrameSource {' x '.join(map(str, self.shape))} {self.dtype}{where}>"

    def __getitem__(self, key) -> np.ndarray:
        """``source[i]`` one frame, ``source[i:j]`` (with a step too) several, read into
        memory (negative indices from the end)."""
        n = self.shape[0]
        if isinstance(key, slice):
            start, stop, step = key.indices(n)
            if step < 0:
                raise IndexError("frames are read forwards: give a positive step, and "
                                 "reverse the array read if needed")
            return self.read(start, max(start, stop))[::step]
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            if not -n <= key < n:
                raise IndexError(f"frame {key} is outside the {n} frames")
            i = int(key) % n
            return self.read(i, i + 1)[0]
        raise TypeError(f"frames are indexed by an integer or a slice, not "
                        f"{type(key).__name__}")

    def view(self, start: int, stop: int) -> "FrameSource":
        """Frames ``start:stop`` as a source of their own, read on demand from this one
        (which stays the owner of the file: closing the view releases nothing)."""
        return _FrameRange(self, start, stop)

    def read(self, start: int, stop: int) -> np.ndarray:
        """Frames ``start:stop`` as an in-memory array.

        Any failure is an input error naming the file (:func:`vibroelasto.io.guard.
        input_error`): a damaged chunk, a failed checksum or a truncated file a
        :class:`CorruptFileError`, a block too big for memory an ``InputError``.
        """
        try:
            block = np.asarray(self._data[start:stop])
            if self._transform is not None:
                block = self._transform(block)
        except OSError as exc:
            raise CorruptFileError(
                f"frames {start}:{stop} cannot be read ({exc}); the file is damaged (a "
                "checksum failed or data is missing): copy it again from its source",
                path=self._where) from None
        except (InputError, ConfigError) + PROGRAMMING_ERRORS:
            raise
        except Exception as exc:
            raise input_error(exc, self._where, f"reading frames {start}:{stop}") from exc
        return block

    def close(self) -> None:
        if self._close is not None:
            self._close()
            self._close = None

    @property
    def in_memory(self) -> bool:
        return isinstance(self._data, np.ndarray) and not isinstance(self._data, np.memmap) \
            and self._transform is None


class _FrameRange(FrameSource):
    """Frames ``start:stop`` of another :class:`FrameSource`."""

    def __init__(self, parent: FrameSource, start: int, stop: int):
        self._parent, self._start = parent, int(start)
        self._where = parent._where
        self.shape = (int(stop) - int(start),) + tuple(parent.shape[1:])
        self.dtype = parent.dtype
        self._close = None

    def read(self, start: int, stop: int) -> np.ndarray:
        return self._parent.read(self._start + start, self._start + stop)

    @property
    def in_memory(self) -> bool:
        return False


def _frame_slice(a, start: int, stop: int):
    """Frames ``start:stop`` of a per-frame array or :class:`FrameSource` (None stays)."""
    if a is None:
        return None
    if isinstance(a, FrameSource):
        return a.view(start, stop)
    return np.asarray(a)[start:stop]


def _shape(a) -> tuple:
    return tuple(int(n) for n in (a.shape if hasattr(a, "shape") else np.shape(a)))


def as_source(data) -> FrameSource:
    """Wrap an array (or return a :class:`FrameSource` as it is)."""
    return data if isinstance(data, FrameSource) else FrameSource(data)


#: The optional noise-free twins of the probe records in :class:`Truth` (``/truth/<name>``).
TRUTH_RECORDS = ("probe_acceleration_m_s2", "probe_force_n")


@dataclass(frozen=True)
class Truth:
    """Ground truth of a simulated scan (the ``/truth`` group of a native file).

    Attributes
    ----------
    node_depth_m : (n_nodes,) depth of each chain node at rest, in metres.
    node_displacement_m : FrameSource or array, (n_frames, n_lines, n_nodes): absolute axial
        displacement of each node from its rest position, metres, + away from the probe.
    probe_displacement_m : (n_frames,) absolute axial probe displacement, metres.
    mass_kg, damping_n_s_per_m, stiffness_n_per_m : (n_lines, n_elements) chain parameters.
    relative_modulus : (n_depths, n_lines) Young's modulus over the background's.
    relative_modulus_depth_m : (n_depths,) depth of each row of ``relative_modulus``.
    probe_acceleration_m_s2 : (n_frames,) or None, the probe's noise-free acceleration,
        m/s^2, + into the tissue (present when the scan has an accelerometer record).
    probe_force_n : (n_frames,) or None, the noise-free total force of the probe face on
        the tissue, N, + into the tissue (present when the scan has a force record).
    extra : further named arrays of the group (kept as read).
    """
    node_depth_m: np.ndarray
    node_displacement_m: object
    probe_displacement_m: np.ndarray
    mass_kg: np.ndarray
    damping_n_s_per_m: np.ndarray
    stiffness_n_per_m: np.ndarray
    relative_modulus: np.ndarray
    relative_modulus_depth_m: np.ndarray
    probe_acceleration_m_s2: np.ndarray | None = None
    probe_force_n: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def frames(self, start: int, stop: int, n_frames: int) -> "Truth":
        """The truth of frames ``start:stop`` of a scan of ``n_frames`` (the per-frame
        arrays sliced, the others kept)."""
        extra = {k: _frame_slice(v, start, stop) if len(_shape(v)) >= 2 and _shape(v)[0] == n_frames
                 else v
                 for k, v in self.extra.items()}
        return dataclasses.replace(
            self, node_displacement_m=_frame_slice(self.node_displacement_m, start, stop),
            probe_displacement_m=_frame_slice(self.probe_displacement_m, start, stop),
            **{n: _frame_slice(getattr(self, n), start, stop) for n in TRUTH_RECORDS},
            extra=extra)

    def validate(self, n_frames: int, n_lines: int, *, where=None) -> None:
        n_nodes = np.shape(self.node_depth_m)[0]
        expect = {
            "node_displacement_m": (n_frames, n_lines, n_nodes),
            "probe_displacement_m": (n_frames,),
        }
        expect.update({n: (n_frames,) for n in TRUTH_RECORDS if getattr(self, n) is not None})
        for name, shape in expect.items():
            got = _shape(getattr(self, name))
            if got != shape:
                raise SchemaError(f"truth {name} has shape {got}, expected {shape} "
                                  "(n_frames, n_lines, n_nodes from the RF and node_depth_m)",
                                  path=where)
        for name in ("mass_kg", "damping_n_s_per_m", "stiffness_n_per_m"):
            got = np.shape(getattr(self, name))
            if len(got) != 2 or got[0] != n_lines:
                raise SchemaError(f"truth {name} has shape {got}, expected (n_lines={n_lines}, "
                                  "n_elements)", path=where)
        img = np.shape(self.relative_modulus)
        if len(img) != 2 or img != (np.shape(self.relative_modulus_depth_m)[0], n_lines):
            raise SchemaError(f"truth relative_modulus has shape {img}, expected (n_depths, "
                              f"n_lines={n_lines}) with n_depths = len(depth_m)", path=where)


def _truth_lines(truth: Truth, l0: int, l1: int) -> Truth:
    """The truth of lines ``l0:l1``: the per-line arrays cut along their line axis."""
    node = truth.node_displacement_m
    if isinstance(node, FrameSource):
        node = FrameSource(node, transform=lambda b: np.ascontiguousarray(b[:, l0:l1]),
                           shape=(node.shape[0], l1 - l0) + tuple(node.shape[2:]),
                           dtype=node.dtype)
    else:
        node = np.asarray(node)[:, l0:l1]
    return dataclasses.replace(
        truth, node_displacement_m=node,
        mass_kg=np.asarray(truth.mass_kg)[l0:l1],
        damping_n_s_per_m=np.asarray(truth.damping_n_s_per_m)[l0:l1],
        stiffness_n_per_m=np.asarray(truth.stiffness_n_per_m)[l0:l1],
        relative_modulus=np.asarray(truth.relative_modulus)[:, l0:l1])


def check_samples(block: np.ndarray, *, where=None, offset: int = 0) -> None:
    """Refuse RF samples that are not finite or beyond :data:`RF_SAMPLE_LIMIT` in
    magnitude, naming the first one (frame index counted from ``offset``)."""
    if block.size == 0 or (block.dtype.kind in "iu" and block.dtype.itemsize < 8):
        return       # integers up to 32 bits are far below the limit
    lo, hi = block.min(), block.max()        # NaN propagates through both
    if not (np.isfinite(lo) and np.isfinite(hi)):
        check_all_finite("rf", block, where=where, offset=offset)
    if max(-float(lo), float(hi)) > RF_SAMPLE_LIMIT:
        bad = np.abs(block.astype(np.float64, copy=False)) > RF_SAMPLE_LIMIT
        idx = np.unravel_index(int(np.argmax(bad)), block.shape)
        first = (int(idx[0]) + offset,) + tuple(int(i) for i in idx[1:])
        raise PhysicalRangeError(
            f"rf holds {int(bad.sum())} sample(s) beyond +-{RF_SAMPLE_LIMIT:g} in this block, "
            f"the first at index {first} ({float(block[idx]):g}); such samples overflow "
            "float32 arithmetic (products beyond 3.4e38) and no acquisition writes them: "
            "the file is damaged or in the wrong units; rescale it", path=where)


def _beyond(value: float, limit: float) -> str:
    """``value`` with the fewest significant digits (at least 6) that still show it beyond
    ``limit``: 2000.0001 is said so, not rounded to the limit it exceeds."""
    for digits in range(6, 18):
        text = f"{value:.{digits}g}"
        if abs(float(text)) > limit:
            return text
    return repr(value)


def check_probe_record(name, values, n_frames, where=None) -> np.ndarray:
    """An external probe record (``name`` one of :data:`PROBE_RECORD_FIELDS`) checked:
    ``(n_frames,)``, finite, within its plausible range (:data:`_PROBE_RECORD_RULES`)."""
    limit, unit, fix = _PROBE_RECORD_RULES[name]
    if np.iscomplexobj(values):
        raise SchemaError(f"{name} holds complex numbers; a probe record is real (its "
                          "imaginary part is not dropped)", path=where)
    p = np.asarray(values, dtype=float)
    if p.shape != (n_frames,):
        raise SchemaError(f"{name} has shape {p.shape}, expected (n_frames={n_frames},)",
                          path=where)
    check_all_finite(name, p, where=where)
    i = int(np.argmax(np.abs(p))) if p.size else 0
    if p.size and abs(p[i]) > limit:
        shown = _beyond(float(p[i]), limit)
        raise PhysicalRangeError(f"{name}[{i}]={shown} {unit} must be within +-{limit:g} "
                                 f"{unit} (a hand-held probe); {fix}", path=where)
    return p


#: Frames a scan needs (1 while the files of a frame sequence are read: one frame each is
#: enough, the joined sequence needs 2).
_MIN_FRAMES = contextvars.ContextVar("vibroelasto_min_frames", default=2)


@contextlib.contextmanager
def sequence_member():
    """While reading one file of a frame sequence: a single frame is a whole file (the
    joined scan is checked for at least two)."""
    token = _MIN_FRAMES.set(1)
    try:
        yield
    finally:
        _MIN_FRAMES.reset(token)


def min_frames() -> int:
    """Frames a scan (or a file of one) needs here: 2, or 1 inside :func:`sequence_member`."""
    return _MIN_FRAMES.get()


@dataclass(frozen=True, repr=False)
class RFScan:
    """Beamformed RF frames and the acquisition metadata, in SI units.

    ``scan[i]`` is frame i, ``(n_lines, n_samples)``, read into memory; ``scan[i:j]`` a
    scan of frames i to j - 1 with the same metadata (its records and truth sliced), read
    on demand from this one; :meth:`plot` draws a B-mode image. A scan opened from a file
    holds it open until :meth:`close` (or the end of a ``with`` block).

    Examples
    --------
    >>> from vibroelasto.testing import small_scan
    >>> scan = small_scan()
    >>> scan
    <RFScan 8 frames x 4 lines x 1024 samples | 0.0-19.7 mm deep, 1.2 mm wide | 100 frames/s, 5 MHz | array: memory>
    >>> scan[0].shape, scan[2:4].n_frames, f"{scan.axial_step_m * 1e6:.2f} um"
    ((4, 1024), 2, '19.25 um')

    Attributes
    ----------
    rf : FrameSource
        ``(n_frames, n_lines, n_samples)`` real samples, read on demand (see :meth:`frames`).
    sampling_frequency_hz : float
        Axial (fast-time) sampling frequency, in Hz.
    center_frequency_hz : float
        Transmit centre frequency, in Hz; below the Nyquist frequency.
    speed_of_sound_m_s : float
        Assumed speed of sound, in m/s, within [1000, 2000].
    frame_rate_hz : float
        Frames per second, in Hz.
    line_pitch_m : float
        Lateral distance between neighbouring A-lines, in metres.
    start_depth_m : float
        Depth of sample 0, in metres.
    probe_displacement_m : (n_frames,) array, optional
        Axial probe motion from an external tracker, metres, + away from the probe face;
        |value| <= 0.05 m.
    probe_acceleration_m_s2 : (n_frames,) array, optional
        Axial probe acceleration from an accelerometer on the probe, m/s^2, on the same
        axis and with the same sign as ``probe_displacement_m``; |value| <= 2000 m/s^2.
    probe_force_n : (n_frames,) array, optional
        Total axial force of the probe face on the tissue from a force sensor between the
        hand (or exciter) and the face, newtons, + pushing into the tissue; |value| <= 200 N.
    truth : Truth, optional
        Ground truth of a simulated scan.
    lateral_m : (n_lines,) array, optional
        Lateral position of each line, metres; default centred lines ``line_pitch_m`` apart.
    source : str
        The file the scan was read from.
    format : str
        The reader that produced it (``native``, ``uff``, ``ultrasonix``, ``mat``, ``npz``,
        ``metaimage``).
    defaults_used : tuple of str
        Metadata that the file lacked and a documented default supplied, as ``"name=value"``.
    notes : tuple of str
        What the reader noticed or changed, as ``"name=what"`` (a non-uniform frame timing,
        an image orientation brought to the reference one, a frame sequence's files).
    sequence : tuple of (str, int)
        For a scan read from a frame sequence (several files), each file and its number of
        frames, in order; empty for a scan from one file.
    """
    rf: FrameSource
    sampling_frequency_hz: float
    center_frequency_hz: float
    speed_of_sound_m_s: float
    frame_rate_hz: float
    line_pitch_m: float
    start_depth_m: float = 0.0
    probe_displacement_m: np.ndarray | None = None
    probe_acceleration_m_s2: np.ndarray | None = None
    probe_force_n: np.ndarray | None = None
    truth: Truth | None = None
    lateral_m: np.ndarray | None = None
    source: str = ""
    format: str = "array"
    defaults_used: tuple = ()
    notes: tuple = ()
    sequence: tuple = ()

    def __post_init__(self):
        where = self.source or None
        object.__setattr__(self, "rf", as_source(self.rf))
        shape = self.rf.shape
        if len(shape) != 3:
            raise SchemaError(f"rf has shape {shape}, expected 3 axes (n_frames, n_lines, "
                              "n_samples)", path=where)
        if self.rf.dtype.kind not in RF_DTYPE_KINDS:
            raise SchemaError(f"rf has dtype {self.rf.dtype}, expected real integers or floats "
                              "(int16 or float32 in a native file); convert complex IQ to RF "
                              "first", path=where)
        n_frames, n_lines, n_samples = shape
        if n_frames < min_frames():
            raise SchemaError(f"rf has {n_frames} frame(s); at least 2 are needed to measure "
                              "motion", path=where)
        if n_lines < 1 or n_samples < 2:
            raise SchemaError(f"rf has shape {shape}: need at least 1 line and 2 samples",
                              path=where)
        for name in ("sampling_frequency_hz", "center_frequency_hz", "frame_rate_hz",
                     "line_pitch_m"):
            object.__setattr__(self, name, check_positive(
                name, getattr(self, name), where=where, error=PhysicalRangeError))
        lo, hi = SAMPLING_FREQUENCY_RANGE_HZ
        check_range("sampling_frequency_hz", self.sampling_frequency_hz, lo, hi, where=where,
                    unit="Hz", fix="the file's (or the option's) value is implausible for RF: "
                    "check its units (Hz, not MHz)", error=PhysicalRangeError)
        check_array_bytes(n_lines * n_samples * self.rf.dtype.itemsize,
                          f"one frame ({n_lines} lines x {n_samples} samples of "
                          f"{self.rf.dtype})", path=where)
        lo, hi = FRAME_RATE_RANGE_HZ
        check_range("frame_rate_hz", self.frame_rate_hz, lo, hi, where=where, unit="Hz",
                    fix="the file's (or the option's) value is implausible: check its units "
                    "(frames per second)", error=PhysicalRangeError)
        lo, hi = LINE_PITCH_RANGE_M
        check_range("line_pitch_m", self.line_pitch_m, lo, hi, where=where, unit="m",
                    fix="the file's (or the option's) value is implausible: check its units "
                    "(metres between neighbouring lines)", error=PhysicalRangeError)
        lo, hi = SPEED_OF_SOUND_RANGE_M_S
        object.__setattr__(self, "speed_of_sound_m_s", check_range(
            "speed_of_sound_m_s", self.speed_of_sound_m_s, lo, hi, where=where, unit="m/s",
            fix="soft tissue is about 1540 m/s", error=PhysicalRangeError))
        object.__setattr__(self, "start_depth_m", check_range(
            "start_depth_m", self.start_depth_m, 0.0, 10.0, where=where, unit="m",
            error=PhysicalRangeError))
        nyquist = self.sampling_frequency_hz / 2
        if self.center_frequency_hz >= nyquist:
            raise PhysicalRangeError(
                f"center_frequency_hz={self.center_frequency_hz:g} must be below the Nyquist "
                f"frequency sampling_frequency_hz/2={nyquist:g}; check the units (Hz, not MHz)",
                path=where)
        for name in PROBE_RECORD_FIELDS:
            if getattr(self, name) is not None:
                object.__setattr__(self, name, check_probe_record(name, getattr(self, name),
                                                             n_frames, where))
        if self.lateral_m is not None:
            lat = np.asarray(self.lateral_m, dtype=float)
            if lat.shape != (n_lines,):
                raise SchemaError(f"lateral_m has shape {lat.shape}, expected (n_lines={n_lines},)",
                                  path=where)
            check_all_finite("lateral_m", lat, where=where)
            object.__setattr__(self, "lateral_m", lat)
        if self.truth is not None:
            self.truth.validate(n_frames, n_lines, where=where)
        object.__setattr__(self, "defaults_used", tuple(self.defaults_used))
        object.__setattr__(self, "notes", tuple(self.notes))
        object.__setattr__(self, "sequence", tuple(self.sequence))

    # -- shape and axes --------------------------------------------------------------------
    @property
    def shape(self) -> tuple:
        return self.rf.shape

    @property
    def n_frames(self) -> int:
        return self.rf.shape[0]

    @property
    def n_lines(self) -> int:
        return self.rf.shape[1]

    @property
    def n_samples(self) -> int:
        return self.rf.shape[2]

    @property
    def axial_step_m(self) -> float:
        """Depth between neighbouring samples, ``c / (2 fs)``, in metres."""
        return self.speed_of_sound_m_s / (2.0 * self.sampling_frequency_hz)

    @property
    def depth_m(self) -> np.ndarray:
        """(n_samples,) depth of each sample, ``start_depth + n c / (2 fs)``, in metres."""
        return self.start_depth_m + np.arange(self.n_samples) * self.axial_step_m

    @property
    def lateral_positions_m(self) -> np.ndarray:
        """(n_lines,) lateral position of each line, in metres."""
        if self.lateral_m is not None:
            return self.lateral_m
        return (np.arange(self.n_lines) - (self.n_lines - 1) / 2.0) * self.line_pitch_m

    @property
    def time_s(self) -> np.ndarray:
        """(n_frames,) acquisition time of each frame, in seconds."""
        return np.arange(self.n_frames) / self.frame_rate_hz

    def metadata(self) -> dict:
        """The acquisition metadata as the native file's root attributes."""
        return {name: getattr(self, name) for name in METADATA_FIELDS}

    # -- data ------------------------------------------------------------------------------
    def frames(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Frames ``start:stop`` read into memory, checked to be finite."""
        stop = self.n_frames if stop is None else stop
        if not 0 <= start <= stop <= self.n_frames:
            raise IndexError(f"frames {start}:{stop} outside 0:{self.n_frames}")
        block = self.rf.read(start, stop)
        check_samples(block, where=self.source or None, offset=start)
        return block

    def iter_chunks(self, chunk_frames: int = 64, *, start: int = 0,
                    stop: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(first_frame, block)`` over frames ``start:stop`` in blocks."""
        stop = self.n_frames if stop is None else stop
        if chunk_frames < 1:
            raise ValueError(f"{chunk_frames=} must be >= 1")
        for i in range(start, stop, chunk_frames):
            yield i, self.frames(i, min(i + chunk_frames, stop))

    def __len__(self) -> int:
        return self.n_frames

    def __getitem__(self, key):
        n = self.n_frames
        if isinstance(key, slice):
            start, stop, step = key.indices(n)
            if step != 1:
                raise IndexError(f"scan[{key.start}:{key.stop}:{key.step}]: a scan is sliced "
                                 "without a step (its frame rate would change); read the "
                                 "frames with scan.frames(i, j)[::k]")
            stop = max(start, stop)
            if stop - start < 1:
                raise IndexError(f"scan[{key.start}:{key.stop}] holds no frame of the {n}")
            with sequence_member():      # one frame is a scan to look at, not to track
                return dataclasses.replace(
                    self, rf=self.rf.view(start, stop),
                    **{n: _frame_slice(getattr(self, n), start, stop)
                       for n in PROBE_RECORD_FIELDS},
                    truth=None if self.truth is None else self.truth.frames(start, stop, n),
                    sequence=(), notes=self.notes + (f"frames={start}:{stop} of {n}",))
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            if not -n <= key < n:
                raise IndexError(f"frame {key} is outside the {n} frames (0 to {n - 1}, or "
                                 "negative from the end)")
            i = int(key) % n
            return self.frames(i, i + 1)[0]
        raise TypeError(f"a scan is indexed by a frame number or a slice of frames, not "
                        f"{type(key).__name__}")

    def __repr__(self) -> str:
        z = self.depth_m * 1e3
        lat = self.lateral_positions_m * 1e3
        width = float(np.ptp(lat)) + self.line_pitch_m * 1e3 if lat.size else 0.0
        name = self.source.replace("\\", "/").rsplit("/", 1)[-1] if self.source else "memory"
        if len(name) > 40:
            name = name[:37] + "..."
        return (f"<RFScan {self.n_frames} frames x {self.n_lines} lines x {self.n_samples} "
                f"samples | {z[0]:.1f}-{z[-1]:.1f} mm deep, {width:.1f} mm wide | "
                f"{self.frame_rate_hz:.4g} frames/s, {self.center_frequency_hz / 1e6:.3g} MHz "
                f"| {self.format}: {name}>")

    def plot(self, ax=None, *, frame: int = 0, dynamic_range_db: float = 50.0, cax=None,
             title=None, **kwargs):
        """Draw a B-mode image of one frame: the log-compressed envelope of the RF
        (:func:`vibroelasto.plotting.bmode_db`), in dB below its brightest echo.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Where to draw; default a new figure (pyplot).
        frame : int
            The frame (negative from the end).
        dynamic_range_db : float
            The range shown below the brightest echo, in dB.
        cax : matplotlib Axes, optional
            Where to draw the colour bar; default beside ``ax``.
        title : str, optional
        **kwargs
            Passed to :func:`vibroelasto.plotting.draw_image` (``cmap``).

        Returns
        -------
        matplotlib Axes
            Depth down and lateral position across, in mm at true aspect.

        Examples
        --------
        >>> from vibroelasto.testing import small_scan
        >>> ax = small_scan().plot(dynamic_range_db=40)
        >>> ax.get_xlabel(), ax.get_ylabel()
        ('lateral position (mm)', 'depth (mm)')
        """
        from vibroelasto import plotting

        rf = self[frame]
        k = int(frame) % self.n_frames
        kw = dict(cmap="gray", vmin=-float(dynamic_range_db), vmax=0.0,
                  label="echo amplitude (dB)")
        kw.update(kwargs)
        return plotting.draw_image(
            plotting.bmode_db(rf, dynamic_range_db=dynamic_range_db), depth_m=self.depth_m,
            lateral_m=self.lateral_positions_m, ax=ax, cax=cax,
            title=f"B-mode, frame {k}" if title is None else title, **kw)

    def crop(self, *, depth_range_m=None, lines=None) -> "RFScan":
        """The scan cut to a depth range and a range of lines, read on demand from this one.

        Parameters
        ----------
        depth_range_m : (float, float), optional
            Depths from and to, in metres: the samples whose depth lies in ``[from, to]``
            are kept; the range must lie within the data's depths.
        lines : (int, int), optional
            Lines ``i`` to ``j - 1`` (0-based, ``j`` excluded, as a slice), within the
            data's lines.

        Returns
        -------
        RFScan
            Its start depth, lateral positions, probe records and truth follow the cut;
            ``notes`` records it as ``crop=...``. A range outside the data is a
            :class:`~vibroelasto.errors.ConfigError` naming the valid one.

        Examples
        --------
        >>> from vibroelasto.testing import small_scan
        >>> scan = small_scan()
        >>> c = scan.crop(depth_range_m=(5e-3, 15e-3), lines=(1, 3))
        >>> c.shape, f"{c.start_depth_m * 1e3:.3f} mm"
        ((8, 2, 520), '5.005 mm')
        """
        n_lines, n_samples = self.n_lines, self.n_samples
        s0, s1, l0, l1 = 0, n_samples, 0, n_lines
        said = []
        if depth_range_m is not None:
            a, b = (float(v) for v in depth_range_m)
            z = self.depth_m
            half = self.axial_step_m / 2
            if not (a < b and z[0] - half <= a and b <= z[-1] + half):
                raise ConfigError(
                    f"depth range {a * 1e3:g}-{b * 1e3:g} mm (--depth-range-mm, "
                    f"ingest.depth_range_m) is outside the data: give a range from, to "
                    f"within {z[0] * 1e3:.4g}-{z[-1] * 1e3:.4g} mm (from below to)")
            s0 = int(np.ceil((a - z[0]) / self.axial_step_m - 1e-9))
            s1 = int(np.floor((b - z[0]) / self.axial_step_m + 1e-9)) + 1
            s0, s1 = max(s0, 0), min(s1, n_samples)
            if s1 - s0 < 2:
                raise ConfigError(f"depth range {a * 1e3:g}-{b * 1e3:g} mm holds {s1 - s0} "
                                  f"sample(s) (one every {self.axial_step_m * 1e3:.3g} mm); "
                                  "a scan needs at least 2: widen it")
            said.append(f"depth {z[s0] * 1e3:.4g}-{z[s1 - 1] * 1e3:.4g} mm (samples "
                        f"{s0}:{s1} of {n_samples})")
        if lines is not None:
            i, j = lines
            if isinstance(i, bool) or isinstance(j, bool) or int(i) != i or int(j) != j \
                    or not 0 <= i < j <= n_lines:
                raise ConfigError(f"lines {i} {j} (--lines, ingest.lines) are outside the "
                                  f"data: give I J with 0 <= I < J <= {n_lines} (lines I to "
                                  f"J - 1 of the {n_lines})")
            l0, l1 = int(i), int(j)
            said.append(f"lines {l0}:{l1} of {n_lines}")
        if not said:
            return self
        cut = (slice(None), slice(l0, l1), slice(s0, s1))
        rf = FrameSource(self.rf, transform=lambda block: np.ascontiguousarray(block[cut]),
                         shape=(self.n_frames, l1 - l0, s1 - s0), dtype=self.rf.dtype,
                         where=self.source or None)
        truth = self.truth
        if truth is not None and (l0, l1) != (0, n_lines):
            truth = _truth_lines(truth, l0, l1)
        return dataclasses.replace(
            self, rf=rf, start_depth_m=float(self.depth_m[s0]),
            lateral_m=np.array(self.lateral_positions_m[l0:l1]), truth=truth,
            notes=self.notes + ("crop=" + ", ".join(said),))

    def with_changes(self, **changes) -> "RFScan":
        """A copy with some fields replaced (validated again)."""
        return dataclasses.replace(self, **changes)

    def close(self) -> None:
        """Release the file behind the frames (and the truth)."""
        self.rf.close()
        if self.truth is not None and isinstance(self.truth.node_displacement_m, FrameSource):
            self.truth.node_displacement_m.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


METADATA_FIELDS = ("sampling_frequency_hz", "center_frequency_hz", "speed_of_sound_m_s",
                   "frame_rate_hz", "line_pitch_m", "start_depth_m")


#: The widest aperture of a linear probe, metres, and the shortest depth range of a scan:
#: a geometry beyond them that comes from a default is named (:func:`geometry_notes`).
MAX_APERTURE_M = 60e-3
MIN_AXIAL_EXTENT_M = 10e-3


def geometry_notes(scan: "RFScan") -> tuple:
    """``geometry=...`` notes for a geometry no probe has that a default made: an aperture
    over :data:`MAX_APERTURE_M` from the default line pitch, an axial extent under
    :data:`MIN_AXIAL_EXTENT_M` with the default speed of sound. Each says which flag
    gives the real value."""
    defaults = {u.split("=", 1)[0]: u.split("=", 1)[1] for u in scan.defaults_used}
    notes = []
    width_m = scan.n_lines * scan.line_pitch_m
    if "line_pitch_m" in defaults and width_m > MAX_APERTURE_M:
        notes.append(f"geometry=lateral extent {width_m * 1e3:.1f} mm ({scan.n_lines} lines) "
                     f"from the default line pitch {scan.line_pitch_m * 1e3:g} mm is wider "
                     f"than any linear probe ({MAX_APERTURE_M * 1e3:.0f} mm): give "
                     "--line-pitch-mm")
    depth_m = scan.n_samples * scan.axial_step_m
    if "speed_of_sound_m_s" in defaults and depth_m < MIN_AXIAL_EXTENT_M:
        notes.append(f"geometry=axial extent {depth_m * 1e3:.2g} mm ({scan.n_samples} samples "
                     f"at {scan.sampling_frequency_hz / 1e6:g} MHz with the default speed "
                     f"of sound {scan.speed_of_sound_m_s:g} m/s) is shorter than any scan "
                     f"({MIN_AXIAL_EXTENT_M * 1e3:.0f} mm): check --sampling-frequency (Hz) "
                     "and give --speed-of-sound")
    return tuple(notes)


def estimate_center_frequency_hz(frame, sampling_frequency_hz: float) -> float:
    """The power-weighted mean frequency of a frame's lines ``(n_lines, n_samples)``, Hz:
    ``sum f P(f) / sum P(f)`` of the periodograms (each line's mean removed), summed over
    lines. For a band-pass echo spectrum symmetric about f0 this is f0."""
    x = np.asarray(frame, dtype=np.float64)
    x = x - x.mean(axis=-1, keepdims=True)
    p = (np.abs(np.fft.rfft(x, axis=-1)) ** 2).sum(axis=0)
    f = np.fft.rfftfreq(x.shape[-1], 1.0 / sampling_frequency_hz)
    return float((f * p).sum() / p.sum()) if p.sum() > 0 else sampling_frequency_hz / 8.0


def settle_unstated(scan: "RFScan") -> "RFScan":
    """A scan read with ``unstated_allowed`` (vibroelasto.io.sidecar): the centre frequency
    the file did not state estimated from its first frame
    (:func:`estimate_center_frequency_hz`), an unstated frame rate kept at 1 frame/s (time
    then counts frames), each said in ``defaults_used``."""
    used = list(scan.defaults_used)
    changes = {}
    if "center_frequency_hz=unstated" in used:
        f0 = estimate_center_frequency_hz(scan.frames(0, 1)[0], scan.sampling_frequency_hz)
        used[used.index("center_frequency_hz=unstated")] = (
            f"center_frequency_hz={f0:.4g} (estimated from the RF spectrum)")
        changes["center_frequency_hz"] = f0
    if "frame_rate_hz=unstated" in used:
        used[used.index("frame_rate_hz=unstated")] = (
            "frame_rate_hz=1 (not stated: time counts frames; give --frame-rate for seconds)")
    if not changes and used == list(scan.defaults_used):
        return scan
    return scan.with_changes(defaults_used=tuple(used), **changes)

