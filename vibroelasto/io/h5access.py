"""Contained access to the objects of an HDF5 input: the one way the HDF5-based readers
(native, UFF, MATLAB v7.3) open a group, a dataset or an attribute.

Every object is reached link by link from the group it is asked of (:func:`resolve`): a
hard link is followed, a soft link is resolved in turn (at most :data:`MAX_LINK_HOPS`
of them in a row), an external link anywhere on the way is refused, and so is a soft link
that leads nowhere (dangling) or through one. A dataset is then checked before anything is
read from it (:func:`check_dataset`): no external storage (raw data in other files), no
virtual dataset (VDS, data mapped from other files), not a null dataspace, and every byte
its shape declares actually stored: a contiguous dataset's storage covers its shape, a
chunked one has every chunk its shape needs (a chunk never written would read as the fill
value). Arrays read whole (:func:`read_array`, :func:`read_scalar`) are refused beyond the
ceiling of :mod:`vibroelasto.io.limits` before they are read; attributes are read as one
string or one finite number (:func:`text_attr`, :func:`number_attr`), anything else (an
array, invalid UTF-8, NaN, text where a number belongs) a :class:`SchemaError`.

What each refusal is: an external link or storage, an input error naming the object and
the outside file; the rest :class:`SchemaError` (exit code 1), naming the object.
"""
from __future__ import annotations

import math

import h5py
import numpy as np

from vibroelasto.errors import InputError, PhysicalRangeError, SchemaError, UnsupportedFormatError
from vibroelasto.io.limits import check_array_bytes

#: Soft links followed in a row before the chain is taken for a loop (HDF5's own limit).
MAX_LINK_HOPS = 16
_OUTSIDE = ("readers do not follow links out of the input file: copy the data into it "
            "(h5repack, or h5py's copy) and read that")


def _join(node, part: str) -> str:
    return f"{node.name.rstrip('/')}/{part}" if node.name else part


def resolve(group, name: str, *, path=None):
    """The object ``name`` (a path relative to ``group``, or absolute) names, or ``None``
    when no link of that name exists (or the way passes through a dataset).

    Raises :class:`InputError` for an external link on the way, :class:`SchemaError` for
    a dangling soft link or a loop of them.
    """
    return _resolve(group, name, path, [0], ())


def _through(chain) -> str:
    return f" (reached through {', '.join(chain)})" if chain else ""


def _resolve(group, name, path, hops, chain):
    node = group.file["/"] if name.startswith("/") else group
    for part in name.split("/"):
        if part in ("", "."):
            continue
        if not isinstance(node, h5py.Group):
            return None
        here = _join(node, part)
        link = node.get(part, getlink=True)
        if link is None:
            return None
        if isinstance(link, h5py.ExternalLink):
            raise InputError(f"{here} is an external link to {link.filename}:{link.path}"
                             f"{_through(chain)}; " + _OUTSIDE, path=path)
        if isinstance(link, h5py.SoftLink):
            hops[0] += 1
            if hops[0] > MAX_LINK_HOPS:
                raise SchemaError(f"{here}: more than {MAX_LINK_HOPS} soft links in a row "
                                  f"(a loop of links){_through(chain)}; the file is damaged "
                                  "or crafted", path=path)
            step = chain + (f"{here}, a soft link to {link.path}",)
            target = _resolve(node, link.path, path, hops, step)
            if target is None:
                raise SchemaError(f"{here} is a soft link to {link.path}, which does not "
                                  f"exist (a dangling link){_through(chain)}; the file is "
                                  "incomplete", path=path)
            node = target
        elif isinstance(link, h5py.HardLink):
            node = node[part]
        else:
            raise UnsupportedFormatError(f"{here} is a {type(link).__name__}, a kind of link "
                                         "no reader follows", path=path)
    return node


def _layout_name(layout) -> str:
    return {h5py.h5d.COMPACT: "compact", h5py.h5d.CONTIGUOUS: "contiguous",
            h5py.h5d.CHUNKED: "chunked"}.get(layout, f"layout {layout}")


def check_dataset(ds: h5py.Dataset, *, path=None) -> h5py.Dataset:
    """Refuse a dataset whose data is elsewhere or not there (module docstring)."""
    if ds.is_virtual:
        raise InputError(f"dataset {ds.name} is a virtual dataset (VDS) mapping data from "
                         "other files; " + _OUTSIDE, path=path)
    if ds.external:
        files = ", ".join(str(e[0]) for e in ds.external)
        raise InputError(f"dataset {ds.name} keeps its data in other files ({files}: "
                         "external storage); " + _OUTSIDE, path=path)
    if ds.shape is None:
        raise SchemaError(f"dataset {ds.name} has a null dataspace: it holds no data at all",
                          path=path)
    _check_allocated(ds, path)
    return ds


def _check_allocated(ds: h5py.Dataset, path) -> None:
    declared = int(np.prod(ds.shape, dtype=np.int64)) * ds.dtype.itemsize if ds.shape else \
        ds.dtype.itemsize
    if declared == 0:
        return
    dcpl = ds.id.get_create_plist()
    layout = dcpl.get_layout()
    if layout == h5py.h5d.COMPACT:     # the data is in the object header itself
        return
    stored = int(ds.id.get_storage_size())
    what = (f"dataset {ds.name} declares {declared:,} bytes ({ds.shape} {ds.dtype}) but "
            f"stores {stored:,}")
    fix = ("the data was never written (an interrupted writer, or a crafted file): unwritten "
           "data would read as the fill value, so the file is refused; write it again")
    if layout == h5py.h5d.CHUNKED:
        needed = math.prod(-(-n // c) for n, c in zip(ds.shape, ds.chunks))
        have = int(ds.id.get_num_chunks())
        if have < needed:
            raise SchemaError(f"{what}: {have:,} of the {needed:,} chunks its shape needs "
                              f"are written; {fix}", path=path)
    elif stored < declared:
        raise SchemaError(f"{what} ({_layout_name(layout)}); {fix}", path=path)


def _lookup(group, name: str, kind: str, *, path, required: bool, need: str):
    """``(object, its full name)``: ``name`` resolved from ``group``; the object None when
    absent, unless ``required`` (then a :class:`SchemaError`: the ``kind`` is missing, and
    ``need``, the rule that asks for it)."""
    obj = resolve(group, name, path=path)
    where = _join(group, name.lstrip("/")) if not name.startswith("/") else name
    if obj is None and required:
        raise SchemaError(f"{kind} {where} is missing" + (f"; {need}" if need else ""),
                          path=path)
    return obj, where


def open_dataset(group, name: str, *, path=None, required: bool = False, need: str = ""):
    """The dataset ``name`` of ``group``, resolved and checked (:func:`check_dataset`);
    ``None`` when absent, unless ``required`` (then a :class:`SchemaError` ending with
    ``need``, the rule that asks for it)."""
    obj, where = _lookup(group, name, "dataset", path=path, required=required, need=need)
    if obj is None:
        return None
    if isinstance(obj, h5py.Group):
        raise SchemaError(f"{where} is a group, expected a dataset"
                          + (f"; {need}" if need else ""), path=path)
    if not isinstance(obj, h5py.Dataset):
        raise SchemaError(f"{where} is a {type(obj).__name__}, expected a dataset", path=path)
    return check_dataset(obj, path=path)


def open_group(group, name: str, *, path=None, required: bool = False, need: str = ""):
    """The group ``name`` of ``group``, resolved; ``None`` when absent (unless
    ``required``); a dataset there is a :class:`SchemaError`."""
    obj, where = _lookup(group, name, "group", path=path, required=required, need=need)
    if obj is None:
        return None
    if not isinstance(obj, h5py.Group):
        raise SchemaError(f"{where} is a dataset, expected a group"
                          + (f"; {need}" if need else ""), path=path)
    return obj


#: The most objects :func:`check_all` visits (a product holds a few dozen).
MAX_OBJECTS = 100_000


def check_all(f, *, path=None) -> None:
    """Resolve and check every object of the open file ``f`` as :func:`open_dataset` and
    :func:`open_group` would: for a file that another module then reads with plain h5py
    (``results.h5``), so that no link leads out of it and no dataset reads what was never
    stored. Each object is visited once (a hard link back to a group is no loop)."""
    seen, todo, count = {f.id}, [f], 0
    while todo:
        group = todo.pop()
        for name in group:
            obj = resolve(group, name, path=path)
            count += 1
            if count > MAX_OBJECTS:
                raise SchemaError(f"holds more than {MAX_OBJECTS:,} objects; a product holds a "
                                  "few dozen: the file is damaged or crafted", path=path)
            if isinstance(obj, h5py.Dataset):
                check_dataset(obj, path=path)
            elif isinstance(obj, h5py.Group) and obj.id not in seen:
                seen.add(obj.id)
                todo.append(obj)


def members(group, *, path=None) -> dict:
    """Every member of ``group`` by name, each resolved (links checked)."""
    return {name: resolve(group, name, path=path) for name in group}


#: Field names of a compound that stores complex numbers (h5py, USTB, others).
COMPLEX_FIELDS = (("r", "i"), ("real", "imag"), ("re", "im"))


def complex_fields(dtype) -> tuple | None:
    """The (real, imaginary) field names of a compound complex dtype, else ``None``."""
    names = np.dtype(dtype).names or ()
    return next(((re, im) for re, im in COMPLEX_FIELDS if re in names and im in names), None)


def is_complex(dtype) -> bool:
    """Complex numbers, native or as a compound of real and imaginary fields."""
    return np.dtype(dtype).kind == "c" or complex_fields(dtype) is not None


def real_kind(ds, *, path=None, what: str | None = None) -> None:
    """Refuse a dataset that does not hold real numbers (naming complex ones as such)."""
    what = what or f"dataset {ds.name}"
    if is_complex(ds.dtype):
        raise SchemaError(f"{what} holds complex numbers ({ds.dtype}); it must be real: "
                          "a complex value is not cast to its real part", path=path)
    if ds.dtype.kind not in "iuf":
        raise SchemaError(f"{what} has dtype {ds.dtype}, expected real numbers", path=path)


def read_array(ds: h5py.Dataset, *, path=None, real: bool = True,
               what: str | None = None) -> np.ndarray:
    """All of a checked dataset, refused beyond the array ceiling before it is read."""
    what = what or f"dataset {ds.name}"
    if real:
        real_kind(ds, path=path, what=what)
    check_array_bytes(ds.size * ds.dtype.itemsize, what, path=path)
    return np.asarray(ds[()])


def read_vector(group, name: str, *, path=None, one_axis: bool = False) -> np.ndarray | None:
    """A real vector (one axis longer than 1 at most, not a scalar) as float64, or None;
    with ``one_axis`` a dataset of exactly one axis (a record of shape ``(n_frames,)``, as
    the other readers require: ``(n, 1)`` and ``(1, n)`` are refused)."""
    ds = open_dataset(group, name, path=path)
    if ds is None:
        return None
    if ds.ndim == 0 or len([n for n in ds.shape if n != 1]) > 1 or (one_axis and ds.ndim != 1):
        raise SchemaError(f"dataset {ds.name} has shape {ds.shape}, expected a vector",
                          path=path)
    return np.asarray(read_array(ds, path=path), dtype=np.float64).ravel()


def read_scalar(group, name: str, *, path=None) -> float | None:
    """A real, finite scalar (any shape of one element), or ``None`` when absent."""
    ds = open_dataset(group, name, path=path)
    if ds is None:
        return None
    if ds.size != 1:
        raise SchemaError(f"dataset {ds.name} has shape {ds.shape}, expected a scalar",
                          path=path)
    value = float(read_array(ds, path=path).ravel()[0])
    if not math.isfinite(value):
        raise PhysicalRangeError(f"dataset {ds.name} holds {value}, expected a finite number",
                                 path=path)
    return value


def _attr_name(obj, name) -> str:
    return f"root attribute {name!r}" if obj.name == "/" else \
        f"attribute {name!r} of {obj.name}"


def _attr(obj, name, path):
    try:
        return obj.attrs[name]
    except UnicodeDecodeError as exc:
        raise SchemaError(f"{_attr_name(obj, name)} is not valid UTF-8 text ({exc.reason} "
                          f"at byte {exc.start})", path=path) from None
    except (OSError, TypeError, ValueError) as exc:
        raise SchemaError(f"{_attr_name(obj, name)} cannot be read ({exc})",
                          path=path) from None


def _decode(value, name, obj, path) -> str:
    if isinstance(value, bytes):
        try:
            return value.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise SchemaError(f"{_attr_name(obj, name)} is not valid UTF-8 text "
                              f"({exc.reason} at byte {exc.start})", path=path) from None
    return str(value)


def text_attr(obj, name: str, *, path=None, char_codes: bool = False) -> str | None:
    """Attribute ``name`` of ``obj`` as one string, ``None`` when absent.

    Accepted: a string or bytes (UTF-8), or an array of exactly one of them; with
    ``char_codes`` also MATLAB's char arrays, integer UTF-16 code units (0 to 65535), with
    trailing NULs dropped. Anything else is a :class:`SchemaError` naming the attribute.
    """
    if name not in obj.attrs:
        return None
    value = _attr(obj, name, path)
    if isinstance(value, (str, bytes)):
        return _decode(value, name, obj, path).rstrip("\x00")
    a = np.asarray(value)
    if a.dtype.kind in "SUO" and a.size == 1:
        item = a.ravel()[0]
        if isinstance(item, (str, bytes)):
            return _decode(item, name, obj, path).rstrip("\x00")
    if char_codes and a.dtype.kind in "iuf" and a.size <= 65536:
        codes = a.astype(np.float64).ravel()
        if np.all(np.isfinite(codes)) and np.all(codes == np.rint(codes)) \
                and np.all((codes >= 0) & (codes <= 0xFFFF)):
            try:
                return codes.astype("<u2").tobytes().decode("utf-16-le").rstrip("\x00")
            except UnicodeDecodeError:
                pass
        raise SchemaError(f"{_attr_name(obj, name)} holds character codes that are "
                          f"not text ({a.dtype} values such as {codes[:4].tolist()}; MATLAB "
                          "chars are integers 0 to 65535 forming UTF-16)", path=path)
    what = f"an array of shape {a.shape} ({a.dtype})" if a.ndim else f"a {a.dtype} value"
    raise SchemaError(f"{_attr_name(obj, name)} is {what}, expected one string", path=path)


def number_attr(obj, name: str, *, path=None, nonfinite=PhysicalRangeError) -> float | None:
    """Attribute ``name`` of ``obj`` as one finite real number, ``None`` when absent.

    Text (even ``"4e7"``), booleans, arrays of more than one value and complex numbers are
    a :class:`SchemaError`; NaN or infinity a ``nonfinite`` error (a value out of its
    physical range, by default), naming the attribute and its value.
    """
    if name not in obj.attrs:
        return None
    value = _attr(obj, name, path)
    a = np.asarray(value)
    where = _attr_name(obj, name)
    if a.dtype.kind not in "iuf":
        raise SchemaError(f"{where} is {value!r} ({a.dtype}), expected a number", path=path)
    if a.size != 1:
        raise SchemaError(f"{where} is an array of shape {a.shape}, expected one number",
                          path=path)
    x = float(a.ravel()[0])
    if not math.isfinite(x):
        raise nonfinite(f"{where} is {x}, expected a finite number", path=path)
    return x
