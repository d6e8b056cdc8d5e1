"""The ``vibroelasto`` command.

Each subpackage registers its own subcommands from a ``commands`` module with a
``register(subparsers)`` function; a subcommand's handler takes the parsed arguments
and returns an exit code. Exit codes: 0 success, 1 an input failed, 2 a usage or
configuration error, each failure with one clear line on stderr and no traceback.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys

from vibroelasto import __version__
from vibroelasto.errors import ConfigError, InputError

# Modules whose ``register(subparsers)`` adds subcommands, in the order --help lists them,
# with the subcommands each one adds: a command imports only its own module, so that
# `vibroelasto info` does not pay for Numba and SciPy start-up it never uses.
COMMAND_MODULES = {
    "vibroelasto.io.commands": ("info", "convert"),
    "vibroelasto.tracking.commands": ("track",),
    "vibroelasto.identification.commands": ("identify",),
    "vibroelasto.controlsim.commands": ("controlsim",),
    "vibroelasto.data.commands": ("simulate",),
    "vibroelasto.pipeline.commands": ("run", "batch", "demo", "image", "config"),
}

EXIT_OK, EXIT_INPUT, EXIT_USAGE = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse that exits 2 with one line (its default, kept explicit)."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser(argv=None) -> argparse.ArgumentParser:
    """The parser; with ``argv`` naming a known command, only that command's module is
    imported (``--help`` and unknown commands import them all)."""
    parser = _Parser(prog="vibroelasto", description="Ultrasound vibro-elastography: RF "
                     "frames in; tracked motion, mechanical parameters and elastograms out.")
    parser.add_argument("--version", action="version", version=f"vibroelasto {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    first = next((a for a in (argv or ()) if not a.startswith("-")), None)
    modules = [m for m, names in COMMAND_MODULES.items() if first in names] or COMMAND_MODULES
    for name in modules:
        importlib.import_module(name).register(sub)
    return parser


def print_json(obj) -> None:
    """Print a JSON summary on stdout (the ``--json`` output of every command)."""
    json.dump(obj, sys.stdout, indent=2, sort_keys=False, default=_json_default)
    sys.stdout.write("\n")


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"cannot write {type(o).__name__} as JSON")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or EXIT_OK)
    except InputError as exc:
        print(f"vibroelasto {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except (ConfigError, ValueError) as exc:
        # Parameter objects validate with ValueError (house style); from the command line
        # such a value came from a flag or a configuration file, so it is a usage error.
        print(f"vibroelasto {args.command}: configuration error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"vibroelasto {args.command}: interrupted; finished outputs are kept, "
              "partial ones were removed", file=sys.stderr)
        return 130
