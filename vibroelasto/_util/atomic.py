"""Atomic file writes: a product is either complete on disk or absent.

A writer works on a temporary file in the destination's folder; on success the file is
flushed, fsynced and moved into place with :func:`os.replace` (atomic on POSIX), then
the folder is fsynced; on any error, ``KeyboardInterrupt`` included, the temporary file
is removed and the destination is left as it was.

A temporary file is named after the process that writes it (docs/FORMATS.md, "Temporary
files")::

    .vibroelasto-tmp-<host>~<pid>~<output name>.<random><suffix>

so that the debris of a killed writer can be told from the file another writer is
filling right now: a temporary file is *stale* when its host is this host and no process
of its pid is alive. The next writer of the same output removes the stale temporary files
of that output (:func:`atomic_path`), and a pipeline run or batch, which holds its
folder's lock, removes every stale one in its folder (:func:`remove_stale_temporaries`).
A file that does not parse as such a name (an input that merely starts with the prefix,
a folder, a link) is never removed.

A write that fails because the disk is full (``ENOSPC``, ``EDQUOT``, or ``EFBIG`` past a
file-size limit) raises :class:`~vibroelasto.errors.OutputError` (exit 1) with one line.
The HDF5 products are written so that such a failure never reaches the HDF5 library
(:mod:`vibroelasto.io.h5write`); an HDF5 file opened by its path whose write failed is
still held open, broken, by the library, and the process must not free it
(:func:`abandon`).
"""
from __future__ import annotations

import atexit
import contextlib
import errno
import os
import re
import socket
import stat
import sys
import tempfile
from pathlib import Path

from vibroelasto._util.interrupt import check as check_interrupt
from vibroelasto.errors import OutputError

TMP_PREFIX = ".vibroelasto-tmp-"
#: Characters of the output's name kept in a temporary file's name (a file name has at
#: most 255 bytes; the prefix, host, pid and random part take the rest).
NAME_KEPT = 120
#: errno values of a full disk, a full quota and a file past the size limit.
DISK_FULL = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})

_TMP_NAME = re.compile(re.escape(TMP_PREFIX)
                       + r"(?P<host>[A-Za-z0-9._-]{1,64})~(?P<pid>[1-9][0-9]{0,9})~(?P<rest>.+)",
                       re.DOTALL)
#: The temporary files this process created and has not yet moved or removed, with their
#: outputs: the command line's boundary removes them whatever ended the command.
_LIVE: dict = {}
#: Exceptions of writes that failed on a full disk, kept with everything their tracebacks
#: hold (:func:`abandon`).
_ABANDONED: list = []


def host_tag() -> str:
    """This host's name as it appears in a temporary file's name (letters, digits, ``.``,
    ``-``, ``_``; at most 64 characters)."""
    name = re.sub(r"[^A-Za-z0-9._-]", "_", socket.gethostname() or "localhost")[:64]
    return name or "localhost"


def temp_prefix(output_name: str) -> str:
    """The start of the name of this process's temporary files for ``output_name``."""
    return f"{TMP_PREFIX}{host_tag()}~{os.getpid()}~{output_name[:NAME_KEPT]}."


def temp_owner(name: str):
    """``(host, pid, rest)`` of a temporary file's name, or None if ``name`` is not one."""
    m = _TMP_NAME.fullmatch(name)
    return None if m is None else (m["host"], int(m["pid"]), m["rest"])


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host (a pid that is someone else's counts
    as alive: its file is left alone)."""
    if pid <= 0:
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True
    return True


def is_stale(path, *, output=None) -> bool:
    """Whether ``path`` is a temporary file a writer on this host left when it died: its
    name parses, its host is this one, its pid is not this process and is dead, and it is
    a regular file (not a folder, not a link). With ``output`` (a path or name), only the
    temporary files of that output count."""
    path = Path(path)
    owner = temp_owner(path.name)
    if owner is None:
        return False
    host, pid, rest = owner
    if host != host_tag() or pid == os.getpid():
        return False
    if output is not None and not rest.startswith(Path(output).name[:NAME_KEPT] + "."):
        return False
    try:
        if not stat.S_ISREG(os.lstat(path).st_mode):
            return False
    except OSError:
        return False
    return not pid_alive(pid)


def stale_temporaries(folder, *, output=None) -> list[Path]:
    """The stale temporary files (:func:`is_stale`) in ``folder``, sorted."""
    try:
        with os.scandir(folder) as it:
            names = [e.name for e in it if e.name.startswith(TMP_PREFIX)]
    except OSError:
        return []
    return sorted(Path(folder) / n for n in names
                  if is_stale(Path(folder) / n, output=output))


def remove_stale_temporaries(folder, *, output=None, keep=()) -> list[Path]:
    """Delete the temporary files killed writers left in ``folder`` (all of them, or only
    ``output``'s); never a live writer's, never anything in ``keep`` (the inputs), never a
    file whose name only looks like one. Returns what was removed."""
    keep = [Path(k) for k in keep]
    removed = []
    for p in stale_temporaries(folder, output=output):
        if any(_same_file(p, k) for k in keep):
            continue
        try:
            p.unlink()
            removed.append(p)
        except OSError:   # gone already, or not ours to remove: leave it
            pass
    return removed


def remove_own_temporaries() -> list[Path]:
    """Delete every temporary file this process created and did not finish (what a writer
    interrupted where no cleanup could run left); the command line calls it on its way
    out."""
    removed = []
    for p in sorted(_LIVE):
        with contextlib.suppress(OSError):
            p.unlink()
            removed.append(p)
        _LIVE.pop(p, None)
    return removed


_H5_FILENAME = re.compile(r"filename = '([^']*)'")
#: The C library's errno as the HDF5 library's error messages quote it.
_H5_ERRNO = re.compile(r"errno = (\d+)")


def _chain(exc):
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        yield exc
        exc = exc.__cause__ or exc.__context__


def output_of(exc: BaseException):
    """The output a failed write was writing (from the file name of the error or of one it
    was raised from, or one of this process's temporary files that they quote), or None."""
    names = [n for e in _chain(exc)
             for n in (getattr(e, "filename", None), *_H5_FILENAME.findall(str(e)))]
    for name in filter(None, names):
        p = Path(str(name))
        for tmp, dest in _LIVE.items():
            if tmp.name == p.name:
                return dest
        if temp_owner(p.name) is None:
            return p
    return None


def abandon(exc: BaseException) -> None:
    """Keep ``exc`` alive, with every object its traceback holds, and let the process end
    without freeing them. HDF5 crashes (SIGSEGV) when it frees the objects of a file whose
    write failed on a full disk, or closes it; so when the library still holds such a file
    (one opened by its path rather than through :mod:`vibroelasto.io.h5write`), its
    objects are never freed: the process exits (:func:`_exit_if_abandoned`) before the
    interpreter would free them. Nothing of the file remains on disk (its temporary file
    is removed, and the library's descriptor of it points at /dev/null)."""
    _ABANDONED.append(exc)


def _descriptors_on(path: Path) -> list[int]:
    """This process's file descriptors open on the file ``path`` (same device and inode),
    found without asking the library that holds them (an HDF5 library whose write failed
    crashes when asked anything)."""
    try:
        st = os.stat(path)
    except OSError:
        return []
    try:
        fds = [int(n) for n in os.listdir("/proc/self/fd")]
    except OSError:   # no /proc: the low descriptors, where files are opened
        fds = list(range(1024))
    found = []
    for fd in fds:
        with contextlib.suppress(OSError):
            other = os.fstat(fd)
            if (other.st_dev, other.st_ino) == (st.st_dev, st.st_ino):
                found.append(fd)
    return found


def _release_failed_hdf5(tmp: Path, exc: BaseException) -> None:
    """After a failed write into ``tmp``: when the HDF5 library itself reported the
    failure (its error text quotes the C library's errno; a file written through
    :mod:`vibroelasto.io.h5write` never lets it see one), the library's state of that file
    is broken: point every descriptor still open on ``tmp`` at /dev/null, so that nothing
    more reaches the disk, and keep the failed write's objects (:func:`abandon`). The
    library is not asked anything: it would crash."""
    def about_tmp(text):   # a failure of this file (not, say, of the input being read)
        names = _H5_FILENAME.findall(text)
        return _H5_ERRNO.search(text) and (not names or any(
            Path(n).name == tmp.name for n in names))

    if not any(about_tmp(str(e)) for e in _chain(exc) if isinstance(e, (OSError,
                                                                          RuntimeError))):
        return
    fds = _descriptors_on(tmp)
    if fds:
        with contextlib.suppress(OSError):
            null = os.open(os.devnull, os.O_RDWR)
            try:
                for fd in fds:
                    os.dup2(null, fd)
            finally:
                os.close(null)
    abandon(exc)


def abandoned() -> bool:
    """Whether a failed write's objects are being kept (:func:`abandon`)."""
    return bool(_ABANDONED)


@atexit.register   # registered early, so it runs after the others
def _exit_if_abandoned() -> None:
    if _ABANDONED:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError, AttributeError):
                stream.flush()
        os._exit(1)   # a write failed: the exit code of a failed run


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def disk_full_reason(exc: BaseException) -> str | None:
    """The reason (``"No space left on device"``, ...) when ``exc``, or an exception it was
    raised from or while handling, says the disk is full, the quota is used up or a file
    grew past the size limit; else None. h5py reports the C library's errno inside its
    message."""
    for e in _chain(exc):
        code = getattr(e, "errno", None)
        if code is None and isinstance(e, (OSError, RuntimeError)):
            m = _H5_ERRNO.search(str(e))
            code = int(m.group(1)) if m else None
        if code in DISK_FULL:
            return os.strerror(code)
    return None


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # some file systems do not allow opening a folder
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path, *, suffix: str | None = None):
    """Yield a temporary path beside ``path``; move it onto ``path`` if the block succeeds.

    The block writes the temporary file by any means (h5py, matplotlib, ...). The final
    file gets ordinary permissions (0666 less the umask), not mkstemp's 0600. Stale
    temporary files of ``path`` (killed writers') are removed first. An interrupt asked
    for while the block ran (:mod:`vibroelasto._util.interrupt`) stops the move: nothing
    is written. A full disk raises :class:`~vibroelasto.errors.OutputError`.
    """
    dest = Path(path)
    folder = dest.parent if str(dest.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(folder, output=dest)
    fd, tmp = tempfile.mkstemp(prefix=temp_prefix(dest.name), dir=folder,
                               suffix=dest.suffix if suffix is None else suffix)
    os.close(fd)
    tmp = Path(tmp)
    _LIVE[tmp] = dest
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        check_interrupt()
        os.replace(tmp, dest)
        _LIVE.pop(tmp, None)
        _fsync_dir(folder)
    except BaseException as exc:
        _release_failed_hdf5(tmp, exc)
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        _LIVE.pop(tmp, None)
        reason = disk_full_reason(exc)
        if reason is not None:
            raise OutputError(f"cannot write {dest} ({reason}); nothing was written: free "
                              "some space or choose another output") from None
        raise


def write_bytes_atomic(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))
