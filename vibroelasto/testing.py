"""Fixture writers: an RF array and its metadata written in every input format.

The tests use them for round trips (and build files with independent code as well);
the demo uses them to make example inputs. Each writer takes RF as
``(n_frames, n_lines, n_samples)`` and the metadata as the native attribute names
(:data:`~vibroelasto.io.container.METADATA_FIELDS`), in SI units, and writes the file
atomically. :func:`example_rf` makes speckle-like RF to write.
"""
from __future__ import annotations

import datetime as _dt
import zlib
from pathlib import Path

import h5py
import numpy as np

from vibroelasto._util.atomic import atomic_path
from vibroelasto.io.container import METADATA_FIELDS

#: Metadata of :func:`example_rf` scans (a 5 MHz linear probe sampled at 40 MHz).
EXAMPLE_METADATA = {
    "sampling_frequency_hz": 40e6,
    "center_frequency_hz": 5e6,
    "speed_of_sound_m_s": 1540.0,
    "frame_rate_hz": 100.0,
    "line_pitch_m": 3.0e-4,
    "start_depth_m": 0.0,
}


def example_rf(n_frames: int = 4, n_lines: int = 8, n_samples: int = 256, *, seed: int = 0,
               sampling_frequency_hz: float = 40e6, center_frequency_hz: float = 5e6,
               fractional_bandwidth: float = 0.6, amplitude: float = 8000.0) -> np.ndarray:
    """Speckle-like int16 RF ``(n_frames, n_lines, n_samples)``.

    Random scatterers (seeded) convolved with a Gaussian-windowed cosine pulse at
    ``center_frequency_hz`` of ``fractional_bandwidth`` (-6 dB), scaled so that the
    peak is about ``amplitude``. Each frame is the first shifted by its frame index
    in samples, a known motion.
    """
    rng = np.random.default_rng(seed)
    sigma_s = np.sqrt(2 * np.log(2)) / (np.pi * fractional_bandwidth * center_frequency_hz)
    t = np.arange(-4 * sigma_s, 4 * sigma_s, 1 / sampling_frequency_hz)
    pulse = np.exp(-t ** 2 / (2 * sigma_s ** 2)) * np.cos(2 * np.pi * center_frequency_hz * t)
    pad = n_frames + 1
    scat = rng.standard_normal((n_lines, n_samples + pad))
    lines = np.stack([np.convolve(s, pulse, mode="same") for s in scat])
    lines *= amplitude / np.abs(lines).max()
    frames = np.stack([lines[:, pad - k:pad - k + n_samples] for k in range(n_frames)])
    return np.rint(frames).astype(np.int16)


def _metadata(metadata: dict) -> dict:
    meta = {**{"start_depth_m": 0.0}, **metadata}
    missing = [n for n in METADATA_FIELDS if n not in meta]
    if missing:
        raise ValueError(f"metadata lacks {', '.join(missing)}")
    return {n: float(meta[n]) for n in METADATA_FIELDS}


def _rf3(rf) -> np.ndarray:
    rf = np.asarray(rf)
    if rf.ndim != 3:
        raise ValueError(f"rf has shape {rf.shape}, expected (n_frames, n_lines, n_samples)")
    return rf


# -- USTB UFF --------------------------------------------------------------------------------
def _uff_attrs(obj, cls: str, name: str, **extra) -> None:
    obj.attrs["class"] = np.bytes_(cls)
    obj.attrs["name"] = np.bytes_(name)
    for k, v in extra.items():
        obj.attrs[k] = v


def _uff_scalar(group, name, value) -> None:
    ds = group.create_dataset(name, data=np.full((1, 1), value, dtype=np.float32))
    _uff_attrs(ds, "double", name, imaginary=0, complex=0)


def _uff_vector(group, name, value) -> None:
    # MATLAB column vector [N x 1] is (1, N) in h5py
    ds = group.create_dataset(name, data=np.asarray(value, dtype=np.float32)[np.newaxis, :])
    _uff_attrs(ds, "double", name, imaginary=0, complex=0)


def write_uff_fixture(path, rf, metadata: dict, *, iq: bool = False,
                      modulation_frequency_hz: float | None = None,
                      complex_layout: str = "group", name: str = "b_data",
                      x_axis_m=None) -> Path:
    """Write ``rf`` as a USTB UFF ``uff.beamformed_data`` on a ``uff.linear_scan``.

    The layout follows USTB's ``uff.write_object``: data of MATLAB size
    ``[pixel x 1 x 1 x frame]`` (h5py shape ``(frame, 1, 1, pixel)``, pixel = line *
    n_samples + sample), ``scan/x_axis`` and ``scan/z_axis`` as ``(1, N)``, scalars
    ``(1, 1)``, ``pulse/center_frequency``, ``sequence/wave_0001/sound_speed``,
    ``sampling_frequency``, ``frame_rate``. With ``iq=True`` the data is the analytic
    signal demodulated by ``exp(-j 2 pi f_mod tau)``, ``tau = 2 z / c``, stored as
    ``data/real`` + ``data/imag`` (``complex_layout="group"``) or a compound dataset
    (``"compound"``).
    """
    rf = _rf3(rf)
    meta = _metadata(metadata)
    n_frames, n_lines, n_samples = rf.shape
    c, fs = meta["speed_of_sound_m_s"], meta["sampling_frequency_hz"]
    z = meta["start_depth_m"] + np.arange(n_samples) * c / (2 * fs)
    x = ((np.arange(n_lines) - (n_lines - 1) / 2) * meta["line_pitch_m"]
         if x_axis_m is None else np.asarray(x_axis_m, dtype=float))
    data = rf.astype(np.float64)
    if iq:
        from scipy.signal import hilbert

        f_mod = meta["center_frequency_hz"] if modulation_frequency_hz is None \
            else float(modulation_frequency_hz)
        tau = 2 * z / c
        data = hilbert(data, axis=-1) * np.exp(-2j * np.pi * f_mod * tau)
    pixels = data.reshape(n_frames, 1, 1, n_lines * n_samples)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["version"] = np.bytes_("v1.0.2")
            g = f.create_group(name)
            if iq and complex_layout == "compound":
                ct = np.dtype([("real", "<f4"), ("imag", "<f4")])
                arr = np.empty(pixels.shape, dtype=ct)
                arr["real"], arr["imag"] = pixels.real, pixels.imag
                ds = g.create_dataset("data", data=arr, chunks=(1, 1, 1, pixels.shape[-1]))
                _uff_attrs(ds, "single", "data", complex=1)
            elif iq:
                d = g.create_group("data")
                for part, arr in (("real", pixels.real), ("imag", pixels.imag)):
                    ds = d.create_dataset(part, data=arr.astype(np.float32),
                                          chunks=(1, 1, 1, pixels.shape[-1]))
                    _uff_attrs(ds, "single", "data", imaginary=int(part == "imag"))
                _uff_attrs(d, "single", "data", complex=1)
            else:
                ds = g.create_dataset("data", data=pixels.astype(np.float32),
                                      chunks=(1, 1, 1, pixels.shape[-1]))
                _uff_attrs(ds, "single", "data", imaginary=0, complex=0)
            scan = g.create_group("scan")
            _uff_vector(scan, "x_axis", x)
            _uff_vector(scan, "z_axis", z)
            _uff_attrs(scan, "uff.linear_scan", "scan", size=np.array([1.0, 1.0]), array=0)
            _uff_scalar(g, "sampling_frequency", fs)
            _uff_scalar(g, "frame_rate", meta["frame_rate_hz"])
            if iq:
                _uff_scalar(g, "modulation_frequency", f_mod)
            pulse = g.create_group("pulse")
            _uff_scalar(pulse, "center_frequency", meta["center_frequency_hz"])
            _uff_attrs(pulse, "uff.pulse", "pulse", size=np.array([1.0, 1.0]), array=0)
            seq = g.create_group("sequence")
            wave = seq.create_group("sequence_0001")
            _uff_scalar(wave, "sound_speed", c)
            _uff_attrs(wave, "uff.wave", "sequence_0001", size=np.array([1.0, 1.0]), array=0)
            _uff_attrs(seq, "uff.wave", "sequence", size=np.array([1.0, 1.0]), array=1)
            _uff_attrs(g, "uff.beamformed_data", name, size=np.array([1.0, 1.0]), array=0)
    return Path(path)


# -- Ultrasonix .rf --------------------------------------------------------------------------
def write_ultrasonix_fixture(path, rf, metadata: dict, *, tagged: bool = False,
                             probe: int = 0, line_density: int = 128) -> Path:
    """Write int16 ``rf`` as an Ultrasonix ``.rf`` (76-byte header, then the frames).

    ``tagged=True`` writes the older layout with a 4-byte frame number before each frame.
    The header holds ``sf``, ``txf`` (Hz) and ``dr`` (frames/s), rounded to integers;
    speed of sound, line pitch and start depth are not stored (the format lacks them).
    """
    from vibroelasto.io.ultrasonix import SonixHeader

    rf = _rf3(rf)
    if rf.dtype != np.int16:
        raise ValueError(f"an .rf file holds int16 samples, got {rf.dtype}")
    meta = _metadata(metadata)
    n_frames, n_lines, n_samples = rf.shape
    hdr = SonixHeader(type=16, frames=n_frames, w=n_lines, h=n_samples, ss=16,
                      ul_x=0, ul_y=0, ur_x=n_lines - 1, ur_y=0, br_x=n_lines - 1,
                      br_y=n_samples - 1, bl_x=0, bl_y=n_samples - 1, probe=probe,
                      txf=int(round(meta["center_frequency_hz"])),
                      sf=int(round(meta["sampling_frequency_hz"])),
                      dr=int(round(meta["frame_rate_hz"])), ld=line_density, extra=0)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(hdr.pack())
            for k in range(n_frames):
                if tagged:
                    fh.write(np.int32(k).astype("<i4").tobytes())
                fh.write(rf[k].astype("<i2").tobytes())
    return Path(path)


# -- MATLAB ----------------------------------------------------------------------------------
def write_mat_v5_fixture(path, rf, metadata: dict, *, rf_variable: str = "rf",
                         names: dict | None = None, extra: dict | None = None) -> Path:
    """Write a MATLAB v5 MAT-file: ``rf`` as ``[n_samples x n_lines x n_frames]`` and
    the metadata as double scalars (``names`` maps a field to another variable name)."""
    import scipy.io

    rf = _rf3(rf)
    meta = _metadata(metadata)
    names = names or {}
    mdict = {rf_variable: np.transpose(rf, (2, 1, 0))}
    mdict.update({names.get(k, k): np.float64(v) for k, v in meta.items()})
    mdict.update(extra or {})
    with atomic_path(path) as tmp:
        scipy.io.savemat(tmp, mdict, format="5", do_compression=False, oned_as="column")
    return Path(path)


def mat73_header(created_utc: str | None = None) -> bytes:
    """The 128-byte text header MATLAB puts in the 512-byte user block of a v7.3 file."""
    when = created_utc or _dt.datetime.now(_dt.timezone.utc).strftime("%a %b %d %H:%M:%S %Y")
    text = f"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: {when} HDF5 schema 1.00 ."
    return text.encode("ascii").ljust(116, b" ") + b" " * 8 + b"\x00\x02" + b"IM"


_MATLAB_CLASS = {"f8": "double", "f4": "single", "i2": "int16", "i4": "int32", "u2": "uint16",
                 "i1": "int8", "u1": "uint8", "i8": "int64", "u4": "uint32", "u8": "uint64"}


def write_mat_v73_fixture(path, rf, metadata: dict, *, rf_variable: str = "rf",
                          names: dict | None = None, extra: dict | None = None) -> Path:
    """Write a MATLAB v7.3 MAT-file (HDF5 with a 512-byte user block and MATLAB's text
    header): ``rf`` of MATLAB size ``[n_samples x n_lines x n_frames]``, i.e. h5py shape
    ``(n_frames, n_lines, n_samples)``, and the metadata as ``(1, 1)`` double datasets,
    each with the attribute ``MATLAB_class``. ``extra`` maps further variable names to
    vectors, written as MATLAB column vectors ``[N x 1]`` (h5py shape ``(1, N)``)."""
    rf = _rf3(rf)
    meta = _metadata(metadata)
    names = names or {}
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w", userblock_size=512) as f:
            ds = f.create_dataset(rf_variable, data=rf, chunks=(1,) + rf.shape[1:])
            ds.attrs["MATLAB_class"] = np.bytes_(_MATLAB_CLASS[rf.dtype.str[1:]])
            for k, v in meta.items():
                d = f.create_dataset(names.get(k, k), data=np.full((1, 1), v))
                d.attrs["MATLAB_class"] = np.bytes_("double")
            for k, v in (extra or {}).items():
                d = f.create_dataset(k, data=np.asarray(v, dtype=np.float64).reshape(1, -1))
                d.attrs["MATLAB_class"] = np.bytes_("double")
        with open(tmp, "r+b") as fh:
            fh.write(mat73_header())
    return Path(path)


# -- NumPy .npz ------------------------------------------------------------------------------
def write_npz_fixture(path, rf, metadata: dict, *, compressed: bool = False,
                      rf_variable: str = "rf", extra: dict | None = None) -> Path:
    """Write a ``.npz``: ``rf`` ``(n_frames, n_lines, n_samples)`` and 0-d metadata."""
    rf = _rf3(rf)
    arrays = {rf_variable: rf, **{k: np.float64(v) for k, v in _metadata(metadata).items()},
              **(extra or {})}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            (np.savez_compressed if compressed else np.savez)(fh, **arrays)
    return Path(path)


def write_metaimage_fixture(path, rf, *, spacing_mm=(0.3, 0.0192), dtype: str = "<f4",
                            data: str = "single", compressed: bool = False,
                            timestamps_s=None, orientation: str | None = None,
                            header_size: int = 0, extra: dict | None = None) -> Path:
    """Write a MetaImage header ``path`` (``.mhd``, or ``.mha`` for ``data="local"``) and
    its data: ``rf`` ``(n_frames, n_lines, n_samples)`` stored with the lines varying
    fastest (``DimSize = lines samples frames``) as ``dtype`` (its byte order sets
    ``ElementByteOrderMSB``).

    ``data``: ``"single"`` (one ``<stem>.raw``), ``"pattern"`` (``<stem>_%02d.raw 1 N 1``),
    ``"list"`` (``ElementDataFile = LIST`` and ``<stem>_K.raw``) or ``"local"`` (the data
    after the header). ``timestamps_s`` writes ``Seq_FrameNNNN_Timestamp`` fields;
    ``extra`` further header fields (before ``ElementDataFile``).
    """
    path = Path(path)
    rf = _rf3(rf)
    dt = np.dtype(dtype)
    met = {"f4": "MET_FLOAT", "f8": "MET_DOUBLE", "i2": "MET_SHORT", "u2": "MET_USHORT",
           "u1": "MET_UCHAR", "i1": "MET_CHAR", "i4": "MET_INT", "u4": "MET_UINT"}[
               dt.kind + str(dt.itemsize)]
    n_frames, n_lines, n_samples = rf.shape
    disk = np.ascontiguousarray(rf.transpose(0, 2, 1)).astype(dt)   # (frames, samples, lines)
    blobs = [disk[k].tobytes() for k in range(n_frames)]
    fields = {"ObjectType": "Image", "NDims": "3", "DimSize": f"{n_lines} {n_samples} {n_frames}",
              "ElementType": met, "ElementSpacing": " ".join(map(str, spacing_mm)) + " 1",
              "BinaryData": "True",
              "ElementByteOrderMSB": str(dt.byteorder == ">" or (dt.byteorder == "=" and
                                                                  np.little_endian is False)),
              "CompressedData": str(compressed)}
    if header_size:
        fields["HeaderSize"] = str(header_size)
    if orientation:
        fields["UltrasoundImageOrientation"] = orientation
    for k, t in enumerate(timestamps_s if timestamps_s is not None else ()):
        fields[f"Seq_Frame{k:04d}_Timestamp"] = repr(float(t))
    fields.update(extra or {})

    def payload(parts):
        raw = b"".join(parts)
        return zlib.compress(raw) if compressed else raw

    files = {}
    if data == "single":
        files[path.with_suffix(".raw")] = payload(blobs)
        if compressed:
            fields["CompressedDataSize"] = str(len(files[path.with_suffix(".raw")]))
        fields["ElementDataFile"] = path.with_suffix(".raw").name
    elif data in ("pattern", "list"):
        names = [f"{path.stem}_{k + 1:02d}.raw" for k in range(n_frames)]
        files.update({path.parent / n: payload([b]) for n, b in zip(names, blobs)})
        fields["ElementDataFile"] = (f"{path.stem}_%02d.raw 1 {n_frames} 1" if data == "pattern"
                                     else "LIST\n" + "\n".join(names))
    elif data == "local":
        fields["ElementDataFile"] = "LOCAL"
        local = payload(blobs)
        if compressed:
            fields["CompressedDataSize"] = str(len(local))
    else:
        raise ValueError(f"{data=} must be single, pattern, list or local")
    fields["ElementDataFile"] = fields.pop("ElementDataFile")   # the header's last line
    text = "".join(f"{k} = {v}\n" for k, v in fields.items()).encode("ascii")
    for f, blob in files.items():
        with atomic_path(f) as tmp:
            Path(tmp).write_bytes(b"\0" * header_size + blob)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(text + (local if data == "local" else b""))
    return path


def small_scan(n_frames: int = 8, n_lines: int = 4, n_samples: int = 1024, *,
               seed: int = 0):
    """An in-memory :class:`~vibroelasto.io.RFScan` of :func:`example_rf` speckle (each
    frame the first shifted by its index in samples, a known motion) with
    :data:`EXAMPLE_METADATA`: the smallest scan the examples track."""
    from vibroelasto.io.container import RFScan

    return RFScan(rf=example_rf(n_frames, n_lines, n_samples, seed=seed), source="",
                  format="array", **EXAMPLE_METADATA)


def chain_displacements(n_lines: int = 4, *, duration_s: float = 3.0,
                        frame_rate_hz: float = 200.0, seed: int = 0):
    """The exact motion of the three-layer phantom's chains (10 kPa, 30 kPa from 13 to
    27 mm, 10 kPa; :func:`~vibroelasto.data.named_phantom`) under a 5-25 Hz sweep, relative
    to the probe, as a :class:`~vibroelasto.tracking.Displacements` that tracking without
    error would give: one window per chain node. For examples and tests of the
    identification."""
    from vibroelasto.data import Excitation, ScanConfig, named_phantom, simulate_motion
    from vibroelasto.tracking import Displacements, TrackingParams

    config = ScanConfig(phantom=named_phantom("three-layer"), n_lines=n_lines,
                        duration_s=duration_s, frame_rate_hz=frame_rate_hz, seed=seed,
                        excitation=Excitation(sweep_s=duration_s))
    motion = simulate_motion(config)
    x = (motion.node_displacement_m - motion.probe_displacement_m[:, None, None])
    x = x.astype(np.float32)
    depth = np.asarray(motion.chains.node_depth_m, dtype=float)
    return Displacements(displacement_m=x, correlation=np.ones_like(x),
                         outlier=np.zeros(x.shape, bool), depth_m=depth,
                         time_s=motion.time_s, lateral_m=config.lateral_m,
                         frame_rate_hz=frame_rate_hz, params=TrackingParams(),
                         probe_displacement_m=motion.probe_displacement_m)
