"""The one boundary every command runs inside: whatever ends a command becomes an exit
code and at most one line on stderr (docs/FORMATS.md, "Exit codes").

======  ==================================================================================
code    meaning
======  ==================================================================================
0       success
1       an input could not be used (:class:`~vibroelasto.errors.InputError`), a product
        could not be written (:class:`~vibroelasto.errors.OutputError`: a full disk), a
        file-system error, out of memory; or, for ``batch``, some scans failed
2       a usage or configuration error (:class:`~vibroelasto.errors.ConfigError`, a
        parameter's ``ValueError`` (one the toolkit's own code raises), a missing optional
        dependency, an output path refused)
3       an internal error: a bug; the line says so and asks for a report (a ``ValueError``
        from inside NumPy, SciPy or any other library, or from a call the toolkit made
        that it did not check first, is a bug too: nothing validated the value)
130     interrupted (Ctrl-C, SIGINT); finished outputs are kept, partial ones removed
141     standard output was closed by its reader (``| head``): nothing is said
======  ==================================================================================

No traceback or library warning reaches the user unless the environment variable
``VIBROELASTO_DEBUG`` is set to a non-empty value other than ``0``; then the traceback is
printed before the line, and warnings and exceptions Python could not raise (in
``__del__``, weakref callbacks) are shown too.
Whatever ends the command, the temporary files this process still owns are removed.
"""
from __future__ import annotations

import contextlib
import dis
import errno
import os
import sys
import traceback
import warnings

from vibroelasto._util import interrupt
from vibroelasto._util.atomic import disk_full_reason, output_of, remove_own_temporaries
from vibroelasto._util.outputs import escape_controls
from vibroelasto.errors import (ConfigError, InputError, OutOfMemoryError,
                                SettingDeprecationWarning)

EXIT_OK, EXIT_INPUT, EXIT_USAGE, EXIT_INTERNAL = 0, 1, 2, 3
EXIT_INTERRUPTED = 130          # 128 + SIGINT, what a shell reports for Ctrl-C
EXIT_STDOUT_CLOSED = 141        # 128 + SIGPIPE, what a shell reports for a closed pipe
DEBUG_ENV = "VIBROELASTO_DEBUG"


def debugging() -> bool:
    return os.environ.get(DEBUG_ENV, "") not in ("", "0")


class StdoutError(BaseException):
    """Writing the command's standard output failed (closed pipe, full device). A
    ``BaseException``, so that no handler meant for a stage's errors catches it."""

    def __init__(self, error: OSError):
        super().__init__(error)
        self.error = error


class GuardedStdout:
    """Standard output whose write errors become :class:`StdoutError`, whose control
    characters are escaped (:func:`escape_controls`: a member name printed by ``info``),
    and whose text that the stream's encoding cannot hold (a file name that is not UTF-8)
    is written with backslash escapes instead of stopping the command."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text):
        text = escape_controls(text)
        try:
            try:
                return self._stream.write(text)
            except UnicodeEncodeError:
                enc = getattr(self._stream, "encoding", None) or "utf-8"
                return self._stream.write(text.encode(enc, "backslashreplace").decode(enc))
        except OSError as exc:
            raise StdoutError(exc) from None

    def flush(self):
        try:
            return self._stream.flush()
        except OSError as exc:
            raise StdoutError(exc) from None

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _say(line: str) -> None:
    """One line on stderr; a stderr that cannot take it is left alone."""
    with contextlib.suppress(OSError, ValueError):
        print(escape_controls(_one_line(line)), file=sys.stderr)
        sys.stderr.flush()


def _silence_stdout() -> None:
    """Point the process's stdout at /dev/null, so that the interpreter's last flush does
    not fail again on the closed pipe or full device."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        fd = sys.__stdout__.fileno()
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, fd)
        os.close(devnull)


def _unraisable(unraisable) -> None:
    """An exception Python could not raise: a Ctrl-C that landed in a ``__del__`` is
    remembered (the command still stops); the rest is shown only when debugging."""
    if issubclass(unraisable.exc_type, KeyboardInterrupt):
        interrupt.request()
    elif debugging():
        sys.__unraisablehook__(unraisable)


def _excepthook(exc_type, exc, tb) -> None:
    """An exception printed rather than raised (Cython's ``__dealloc__`` does, h5py's
    among them, when HDF5 cannot close a file on a full disk): as :func:`_unraisable`.
    Nothing escapes the boundary uncaught, so no other exception comes here."""
    if issubclass(exc_type, KeyboardInterrupt):
        interrupt.request()
    elif debugging():
        sys.__excepthook__(exc_type, exc, tb)


_PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__))) + os.sep


def raised_by_the_toolkit(exc: BaseException) -> bool:
    """Whether ``exc`` was raised by a ``raise`` statement of the toolkit's own code (a
    parameter's validation), not inside a library (NumPy's broadcasting, an index out of
    range) nor by a built-in call the toolkit made (``int("x")``, ``np.zeros(-1)``): the
    innermost frame of its traceback is in the package and stops at a ``raise``."""
    tb = exc.__traceback__
    if tb is None:
        return True             # built and handed over, never raised: the toolkit's own
    while tb.tb_next is not None:
        tb = tb.tb_next
    code = tb.tb_frame.f_code
    if not os.path.abspath(code.co_filename).startswith(_PACKAGE):
        return False
    for ins in dis.get_instructions(code):
        if ins.offset == tb.tb_lasti:
            return ins.opname in ("RAISE_VARARGS", "RERAISE")
    return False


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def exit_code(exc: BaseException, command: str) -> int:
    """Say what ended the command (one line on stderr) and return its exit code."""
    name = f"vibroelasto {command}".strip()
    if interrupt.requested() and not isinstance(exc, StdoutError):
        # a Ctrl-C that a library turned into another error (numba's import does) or that
        # was lost and came back at a safe point: the command was interrupted
        exc = KeyboardInterrupt()
    if debugging() and not isinstance(exc, (KeyboardInterrupt, StdoutError)):
        with contextlib.suppress(OSError, ValueError):
            traceback.print_exception(exc, file=sys.stderr)
    if isinstance(exc, KeyboardInterrupt):
        _say(f"{name}: interrupted; finished outputs are kept, partial ones were removed")
        return EXIT_INTERRUPTED
    if isinstance(exc, StdoutError):
        _silence_stdout()
        if exc.error.errno == errno.EPIPE:
            return EXIT_STDOUT_CLOSED
        _say(f"{name}: error: cannot write to standard output "
             f"({exc.error.strerror or exc.error})")
        return EXIT_INPUT
    if isinstance(exc, InputError):
        _say(f"{name}: error: {_one_line(exc)}")
        return EXIT_INPUT
    if isinstance(exc, ConfigError) or (isinstance(exc, ValueError)
                                        and raised_by_the_toolkit(exc)):
        # Parameter objects validate with ValueError (house style); from the command line
        # such a value came from a flag or a configuration file, so it is a usage error.
        # A ValueError from inside a library is not a judged value: it falls to a bug.
        _say(f"{name}: configuration error: {_one_line(exc)}")
        return EXIT_USAGE
    if isinstance(exc, ImportError):
        _say(f"{name}: configuration error: {_one_line(exc)}")
        return EXIT_USAGE
    reason = disk_full_reason(exc)
    if reason is not None:
        where = output_of(exc)
        _say(f"{name}: error: cannot write{' ' + str(where) if where else ''} ({reason}); "
             "nothing was written: free some space or choose another output")
        return EXIT_INPUT
    if isinstance(exc, OSError):
        where = exc.filename or ""
        _say(f"{name}: error: {where}{': ' if where else ''}"
             f"{_one_line(exc.strerror or exc)}")
        return EXIT_INPUT
    if isinstance(exc, OutOfMemoryError):       # it says what ran out and what to change
        _say(f"{name}: error: out of memory: {_one_line(exc)}")
        return EXIT_INPUT
    if isinstance(exc, MemoryError):
        _say(f"{name}: error: out of memory: the input or the settings need more memory "
             "than this machine has (a smaller chunk_frames, or fewer batch workers)")
        return EXIT_INPUT
    text = _one_line(exc)
    if len(text) > 300:
        text = text[:300] + "..."
    _say(f"{name}: internal error: {type(exc).__name__}: {text}; this is a bug, please report "
         f"it with the command line (run it again with {DEBUG_ENV}=1 for the traceback)")
    return EXIT_INTERNAL


def _shown_when_debugging(show):
    """The warning display of the boundary: a setting in an earlier form
    (:class:`~vibroelasto.errors.SettingDeprecationWarning`) is one ``note:`` line on
    stderr; a warning that a library printed (NumPy, Numba, matplotlib) is shown (by
    ``show``) only when debugging, so that a command says one line or nothing. (The test
    suite turns every warning into an error before it would be shown, so none goes
    unnoticed there.)"""
    def showwarning(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, SettingDeprecationWarning):
            _say(f"note: {_one_line(message)}")
        elif debugging():
            show(message, category, filename, lineno, file, line)
    return showwarning


@contextlib.contextmanager
def boundary():
    """Install the boundary's stdout, unraisable hook, warning display and Ctrl-C handling
    for one command; restore them and remove this process's unfinished temporary files
    afterwards."""
    saved = sys.stdout, sys.unraisablehook, sys.excepthook, warnings.showwarning
    sys.stdout = GuardedStdout(sys.stdout)
    sys.unraisablehook, sys.excepthook = _unraisable, _excepthook
    warnings.showwarning = _shown_when_debugging(warnings.showwarning)
    interrupt.clear()
    try:
        with interrupt.sigint_handled():
            yield
    finally:
        remove_own_temporaries()
        sys.stdout, sys.unraisablehook, sys.excepthook, warnings.showwarning = saved
        interrupt.clear()
