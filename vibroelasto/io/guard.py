"""The boundary of the readers: what may be opened, and what a failure becomes.

:func:`check_regular_file` runs before any reader opens a path, so that a FIFO (which would
block ``open`` until a writer comes), a device such as ``/dev/null`` or a folder gets a
message saying what it is. :func:`open_regular` opens a file for reading without ever
blocking (``O_NONBLOCK``) and checks by descriptor what was opened: a regular file, and
where the caller holds the identity taken when the input was checked
(:func:`file_identity`), that very file, so that a link or a FIFO swapped in after the
check is refused, never read. :func:`reader_errors` wraps every reader call in
:func:`vibroelasto.io.readers.read_rf` (and each frame read,
:meth:`vibroelasto.io.container.FrameSource.read`): any exception a reader or a library
under it raises (``OSError``, ``KeyError``, ``zlib.error``, ``struct.error``,
``UnicodeDecodeError``, ``MemoryError``, h5py's and scipy's errors, ...) becomes one of the
project's :class:`~vibroelasto.errors.InputError` classes naming the file, the problem and
a fix, so that no traceback escapes a reader. A reader's own ``InputError`` or
``ConfigError`` passes unchanged.
"""
from __future__ import annotations

import contextlib
import contextvars
import errno
import os
import stat
import struct
import zipfile
import zlib
from pathlib import Path

from vibroelasto.errors import (ConfigError, CorruptFileError, InputError, PhysicalRangeError,
                                SchemaError, UnsupportedFormatError)

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


def not_regular(path) -> str | None:
    """What ``path`` is when it is not a regular file (``"a FIFO (named pipe)"``,
    ``"a folder"``, ``"missing"``, ...), or ``None`` for a regular file. Links are followed;
    nothing is opened."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "a loop of symbolic links"
        return f"not accessible ({exc.strerror})"
    if stat.S_ISREG(mode):
        return None
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


#: The files a reopen must find as they were first opened: path text -> (device, inode).
_EXPECTED: contextvars.ContextVar = contextvars.ContextVar("expected_files", default=None)


@contextlib.contextmanager
def expect_file(path, identity: tuple):
    """While the block runs, :func:`check_regular_file` of ``path`` (which every reader
    calls before it opens its file, and whose ``stat`` the readers compare with their open
    descriptor) also requires the file ``identity`` names: a reopened file must be the one
    opened first."""
    token = _EXPECTED.set({**(_EXPECTED.get() or {}), str(Path(path)): tuple(identity)})
    try:
        yield
    finally:
        _EXPECTED.reset(token)


def check_regular_file(path, *, what: str = "input", error=CorruptFileError) -> Path:
    """Refuse ``path`` unless it is a regular file (or a link to one), before it is opened
    (and, inside :func:`expect_file`, unless it is still the file first opened)."""
    path = Path(path)
    kind = not_regular(path)
    expected = (_EXPECTED.get() or {}).get(str(path))
    if expected is not None and (kind is not None or file_identity(os.stat(path)) != expected):
        raise CorruptFileError(f"the {what} {SWAPPED}", path=path)
    if kind is None:
        return path
    if kind == "missing":
        msg = "no such file"
    else:
        msg = (f"the {what} is {kind}, not a regular file; readers open regular files "
               "only" + (" (a pipe or device would block or read nothing)"
                         if kind.startswith(("a FIFO", "a character", "a block", "a socket"))
                         else ""))
    if issubclass(error, InputError):
        raise error(msg, path=path)
    raise error(f"{path}: {msg}")


def file_identity(st: os.stat_result) -> tuple:
    """What names one file whatever its path: (device, inode)."""
    return (st.st_dev, st.st_ino)


SWAPPED = ("was replaced after the scan was opened (now another file, a link to one or "
            "a pipe); nothing of it is read: leave the input unchanged while it is read")


@contextlib.contextmanager
def open_regular(path, *, identity: tuple | None = None, what: str = "input",
                 error=CorruptFileError):
    """A binary file object of ``path`` opened without blocking and checked by descriptor.

    The open never waits (``O_NONBLOCK``: a FIFO opens at once and is then refused), and
    ``os.fstat`` of the descriptor must show a regular file; with ``identity`` (what
    :func:`file_identity` gave when the input was checked) it must also be that file, so
    that a symbolic link, another file or a pipe put in its place since is refused before
    a byte is read. The file is closed when the block ends.
    """
    path = Path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        check_regular_file(path, what=what, error=error)   # says what the path is
        raise
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = next((name for test, name in _KINDS if test(st.st_mode)),
                        "not a regular file")
            msg = (f"the {what} {SWAPPED}" if identity is not None else
                   f"the {what} is {kind}, not a regular file; readers open regular files "
                   "only")
            raise error(msg, path=path) if issubclass(error, InputError) else \
                error(f"{path}: {msg}")
        if identity is not None and file_identity(st) != tuple(identity):
            msg = f"the {what} {SWAPPED}"
            raise error(msg, path=path) if issubclass(error, InputError) else \
                error(f"{path}: {msg}")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        fh = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    with fh:
        yield fh


_FIX_CORRUPT = ("the file is truncated, damaged or not what its name says: copy it again "
                "from its source")
_FIX_SCHEMA = "the file does not follow its format's layout (docs/FORMATS.md)"


def input_error(exc: BaseException, path, what: str) -> InputError:
    """The project's error for ``exc`` raised while reading ``what`` of the file ``path``."""
    if isinstance(exc, InputError):
        return exc
    detail = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    if isinstance(exc, MemoryError):
        return InputError(f"{what} needs more memory than is available ({detail}); the "
                          "file declares more data than this machine can hold: read a "
                          "part of it, or use a machine with more memory", path=path)
    if isinstance(exc, PermissionError):
        return InputError(f"{what}: permission denied; make the file readable", path=path)
    if isinstance(exc, UnicodeDecodeError):
        return SchemaError(f"{what}: holds text that is not valid UTF-8 ({exc.reason} at "
                           f"byte {exc.start}); {_FIX_SCHEMA}", path=path)
    if isinstance(exc, ArithmeticError):        # OverflowError, ZeroDivisionError, ...
        return PhysicalRangeError(f"{what}: a value of the file is out of range ({detail}); "
                                  "check the file's values and their units", path=path)
    if isinstance(exc, NotImplementedError):
        return UnsupportedFormatError(f"{what} uses a feature no reader supports ({detail})",
                                      path=path)
    if isinstance(exc, (OSError, EOFError, zipfile.BadZipFile, zlib.error, struct.error,
                        RuntimeError)):
        return CorruptFileError(f"{what} cannot be read ({detail}); {_FIX_CORRUPT}",
                                path=path)
    if isinstance(exc, (KeyError, IndexError, TypeError, ValueError, AttributeError)):
        return SchemaError(f"{what}: unexpected content ({detail}); {_FIX_SCHEMA}", path=path)
    return CorruptFileError(f"{what} cannot be read ({detail}); {_FIX_CORRUPT}", path=path)


#: Errors of the code, not of the file: they pass, so that a bug (or a missing optional
#: dependency, whose ImportError names the extra to install) is not blamed on the input.
PROGRAMMING_ERRORS = (ImportError, NameError, SyntaxError, AssertionError)


@contextlib.contextmanager
def reader_errors(path, what: str):
    """Turn any exception of the block into :func:`input_error` (``InputError`` and
    ``ConfigError`` pass unchanged; so do ``KeyboardInterrupt``, ``SystemExit`` and the
    errors of the code itself, :data:`PROGRAMMING_ERRORS`)."""
    try:
        yield
    except (InputError, ConfigError) + PROGRAMMING_ERRORS:
        raise
    except Exception as exc:
        raise input_error(exc, path, what) from exc
