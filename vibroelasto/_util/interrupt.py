"""Ctrl-C that always stops a command.

Python turns SIGINT into a ``KeyboardInterrupt`` raised wherever the main thread happens to
be; raised inside a ``__del__`` or a weakref callback (h5py and NumPy run many while a file
is written) it is printed as "Exception ignored" and lost, and the command goes on to
finish. :func:`sigint_handled` installs a handler that also *remembers* the interrupt:
:func:`check` raises it again at the next safe point (before a finished product is moved
into place, :func:`~vibroelasto._util.atomic.atomic_path`, and when the command ends), so
a lost ``KeyboardInterrupt`` still ends the command with nothing half-written.
"""
from __future__ import annotations

import contextlib
import signal
import threading

_requested = False


def request() -> None:
    """Remember that the user asked to stop."""
    global _requested
    _requested = True


def requested() -> bool:
    """Whether an interrupt was asked for (and not yet cleared)."""
    return _requested


def clear() -> None:
    global _requested
    _requested = False


def check() -> None:
    """Raise ``KeyboardInterrupt`` if an interrupt was asked for."""
    if _requested:
        raise KeyboardInterrupt


def _handler(signum, frame):
    request()
    raise KeyboardInterrupt


@contextlib.contextmanager
def sigint_handled():
    """Within the block, SIGINT raises ``KeyboardInterrupt`` and is remembered; also when it
    was ignored when the block began (a process started in the background by a shell
    without job control, or by a parent that ignores SIGINT, inherits it ignored): a
    SIGINT sent to a command always ends it (exit code 130). A handler of the caller's own
    (an application that embeds the toolkit) is left in place. Only in the main thread;
    elsewhere the block changes nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)
    install = previous in (signal.default_int_handler, signal.SIG_IGN, signal.SIG_DFL)
    if install:
        signal.signal(signal.SIGINT, _handler)
    try:
        yield
    finally:
        if install:
            signal.signal(signal.SIGINT, previous)
