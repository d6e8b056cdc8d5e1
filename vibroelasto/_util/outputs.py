"""Where a command may write: one set of rules for every output path, checked before any
work starts (docs/FORMATS.md, "Output paths").

An output file is refused when it is one of the command's inputs (the same path once
resolved, or the same file under another name: a hard or symbolic link), when it exists and
is a folder or anything but a regular file (a device, a FIFO, a socket), when it lies under
a file, or when its folder cannot be written (read-only, no permission). An output folder
is refused when it exists and is not a folder, lies under a file, cannot be written, is
inside an input folder (a frame sequence), or when an input is one of the products the
command writes into it. Each refusal is a :class:`~vibroelasto.errors.ConfigError` (exit
code 2) of one line: the path given on the command line is what has to change. A write
that fails later (a full disk) is an :class:`~vibroelasto.errors.OutputError` (exit 1).
"""
from __future__ import annotations

import glob
import itertools
import os
import stat
from pathlib import Path

from vibroelasto.errors import ConfigError


def printable(path) -> str:
    """``path`` as text that any UTF-8 writer accepts: a file name that is not UTF-8 (its
    undecodable bytes held as surrogates) shows those bytes as ``\\xNN``."""
    return os.fsencode(str(path)).decode("utf-8", "backslashreplace")


def special_kind(mode: int) -> str | None:
    """What a non-regular, non-folder file is ("a character device", ...), or None for a
    regular file or a folder."""
    if stat.S_ISREG(mode) or stat.S_ISDIR(mode):
        return None
    for test, name in ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "a special file"


def same_file(a, b) -> bool:
    """Whether ``a`` and ``b`` name the same file: equal once resolved, or the same inode
    (a hard link, a symbolic link)."""
    a, b = Path(a), Path(b)
    try:
        if a.resolve() == b.resolve():
            return True
    except (OSError, RuntimeError):
        pass
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return False


def _nearest_existing(path: Path) -> Path:
    p = path
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def writable_folder(folder) -> str | None:
    """None if this process may create files in ``folder`` (or in the nearest folder above
    it that exists, where the rest would be created); else the reason. ``os.access``
    reports a read-only file system (EROFS) as well as the permission bits."""
    p = _nearest_existing(Path(folder))
    if not p.is_dir():
        return f"{p} is a file, not a folder"
    mode = os.W_OK | os.X_OK
    ok = (os.access(p, mode, effective_ids=True) if os.access in os.supports_effective_ids
          else os.access(p, mode))
    if not ok:
        why = "read-only file system" if _read_only(p) else "permission denied"
        return f"cannot create files in {p} ({why})"
    return None


def _read_only(p: Path) -> bool:
    try:
        return bool(os.statvfs(p).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        return False


def _inputs(inputs) -> list[Path]:
    return [Path(i) for i in inputs if i is not None and str(i) != ""]


def check_output_file(path, *, inputs=(), flag: str = "--out", example: str = "") -> Path:
    """Refuse an output file path that breaks the rules of the module docstring; returns
    it as a :class:`~pathlib.Path`. ``inputs``: the files the command reads (a name that is
    not an existing file is ignored); ``example``: a file name to suggest for a folder."""
    path = Path(path)
    what = f"{flag} {path}" if flag else str(path)
    for inp in _inputs(inputs):
        if os.path.lexists(inp) and same_file(path, inp):
            raise ConfigError(f"{what} is the input {inp}: writing it would replace the "
                              "input; choose another output path")
    try:
        st = os.stat(path)
    except FileNotFoundError:
        st = None
    except NotADirectoryError:
        st = None   # a parent is a file: said below
    except OSError as exc:
        raise ConfigError(f"{what} cannot be checked ({exc.strerror})") from None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            hint = f", e.g. {path / example}" if example else ""
            raise ConfigError(f"{what} is a folder; give a file name{hint}")
        kind = special_kind(st.st_mode)
        if kind is not None:
            raise ConfigError(f"{what} is {kind}, not a regular file; vibroelasto writes only "
                              "regular files: give a file path")
    reason = writable_folder(path.parent if str(path.parent) else Path("."))
    if reason is not None:
        raise ConfigError(f"{what}: {reason}; choose another output path")
    return path


def check_output_folder(folder, *, inputs=(), products=(), flag: str = "--out") -> Path:
    """Refuse an output folder that breaks the rules of the module docstring; returns it.
    ``products``: the names the command writes into the folder (an input that is one of
    them would be overwritten)."""
    folder = Path(folder)
    what = f"{flag} {folder}" if flag else str(folder)
    if os.path.lexists(folder) and not folder.is_dir():
        raise ConfigError(f"{what} exists and is not a folder; give a folder (created if "
                          "absent)")
    reason = writable_folder(folder)
    if reason is not None:
        raise ConfigError(f"{what}: {reason}; choose another output folder")
    for inp in _inputs(inputs):
        if glob.has_magic(str(inp)):   # a frame sequence as a glob: its folder is input
            inp = Path(*[p for p in itertools.takewhile(
                lambda part: not glob.has_magic(part), inp.parts)] or ["."])
        if not os.path.lexists(inp):
            continue
        if inp.is_dir():
            try:
                inside = folder.resolve() == inp.resolve() or inp.resolve() in \
                    folder.resolve().parents
            except (OSError, RuntimeError):
                inside = False
            if inside:
                raise ConfigError(f"{what} is inside the input folder {inp}: the products "
                                  "would join the input; choose a folder outside it")
            continue
        for name in products:
            if same_file(inp, folder / name):
                raise ConfigError(f"the input {inp} is the {name} this command writes "
                                  f"into {folder}: it would be overwritten; move the input or "
                                  f"choose another {flag or 'folder'}")
    return folder
