"""Every file an RF input consists of, for the rule that an output never replaces an input
(docs/FORMATS.md, "Output paths").

An input is more than the path on the command line: a ``.mhd`` header names its data
files (one file, a pattern or a ``LIST``), a frame sequence (a folder, a glob, a list) is
its members and each member's own data files, and a TOML sidecar beside any of them is read
too. :func:`input_files` lists them from the headers alone (nothing but a MetaImage header
is opened, and that within the header's limits), so that a command can check its output
path against all of them before any work. A header that cannot be parsed contributes only
its own path: the reader refuses it before anything is written.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from vibroelasto.errors import InputError


@dataclass(frozen=True)
class InputFiles:
    """The files an input consists of, each with what it is to the input.

    Attributes
    ----------
    files : tuple of (Path, str)
        Every file read: ``(path, "the input X")``, ``(path, "a data file of the input
        X")``, ``(path, "the sidecar read beside X")``, ``(path, "a member of the input
        X")``.
    folders : tuple of Path
        Folders whose contents are the input (a folder sequence): a file written there
        would join the input.
    patterns : tuple of str
        Glob patterns of the input: a file they match would join the input.
    """
    files: tuple
    folders: tuple = ()
    patterns: tuple = ()


def _metaimage_data_files(path: Path) -> tuple:
    from vibroelasto.io.metaimage import read_header

    try:
        return read_header(path).data_files
    except (InputError, OSError, ValueError):
        return ()


def _one_file(path: Path, role: str) -> list:
    from vibroelasto.io.metaimage import SUFFIXES
    from vibroelasto.io.sidecar import sidecar_path

    out = [(path, role)]
    if path.suffix.lower() in SUFFIXES and path.is_file():
        out += [(f, f"a data file of the input {path}") for f in _metaimage_data_files(path)]
    side = sidecar_path(path)
    if side != path and os.path.lexists(side):
        out.append((side, f"the sidecar read beside the input {path}"))
    return out


def input_files(spec) -> InputFiles:
    """The files (and folders, and glob patterns) the RF input ``spec`` consists of.

    Examples
    --------
    >>> from vibroelasto.testing import example_rf, write_metaimage_fixture
    >>> header = write_metaimage_fixture(tmp / "scan.mhd", example_rf(), data="pattern")
    >>> [p.name for p, _ in input_files(header).files]
    ['scan.mhd', 'scan_01.raw', 'scan_02.raw', 'scan_03.raw', 'scan_04.raw']
    """
    from vibroelasto.io.readers import SUFFIXES
    from vibroelasto.io.sequence import is_sequence, members

    if not is_sequence(spec):
        return InputFiles(tuple(_one_file(Path(spec), f"the input {spec}")))
    folders, patterns = [], []
    if not isinstance(spec, (list, tuple)):
        if Path(spec).is_dir():
            folders.append(Path(spec))
        else:
            patterns.append(str(spec))
    try:
        found = members(spec, SUFFIXES)
    except InputError:
        found = [Path(p) for p in spec] if isinstance(spec, (list, tuple)) else []
    whole = "" if isinstance(spec, (list, tuple)) else f" {spec}"
    files = []
    for f in found:
        files += _one_file(Path(f), f"a member of the input{whole}")
    return InputFiles(tuple(files), tuple(folders), tuple(patterns))


def check_rf_output_file(path, rf, *, inputs=(), flag: str = "--out",
                         example: str = "") -> Path:
    """:func:`~vibroelasto._util.outputs.check_output_file` of an output written from the
    RF input ``rf``: every file ``rf`` consists of (:func:`input_files`) is an input, its
    folders and patterns are ones the output may not join; ``inputs`` are the command's
    other inputs (a path or ``(path, role)`` each)."""
    from vibroelasto._util.outputs import check_output_file

    found = input_files(rf)
    return check_output_file(path, inputs=[*found.files, *inputs],
                             input_folders=found.folders, input_patterns=found.patterns,
                             flag=flag, example=example)


def check_rf_output_folder(folder, rf, *, inputs=(), products=(), flag: str = "--out",
                           found: InputFiles | None = None) -> Path:
    """:func:`~vibroelasto._util.outputs.check_output_folder` of a folder the products of
    the RF input ``rf`` go into (``run``, :func:`vibroelasto.pipeline.run_scan`): the folder
    may not lie inside the input (a frame sequence's folder, a glob's), and no file ``rf``
    consists of (:func:`input_files`, or ``found`` where the caller has it), nor one of
    ``inputs``, may be one of ``products`` (by path, hard link or symbolic link)."""
    from vibroelasto._util.outputs import check_output_folder

    found = input_files(rf) if found is None else found
    return check_output_folder(folder, inputs=[*found.folders, *found.patterns, *found.files,
                                               *inputs], products=products, flag=flag)
