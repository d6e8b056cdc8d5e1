"""Reading the toolkit's TOML files (parameter files, phantoms, sidecars, configurations).

One reader so that every TOML file fails the same way: a :class:`ConfigError` naming the
file and the parser's line and column, or, for a file that is not UTF-8 text, a
:class:`CorruptFileError`. What the file must hold is checked by its owner.
"""
from __future__ import annotations

import sys
from pathlib import Path

from vibroelasto.errors import ConfigError, CorruptFileError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

TOMLDecodeError = tomllib.TOMLDecodeError


def parse_toml(text: str) -> dict:
    """Parse TOML text (raises ``TOMLDecodeError``)."""
    return tomllib.loads(text)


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
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what}" + (f"; {missing}" if missing else "")) \
            from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise CorruptFileError(f"is not a UTF-8 TOML {what}", path=path) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})" + (f"; see {see}" if see else "")) \
            from None
