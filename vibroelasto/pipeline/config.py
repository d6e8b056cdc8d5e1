"""Pipeline configuration: one frozen parameter object per section, from TOML and flags.

Precedence: built-in defaults < the TOML file < ``--set SECTION.KEY=VALUE`` flags (and the
batch flags). Sections, in pipeline order:

``ingest``      :class:`IngestParams` (here)
``track``       ``vibroelasto.tracking.TrackingParams``
``compensate``  ``vibroelasto.identification.CompensationParams``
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
from dataclasses import dataclass, field

from vibroelasto._util.toml import TOMLDecodeError, parse_toml, read_toml
from vibroelasto._util.validate import check_integer, check_option, check_range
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
    """
    format: str = ""
    dtype: str = "auto"
    chunk_frames: int = 32
    reader: dict = field(default_factory=dict)

    def __post_init__(self):
        check_option("dtype", self.dtype, ("auto", "int16", "float32"))
        check_integer("chunk_frames", self.chunk_frames, minimum=1)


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
        K: consecutive displacement windows in each least-squares strain estimate.
    strain_frame : int
        Frame whose accumulated strain (against frame 0) is shown; -1 picks the frame of
        largest total compression.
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
    report_lines: tuple = ()
    dpi: int = 100

    def __post_init__(self):
        check_range("dynamic_range_db", self.dynamic_range_db, 0.0, 200.0, unit="dB",
                    lo_open=True)
        check_integer("strain_windows", self.strain_windows, minimum=2,
                      fix="a slope needs two points")
        check_integer("bmode_frame", self.bmode_frame, minimum=0)
        check_integer("strain_frame", self.strain_frame, minimum=-1, fix="-1 for automatic")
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
        Worker processes; 0 = one per CPU core.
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
    "compensate": ("vibroelasto.identification", "CompensationParams"),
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
    close = difflib.get_close_matches(key.rsplit(".", 1)[-1], valid, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ConfigError(f"unknown key {key!r}{where}{hint}; valid keys: {', '.join(valid)}")


def _coerce(key: str, value, default, where: str):
    """Turn a TOML value into the type the field's default has."""
    if default is dataclasses.MISSING or default is None:
        return tuple(value) if isinstance(value, list) else value
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{key}={value!r}{where} must be true or false")
        return value
    if isinstance(default, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}={value!r}{where} must be a number"
                              f" (like the default {default!r}), in SI units")
        if isinstance(default, int) and isinstance(value, float):
            if value != int(value):
                raise ConfigError(f"{key}={value!r}{where} must be an integer")
            return int(value)
        return float(value) if isinstance(default, float) else value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{key}={value!r}{where} must be a string (like {default!r})")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}={value!r}{where} must be an array (like {list(default)})")
        return tuple(value)
    if isinstance(default, dict):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}={value!r}{where} must be a table")
        return dict(value)
    return value


def build_section(cls, values: dict, *, prefix: str, where: str = "", base=None):
    """Build ``cls`` from ``base`` (or its defaults) updated with ``values``.

    Unknown keys raise :class:`ConfigError` naming the key; nested dataclass fields take
    sub-tables; a ``ValueError`` from the class's own validation is re-raised as a
    :class:`ConfigError` naming the section.
    """
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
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
            kwargs[key] = build_section(type(current), value, prefix=full, where=where,
                                        base=current)
        else:
            kwargs[key] = _coerce(full, value, current, where)
    try:
        if base is not None:
            return dataclasses.replace(base, **kwargs)
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"[{prefix}]{where}: {exc}") from None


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
    return key, value


def _nest(dotted: dict) -> dict:
    out: dict = {}
    for key, value in dotted.items():
        parts = key.split(".")
        if len(parts) < 2:
            raise ConfigError(f"--set key {key!r} must name a section and a key, e.g. "
                              f"track.{key}; sections: {', '.join(SECTIONS)}")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set key {key!r} conflicts with another --set")
        node[parts[-1]] = value
    return out


def load_config(path=None, *, overrides=(), base: PipelineConfig | None = None) \
        -> PipelineConfig:
    """Defaults (or ``base``) < TOML file ``path`` < ``overrides`` (``"sec.key=value"``
    strings or a ``{"sec.key": value}`` dict)."""
    config = default_config() if base is None else base
    layers = []
    if path is not None:
        layers.append((read_toml(path, what="configuration file", see="docs/pipeline.md"),
                       f" in {path}"))
    if overrides:
        items = overrides.items() if isinstance(overrides, dict) else \
            (parse_override(o) for o in overrides)
        layers.append((_nest(dict(items)), " (command line)"))
    for data, where in layers:
        for name, values in data.items():
            if name not in SECTIONS:
                raise _unknown(where, name, SECTIONS)
            if not isinstance(values, dict):
                raise ConfigError(f"{name}{where} must be a table [{name}], not a value")
            current = config.section(name)
            config = config.replace(**{name: build_section(
                type(current), values, prefix=name, where=where, base=current)})
    if path is not None:
        config = config.replace(source=str(path))
    return config
