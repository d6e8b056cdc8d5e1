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

import contextlib
import fnmatch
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


#: Control characters (C0 but line feed and tab, DEL, C1): a file name holding ESC
#: sequences would recolour, move the cursor in or retitle the user's terminal.
_CONTROLS = {c: f"\\x{c:02x}" for c in [*range(0x20), *range(0x7f, 0xa0)]
             if chr(c) not in "\n\t"}


def escape_controls(text: str) -> str:
    """``text`` with every control character but line feed and tab written as ``\\xNN``
    (the one escaping of what a command says, on stdout and on stderr alike: the
    command line's standard output and its one-line messages use it)."""
    return text.translate(_CONTROLS) if not text.isprintable() else text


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


def _inputs(inputs) -> list[tuple[Path, str]]:
    """``(path, what it is)`` of each input: a path alone is "the input PATH"; a pair
    ``(path, role)`` names its role ("a data file of the input s.mhd", ...)."""
    out = []
    for i in inputs:
        path, role = i if isinstance(i, tuple) else (i, None)
        if path is None or str(path) == "":
            continue
        out.append((Path(path), role or f"the input {path}"))
    return out


class _Identity:
    """A path's identities (the resolved path; the device and inode when it exists), so
    that a list of thousands of inputs is compared with one output in one pass."""

    def __init__(self, path):
        try:
            self.real = os.path.realpath(path)
        except (OSError, ValueError):
            self.real = None
        try:
            st = os.stat(path)
            self.inode = (st.st_dev, st.st_ino)
        except (OSError, ValueError):
            self.inode = None

    def same(self, other: "_Identity") -> bool:
        return (self.real is not None and self.real == other.real) or \
            (self.inode is not None and self.inode == other.inode)


def _joins_input(path: Path, folders, patterns) -> str | None:
    """The input folder or pattern a new file ``path`` would join, or None."""
    parent = os.path.realpath(path.parent if str(path.parent) else ".")
    for folder in folders:
        if os.path.realpath(folder) == parent:
            return f"inside the input folder {folder}"
    for pattern in patterns:
        if fnmatch.fnmatch(os.path.abspath(path), os.path.abspath(pattern)):
            return f"matched by the input pattern {pattern!r}"
    return None


def check_output_file(path, *, inputs=(), input_folders=(), input_patterns=(),
                      flag: str = "--out", example: str = "") -> Path:
    """Refuse an output file path that breaks the rules of the module docstring; returns
    it as a :class:`~pathlib.Path`. ``inputs``: the files the command reads, each a path
    or ``(path, role)`` (every file an input consists of:
    :func:`vibroelasto.io.inputs.input_files`; a name that is not an existing file is
    ignored); ``input_folders`` and ``input_patterns``: folders and glob patterns whose
    files are an input (a file written there would join it); ``example``: a file name to
    suggest for a folder."""
    path = Path(path)
    what = f"{flag} {path}" if flag else str(path)
    out = _Identity(path)
    for inp, role in _inputs(inputs):
        if os.path.lexists(inp) and out.same(_Identity(inp)):
            raise ConfigError(f"{what} is {printable(role)}: writing it would replace the "
                              "input; choose another output path")
    joins = _joins_input(path, input_folders, input_patterns)
    if joins is not None:
        raise ConfigError(f"{what} is {printable(joins)}: the output would become part of "
                          "the input; choose an output path outside it")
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
    real_folder = os.path.realpath(folder)
    written = [(name, _Identity(folder / name)) for name in products]
    for inp, role in _inputs(inputs):
        if glob.has_magic(str(inp)):   # a frame sequence as a glob: its folder is input
            inp = Path(*[p for p in itertools.takewhile(
                lambda part: not glob.has_magic(part), inp.parts)] or ["."])
        if not os.path.lexists(inp):
            continue
        if inp.is_dir():
            real = os.path.realpath(inp)
            if real_folder == real or real_folder.startswith(real.rstrip(os.sep) + os.sep):
                raise ConfigError(f"{what} is inside the input folder {printable(inp)}: the "
                                  "products would join the input; choose a folder outside it")
            continue
        ident = _Identity(inp)
        for name, target in written:
            if ident.same(target):
                raise ConfigError(f"{printable(role)} is the {name} this command writes "
                                  f"into {printable(folder)}: it would be overwritten; move "
                                  f"the input or choose another {flag or 'folder'}")
    return folder


@contextlib.contextmanager
def output_folder(folder: Path, *, leftovers=()):
    """Create ``folder`` (and its missing parents) for the block; when the block fails, the
    folders made here are removed again if they hold nothing but ``leftovers`` (names of
    the command's own bookkeeping, such as its lock file), so that a refused command
    leaves no empty output folder behind (a folder that was there stays)."""
    folder = Path(folder)
    made, p = [], folder
    while not p.exists() and p != p.parent:
        made.append(p)
        p = p.parent
    folder.mkdir(parents=True, exist_ok=True)
    try:
        yield folder
    except BaseException:
        if made and folder.is_dir() and {q.name for q in folder.iterdir()} <= set(leftovers):
            for name in leftovers:
                (folder / name).unlink(missing_ok=True)
        for p in made:                  # deepest first; stops at the first non-empty
            try:
                p.rmdir()
            except OSError:
                break
        raise
