"""MATLAB MAT-files: v5 (through :func:`scipy.io.loadmat`) and v7.3 (HDF5, through h5py).

By default the RF is the variable ``rf`` of MATLAB size ``[n_samples x n_lines x
n_frames]`` (one A-line per column) and the metadata are scalar variables named like the
native attributes (``sampling_frequency_hz``, ...). Reader options or a TOML sidecar
rename them (``rf_variable``, ``variables``), reorder the axes (``axis_order``, in
MATLAB's ``size`` order) and rescale values (``scale``). A struct field is named
``struct.field``. A v7.3 file keeps the RF in the file (read frame by frame); it is an
HDF5 file whose dimensions h5py sees reversed, so ``[n_samples x n_lines x n_frames]`` is
the h5py shape ``(n_frames, n_lines, n_samples)``. A v5 file is read into memory.
"""
from __future__ import annotations

import numpy as np

from vibroelasto.errors import CorruptFileError, SchemaError
from vibroelasto.io.container import PROBE_RECORD_FIELDS, FrameSource, RFScan
from vibroelasto.io.limits import LimitExceededError, check_array_bytes
from vibroelasto.io.sidecar import (ReaderOptions, check_mapped, metadata_from_variables,
                                    missing_rf, variable_name)

DEFAULT_RF_VARIABLE = "rf"
DEFAULT_AXIS_ORDER = ("samples", "lines", "frames")   # MATLAB size order
MAT73_TEXT = b"MATLAB 7.3 MAT-file"
NOT_NUMERIC_CLASSES = ("char", "logical", "cell", "struct", "function_handle")
#: Structs in which scanners' exports keep the acquisition settings (a Siemens-style
#: ``FileHeader``), read without the user naming them.
HEADER_STRUCTS = ("FileHeader", "Header", "header")
#: Field names of a header struct for each metadata field, compared lower-case without
#: underscores (``SamplingRate``, ``sampling_rate`` and ``samplingrate`` alike).
HEADER_FIELDS = {
    "sampling_frequency_hz": ("samplingrate", "samplingfrequency", "samplerate", "fs",
                              "rfsamplingrate", "rfsamplingfrequency"),
    "center_frequency_hz": ("centerfrequency", "centrefrequency", "transmitfrequency",
                            "txfrequency", "fc", "f0"),
    "frame_rate_hz": ("framerate", "fps"),
    "speed_of_sound_m_s": ("soundspeed", "speedofsound", "c", "c0"),
    "line_pitch_m": ("linepitch", "linespacing"),
}
#: A header frequency below this is in MHz (no RF is sampled, and no transducer transmits,
#: below 10 kHz); a header line pitch above this is in mm (no array's lines are a
#: centimetre apart: vibroelasto.io.container.LINE_PITCH_RANGE_M).
MHZ_BELOW_HZ = 1e4
MM_ABOVE_M = 1e-2


class AxisView:
    """A 3-D array seen with its axes permuted to ``(frames, lines, samples)``.

    Slicing the first axis slices the array's frame axis, so an ``h5py.Dataset``
    is read only where asked.
    """

    def __init__(self, data, perm):
        self.data, self.perm = data, tuple(perm)   # perm[k] = source axis of output axis k
        self.shape = tuple(data.shape[p] for p in self.perm)
        self.dtype = data.dtype

    def __getitem__(self, sl):
        index = [slice(None)] * 3
        index[self.perm[0]] = sl
        block = np.asarray(self.data[tuple(index)])
        return np.array(np.transpose(block, self.perm), order="C")  # a copy, writable


def _perm(order_in_file) -> tuple:
    """Source axis for each of (frames, lines, samples), given the file's axis names."""
    order = list(order_in_file)
    return tuple(order.index(a) for a in ("frames", "lines", "samples"))


def read_mat(path, opts: ReaderOptions = ReaderOptions()) -> RFScan:
    """Open a MAT-file (v5 or v7.3) as an :class:`RFScan`."""
    from vibroelasto.io.guard import check_regular_file

    path = check_regular_file(path)
    with open(path, "rb") as fh:
        head = fh.read(len(MAT73_TEXT))
    if head == MAT73_TEXT or head.startswith(b"\x89HDF\r\n\x1a\n"):
        return _read_v73(path, opts)
    return _read_v5(path, opts)


def _rf_shape_check(shape, name, order, path):
    if len(shape) == 2:   # MATLAB drops a trailing singleton axis: one frame
        return
    if len(shape) != 3:
        raise SchemaError(f"variable {name!r} has size {list(shape)}, expected 3 axes "
                          f"[{' x '.join('n_' + a for a in order)}]", path=path)


def header_metadata(struct: str, fields: dict) -> tuple[dict, list]:
    """The metadata a header struct holds: ``fields`` maps each of its field names to a
    real scalar (or None); returns ``(field -> SI value, notes)``, the notes saying where
    each value came from and in which unit it was read (:data:`MHZ_BELOW_HZ`,
    :data:`MM_ABOVE_M`)."""
    by_key = {k.lower().replace("_", ""): k for k in fields}
    found, notes = {}, []
    for name, keys in HEADER_FIELDS.items():
        key = next((by_key[k] for k in keys if k in by_key and fields[by_key[k]] is not None),
                   None)
        if key is None:
            continue
        value, unit = float(fields[key]), ""
        if name.endswith("_hz") and name != "frame_rate_hz" and 0 < value < MHZ_BELOW_HZ:
            value, unit = value * 1e6, " (read as MHz)"
        elif name == "line_pitch_m" and value > MM_ABOVE_M:
            value, unit = value * 1e-3, " (read as mm)"
        found[name] = value
        notes.append(f"{name}={value:g} from {struct}.{key} = {float(fields[key]):g}{unit}")
    return found, notes


def _assemble(path, opts, rf_data, order, lookup, array_lookup, fmt_close=None,
              header=None) -> RFScan:
    def array(name):
        return check_mapped(opts, name, array_lookup(variable_name(opts, name)), path=path)

    lateral = array("lateral_m")
    records = {name: array(name) for name in PROBE_RECORD_FIELDS}
    found, notes = header or ({}, [])
    meta, used = metadata_from_variables(opts, lookup, where=path, lateral_m=lateral,
                                         header=found)
    # a note for each header value that was used (not one a variable or option gave)
    notes = [n for n in notes if meta[n.split("=")[0]] == found[n.split("=")[0]]]
    view = AxisView(rf_data, _perm(order))
    return RFScan(rf=FrameSource(view, close=fmt_close, where=path), lateral_m=lateral,
                  **records, source=str(path), format="mat", defaults_used=used,
                  notes=tuple(notes), **meta)


# -- v5 -------------------------------------------------------------------------------------
#: Bytes per element of the numeric MATLAB classes (whosmat's class names).
_CLASS_BYTES = {"double": 8, "single": 4, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
                "int32": 4, "uint32": 4, "int64": 8, "uint64": 8, "logical": 1, "char": 2}


def _open_v5(path):
    """A :class:`~vibroelasto.io.mat5.Mat5View` of the file (compressed variables inflated
    lazily, within what they declare), or the file itself for a v4 file (no compression)."""
    from vibroelasto.io.mat5 import HEADER_BYTES, Mat5View, is_v5

    with open(path, "rb") as fh:
        head = fh.read(HEADER_BYTES)
    return Mat5View(path) if is_v5(head) else open(path, "rb")


def _v5_call(path, func, *args, **kwargs):
    """``func(*args, **kwargs)`` of scipy.io, its errors turned into a CorruptFileError."""
    try:
        return func(*args, **kwargs)
    except (CorruptFileError, LimitExceededError):
        raise
    except NotImplementedError:
        raise CorruptFileError("is a MAT-file version this reader cannot read; save it with "
                               "-v7 or -v7.3", path=path) from None
    except Exception as exc:  # scipy raises ValueError, TypeError, OSError, zlib.error ...
        raise CorruptFileError(f"cannot be read as a MATLAB v5 MAT-file ({type(exc).__name__}:"
                               f" {exc}); the file is truncated or damaged", path=path) from None


def _check_v5_sizes(view, listing, names, path):
    """Refuse a variable to be loaded whose declared size is beyond the array ceiling:
    its dimensions times its class's bytes, and (v5) its element's declared bytes,
    compressed or not, both known before anything is inflated."""
    sizes = getattr(view, "element_bytes", [0] * len(listing))
    for k, ((name, shape, cls), element) in enumerate(zip(listing, sizes)):
        if name in names:
            n = int(np.prod(shape, dtype=np.float64)) * _CLASS_BYTES.get(cls, 1)
            check_array_bytes(max(n, element), f"variable {name!r} (size "
                              f"{' x '.join(map(str, shape))}, {cls})", path=path)
            if hasattr(view, "check_element"):
                view.check_element(k, name)


def _v5_get(variables, name):
    top, *fields = name.split(".")
    value = variables.get(top)
    for f in fields:
        if value is None:
            return None
        if not (isinstance(value, np.ndarray) and value.dtype.names and f in value.dtype.names
                and value.size == 1):
            return None
        value = value.ravel()[0][f]
    return value


def _v5_scalar(variables, name, path):
    v = _v5_get(variables, name)
    if v is None:
        return None
    v = np.asarray(v)
    if v.size == 0:
        return None
    if v.size != 1 or v.dtype.kind not in "iuf":
        raise SchemaError(f"variable {name!r} has size {list(v.shape)} and class {v.dtype}, "
                          "expected a real scalar", path=path)
    return float(v.ravel()[0])


def _v5_vector(variables, name, path):
    v = _v5_get(variables, name)
    if v is None or np.size(v) == 0:
        return None
    v = np.asarray(v)
    if v.dtype.kind not in "iuf" or len([n for n in v.shape if n != 1]) > 1:
        raise SchemaError(f"variable {name!r} has size {list(v.shape)}, expected a real "
                          "vector", path=path)
    return v.astype(float).ravel()


def _read_v5(path, opts):
    import scipy.io

    rf_name = opts.rf_variable or DEFAULT_RF_VARIABLE
    order = opts.axis_order or DEFAULT_AXIS_ORDER
    with _open_v5(path) as view:
        found = _v5_call(path, scipy.io.whosmat, view)
        listing = {n: (shape, cls) for n, shape, cls in found}
        top = rf_name.split(".")[0]
        if top not in listing:
            raise missing_rf(rf_name, listing, where="file", path=path)
        fields = list(opts.variables.values()) + [variable_name(opts, n) for n in
                                                  ("sampling_frequency_hz", "center_frequency_hz",
                                                   "speed_of_sound_m_s", "frame_rate_hz",
                                                   "line_pitch_m", "start_depth_m", "lateral_m",
                                                   *PROBE_RECORD_FIELDS)]
        names = sorted({top} | {n.split(".")[0] for n in fields if n.split(".")[0] in listing}
                       | {h for h in HEADER_STRUCTS if h in listing})
        _check_v5_sizes(view, found, names, path)
        view.seek(0)
        variables = _v5_call(path, scipy.io.loadmat, view, variable_names=names,
                             squeeze_me=False, struct_as_record=True, mat_dtype=False)
    rf = _v5_get(variables, rf_name)
    if not isinstance(rf, np.ndarray) or rf.dtype.names or rf.dtype == object:
        raise SchemaError(f"variable {rf_name!r} is not a numeric array (it is "
                          f"{type(rf).__name__} of {getattr(rf, 'dtype', '?')})", path=path)
    _rf_shape_check(rf.shape, rf_name, order, path)
    if rf.ndim == 2:
        rf = rf.reshape(rf.shape + (1,))
    return _assemble(path, opts, rf, order, lambda n: _v5_scalar(variables, n, path),
                     lambda n: _v5_vector(variables, n, path), header=_v5_header(variables))


def _v5_header(variables):
    """The metadata of the first header struct (:data:`HEADER_STRUCTS`) of a v5 file."""
    for struct in HEADER_STRUCTS:
        value = variables.get(struct)
        if isinstance(value, np.ndarray) and value.dtype.names and value.size == 1:
            rec = value.ravel()[0]
            fields = {}
            for key in value.dtype.names:
                v = np.asarray(rec[key])
                fields[key] = (float(v.ravel()[0]) if v.size == 1 and v.dtype.kind in "iuf"
                               else None)
            return header_metadata(struct, fields)
    return None


# -- v7.3 -----------------------------------------------------------------------------------
def _h5_get(f, name, path):
    from vibroelasto.io.h5access import resolve

    return resolve(f, name.replace(".", "/"), path=path)


def _matlab_class(obj, path) -> str:
    from vibroelasto.io.h5access import text_attr

    return text_attr(obj, "MATLAB_class", path=path) or ""


def _h5_numeric(f, name, path):
    """The dataset of variable ``name``, checked (storage, links; real numbers), or
    ``None`` when absent or MATLAB-empty. References (cells, struct arrays) are refused,
    never followed."""
    import h5py

    from vibroelasto.io.h5access import check_dataset, is_complex, number_attr

    ds = _h5_get(f, name, path)
    if ds is None:
        return None
    if not isinstance(ds, h5py.Dataset):
        raise SchemaError(f"variable {name!r} is a {_matlab_class(ds, path) or 'group'}, "
                          "expected a numeric array", path=path)
    check_dataset(ds, path=path)
    if number_attr(ds, "MATLAB_empty", path=path) == 1:
        return None
    cls = _matlab_class(ds, path)
    if h5py.check_dtype(ref=ds.dtype) is not None:
        raise SchemaError(f"variable {name!r} holds object references (MATLAB class "
                          f"{cls or 'cell'}); readers do not follow references: store it as a "
                          "numeric array", path=path)
    if is_complex(ds.dtype):
        raise SchemaError(f"variable {name!r} is complex; it must be real (convert IQ to "
                          "real RF before reading)", path=path)
    if cls in NOT_NUMERIC_CLASSES or ds.dtype.kind not in "iuf":
        raise SchemaError(f"variable {name!r} has MATLAB class {cls or ds.dtype}, expected "
                          "real numbers", path=path)
    return ds


def _h5_scalar(f, name, path):
    from vibroelasto.io.h5access import read_array

    ds = _h5_numeric(f, name, path)
    if ds is None:
        return None
    if ds.size != 1:
        raise SchemaError(f"variable {name!r} has size {list(reversed(ds.shape))}, expected "
                          "a scalar", path=path)
    return float(read_array(ds, path=path).ravel()[0])


def _h5_vector(f, name, path):
    from vibroelasto.io.h5access import read_array

    ds = _h5_numeric(f, name, path)
    if ds is None:
        return None
    if len([n for n in ds.shape if n != 1]) > 1:
        raise SchemaError(f"variable {name!r} has size {list(reversed(ds.shape))}, expected "
                          "a vector", path=path)
    return np.asarray(read_array(ds, path=path), dtype=float).ravel()


def _h5_header(f, path):
    """The metadata of the first header struct (:data:`HEADER_STRUCTS`) of a v7.3 file
    (a group of scalar datasets; anything else in it is passed over)."""
    import h5py

    for struct in HEADER_STRUCTS:
        group = _h5_get(f, struct, path)
        if not isinstance(group, h5py.Group):
            continue
        fields = {}
        for key in group.keys():
            try:
                fields[key] = _h5_scalar(f, f"{struct}.{key}", path)
            except SchemaError:      # a string, an array: not a metadata scalar
                fields[key] = None
        return header_metadata(struct, fields)
    return None


def _read_v73(path, opts):
    from vibroelasto.io.h5access import read_array
    from vibroelasto.io.hdf5 import open_hdf5

    rf_name = opts.rf_variable or DEFAULT_RF_VARIABLE
    order = opts.axis_order or DEFAULT_AXIS_ORDER
    f = open_hdf5(path, kind="a MATLAB v7.3 MAT-file")
    try:
        ds = _h5_get(f, rf_name, path)
        if ds is None:
            raise missing_rf(rf_name, [k for k in f.keys() if not k.startswith("#")],
                             where="file", path=path)
        ds = _h5_numeric(f, rf_name, path)
        if ds is None:
            raise SchemaError(f"variable {rf_name!r} is empty", path=path)
        shape = tuple(reversed(ds.shape))   # MATLAB size
        _rf_shape_check(shape, rf_name, order, path)
        data = ds if ds.ndim == 3 else read_array(ds, path=path)[np.newaxis]
        # h5py sees the axes reversed: its axis k is MATLAB axis (2 - k).
        h5_order = tuple(reversed(order))
        return _assemble(path, opts, data, h5_order, lambda n: _h5_scalar(f, n, path),
                         lambda n: _h5_vector(f, n, path), fmt_close=f.close,
                         header=_h5_header(f, path))
    except BaseException:
        f.close()
        raise
