"""The ``vibroelasto`` command.

One module of this package per command group (``info``, ``track``, ``identify``,
``controlsim``, ``simulate``, ``pipeline``), each with a ``register(subparsers)``
function; a subcommand's handler takes the parsed arguments and returns an exit code.
The stage commands run the pipeline's own stage functions
(:mod:`vibroelasto.pipeline.stages`) with the pipeline's configuration schema. Nothing
outside this package imports it. Exit codes: 0 success, 1 an input failed (or a write: a
full disk), 2 a usage or configuration error, 3 an internal error (a bug), 130
interrupted, 141 standard output closed; each failure with one clear line on stderr and no
traceback (:mod:`vibroelasto.cli._boundary`; ``VIBROELASTO_DEBUG=1`` shows it).
"""
from __future__ import annotations

import sys

# Only ``sys`` at import time: a Ctrl-C during the imports of a command is caught by main.

# Modules whose ``register(subparsers)`` adds subcommands, in the order --help lists them,
# with the subcommands each one adds: a command imports only its own module, so that
# `vibroelasto info` does not pay for Numba and SciPy start-up it never uses.
COMMAND_MODULES = {
    "vibroelasto.cli.info": ("info", "convert"),
    "vibroelasto.cli.track": ("track",),
    "vibroelasto.cli.identify": ("identify", "compensate"),
    "vibroelasto.cli.controlsim": ("controlsim",),
    "vibroelasto.cli.simulate": ("simulate",),
    "vibroelasto.cli.pipeline": ("run", "batch", "demo", "image", "config"),
}
EXIT_INTERRUPTED = 130   # as vibroelasto.cli._boundary.EXIT_INTERRUPTED


def build_parser(argv=None):
    """The parser (a :class:`~vibroelasto.cli._common.Parser`). With ``argv`` naming a
    known command, only that command is registered in full; with ``argv`` naming none
    (``--help``, ``--version``, an unknown command) every command is listed by its
    ``HELP`` line alone, without its arguments, so that no stage is imported; with no
    ``argv``, every command in full."""
    import importlib

    from vibroelasto._util.version import __version__
    from vibroelasto.cli._common import Parser

    parser = Parser(prog="vibroelasto", description="Ultrasound vibro-elastography: RF "
                     "frames in; tracked motion, mechanical parameters and elastograms out.")
    parser.add_argument("--version", action="version", version=f"vibroelasto {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    first = next((a for a in (argv or ()) if not a.startswith("-")), None)
    modules = [m for m, names in COMMAND_MODULES.items() if first in names]
    if not modules and argv is not None:   # the list of commands, nothing more
        for name in COMMAND_MODULES:
            for command, line in importlib.import_module(name).HELP.items():
                sub.add_parser(command, help=line)
        return parser
    for name in modules or COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv=None) -> int:
    """Run one command; every way it can end is an exit code (module docstring) with at
    most one line on stderr (:mod:`vibroelasto.cli._boundary`)."""
    entry = argv is None   # the program itself (console script, python -m vibroelasto)
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), "")
    try:
        from vibroelasto.cli._boundary import boundary

        with boundary():
            code = _main(argv, command)
    except KeyboardInterrupt:   # before the boundary's handler was in place
        print(f"vibroelasto {command}: interrupted".replace("  ", " "), file=sys.stderr)
        code = EXIT_INTERRUPTED
    if entry:
        _end(code)
    return code


def _end(code: int) -> None:
    """The program's end: a late Ctrl-C must not turn the exit code into a traceback; an
    interrupted command exits 130 (Python would end a process whose Ctrl-C passed through
    a C extension's own evaluation, as h5py's does, by SIGINT instead); after a write that
    failed on a full disk the process ends without freeing that file's HDF5 objects
    (:func:`vibroelasto._util.atomic.abandon`)."""
    import contextlib
    import os
    import signal

    from vibroelasto._util.atomic import abandoned

    with contextlib.suppress(ValueError, OSError):
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if code == EXIT_INTERRUPTED or abandoned():   # abandoned: HDF5 objects never freed
        import atexit

        with contextlib.suppress(Exception):   # the cleanups an ordinary exit runs
            atexit._run_exitfuncs()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError):
                stream.flush()
        os._exit(code)


def _main(argv, command) -> int:
    from vibroelasto._util import interrupt
    from vibroelasto.cli._boundary import EXIT_OK, StdoutError, exit_code

    try:
        parser = build_parser(argv)
        args = parser.parse_args(argv)
        command = args.command
        code = int(args.handler(args) or EXIT_OK)
        sys.stdout.flush()
        interrupt.check()   # a Ctrl-C that a library's __del__ swallowed
        return code
    except SystemExit:   # argparse: --help, --version, a usage error (exit 2)
        try:
            sys.stdout.flush()
        except StdoutError as exc:
            return exit_code(exc, command)
        raise
    except BaseException as exc:  # the boundary: every exception becomes an exit code
        return exit_code(exc, command)
