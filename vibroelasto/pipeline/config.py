"""Pipeline configuration: one frozen parameter object per section, from TOML and flags.

Precedence: built-in defaults < the TOML file < ``--set SECTION.KEY=VALUE`` flags (and the
batch flags). Sections, in pipeline order:

``ingest``      :class:`IngestParams` (here)
``track``       ``vibroelasto.tracking.TrackingParams``
``compensate``  ``vibroelasto.compensation.CompensationParams``
``identify``    ``vibroelasto.identification.IdentificationParams``
``image``       :class:`ImageParams` (here)
``batch``       :class:`BatchParams` (here; how a batch runs, never part of a product's hash)

Each section is built by the stage package's own frozen parameter class, so its own
validation applies; an unknown key is rejected with its name and the valid ones.
"""
from __future__ import annotations

import dataclasses
import difflib
import importlib
import math
import typing
from dataclasses import dataclass, field

from vibroelasto._util.limits import check_ceiling
from vibroelasto._util.toml import TOMLDecodeError, parse_toml, read_toml
from vibroelasto._util.validate import check_integer, check_option, check_range, shorten
from vibroelasto.errors import ConfigError

EXECUTORS = ("serial", "processes", "dask")


@dataclass(frozen=True)
class IngestParams:
    """Reading the input and writing the native ``rf.h5``.

    Parameters
    ----------
    format : str
        Input format (``native``, ``uff``, ``ultrasonix``, ``mat``, ``npz``); empty:
        detected from the file's content and suffix.
    dtype : str
        Sample type of ``rf.h5``: ``"auto"`` (int16 for 8/16-bit integer input, else
        float32), ``"int16"`` or ``"float32"``.
    chunk_frames : int
        Frames read and written per block; memory grows with it, not with the scan.
    reader : dict
        Options passed to the input format's reader (``read_rf(path, **reader)``), for
        example metadata a file lacks: ``frame_rate_hz = 500.0``. Empty: none.
    depth_range_m : list of 2 floats
        Keep only the samples from this depth to that one, in metres (``--depth-range-mm``);
        within the data's depths. Empty: every sample.
    lines : list of 2 ints
        Keep only lines ``I`` to ``J - 1`` (0-based, ``--lines I J``). Empty: every line.
    """
    format: str = ""
    dtype: str = "auto"
    chunk_frames: int = 32
    reader: dict = field(default_factory=dict)
    depth_range_m: tuple = ()
    lines: tuple = ()

    def __post_init__(self):
        check_option("dtype", self.dtype, ("auto", "int16", "float32"))
        check_integer("chunk_frames", self.chunk_frames, minimum=1)
        check_ceiling("chunk_frames", self.chunk_frames, "ingest_chunk_frames")
        if not isinstance(self.reader, dict):
            raise ConfigError(f"reader={self.reader!r} must be a table of reader options "
                              "(reader = {frame_rate_hz = 500.0}), or empty")
        from vibroelasto.io.sidecar import check_reader_options

        check_reader_options(self.reader, self.format or None)   # as run applies them
        if self.depth_range_m:
            if len(self.depth_range_m) != 2 or any(isinstance(v, (bool, str))
                                                   for v in self.depth_range_m):
                raise ConfigError(f"depth_range_m={list(self.depth_range_m)} must be two "
                                  "depths [from, to] in metres (or empty: every sample)")
            a, b = self.depth_range_m
            if not 0 <= a < b:
                raise ConfigError(f"depth_range_m={list(self.depth_range_m)} must go from a "
                                  "depth >= 0 to a deeper one")
        if self.lines:
            if len(self.lines) != 2:
                raise ConfigError(f"lines={list(self.lines)} must be two line indices [I, J] "
                                  "(lines I to J - 1), or empty: every line")
            for v in self.lines:
                check_integer("lines[]", v, minimum=0, fix="line indices from 0")
            if self.lines[0] >= self.lines[1]:
                raise ConfigError(f"lines={list(self.lines)} must have I < J (lines I to "
                                  "J - 1)")

    def crop(self, scan):
        """``scan`` cut to :attr:`depth_range_m` and :attr:`lines` (as it is, when both
        are empty): :meth:`~vibroelasto.io.RFScan.crop`."""
        return scan.crop(depth_range_m=self.depth_range_m or None,
                         lines=self.lines or None)


@dataclass(frozen=True)
class ImageParams:
    """Images (PNG) and the per-scan report.

    Parameters
    ----------
    dynamic_range_db : float
        B-mode display range below the brightest echo, in dB (log-compressed envelope).
    bmode_frame : int
        Frame shown in the B-mode image (0 = first).
    strain_windows : int
        K: consecutive displacement windows in each least-squares strain estimate (the
        kernel; the report states its length in mm).
    strain_frame : int
        Frame whose strain (from ``strain_from_frame``) the strain and displacement images
        show; -1 picks the frame of largest overall deformation (for a pair: frame 1).
    strain_from_frame : int
        Frame the strain and displacement are measured from (0 = the first: strain
        accumulated over the scan).
    strain_limit_percent : float
        Colour range of the strain image, +- this axial strain in %; 0: symmetric about 0
        at the 98th percentile of |strain| (away from the top and bottom rows the kernel
        runs off).
    report_lines : list of int
        A-lines whose transfer functions and coherence the report plots; empty: three
        lines at a quarter, half and three quarters of the width.
    dpi : int
        Resolution of the PNG images, in dots per inch (figures are 6.4 x 4.8 in).
    """
    dynamic_range_db: float = 50.0
    bmode_frame: int = 0
    strain_windows: int = 5
    strain_frame: int = -1
    strain_from_frame: int = 0
    strain_limit_percent: float = 0.0
    report_lines: tuple = ()
    dpi: int = 100

    def __post_init__(self):
        check_range("dynamic_range_db", self.dynamic_range_db, 0.0, 200.0, unit="dB",
                    lo_open=True)
        check_integer("strain_windows", self.strain_windows, minimum=2,
                      fix="a slope needs two points")
        check_integer("bmode_frame", self.bmode_frame, minimum=0)
        check_integer("strain_frame", self.strain_frame, minimum=-1, fix="-1 for automatic")
        check_integer("strain_from_frame", self.strain_from_frame, minimum=0)
        check_range("strain_limit_percent", self.strain_limit_percent, 0.0, 100.0,
                    unit="%", fix="0 for automatic")
        check_integer("dpi", self.dpi, minimum=20, maximum=600)
        for i in self.report_lines:
            check_integer("report_lines[]", i, minimum=0, fix="line indices")


@dataclass(frozen=True)
class BatchParams:
    """How a batch runs (never changes a product, so never part of its hash).

    Parameters
    ----------
    executor : str
        ``"serial"`` (in this process), ``"processes"`` (a local process pool) or
        ``"dask"`` (dask.distributed; needs ``pip install 'vibroelasto[dask]'``).
    workers : int
        Worker processes; 0 = one per CPU core; more than the cores are capped at the
        cores (with a note).
    scheduler : str
        Address of a running Dask scheduler (``tcp://host:8786``); empty: start a local
        cluster on 127.0.0.1.
    """
    executor: str = "processes"
    workers: int = 0
    scheduler: str = ""

    def __post_init__(self):
        check_option("executor", self.executor, EXECUTORS)
        check_integer("workers", self.workers, minimum=0, fix="0 = one per CPU core")


# section name -> (module, class name); pipeline order.
SECTIONS = {
    "ingest": ("vibroelasto.pipeline.config", "IngestParams"),
    "track": ("vibroelasto.tracking", "TrackingParams"),
    "compensate": ("vibroelasto.compensation", "CompensationParams"),
    "identify": ("vibroelasto.identification", "IdentificationParams"),
    "image": ("vibroelasto.pipeline.config", "ImageParams"),
    "batch": ("vibroelasto.pipeline.config", "BatchParams"),
}
STAGE_SECTIONS = ("ingest", "track", "compensate", "identify", "image")


def section_class(name: str):
    """The frozen parameter class of a section (imported on demand)."""
    module, cls = SECTIONS[name]
    try:
        return getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"section [{name}] needs {module}.{cls}, which is not available "
                          f"({exc}); reinstall vibroelasto") from None


@dataclass(frozen=True)
class PipelineConfig:
    """The whole configuration: one frozen parameter object per section."""
    ingest: object
    track: object
    compensate: object
    identify: object
    image: object
    batch: object
    source: str = "defaults"

    def section(self, name: str):
        return getattr(self, name)

    def as_dict(self, sections=None) -> dict:
        """Plain nested dict of the sections (TOML/JSON-ready; None kept)."""
        names = SECTIONS if sections is None else sections
        return {n: _plain(getattr(self, n)) for n in names}

    def replace(self, **sections) -> "PipelineConfig":
        return dataclasses.replace(self, **sections)


def _plain(obj):
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if f.init}
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalars
        return obj.item()
    if hasattr(obj, "value") and type(obj).__module__ != "builtins":  # enums
        return obj.value
    return obj


def _field_default(f):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _unknown(where: str, key: str, valid) -> ConfigError:
    valid = sorted(valid)
    last = key.rsplit(".", 1)[-1]
    close = difflib.get_close_matches(last, valid, n=1) if len(last) <= 64 else []
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ConfigError(f"unknown key {shorten(key, 2 * 60)}{where}{hint}; valid keys: "
                       f"{', '.join(valid)}")


#: Integers a setting may hold: those of a signed 64-bit integer (what NumPy and HDF5
#: store), so that no larger one fails later, deep in a stage, with a traceback.
INT64_MAX = 2 ** 63 - 1


def _check_number(key: str, value, where: str, *, allow_infinite: bool = False):
    """A finite float (an infinite one where the default is infinite) or an integer that
    fits 64 bits; anything else is a :class:`ConfigError` naming the key."""
    if isinstance(value, float) and (math.isnan(value) or
                                     (math.isinf(value) and not allow_infinite)):
        raise ConfigError(f"{key}={value!r}{where} must be a finite number")
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > INT64_MAX:
        raise ConfigError(f"{key}={shorten(value)}{where} is too large: integers must lie "
                          f"within +-{INT64_MAX} (64 bits)")
    return value


def _check_elements(key: str, values, where: str) -> tuple:
    """The items of an array setting, each number checked by :func:`_check_number`."""
    out = []
    for v in values:
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            _check_number(f"{key}[]", v, where)
        out.append(tuple(v) if isinstance(v, list) else v)
    return tuple(out)


def _hint_kinds(hint) -> set:
    """The kinds (``bool``, ``int``, ``float``, ``str``, ``tuple``, ``dict``) a field's
    type annotation allows, beside None; empty when it says nothing usable."""
    kinds = set()
    for arg in (typing.get_args(hint) or (hint,)):
        if arg is type(None):
            continue
        origin = typing.get_origin(arg) or arg
        for k in (bool, int, float, str, tuple, dict):
            if origin is k:
                kinds.add(k)
        if getattr(origin, "__name__", "") == "ndarray":
            kinds.add(tuple)
    return kinds


_KIND_NAMES = {bool: "true or false", int: "an integer", float: "a number",
               str: "a string", tuple: "an array", dict: "a table"}


def _coerce_by_hint(key: str, value, hint, where: str):
    """A value for a field whose default is None, checked against its annotation."""
    kinds = _hint_kinds(hint)
    wanted = " or ".join(_KIND_NAMES[k] for k in _KIND_NAMES if k in kinds)
    if isinstance(value, list):
        if kinds and tuple not in kinds:
            raise ConfigError(f"{key}={shorten(value)}{where} must be {wanted}, not an array")
        return _check_elements(key, value, where)
    if isinstance(value, dict):
        if kinds and dict not in kinds:
            raise ConfigError(f"{key}={shorten(value)}{where} must be {wanted}, not a table")
        return value
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if number:
        _check_number(key, value, where)
    if not kinds or any(type(value) is k for k in kinds):
        return value
    if number and float in kinds:
        return float(value)
    if number and int in kinds and math.isfinite(value) and value == int(value):
        return int(value)
    raise ConfigError(f"{key}={shorten(value)}{where} must be {wanted}")


def _coerce(key: str, value, default, where: str, hint=None):
    """Turn a TOML value into the type the field's default has (or, for a None default,
    the type its annotation ``hint`` names): a wrongly typed, non-finite or oversized value
    is a :class:`ConfigError` naming the key."""
    if default is dataclasses.MISSING or default is None:
        return _coerce_by_hint(key, value, hint, where)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{key}={shorten(value)}{where} must be true or false")
        return value
    if isinstance(default, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}={shorten(value)}{where} must be a number"
                              f" (like the default {default!r}), in SI units")
        _check_number(key, value, where,
                      allow_infinite=isinstance(default, float) and math.isinf(default))
        if isinstance(default, int) and isinstance(value, float):
            if not math.isfinite(value) or value != int(value):
                raise ConfigError(f"{key}={value!r}{where} must be an integer")
            return _check_number(key, int(value), where)
        return float(value) if isinstance(default, float) else value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{key}={shorten(value)}{where} must be a string (like "
                              f"{default!r})")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}={shorten(value)}{where} must be an array (like "
                              f"{list(default)})")
        return _check_elements(key, value, where)
    if isinstance(default, dict):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}={shorten(value)}{where} must be a table")
        return dict(value)
    return value


def coerce_section(cls, values: dict, *, prefix: str, where: str = "", base=None,
                   earlier: dict | None = None) -> dict:
    """``values`` (a TOML table for ``cls``) as keyword arguments: each value turned into
    its field's type (:func:`_coerce`), a nested parameter class's table into a dict of
    its own; an unknown key is a :class:`ConfigError` naming it. A section class may
    translate an earlier version's keys first (``cls.translate_table(values, base=,
    earlier=, where=)``, ``earlier`` what the layers before set)."""
    translate = getattr(cls, "translate_table", None)
    if translate is not None:
        values = translate(values, base=base, earlier=earlier or {}, where=where)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    try:
        hints = typing.get_type_hints(cls)
    except (NameError, TypeError, AttributeError):  # unresolved: no hint, the class checks
        hints = {}
    kwargs = {}
    for key, value in values.items():
        full = f"{prefix}.{key}"
        if key not in fields:
            raise _unknown(where, full, fields)
        current = getattr(base, key) if base is not None else _field_default(fields[key])
        if dataclasses.is_dataclass(current) and not isinstance(current, type):
            if not isinstance(value, dict):
                raise ConfigError(f"{full}{where} must be a table of {type(current).__name__} "
                                  "fields")
            kwargs[key] = coerce_section(type(current), value, prefix=full, where=where,
                                         base=current)
        else:
            kwargs[key] = _coerce(full, value, current, where, hints.get(key))
    return kwargs


def _merge(into: dict, values: dict) -> dict:
    """``values`` over ``into``, nested tables merged key by key."""
    out = dict(into)
    for k, v in values.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) \
            else v
    return out


def construct_section(cls, kwargs: dict, *, prefix: str, where: str = "", base=None):
    """``base`` (or ``cls``'s defaults) with the coerced ``kwargs`` applied, nested
    sections first; a ``ValueError`` from the class's own validation is re-raised as a
    :class:`ConfigError` naming the section."""
    base = cls() if base is None else base
    flat = {}
    for key, value in kwargs.items():
        current = getattr(base, key)
        if isinstance(value, dict) and dataclasses.is_dataclass(current) and \
                not isinstance(current, type):
            value = construct_section(type(current), value, prefix=f"{prefix}.{key}",
                                      where=where, base=current)
        flat[key] = value
    try:
        return dataclasses.replace(base, **flat)
    except (ValueError, TypeError, OverflowError) as exc:
        raise ConfigError(f"[{prefix}]{where}: {exc}") from None


def build_section(cls, values: dict, *, prefix: str, where: str = "", base=None):
    """Build ``cls`` from ``base`` (or its defaults) updated with ``values`` (a TOML
    table): :func:`coerce_section`, then :func:`construct_section`."""
    kwargs = coerce_section(cls, values, prefix=prefix, where=where, base=base)
    return construct_section(cls, kwargs, prefix=prefix, where=where, base=base)


def default_config() -> PipelineConfig:
    """Every section at its defaults: the parameter classes' own, the one set of defaults
    every command and the library share."""
    return PipelineConfig(**{name: section_class(name)() for name in SECTIONS})


def parse_override(text: str) -> tuple[str, object]:
    """``"track.window_m=2e-3"`` -> ``("track.window_m", 0.002)`` (value read as TOML)."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r} must read SECTION.KEY=VALUE, e.g. "
                          "track.window_m=0.002")
    key, raw = (s.strip() for s in text.split("=", 1))
    try:
        value = parse_toml(f"v = {raw}")["v"]
    except TOMLDecodeError:
        value = raw  # a bare word is a string: identify.method=tf
    except ConfigError as exc:
        raise ConfigError(f"--set {shorten(key, 2 * 60)}: {exc}") from None
    return key, value


def _nest(dotted: dict) -> dict:
    out: dict = {}
    for key, value in dotted.items():
        parts = key.split(".")
        if len(parts) < 2:
            raise ConfigError(f"--set key {shorten(key, 2 * 60)} must name a section and a "
                              f"key, e.g. track.{key if len(key) <= 40 else 'KEY'}; "
                              f"sections: {', '.join(SECTIONS)}")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set key {shorten(key, 2 * 60)} conflicts with another "
                                  "--set")
        node[parts[-1]] = value
    return out


def load_config(path=None, *, overrides=(), base: PipelineConfig | None = None) \
        -> PipelineConfig:
    """The pipeline's configuration: defaults (or ``base``) < TOML file ``path`` <
    ``overrides``.

    Parameters
    ----------
    path : path-like, optional
        A TOML file of sections (``vibroelasto config --dump-defaults`` writes one).
    overrides : list of str or dict
        ``"SECTION.KEY=VALUE"`` strings (the value read as TOML) or a
        ``{"SECTION.KEY": value}`` dict, as ``--set`` gives them.
    base : PipelineConfig, optional
        The configuration the file and overrides change (default: the defaults).

    Returns
    -------
    PipelineConfig
        One frozen parameter object per section; each section is built once from every
        layer, so that a rule between two keys holds whichever layer set them. A wrong key
        or value is a :class:`~vibroelasto.errors.ConfigError` naming it and where it was.

    Examples
    --------
    >>> from vibroelasto.pipeline import load_config
    >>> c = load_config(overrides=["identify.method=msd-iv", "identify.msd.probe=external"])
    >>> c.identify
    IdentificationParams(method='msd-iv', msd=MSDParams(probe='external'))
    >>> load_config(overrides=["track.window=2e-3"])
    Traceback (most recent call last):
    ...
    vibroelasto.errors.ConfigError: unknown key 'track.window' (command line) (did you mean 'window_m'?); valid keys: ...
    """
    config = default_config() if base is None else base
    layers = []
    if path is not None:
        layers.append((read_toml(path, what="configuration file", see="docs/pipeline.md"),
                       f" in {path}"))
    if overrides:
        items = overrides.items() if isinstance(overrides, dict) else \
            (parse_override(o) for o in overrides)
        layers.append((_nest(dict(items)), " (command line)"))
    # each layer's values are checked and typed as they are read (naming their file),
    # then every section is built once from all of them: a rule between two settings
    # (identify.method and the section it reads) holds for the result, whichever layer
    # set each of them
    merged: dict = {}
    wheres: dict = {}
    for data, where in layers:
        for name, values in data.items():
            if name not in SECTIONS:
                raise _unknown(where, name, SECTIONS)
            if not isinstance(values, dict):
                raise ConfigError(f"{name}{where} must be a table [{name}], not a value")
            current = config.section(name)
            kwargs = coerce_section(type(current), values, prefix=name, where=where,
                                    base=current, earlier=merged.get(name))
            merged[name] = _merge(merged.get(name, {}), kwargs)
            wheres.setdefault(name, []).append(where.strip())
    for name, kwargs in merged.items():
        where = " (" + " and ".join(w.strip("()") for w in wheres[name]) + ")"
        config = config.replace(**{name: construct_section(
            type(config.section(name)), kwargs, prefix=name, where=where,
            base=config.section(name))})
    if path is not None:
        config = config.replace(source=str(path))
    return config
