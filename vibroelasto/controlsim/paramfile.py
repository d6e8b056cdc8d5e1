"""Read and write controlsim parameter files (TOML), described in docs/FORMATS.md.

Tables ``[absorber]``, ``[primary]``, ``[actuator]`` (leave out for an ideal force actuator) and
``[filters]`` (leave out a key for no such filter; leave out the table for no filters). A key
(or the whole table) left out of ``[absorber]`` or ``[primary]`` takes the thesis-ch3 value; an
unknown table or key is an error naming the key and the file.
"""
from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from vibroelasto.errors import ConfigError, InputError

from .params import (AbsorberParams, ActuatorParams, FilterParams, PrimaryParams, SystemParams,
                     named_parameters)


_TABLES = {"absorber": AbsorberParams, "primary": PrimaryParams, "actuator": ActuatorParams,
           "filters": FilterParams}


def parameters_from_dict(data: dict, *, source: str = "<dict>") -> SystemParams:
    """Build :class:`SystemParams` from a TOML-shaped mapping, rejecting unknown keys."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the parameters must be a table, not {type(data).__name__}")
    for table in data:
        if table not in _TABLES:
            raise ConfigError(f"{source}: unknown table [{table}]; the tables are "
                              f"{', '.join('[' + t + ']' for t in _TABLES)}")
    parts = {}
    for table, kind in _TABLES.items():
        if table not in data:
            continue
        values = data[table]
        if not isinstance(values, dict):
            raise ConfigError(f"{source}: {table} must be a table [{table}], not a value")
        known = [f.name for f in fields(kind)]
        for key, value in values.items():
            if key not in known:
                raise ConfigError(f"{source}: unknown key {key!r} in [{table}]; "
                                  f"the keys of [{table}] are {', '.join(known)}")
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{source}: [{table}] {key}={value!r} must be a number")
        try:
            parts[table] = kind(**{k: float(v) for k, v in values.items()})
        except (InputError, ValueError) as exc:
            raise ConfigError(f"{source}: [{table}] {exc}") from None
    if "filters" in data:
        # A key left out of [filters] means no such filter.
        filters = FilterParams(lowpass_hz=data["filters"].get("lowpass_hz"),
                               highpass_hz=data["filters"].get("highpass_hz"))
    else:
        filters = FilterParams(lowpass_hz=None, highpass_hz=None)
    base = named_parameters("thesis-ch3")
    return SystemParams(absorber=parts.get("absorber", base.absorber),
                        primary=parts.get("primary", base.primary),
                        actuator=parts.get("actuator"), filters=filters)


def load_parameters(path) -> SystemParams:
    """Read a parameter file (TOML) into :class:`SystemParams`.

    Raises
    ------
    ConfigError
        The file cannot be parsed, holds an unknown table or key (named with the file), or a
        value breaks its rule (a mass <= 0, ...).
    """
    from vibroelasto._util.toml import read_toml

    data = read_toml(path, what="parameter file", see="docs/FORMATS.md, 'controlsim parameter "
                     "files (TOML)'")
    return parameters_from_dict(data, source=str(Path(path)))


def parameters_to_toml(params: SystemParams) -> str:
    """The TOML text that :func:`load_parameters` reads back to ``params``."""
    lines = []
    for table in ("absorber", "primary", "actuator"):
        obj = getattr(params, table)
        if obj is None:
            lines.append("# [actuator] left out: ideal force actuator")
            continue
        lines.append(f"[{table}]")
        lines += [f"{f.name} = {getattr(obj, f.name)!r}" for f in fields(obj)]
    lines.append("[filters]")
    for key in ("lowpass_hz", "highpass_hz"):
        value = getattr(params.filters, key)
        lines.append(f"{key} = {value!r}" if value is not None else f"# {key} left out: no filter")
    return "\n".join(lines) + "\n"


def resolve_parameters(spec) -> SystemParams:
    """A :class:`SystemParams`, a named set, or a path to a ``.toml`` file -> SystemParams."""
    if isinstance(spec, SystemParams):
        return spec
    if spec is None:
        return named_parameters("thesis-ch3")
    s = str(spec)
    if s.endswith(".toml") or Path(s).is_file():
        return load_parameters(s)
    return named_parameters(s)
