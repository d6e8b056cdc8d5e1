"""One validation vocabulary, so that every message reads the same and a bad value gets
the same error wherever it is caught.

Each check returns the value (converted) or raises with the name, the value and the rule
(``name=value must be ...``), then the fix where one is given. What it raises says whose
fault it is: a parameter value (the default, ``error=ConfigError``: a flag, a
configuration file, an argument; exit code 2) or a value read from a file
(``error=PhysicalRangeError``, an ``InputError``: exit code 1), whose path ``where`` names.
Array contents (:func:`check_all_finite`) are data, an input error.
"""
from __future__ import annotations

import difflib
import math
import numbers

import numpy as np

from vibroelasto.errors import ConfigError, InputError, PhysicalRangeError


#: About how many characters of a value a message echoes (:func:`shorten`).
ECHO_CHARS = 60


def shorten(value, limit: int = ECHO_CHARS) -> str:
    """``repr(value)`` cut to about ``limit`` characters, saying how long it was: a message
    echoes a 300-digit integer or a 10 MB key as its start and its size."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 3 * limit:
        # repr of a huge integer is slow, and refused past 4300 digits
        return f"<an integer of about {int((value.bit_length() - 1) * math.log10(2)) + 1} digits>"
    text = repr(value)
    if len(text) <= limit:
        return text
    if isinstance(value, (str, bytes)):
        size = f"{len(value)} characters"
    elif isinstance(value, (list, tuple, dict)):
        size = f"{len(value)} items"
    else:
        size = f"{len(text)} characters"
    return f"{text[:max(limit - 20, 8)]}... ({size})"


def _fail(name, value, rule, where, fix, error=ConfigError):
    name = name if len(str(name)) <= 2 * ECHO_CHARS else shorten(str(name), 2 * ECHO_CHARS)
    msg = f"{name}={shorten(value)} {rule}"
    if fix:
        msg += f"; {fix}"
    if issubclass(error, InputError):
        raise error(msg, path=where)
    raise error(f"{where}: {msg}" if where else msg)


def check_finite(name: str, value, *, where=None, fix: str | None = None,
                 error=ConfigError) -> float:
    """Return ``value`` as a float, raising if it is not a finite real number."""
    if isinstance(value, (bool, np.bool_)):
        _fail(name, value, "must be a real number, not true or false", where, fix, error)
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        _fail(name, value, "must be a real number", where, fix, error)
    if not math.isfinite(v):
        _fail(name, value, "must be finite", where, fix, error)
    return v


def check_positive(name: str, value, *, where=None, fix: str | None = None,
                   error=ConfigError) -> float:
    """Return ``value`` as a float, raising unless it is finite and > 0."""
    v = check_finite(name, value, where=where, fix=fix, error=error)
    if v <= 0:
        _fail(name, v, "must be > 0", where, fix, error)
    return v


def check_nonnegative(name: str, value, *, where=None, fix: str | None = None,
                      error=ConfigError) -> float:
    """Return ``value`` as a float, raising unless it is finite and >= 0."""
    v = check_finite(name, value, where=where, fix=fix, error=error)
    if v < 0:
        _fail(name, v, "must be >= 0", where, fix, error)
    return v


def check_range(name: str, value, lo: float, hi: float, *, where=None,
                fix: str | None = None, unit: str = "", lo_open: bool = False,
                hi_open: bool = False, error=ConfigError) -> float:
    """Return ``value`` as a float, raising unless ``lo <= value <= hi`` (``<`` at an open
    end: ``lo_open``, ``hi_open``)."""
    v = check_finite(name, value, where=where, fix=fix, error=error)
    if not ((lo < v if lo_open else lo <= v) and (v < hi if hi_open else v <= hi)):
        u = f" {unit}" if unit else ""
        _fail(name, v, f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}"
                       f"{')' if hi_open else ']'}{u}", where, fix, error)
    return v


def check_integer(name: str, value, *, minimum: int | None = None,
                  maximum: int | None = None, where=None, fix: str | None = None,
                  error=ConfigError) -> int:
    """Return ``value`` as an int, raising unless it is a whole number (``3`` or ``3.0``,
    not ``True`` or ``3.5``) in ``[minimum, maximum]``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real) \
            or not math.isfinite(value) or value != int(value):
        _fail(name, value, "must be an integer", where, fix, error)
    v = int(value)
    if minimum is not None and v < minimum:
        _fail(name, v, f"must be >= {minimum}", where, fix, error)
    if maximum is not None and v > maximum:
        _fail(name, v, f"must be <= {maximum}", where, fix, error)
    return v


def check_option(name: str, value, options, *, where=None, fix: str | None = None,
                 error=ConfigError):
    """Return ``value`` unless it is not one of ``options`` (then the message lists them,
    with the nearest one when the value looks like a misspelling)."""
    options = tuple(options)
    if value in options and isinstance(value, type(options[0])):
        return value
    close = difflib.get_close_matches(str(value), [str(o) for o in options], n=1) \
        if isinstance(value, str) else []
    rule = f"must be one of {', '.join(map(str, options))}"
    if close:
        rule += f" (did you mean {close[0]!r}?)"
    _fail(name, value, rule, where, fix, error)


def check_all_finite(name: str, array: np.ndarray, *, where=None, offset: int = 0) -> None:
    """Raise if ``array`` holds NaN or infinity, naming the first bad index.

    ``offset`` is added to the first axis index, for arrays read in chunks.
    """
    a = np.asarray(array)
    if a.dtype.kind not in "fc":
        return
    bad = ~np.isfinite(a)
    if bad.any():
        idx = np.unravel_index(int(np.argmax(bad)), a.shape)
        idx = (idx[0] + offset,) + tuple(int(i) for i in idx[1:]) if idx else idx
        raise PhysicalRangeError(
            f"{name} holds {int(bad.sum())} non-finite value(s) in this block, the first at "
            f"index {tuple(int(i) for i in idx)} ({a[tuple(np.subtract(idx, (offset,) + (0,) * (len(idx) - 1)))]!r}); "
            "samples must be finite: re-export the data or mask the bad frames",
            path=where)


def with_options(params, options: dict, *, what: str):
    """``params`` (a frozen parameter object) with the fields ``options`` names replaced,
    validated again; a name that is not a field is a :class:`ConfigError` naming it and
    the valid ones (``what``: whose options, for the message)."""
    import dataclasses

    if not options:
        return params
    fields = [f.name for f in dataclasses.fields(params) if f.init]
    for key in options:
        if key not in fields:
            close = difflib.get_close_matches(key, fields, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"{shorten(key)} is not an option of {what}{hint}; its "
                              f"options: {', '.join(fields)}")
    return dataclasses.replace(params, **options)
