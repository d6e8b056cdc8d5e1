"""One validation helper, so that every message reads the same.

Each check raises :class:`~vibroelasto.errors.PhysicalRangeError` (an ``InputError``)
with the name, the value and the rule; ``where`` prefixes the file or object.
"""
from __future__ import annotations

import math

import numpy as np

from vibroelasto.errors import PhysicalRangeError


def _fail(name, value, rule, where, fix):
    msg = f"{name}={value!r} {rule}"
    if fix:
        msg += f"; {fix}"
    raise PhysicalRangeError(msg, path=where)


def check_finite(name: str, value, *, where=None, fix: str | None = None) -> float:
    """Return ``value`` as a float, raising if it is not a finite real number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        _fail(name, value, "must be a real number", where, fix)
    if not math.isfinite(v):
        _fail(name, value, "must be finite", where, fix)
    return v


def check_positive(name: str, value, *, where=None, fix: str | None = None) -> float:
    """Return ``value`` as a float, raising unless it is finite and > 0."""
    v = check_finite(name, value, where=where, fix=fix)
    if v <= 0:
        _fail(name, v, "must be > 0", where, fix)
    return v


def check_nonnegative(name: str, value, *, where=None, fix: str | None = None) -> float:
    """Return ``value`` as a float, raising unless it is finite and >= 0."""
    v = check_finite(name, value, where=where, fix=fix)
    if v < 0:
        _fail(name, v, "must be >= 0", where, fix)
    return v


def check_range(name: str, value, lo: float, hi: float, *, where=None,
                fix: str | None = None, unit: str = "") -> float:
    """Return ``value`` as a float, raising unless ``lo <= value <= hi``."""
    v = check_finite(name, value, where=where, fix=fix)
    if not lo <= v <= hi:
        u = f" {unit}" if unit else ""
        _fail(name, v, f"must be in [{lo:g}, {hi:g}]{u}", where, fix)
    return v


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
