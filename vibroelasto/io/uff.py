"""USTB UFF ``beamformed_data`` on a ``linear_scan`` (HDF5 written by MATLAB's ``uff``).

Layout (USTB ``uff.write_object``; see docs/FORMATS.md, "USTB UFF"): a group whose
attribute ``class`` is ``"uff.beamformed_data"`` holds ``data``, MATLAB size
``[pixel x channel x wave x frame]``, which h5py sees reversed, ``(frame, wave,
channel, pixel)``; the pixels are ``meshgrid(x_axis, z_axis)(:)``, depth fastest, so
pixel ``p = ix * N_z + iz``. Complex data is a group ``data/real`` + ``data/imag``
(attribute ``complex = 1``) or a compound dataset with ``real``/``imag`` fields.
Scalars are ``(1, 1)`` datasets, vectors ``(1, N)``. The ``scan`` subgroup (class
``"uff.linear_scan"``) holds ``x_axis`` (line positions) and ``z_axis`` (depths), in
metres. Optional: ``sampling_frequency``, ``modulation_frequency``, ``frame_rate``,
``pulse/center_frequency``, ``sequence/*/sound_speed``.

IQ data is remodulated to real RF: upsampled by an integer factor ``U`` (polyphase
FIR, :func:`scipy.signal.resample_poly`) so that the modulated band lies below the new
Nyquist frequency, then ``rf(tau) = Re{iq(tau) exp(j 2 pi f_mod tau)}`` with
``tau = 2 z / c`` the round-trip time of depth ``z`` (USTB demodulates with
``exp(-j 2 pi f_mod tau)``).
"""
from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np

from vibroelasto._util.validate import check_nonnegative, check_positive, check_range
from vibroelasto.errors import (ConfigError, PhysicalRangeError, SchemaError,
                                UnsupportedFormatError)
from vibroelasto.io.container import SPEED_OF_SOUND_RANGE_M_S, FrameSource, RFScan, min_frames
from vibroelasto.io.h5access import (complex_fields, members, open_dataset, open_group,
                                     read_scalar, read_vector, resolve, text_attr)
from vibroelasto.io.hdf5 import open_hdf5
from vibroelasto.io.limits import ENV_MAX_UPSAMPLE, LimitExceededError, max_upsample
from vibroelasto.io.sidecar import DEFAULTS, ReaderOptions, resolve_metadata

BEAMFORMED_CLASS = "uff.beamformed_data"
LINEAR_SCAN_CLASS = "uff.linear_scan"
#: Relative tolerance on the uniformity of the depth axis.
AXIS_UNIFORMITY_RTOL = 1e-3
#: The file's sampling_frequency is kept when c / (2 dz) matches it this closely.
GRID_MATCH_RTOL = 1e-4


def uff_class(obj, path=None) -> str:
    """The ``class`` attribute of a UFF object (a string or MATLAB char codes), or ``""``."""
    return text_attr(obj, "class", path=path, char_codes=True) or ""


def find_uff_groups(f, path=None) -> list[str]:
    """Names of the ``uff.beamformed_data`` groups at the root or one level below.

    Every member looked at is resolved through :func:`~vibroelasto.io.h5access.resolve`
    (an external or dangling link on the way is refused).
    """
    found = []

    def look(group, depth):
        for obj in members(group, path=path).values():
            if not isinstance(obj, h5py.Group):
                continue
            if uff_class(obj, path) == BEAMFORMED_CLASS:
                found.append(obj.name)
            elif depth < 1:
                look(obj, depth + 1)

    look(f, 0)
    return found


def looks_like_uff(f, path=None) -> bool:
    """Whether an open HDF5 file is a UFF file: a beamformed_data group, or any object
    at the root whose ``class`` attribute starts with ``uff.``."""
    if find_uff_groups(f, path):
        return True
    return any(obj is not None and uff_class(obj, path).startswith("uff.")
               for obj in members(f, path=path).values())


def _vector(group, name, path) -> np.ndarray:
    v = read_vector(group, name, path=path)
    if v is None:
        raise SchemaError(f"{group.name}/{name} is missing; a uff.linear_scan needs "
                          "x_axis and z_axis", path=path)
    if not np.isfinite(v).all():
        raise SchemaError(f"{group.name}/{name} holds non-finite values", path=path)
    return v


def _positive(group, name, path, *, fix=""):
    """A scalar of the file that must be > 0 (a frequency), or None when absent."""
    v = read_scalar(group, name, path=path)
    if v is not None:
        check_positive(f"{group.name.rstrip('/')}/{name}", v, where=path, fix=fix,
                       error=PhysicalRangeError)
    return v


def _sound_speed(g, path):
    seq = open_group(g, "sequence", path=path)
    if seq is None:
        return None, None
    groups = [seq] + [obj for _, obj in sorted(members(seq, path=path).items())
                      if isinstance(obj, h5py.Group)]
    for grp in groups:
        c = read_scalar(grp, "sound_speed", path=path)
        if c is not None:
            lo, hi = SPEED_OF_SOUND_RANGE_M_S
            check_range(f"{grp.name}/sound_speed", c, lo, hi, where=path, unit="m/s",
                        fix="soft tissue is about 1540 m/s; supply speed_of_sound_m_s as a "
                            "reader option if the file's value is wrong",
                        error=PhysicalRangeError)
            return c, f"{grp.name}/sound_speed"
    return None, None


class _Frames:
    """Frames of a UFF ``data`` array as ``(n, n_lines, n_samples)`` real RF."""

    def __init__(self, parts, *, wave, channel, n_x, n_z, upsample, f_mod_hz, tau0_s,
                 sampling_frequency_hz):
        self.parts = parts          # (real dataset,) or (real, imag) or (compound,)
        self.index = (wave, channel)
        self.n_x, self.n_z = n_x, n_z
        self.upsample = upsample
        self.f_mod_hz, self.tau0_s = f_mod_hz, tau0_s
        self.sampling_frequency_hz = sampling_frequency_hz
        n_frames = parts[0].shape[0]
        self.shape = (n_frames, n_x, n_z * upsample)
        self.dtype = np.dtype("float32") if len(parts) > 1 or parts[0].dtype.names \
            else parts[0].dtype

    def _raw(self, sl):
        w, c = self.index
        if len(self.parts) == 2:
            re, im = (np.asarray(p[sl, w, c, :]) for p in self.parts)
            return re + 1j * im.astype(np.float64)
        block = np.asarray(self.parts[0][sl, w, c, :])
        if block.dtype.names:
            re, im = complex_fields(block.dtype)
            return block[re] + 1j * block[im].astype(np.float64)
        return block

    def __getitem__(self, sl):
        block = self._raw(sl)
        block = block.reshape(block.shape[0], self.n_x, self.n_z)  # pixel = ix * N_z + iz
        if not np.iscomplexobj(block):
            return block
        if self.upsample > 1:
            from scipy.signal import resample_poly

            block = resample_poly(block, self.upsample, 1, axis=-1)
        n = np.arange(block.shape[-1])
        tau = self.tau0_s + n / (self.upsample * self.sampling_frequency_hz)
        # rf(tau) = Re{ iq(tau) exp(j 2 pi f_mod tau) }
        carrier = np.exp(2j * np.pi * self.f_mod_hz * tau)
        return (block * carrier).real.astype(np.float32)


def _data_parts(g, path):
    node = resolve(g, "data", path=path)
    if node is None:
        raise SchemaError(f"{g.name}/data is missing", path=path)
    if isinstance(node, h5py.Group):
        re = open_dataset(node, "real", path=path)
        im = open_dataset(node, "imag", path=path)
        if re is None or im is None:
            raise SchemaError(f"{node.name} is a group without real and imag datasets",
                              path=path)
        if re.shape != im.shape:
            raise SchemaError(f"{node.name}/real has shape {re.shape} but imag has "
                              f"{im.shape}", path=path)
        parts = (re, im)
    else:
        node = open_dataset(g, "data", path=path)
        if node.dtype.names and complex_fields(node.dtype) is None:
            raise SchemaError(f"{node.name} is a compound of {node.dtype.names}, expected "
                              "real and imag fields", path=path)
        parts = (node,)
    for p in parts:
        kinds = ([p.dtype.fields[n][0].kind for n in complex_fields(p.dtype)]
                 if p.dtype.names else [p.dtype.kind])
        if any(k not in "iuf" for k in kinds):
            raise SchemaError(f"{p.name} has dtype {p.dtype}, expected real numbers (or a "
                              "real/imag pair for IQ)", path=path)
    return parts


def read_uff(path, opts: ReaderOptions = ReaderOptions()) -> RFScan:
    """Open the ``uff.beamformed_data`` of a UFF file; frames are read on demand.

    Parameters
    ----------
    path : path-like
    opts : ReaderOptions
        ``group`` names the beamformed_data group when the file holds several;
        ``channel`` and ``wave`` pick one of each (default 0, reported); ``upsample``
        fixes the IQ-to-RF upsampling factor; metadata options override the file.
    """
    path = Path(path)
    f = open_hdf5(path, kind="a UFF (HDF5) file")
    try:
        return _read(f, path, opts)
    except BaseException:
        f.close()
        raise


def _select_group(f, path, opts):
    """The beamformed_data group to read: the option ``group``, or the only one."""
    groups = find_uff_groups(f, path)
    if opts.group is not None:
        g = resolve(f, opts.group, path=path)
        if not isinstance(g, h5py.Group) or uff_class(g, path) != BEAMFORMED_CLASS:
            raise SchemaError(f"group {opts.group!r} is not a {BEAMFORMED_CLASS}; the file "
                              f"holds {groups or 'none'}", path=path)
        return g
    if len(groups) == 1:
        return resolve(f, groups[0], path=path)
    if not groups:
        raise SchemaError(f"no group with attribute class={BEAMFORMED_CLASS!r}; this reader "
                          "takes beamformed data (not channel_data)", path=path)
    raise SchemaError(f"the file holds several beamformed_data groups {groups}; choose "
                      "one with the reader option group=NAME", path=path)


def _iq_upsample(f_mod, fs, g, path) -> int:
    """The smallest upsampling factor that remodulates IQ at ``f_mod`` sampled at ``fs``:
    the modulated band ``[f_mod - fs/2, f_mod + fs/2]`` must lie below ``U fs / 2``, so
    ``U = floor(2 f_mod / fs + 1) + 1``; refused beyond :func:`limits.max_upsample`
    before any frame is read."""
    if f_mod <= 0:
        return 1
    ratio = 2.0 * f_mod / fs + 1.0
    limit = max_upsample()
    if not ratio < limit:            # also catches an overflow to inf
        need = f"{math.floor(ratio) + 1:,}" if math.isfinite(ratio) else "an unbounded"
        raise LimitExceededError(
            f"{g.name}/modulation_frequency={f_mod:g} Hz with a sampling frequency of "
            f"{fs:g} Hz needs {need} times upsampling to remodulate the IQ data, beyond the "
            f"limit {ENV_MAX_UPSAMPLE}={limit}; check the file's modulation_frequency and "
            "sampling_frequency (Hz), or raise the limit if they are right", path=path)
    return math.floor(ratio) + 1


def _read(f, path, opts):
    g = _select_group(f, path, opts)
    scan = open_group(g, "scan", path=path, required=True,
                      need="a uff.beamformed_data group holds its scan grid there")
    if uff_class(scan, path) != LINEAR_SCAN_CLASS:
        raise UnsupportedFormatError(f"{scan.name} is a {uff_class(scan, path) or 'scan without class'}"
                                     f"; only {LINEAR_SCAN_CLASS} is read (lines along x)",
                                     path=path)
    x, z = _vector(scan, "x_axis", path), _vector(scan, "z_axis", path)
    parts = _data_parts(g, path)
    h5shape = parts[0].shape
    if not 1 <= len(h5shape) <= 4:
        raise SchemaError(f"{g.name}/data has {len(h5shape)} axes, expected at most 4 "
                          "[pixel x channel x wave x frame]", path=path)
    n_pix, n_ch, n_wave, n_frames = tuple(reversed(h5shape)) + (1,) * (4 - len(h5shape))
    if n_pix != x.size * z.size:
        raise SchemaError(f"{g.name}/data has {n_pix} pixels but its linear_scan has "
                          f"{x.size} x_axis x {z.size} z_axis = {x.size * z.size}; the data "
                          "does not belong to this scan", path=path)
    if n_frames < min_frames():
        raise SchemaError(f"{g.name}/data has {n_frames} frame(s); at least 2 are needed to "
                          "measure motion", path=path)
    used = []
    channel, wave = opts.channel, opts.wave
    for name, value, n in (("channel", channel, n_ch), ("wave", wave, n_wave)):
        if value is not None and value >= n:
            raise SchemaError(f"option {name}={value} but the data has {n} {name}(s)",
                              path=path)
        if value is None and n > 1:
            used.append(f"{name}=0")
    channel = channel or 0
    wave = wave or 0
    dz = np.diff(z)
    if z.size < 2 or not np.all(dz > 0) or np.ptp(dz) > AXIS_UNIFORMITY_RTOL * abs(dz.mean()):
        raise SchemaError(f"{scan.name}/z_axis must increase in uniform steps (got "
                          f"{z.size} depths, steps {dz.min() if dz.size else 0:g} to "
                          f"{dz.max() if dz.size else 0:g} m)", path=path)
    dz_m = float(dz.mean())

    # Speed of sound and sampling frequency tie to the depth step: fs = c / (2 dz).
    c = opts.values.get("speed_of_sound_m_s")
    if c is not None:
        lo, hi = SPEED_OF_SOUND_RANGE_M_S
        check_range("option speed_of_sound_m_s", c, lo, hi, unit="m/s")   # ConfigError
    else:
        c, _ = _sound_speed(g, path)
    fs_file = _positive(g, "sampling_frequency", path)
    fs_opt = opts.values.get("sampling_frequency_hz")
    fs_known = fs_opt if fs_opt is not None else fs_file
    if c is None and fs_known is not None:
        c = 2.0 * dz_m * fs_known
    if c is None:
        c = DEFAULTS["speed_of_sound_m_s"]
        used.append(f"speed_of_sound_m_s={c:g}")
    fs = fs_opt if fs_opt is not None else c / (2.0 * dz_m)
    if fs_opt is None and fs_file is not None and abs(fs_file - fs) <= GRID_MATCH_RTOL * fs:
        fs = fs_file  # the grid was made from it; keep the exact value, not float32 dz

    iq = len(parts) == 2 or bool(parts[0].dtype.names)
    f_mod = read_scalar(g, "modulation_frequency", path=path)
    if f_mod is not None:
        check_nonnegative(f"{g.name}/modulation_frequency", f_mod, where=path,
                          error=PhysicalRangeError)
    if iq and f_mod is None:
        f_mod = 0.0
        used.append("modulation_frequency_hz=0")
    f_mod = f_mod or 0.0
    pulse = open_group(g, "pulse", path=path)
    f0 = _positive(pulse, "center_frequency", path) if pulse is not None else None
    if f0 is None and iq and f_mod > 0:
        f0 = f_mod
    upsample = 1
    if opts.upsample is not None and not iq:
        raise ConfigError(f"option upsample={opts.upsample} applies to IQ data; {g.name}/data "
                          "is real RF")
    if iq:
        upsample = opts.upsample or _iq_upsample(f_mod, fs, g, path)
    found = {"sampling_frequency_hz": fs * upsample, "center_frequency_hz": f0,
             "speed_of_sound_m_s": c, "frame_rate_hz": _positive(g, "frame_rate", path),
             "line_pitch_m": float(np.abs(np.diff(x)).mean()) if x.size > 1 else None,
             "start_depth_m": float(z[0])}
    local = opts.values.copy()
    local.pop("sampling_frequency_hz", None)
    local.pop("speed_of_sound_m_s", None)
    opts_for_meta = ReaderOptions(values=local, scale=opts.scale)
    meta, more = resolve_metadata(opts_for_meta, found, where=path, hints={
        "center_frequency_hz": f"no {g.name}/pulse/center_frequency",
        "frame_rate_hz": f"no {g.name}/frame_rate"})
    frames = _Frames(parts, wave=wave, channel=channel, n_x=x.size, n_z=z.size,
                     upsample=upsample, f_mod_hz=f_mod, tau0_s=2.0 * float(z[0]) / c,
                     sampling_frequency_hz=fs)
    return RFScan(rf=FrameSource(frames, close=f.close, where=path), lateral_m=x,
                  source=str(path),
                  format="uff", defaults_used=tuple(used) + more, **meta)
