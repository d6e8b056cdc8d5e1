"""Reading the toolkit's TOML files (parameter files, phantoms, sidecars, configurations).

One reader so that every TOML file fails the same way: a :class:`ConfigError` (exit code 2:
a TOML file is configuration, whichever command reads it) naming the file and the parser's
line and column, or the first byte that is not UTF-8. What the file must hold is checked by
its owner.

Before anything is read, the file must be a regular file of at most
:data:`MAX_TOML_BYTES` (docs/FORMATS.md, "Ceilings"): a FIFO would block the command, a
device such as ``/dev/zero`` would be read until memory runs out. It is opened without
blocking and checked on the open descriptor, then read up to the ceiling and no further,
so a file that grows while it is read is refused too.
"""
from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

from vibroelasto._util.outputs import special_kind
from vibroelasto.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

TOMLDecodeError = tomllib.TOMLDecodeError

#: Largest TOML file read, in bytes (the toolkit's own files take a few kB).
MAX_TOML_BYTES = 1 << 20


def parse_toml(text: str) -> dict:
    """Parse TOML text. Raises ``TOMLDecodeError`` for text that is not TOML, and
    :class:`ConfigError` for TOML that Python cannot hold: arrays or inline tables nested
    deeper than the parser follows, an integer of more than 4300 digits."""
    try:
        return tomllib.loads(text)
    except RecursionError:
        raise ConfigError("arrays or inline tables nested too deeply to be read") from None
    except TOMLDecodeError:
        raise
    except ValueError as exc:   # int() refuses more than sys.get_int_max_str_digits()
        raise ConfigError(f"a value cannot be read ({str(exc).split(':')[0]})") from None


def read_limited(path, *, what: str = "file", limit: int = MAX_TOML_BYTES) -> bytes:
    """The bytes of the regular file ``path``, refusing (:class:`ConfigError`) anything
    but a regular file (checked on the descriptor, opened without blocking) and a file of
    more than ``limit`` bytes. ``FileNotFoundError`` and other ``OSError`` propagate."""
    path = Path(path)
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise ConfigError(f"{path}: is a folder, not a {what}")
        kind = special_kind(st.st_mode)
        if kind is not None:
            raise ConfigError(f"{path}: is {kind}, not a regular file; a {what} must be a "
                              "regular file")
        if st.st_size > limit:
            raise ConfigError(f"{path}: the {what} has {st.st_size} bytes, more than the "
                              f"{limit} a {what} may have (docs/FORMATS.md, 'Ceilings')")
        chunks, n = [], 0
        while n <= limit:
            block = os.read(fd, min(1 << 16, limit + 1 - n))
            if not block:
                break
            chunks.append(block)
            n += len(block)
        if n > limit:
            raise ConfigError(f"{path}: the {what} grew past {limit} bytes while it was read "
                              "(docs/FORMATS.md, 'Ceilings')")
        return b"".join(chunks)
    finally:
        os.close(fd)


def read_toml(path, *, what: str = "TOML file", missing: str = "", see: str = "") -> dict:
    """The mapping in the TOML file ``path``.

    Parameters
    ----------
    what : str
        What the file is, for messages ("parameter file", "phantom file", ...).
    missing : str
        The fix to suggest when the file does not exist.
    see : str
        Where the format is documented, appended to a parse error.
    """
    path = Path(path)
    try:
        raw = read_limited(path, what=what)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what}" + (f"; {missing}" if missing else "")) \
            from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML (byte {exc.start} is not UTF-8 text: a "
                          f"TOML {what} is UTF-8)" + (f"; see {see}" if see else "")) from None
    try:
        return parse_toml(text)
    except (TOMLDecodeError, ConfigError) as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})" + (f"; see {see}" if see else "")) \
            from None
