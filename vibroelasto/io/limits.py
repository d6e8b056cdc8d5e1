"""Ceilings on what a reader allocates from what a file declares, checked before it inflates
or reads anything (docs/FORMATS.md, "Ceilings", with the parameters' ceilings).

A few bytes of a file can declare gigabytes: a ZIP member or a MAT-file element that
inflates a thousandfold, an HDF5 dataset whose shape is never written, an IQ modulation
frequency that multiplies every line. Each reader compares the declared size with the
ceiling here and refuses the file (:class:`LimitExceededError`, an input error: exit 1)
naming the limit and how to raise it, before it allocates. The ceilings are read from the
environment at each check, by the reader of every ceiling's variable
(:func:`vibroelasto._util.limits.env_override`: one rule, one message; a value that is not
a positive integer is a configuration error, exit 2):

``VIBROELASTO_LIMIT_ARRAY_BYTES``
    Bytes of one array read into memory at once: an inflated ``.npz`` member, a MATLAB
    v5 variable, the compressed data of a MetaImage file (all its data files
    together), a whole HDF5 dataset that is not frames (a probe record, an axis, a truth array), one frame. Default 1 GiB.
``VIBROELASTO_LIMIT_HEADER_BYTES``
    Bytes of a text header (a MetaImage header with the names of its ``LIST``), read
    before anything else. Default 64 MiB.
``VIBROELASTO_LIMIT_UPSAMPLE``
    Largest IQ-to-RF upsampling factor (UFF), from the file's modulation frequency or the
    ``upsample`` option. Default 32.
"""
from __future__ import annotations

from vibroelasto._util.limits import ENV_PREFIX, env_override
from vibroelasto.errors import InputError

ENV_MAX_ARRAY_BYTES = ENV_PREFIX + "ARRAY_BYTES"
ENV_MAX_UPSAMPLE = ENV_PREFIX + "UPSAMPLE"
ENV_MAX_HEADER_BYTES = ENV_PREFIX + "HEADER_BYTES"
#: Default of ``VIBROELASTO_LIMIT_HEADER_BYTES``: 64 MiB, the header of a PLUS sequence of
#: about 100,000 frames with a few per-frame fields each.
DEFAULT_MAX_HEADER_BYTES = 64 << 20
#: Default of ``VIBROELASTO_LIMIT_ARRAY_BYTES``: 1 GiB, four times a 1000-frame scan of 128
#: lines x 2048 int16 samples kept in memory, far beyond any probe record or axis.
DEFAULT_MAX_ARRAY_BYTES = 1 << 30
#: Default of ``VIBROELASTO_LIMIT_UPSAMPLE``: IQ data of real probes (a modulation
#: frequency up to a few times the IQ sampling rate) needs a factor of 2 to 10.
DEFAULT_MAX_UPSAMPLE = 32


class LimitExceededError(InputError):
    """A file declares more than a reader's ceiling allows (exit code 1)."""


def max_array_bytes() -> int:
    """The ceiling on the bytes of one array read into memory (environment or default)."""
    return env_override("array_bytes", DEFAULT_MAX_ARRAY_BYTES, integer=True,
                        what="the bytes of one array a reader holds in memory")


def max_header_bytes() -> int:
    """The ceiling on the bytes of a text header (environment or default)."""
    return env_override("header_bytes", DEFAULT_MAX_HEADER_BYTES, integer=True,
                        what="the bytes of a text header a reader reads")


def max_upsample() -> int:
    """The ceiling on the IQ-to-RF upsampling factor (environment or default)."""
    return env_override("upsample", DEFAULT_MAX_UPSAMPLE, integer=True,
                        what="the IQ-to-RF upsampling factor")


def _size(n: int) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n} bytes"


def check_array_bytes(n_bytes: int, what: str, *, path=None) -> int:
    """Refuse ``what`` (an array the file declares) when ``n_bytes`` exceed the ceiling."""
    limit = max_array_bytes()
    n_bytes = int(n_bytes)
    if n_bytes > limit:
        raise LimitExceededError(
            f"{what} declares {n_bytes:,} bytes ({_size(n_bytes)}), more than the limit "
            f"{ENV_MAX_ARRAY_BYTES}={limit:,} ({_size(limit)}) on one array read into "
            f"memory; refused before reading it. If the file is genuine, raise the limit "
            f"(environment variable {ENV_MAX_ARRAY_BYTES}=BYTES)", path=path)
    return n_bytes
