"""Write a :class:`~vibroelasto.pipeline.config.PipelineConfig` as TOML that reads back equal.

Each key is preceded by the description its parameter class's numpydoc docstring gives;
a key whose value is ``None`` (TOML has no null) is written as a comment, and reading the
file back leaves it at its default, which is that ``None``.
"""
from __future__ import annotations

import dataclasses
import json
import math
import re
import textwrap

from vibroelasto.pipeline.config import SECTIONS, PipelineConfig

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _docs(cls) -> dict:
    """``{parameter: description}`` from the numpydoc ``Parameters`` section of ``cls``.

    Grouped entries (``lo, hi : float``) give every name the same description; an entry
    with no description is described by its type (``mode : "a" or "b"``).
    """
    lines = (cls.__doc__ or "").expandtabs().splitlines()
    out, names, head, body, in_params = {}, [], "", [], False

    def flush():
        text = " ".join(body) or (f"one of {head}" if head else "")
        for n in names:
            out[n] = text

    for line in lines:
        stripped = line.strip()
        if stripped == "Parameters":
            in_params = True
            continue
        if not in_params or (stripped and set(stripped) == {"-"}):
            continue
        if stripped in ("Attributes", "Notes", "Examples", "Returns", "See Also"):
            break
        m = re.match(r"^\s{0,4}(\w+(?:\s*,\s*\w+)*)\s*:\s*(.*)$", line)
        if m and not line.startswith(" " * 6):
            flush()
            names = [n.strip() for n in m.group(1).split(",")]
            head, body = m.group(2).strip(), []
        elif names and stripped:
            body.append(stripped)
    flush()
    return out


def _key(k: str) -> str:
    return k if _BARE_KEY.match(k) else json.dumps(k)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        r = repr(v)
        return r if any(c in r for c in ".en") else r + ".0"
    if isinstance(v, str):
        return json.dumps(v)  # JSON string escapes are valid TOML basic-string escapes
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()
                               if x is not None) + "}"
    if hasattr(v, "item"):
        return _value(v.item())
    if hasattr(v, "value"):
        return _value(v.value)
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")


def _table(lines: list, name: str, obj, docs: dict, comments: bool) -> None:
    values, nested = {}, {}
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            nested[f.name] = v
        else:
            values[f.name] = v
    lines.append(f"[{name}]")
    for k, v in values.items():
        if comments and docs.get(k):
            text = docs[k].replace("``", "")
            lines.extend("# " + t for t in textwrap.wrap(text, 92))
        if v is None:
            lines.append(f"# {_key(k)} = (unset; default None)")
        else:
            lines.append(f"{_key(k)} = {_value(v)}")
    lines.append("")
    for k, v in nested.items():
        _table(lines, f"{name}.{k}", v, _docs(type(v)), comments)


def dump_toml(config: PipelineConfig, *, comments: bool = True, sections=None) -> str:
    """The configuration as TOML text; ``load_config`` of it gives ``config`` back."""
    lines = ["# vibroelasto pipeline configuration (SI units: metres, seconds, hertz).",
             "# Precedence: defaults < this file < command-line --set SECTION.KEY=VALUE.", ""]
    for name in (SECTIONS if sections is None else sections):
        obj = config.section(name)
        docs = _docs(type(obj))
        _table(lines, name, obj, docs, comments)
    return "\n".join(lines)
