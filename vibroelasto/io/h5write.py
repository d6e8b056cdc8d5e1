"""New HDF5 files written so that a failed write never reaches the HDF5 library.

HDF5 cannot survive a write that fails on a full disk (``ENOSPC``, ``EDQUOT``, ``EFBIG``
past a file-size limit): once one of its own writes, flushes or its close has failed, the
library's state of that file is broken, and any later use of it, including the close and
the library's cleanup at the interpreter's exit, ends the process with a segmentation
fault. So no write of a product goes to the library's own POSIX driver: every file is
created through h5py's ``fileobj`` driver on a :class:`GuardedFile`, which performs the
writes itself (``os.pwrite``, short writes completed) and, when one fails, remembers the
error and lets HDF5 go on writing into nothing. The library sees only successful writes,
closes the file normally and frees everything; the writer raises the remembered error at
its next check (after each block, and at the end), and
:func:`~vibroelasto._util.atomic.atomic_path` removes the temporary file and reports the
full disk (:class:`~vibroelasto.errors.OutputError`, exit code 1).

A Ctrl-C that lands while HDF5 is inside one of these writes would fail that write the
same way; it is remembered instead (:mod:`vibroelasto._util.interrupt`), the write is
completed (a ``pwrite`` at a fixed offset can be repeated), and the writer stops at its
next check.
"""
from __future__ import annotations

import contextlib
import errno
import os

import h5py

from vibroelasto._util import interrupt


class GuardedFile:
    """The file-like object h5py's ``fileobj`` driver writes a new HDF5 file through.

    ``error`` is the first ``OSError`` a write, a truncation or the open raised (None while
    every write succeeded); from then on writes and truncations are counted but not
    performed, and reads of what was never written give zeros (as HDF5's POSIX driver
    reads beyond the end of a file).
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        self.error: OSError | None = None
        self._pos = 0
        self._size = 0
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_TRUNC
                           | getattr(os, "O_CLOEXEC", 0), 0o600)

    # -- the calls h5py's fileobj driver makes ---------------------------------------
    def seek(self, pos: int, whence: int = os.SEEK_SET) -> int:
        base = {os.SEEK_SET: 0, os.SEEK_CUR: self._pos, os.SEEK_END: self._size}[whence]
        self._pos = base + pos
        return self._pos

    def tell(self) -> int:
        return self._pos

    def read(self, size: int = -1) -> bytes:
        size = self._size - self._pos if size < 0 else size
        data = _uninterrupted(lambda: self._pread(size, self._pos))
        self._pos += size
        return data + bytes(size - len(data))

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        if self.error is None:
            try:
                _uninterrupted(lambda: self._pwrite(view, self._pos))
            except OSError as exc:
                self._fail(exc)
        self._pos += len(view)
        self._size = max(self._size, self._pos)
        return len(view)

    def truncate(self, size: int | None = None) -> int:
        size = self._pos if size is None else int(size)
        if self.error is None:
            try:
                _uninterrupted(lambda: os.ftruncate(self._fd, size))
            except OSError as exc:
                self._fail(exc)
        self._size = size
        return size

    def flush(self) -> None:
        """Nothing is buffered here; :func:`~vibroelasto._util.atomic.atomic_path`
        fsyncs the finished file."""

    # -- the writer's side ------------------------------------------------------------
    def check(self) -> None:
        """Raise the write error, if a write failed, or a Ctrl-C that came during one."""
        if self.error is not None:
            raise self.error
        interrupt.check()

    def close(self) -> None:
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            os.close(fd)

    def _fail(self, exc: OSError) -> None:
        if exc.filename is None:   # name the file (the message of a full disk)
            exc = OSError(exc.errno, exc.strerror, self.path)
        self.error = exc

    def _pread(self, size: int, offset: int) -> bytes:
        chunks, done = [], 0
        while done < size:
            got = os.pread(self._fd, size - done, offset + done)
            if not got:   # the end of what is on disk
                break
            chunks.append(got)
            done += len(got)
        return b"".join(chunks)

    def _pwrite(self, view: memoryview, offset: int) -> None:
        done = 0
        while done < len(view):
            n = os.pwrite(self._fd, view[done:], offset + done)
            if n <= 0:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), self.path)
            done += n


def _uninterrupted(call):
    """``call()`` run to its end: a Ctrl-C raised inside it (Python runs the signal
    handler wherever the main thread is, here inside HDF5) is remembered and the call
    repeated (each is a read or write at a fixed offset, so repeating it is harmless)."""
    while True:
        try:
            return call()
        except KeyboardInterrupt:
            interrupt.request()


@contextlib.contextmanager
def new_hdf5(path, **kwargs):
    """Create the HDF5 file ``path`` (a temporary file of
    :func:`~vibroelasto._util.atomic.atomic_path`) and yield ``(file, guard)``: the open
    :class:`h5py.File` and its :class:`GuardedFile`, whose :meth:`~GuardedFile.check` a
    streaming writer calls after each block. The file is closed when the block ends
    (whatever ended it); a write that failed is raised then, if the block did not raise
    first. ``kwargs`` go to :class:`h5py.File` (``userblock_size``, ...)."""
    guard = GuardedFile(path)
    f = None
    try:
        f = h5py.File(guard, "w", **kwargs)
        yield f, guard
        f.close()
        guard.check()
    finally:
        if f is not None and f.id.valid:
            f.close()
        guard.close()
