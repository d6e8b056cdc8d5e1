"""Reader options: validation, the TOML sidecar, and metadata with documented defaults.

Every reader takes the same keyword options (see docs/FORMATS.md, "Reader options"):
metadata values that override or supply what the file holds, and format-specific
choices (which variable holds the RF, in which axis order). They may also come from a
small TOML *sidecar* beside the input (``scan.mat`` + ``scan.toml``); options passed to
:func:`~vibroelasto.io.readers.read_rf` win over the sidecar, the sidecar over the file.
Unknown options raise :class:`~vibroelasto.errors.ConfigError` naming the option.
"""
from __future__ import annotations

import contextlib
import contextvars

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from vibroelasto.errors import ConfigError, InputError, SchemaError
from vibroelasto.io.container import METADATA_FIELDS, PROBE_RECORD_FIELDS, SPEED_OF_SOUND_RANGE_M_S
from vibroelasto.io.guard import not_regular
from vibroelasto.io.limits import ENV_MAX_UPSAMPLE, max_upsample
from vibroelasto._util.toml import read_toml
from vibroelasto._util.validate import shorten

#: Documented defaults for metadata a file may lack (reported in ``RFScan.defaults_used``).
DEFAULTS = {
    "speed_of_sound_m_s": 1540.0,   # soft tissue, the usual beamforming assumption
    "line_pitch_m": 3.0e-4,         # a typical linear-array element pitch (0.3 mm)
    "start_depth_m": 0.0,           # sample 0 at the probe face
}

#: Options each format accepts besides the metadata fields and ``sidecar``.
FORMAT_OPTIONS = {
    "native": frozenset(),
    "uff": frozenset({"group", "channel", "wave", "upsample"}),
    "ultrasonix": frozenset({"scale"}),
    "mat": frozenset({"rf_variable", "axis_order", "variables", "scale"}),
    "npz": frozenset({"rf_variable", "axis_order", "variables", "scale"}),
    "metaimage": frozenset(),
}
#: Array fields a ``variables`` table may name besides the metadata fields.
ARRAY_FIELDS = PROBE_RECORD_FIELDS + ("lateral_m",)
AXIS_NAMES = ("frames", "lines", "samples")


@dataclass(frozen=True)
class ReaderOptions:
    """Validated reader options (from the call and the sidecar, merged).

    Attributes
    ----------
    values : dict
        Metadata field -> value in SI units, overriding the file.
    rf_variable : str or None
        Name of the RF variable (``.mat``, ``.npz``); default ``rf``.
    axis_order : tuple of str or None
        Order of the RF variable's axes as the writing tool shows them, e.g.
        ``("samples", "lines", "frames")`` (MATLAB's ``size``) or
        ``("frames", "lines", "samples")`` (NumPy's ``shape``).
    variables : dict
        Metadata or array field -> name of the variable holding it in the file.
    scale : dict
        Metadata field -> factor turning the file's value into SI (e.g. 1e6 for MHz).
    group, channel, wave, upsample
        UFF choices (see :mod:`vibroelasto.io.uff`).
    sidecar : Path or None
        The sidecar file the options came from, if any.
    """
    values: dict = field(default_factory=dict)
    rf_variable: str | None = None
    axis_order: tuple | None = None
    variables: dict = field(default_factory=dict)
    scale: dict = field(default_factory=dict)
    group: str | None = None
    channel: int | None = None
    wave: int | None = None
    upsample: int | None = None
    sidecar: Path | None = None


def check_inside_folder(path, *, folder=None, what: str = "file") -> Path:
    """Refuse a path that is, or passes through, a link resolving outside ``folder``.

    ``folder`` defaults to the folder ``path`` appears in. Returns the resolved path.
    """
    path = Path(path)
    folder = Path(os.path.abspath(path.parent if folder is None else folder))
    real = Path(os.path.realpath(path))
    real_folder = Path(os.path.realpath(folder))
    if real != real_folder and real_folder not in real.parents:
        raise InputError(f"the {what} is a link to {real}, outside its folder {folder}; "
                         "readers do not follow links out of the input's folder: copy the "
                         "file there instead", path=path)
    return real


def _load_toml(path: Path) -> dict:
    return read_toml(path, what="sidecar", see="docs/FORMATS.md, 'TOML sidecar'")


def sidecar_path(path) -> Path:
    """The sidecar looked for beside ``path``: the same name with suffix ``.toml``."""
    return Path(path).with_suffix(".toml")


def load_sidecar(path, *, input_path=None) -> dict:
    """Read a sidecar (a flat TOML table plus ``[variables]`` and ``[scale]`` tables).

    A sidecar must not be a link leading out of its folder (nor of the input's folder
    when it was found beside the input).
    """
    path = Path(path)
    kind = not_regular(path)
    if kind == "missing":
        raise ConfigError(f"sidecar {path} does not exist")
    if kind is not None:
        raise ConfigError(f"sidecar {path} is {kind}, not a regular file: a sidecar is a TOML "
                          "file (docs/FORMATS.md, 'TOML sidecar')")
    check_inside_folder(path, folder=None if input_path is None else Path(input_path).parent,
                        what="sidecar")
    data = _load_toml(path)
    return data


def _number(name, value, source) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"option {name}={value!r} ({source}) must be a number in SI "
                              "units") from None
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(f"option {name}={value!r} ({source}) must be finite")
    return v


def _index(name, value, source) -> int:
    if isinstance(value, bool):
        raise ConfigError(f"option {name}={value!r} ({source}) must be an integer, not true "
                          "or false")
    try:
        v = int(value)
    except (TypeError, ValueError, OverflowError):   # OverflowError: int(inf)
        raise ConfigError(f"option {name}={value!r} ({source}) must be a finite "
                          "integer") from None
    if v != float(value) or v < 0:
        raise ConfigError(f"option {name}={value!r} ({source}) must be an integer >= 0")
    return v


def _axis_order(value, source) -> tuple:
    names = value.replace(",", " ").split() if isinstance(value, str) else list(value)
    if sorted(names) != sorted(AXIS_NAMES):
        raise ConfigError(f"option axis_order={value!r} ({source}) must name each of "
                          f"{', '.join(AXIS_NAMES)} once, e.g. 'samples,lines,frames'")
    return tuple(names)


def _table(name, value, source, allowed, conv) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(f"option {name} ({source}) must be a table of field = value, "
                          f"got {value!r}")
    out = {}
    for k, v in value.items():
        if k not in allowed:
            raise ConfigError(f"unknown field {k!r} in option {name} ({source}); known: "
                              f"{', '.join(allowed)}")
        out[k] = conv(f"{name}.{k}", v, source)
    return out


def _variable_name(name, value, source) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"option {name}={value!r} ({source}) must be a variable name")
    return value


def _check_keys(fmt: str | None, options: dict, source: str) -> None:
    """Refuse an option no reader of ``fmt`` (None: of any format) knows."""
    own = FORMAT_OPTIONS[fmt] if fmt is not None else set().union(*FORMAT_OPTIONS.values())
    allowed = set(METADATA_FIELDS) | own | {"sidecar"}
    for key in options:
        if key not in allowed:
            other = sorted(f for f, opts in FORMAT_OPTIONS.items() if key in opts)
            hint = (f"; {key!r} applies to {', '.join(other)} files" if other else "")
            where = f" in {source}" if source.startswith("sidecar") else ""
            kind = f"a {fmt} file" if fmt is not None else "any format"
            raise ConfigError(f"unknown reader option {shorten(str(key))}{where} for "
                              f"{kind}; known: {', '.join(sorted(allowed))}{hint}")


def check_reader_options(options: dict, fmt: str | None = None) -> None:
    """Validate reader options before any file is known (``[ingest] reader``, ``config``)
    by the rules :func:`resolve_options` applies when the file is read: the keys some
    reader (of ``fmt``, when given) knows, and every value (a NaN frequency, an unknown
    variable field, ...), each a :class:`~vibroelasto.errors.ConfigError`."""
    if fmt is not None and fmt not in FORMAT_OPTIONS:
        return                     # the format's own check names it
    _check_keys(fmt, options, "the call")
    options = {k: v for k, v in options.items() if k != "sidecar"}
    _options_from(options, dict.fromkeys(options, "reader option"), None)


def resolve_options(fmt: str, path, options: dict) -> ReaderOptions:
    """Merge the sidecar (explicit ``sidecar=`` or ``<stem>.toml`` beside ``path``) with
    the call's ``options`` and validate both."""
    if fmt not in FORMAT_OPTIONS:
        raise ConfigError(f"no reader options for format {fmt!r}")
    options = dict(options)
    _check_keys(fmt, options, "the call")
    side = options.pop("sidecar", None)
    side_data, side_path = {}, None
    if side is not None:
        side_path = Path(side)
        side_data = load_sidecar(side_path)
    elif fmt != "native" and sidecar_path(path) != Path(path) \
            and not_regular(sidecar_path(path)) != "missing":
        side_path = sidecar_path(path)     # (a FIFO or folder there: load_sidecar says so)
        side_data = load_sidecar(side_path, input_path=path)
    if side_path is not None:
        _check_keys(fmt, side_data, f"sidecar {side_path}")
        side_data.pop("sidecar", None)
    merged = {**side_data, **options}
    source = {k: ("reader option" if k in options else f"sidecar {side_path}") for k in merged}
    # (``source`` names where a bad value came from, for the messages)
    return _options_from(merged, source, side_path)


def _options_from(merged: dict, source: dict, side_path) -> ReaderOptions:
    """The :class:`ReaderOptions` of validated ``merged`` options (``source``: where each
    came from, for the messages)."""
    kw = {"sidecar": side_path}
    kw["values"] = {k: _number(k, merged[k], source[k]) for k in METADATA_FIELDS if k in merged}
    if "rf_variable" in merged:
        kw["rf_variable"] = _variable_name("rf_variable", merged["rf_variable"],
                                           source["rf_variable"])
    if "axis_order" in merged:
        kw["axis_order"] = _axis_order(merged["axis_order"], source["axis_order"])
    if "variables" in merged:
        kw["variables"] = _table("variables", merged["variables"], source["variables"],
                                 METADATA_FIELDS + ARRAY_FIELDS, _variable_name)
    if "scale" in merged:
        kw["scale"] = _table("scale", merged["scale"], source["scale"], METADATA_FIELDS,
                             _number)
    if "group" in merged:
        kw["group"] = _variable_name("group", merged["group"], source["group"])
    for k in ("channel", "wave", "upsample"):
        if k in merged:
            kw[k] = _index(k, merged[k], source[k])
    if kw.get("upsample") == 0:
        raise ConfigError("option upsample=0 must be an integer >= 1")
    if kw.get("upsample") is not None and kw["upsample"] > max_upsample():
        raise ConfigError(f"option upsample={kw['upsample']} ({source['upsample']}) is beyond "
                          f"the limit {ENV_MAX_UPSAMPLE}={max_upsample()} on the IQ-to-RF "
                          "upsampling factor (each line that many times longer); use a "
                          f"smaller factor, or raise the limit (environment variable "
                          f"{ENV_MAX_UPSAMPLE}) if it is really meant")
    for name, v in kw["values"].items():
        _check_metadata_option(name, v, source[name])
    return ReaderOptions(**kw)


def _check_metadata_option(name, value, source) -> None:
    """A metadata option's physical rule, as a configuration error (the option's fault,
    not the file's): frequencies and the pitch > 0, the start depth >= 0, the speed of
    sound in SPEED_OF_SOUND_RANGE_M_S."""
    if name == "speed_of_sound_m_s":
        lo, hi = SPEED_OF_SOUND_RANGE_M_S
        if not lo <= value <= hi:
            raise ConfigError(f"option {name}={value!r} ({source}) must be in [{lo:g}, "
                              f"{hi:g}] m/s; soft tissue is about 1540 m/s")
    elif name == "start_depth_m":
        if value < 0:
            raise ConfigError(f"option {name}={value!r} ({source}) must be >= 0")
    elif value <= 0:
        raise ConfigError(f"option {name}={value!r} ({source}) must be > 0 (SI units)")


#: Fields that a command which can do without them (``track``: the displacement needs
#: neither) accepts unstated: the reader gives a placeholder and lists ``name=unstated``
#: in ``defaults_used``; :func:`vibroelasto.io.container.settle_unstated` then estimates
#: the centre frequency from the RF and says that the frame rate counts frames.
UNSTATED_FIELDS = ("center_frequency_hz", "frame_rate_hz")
_UNSTATED = contextvars.ContextVar("vibroelasto_unstated", default=frozenset())


@contextlib.contextmanager
def unstated_allowed(names=UNSTATED_FIELDS):
    """While reading for a command that can do without ``names`` (of UNSTATED_FIELDS)."""
    token = _UNSTATED.set(frozenset(names))
    try:
        yield
    finally:
        _UNSTATED.reset(token)


#: The command-line flag that supplies each metadata field: (flag, metavar, the factor
#: from the flag's unit to SI). Lengths on the command line are in millimetres and their
#: flags say so (``-mm``); every other quantity is in SI units. ``cli/_common.py`` builds
#: the reader flags from this table, and the messages below name the same flags.
FIELD_FLAGS = {
    "sampling_frequency_hz": ("--sampling-frequency", "HZ", 1.0),
    "center_frequency_hz": ("--center-frequency", "HZ", 1.0),
    "speed_of_sound_m_s": ("--speed-of-sound", "M_PER_S", 1.0),
    "frame_rate_hz": ("--frame-rate", "HZ", 1.0),
    "line_pitch_m": ("--line-pitch-mm", "MM", 1e-3),
    "start_depth_m": ("--start-depth-mm", "MM", 1e-3),
}

#: While writing a sidecar template (``info --sidecar-template``): a missing field gets a
#: placeholder and ``name=missing`` in ``defaults_used`` instead of an error.
_PLACEHOLDERS = contextvars.ContextVar("vibroelasto_placeholders", default=False)
MISSING = "missing"


@contextlib.contextmanager
def missing_allowed():
    """While reading a file to list what it lacks: every missing metadata field gets a
    placeholder value (checked by nothing downstream: the scan is not for processing) and
    is listed as ``name=missing`` in ``defaults_used``."""
    token = _PLACEHOLDERS.set(True)
    try:
        yield
    finally:
        _PLACEHOLDERS.reset(token)


#: Placeholders that pass the scan's checks (sampling 40 MHz, centre a tenth of it).
_PLACEHOLDER_VALUES = {"sampling_frequency_hz": 4.0e7, "center_frequency_hz": None,
                       "frame_rate_hz": 1.0}


def missing_fields_message(missing: dict) -> str:
    """One line naming every missing field (``missing``: name -> where the file would hold
    it, or None), each with the flag that supplies it."""
    parts = []
    for name, hint in missing.items():
        flag, metavar, _ = FIELD_FLAGS[name]
        parts.append(f"{name} is missing ({hint + '; ' if hint else ''}give {flag} {metavar})")
    how = ("the flags set the reader options of the same names (--option NAME=VALUE in SI "
           "units, or [ingest.reader] in a configuration); or write them in a TOML sidecar: "
           "`vibroelasto info FILE --sidecar-template FILE.toml` writes one to fill in")
    if len(parts) == 1:
        return f"{parts[0]}; {how}"
    return f"{len(parts)} metadata fields are missing: {', '.join(parts)}; {how}"


def resolve_metadata(opts: ReaderOptions, found: dict, *, where=None,
                     hints: dict | None = None) -> tuple[dict, tuple]:
    """The six metadata fields: option, else the file's value (scaled), else a default.

    Parameters
    ----------
    found : dict
        Field -> value read from the file, already in SI units unless ``opts.scale``
        says otherwise; missing or ``None`` when the file lacks it.
    hints : dict, optional
        Field -> where the file would hold it (for the error message).

    Returns
    -------
    metadata, defaults_used
        ``defaults_used`` lists ``"name=value"`` for each documented default applied.

    Raises
    ------
    SchemaError
        Naming every field that is missing at once, each with the flag that supplies it.
    """
    meta, used, missing = {}, [], {}
    for name in METADATA_FIELDS:
        if name in opts.values:
            meta[name] = opts.values[name]
        elif found.get(name) is not None:
            meta[name] = float(found[name]) * opts.scale.get(name, 1.0)
        elif name in DEFAULTS:
            meta[name] = DEFAULTS[name]
            used.append(f"{name}={DEFAULTS[name]:g}")
        elif name in _UNSTATED.get():
            # placeholders that pass the scan's checks, replaced by settle_unstated
            meta[name] = (meta["sampling_frequency_hz"] / 8.0
                          if name == "center_frequency_hz" else 1.0)
            used.append(f"{name}=unstated")
        else:
            missing[name] = (hints or {}).get(name)
    if missing and _PLACEHOLDERS.get():
        for name in missing:
            value = _PLACEHOLDER_VALUES[name]
            meta[name] = meta["sampling_frequency_hz"] / 10.0 if value is None else value
            used.append(f"{name}={MISSING}")
        missing = {}
    if missing:
        raise SchemaError(missing_fields_message(missing), path=where)
    return meta, tuple(used)


def missing_rf(rf_name: str, names, *, where: str, path) -> SchemaError:
    """The error for a file (``where``: "archive", "file") holding no RF variable
    ``rf_name``: the name cut short and at most 10 of the names it holds, so that a long
    option or a file of thousands of variables still makes one short line."""
    names = sorted(names)
    shown = ", ".join(shorten(n) for n in names[:10]) + (
        f" and {len(names) - 10} more" if len(names) > 10 else "")
    return SchemaError(f"no {'array' if where == 'archive' else 'variable'} {shorten(rf_name)}"
                       f" (the RF) in the {where}; it holds {shown or 'nothing'}: name the RF "
                       "with the reader option rf_variable=NAME or in a sidecar", path=path)


def variable_name(opts: ReaderOptions, field_name: str) -> str:
    """The variable that holds ``field_name`` in a ``.mat``/``.npz`` (default: its name)."""
    return opts.variables.get(field_name, field_name)


def check_mapped(opts: ReaderOptions, field_name: str, value, *, path):
    """``value`` (what the file holds for ``field_name``), refused when it is absent but
    the options map the field to a variable by name: a mapping is never ignored."""
    if value is None and field_name in opts.variables:
        name = shorten(opts.variables[field_name])
        raise SchemaError(f"variables.{field_name}={name}: the file has no variable {name} "
                          f"(for {field_name}); name one it holds (vibroelasto info lists "
                          "what a file holds), or drop the mapping", path=path)
    return value


def metadata_from_variables(opts: ReaderOptions, lookup, *, where=None,
                            lateral_m=None, header=None) -> tuple[dict, tuple]:
    """Resolve the metadata of a file of named variables (``.mat``, ``.npz``).

    ``lookup(name)`` returns the scalar variable ``name`` as a float, or ``None`` when
    the file lacks it. Without a line pitch, ``lateral_m`` (if given) supplies the mean
    spacing of the lines. ``header`` (field -> value in SI units) holds what a vendor's
    header struct gave, used where the file has no variable of the field's name (and the
    options name none).
    """
    found, hints = {}, {}
    for name in METADATA_FIELDS:
        var = variable_name(opts, name)
        found[name] = check_mapped(opts, name, lookup(var), path=where)
        if found[name] is None and header and name not in opts.variables:
            found[name] = header.get(name)
            if found[name] is not None and name in opts.scale:
                found[name] /= opts.scale[name]     # already SI: the scale is not for it
        hints[name] = f"no scalar variable {var!r} in the file"
    if found["line_pitch_m"] is None and lateral_m is not None and len(lateral_m) > 1:
        import numpy as np

        found["line_pitch_m"] = float(np.abs(np.diff(lateral_m)).mean())
    return resolve_metadata(opts, found, where=where, hints=hints)


#: What each metadata field is, for the comments of a sidecar template.
FIELD_MEANINGS = {
    "sampling_frequency_hz": "axial (fast-time) sampling frequency, Hz",
    "center_frequency_hz": "transmit centre frequency, Hz",
    "speed_of_sound_m_s": "speed of sound assumed in beamforming, m/s",
    "frame_rate_hz": "frames per second, Hz",
    "line_pitch_m": "distance between neighbouring A-lines, metres",
    "start_depth_m": "depth of sample 0, metres",
}


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def sidecar_template(scan, *, given=()) -> str:
    """The text of a TOML sidecar (docs/FORMATS.md, "TOML sidecar") for the file ``scan``
    was read from: every metadata field the reader needs, those the file (or the options
    ``given``) supplied filled in, those it lacks (``name=missing`` in
    ``scan.defaults_used``, read within :func:`missing_allowed`) and those a default
    supplied as commented lines to fill in. Values in SI units.

    Examples
    --------
    >>> from vibroelasto.io.sidecar import sidecar_template
    >>> from vibroelasto.testing import small_scan
    >>> print(sidecar_template(small_scan()).splitlines()[-1])
    start_depth_m = 0.0  # depth of sample 0, metres (from the file)
    """
    used = {u.split("=", 1)[0]: u.split("=", 1)[1] for u in scan.defaults_used}
    name = Path(scan.source).name if scan.source else "the input"
    lines = [f"# Reader options for {name} (docs/FORMATS.md, 'TOML sidecar'), in SI units.",
             "# Fill in each line marked MISSING and remove its leading '#'. Saved beside the",
             f"# input as {Path(name).with_suffix('.toml').name} it is read without --sidecar;"
             " options on the",
             "# command line win over it, it wins over the file.", ""]
    n_missing = 0
    for field_name in METADATA_FIELDS:
        meaning = FIELD_MEANINGS[field_name]
        flag = FIELD_FLAGS[field_name][0]
        state = used.get(field_name)
        if state == MISSING:
            n_missing += 1
            lines.append(f"# {field_name} =   # MISSING: {meaning} (or {flag})")
        elif state is not None and _is_number(state):
            lines.append(f"# {field_name} = {float(state)!r}  # {meaning} (the reader's "
                         "default: not in the file; uncomment to change)")
        else:
            value = float(getattr(scan, field_name))
            origin = "given as an option" if field_name in given else "from the file"
            lines.append(f"{field_name} = {value!r}  # {meaning} ({origin})")
    if n_missing:
        lines.insert(4, f"# {n_missing} field{'s' if n_missing > 1 else ''} missing.")
    return "\n".join(lines) + "\n"
