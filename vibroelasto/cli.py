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

# Modules whose ``register(subparsers)`` adds subcommands, in the order --help lists them.
COMMAND_MODULES = (
    "vibroelasto.io.commands",
    "vibroelasto.tracking.commands",
    "vibroelasto.identification.commands",
    "vibroelasto.controlsim.commands",
    "vibroelasto.data.commands",
    "vibroelasto.pipeline.commands",
)

EXIT_OK, EXIT_INPUT, EXIT_USAGE = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse that exits 2 with one line (its default, kept explicit)."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="vibroelasto", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"vibroelasto {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMAND_MODULES:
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
    parser = build_parser()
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
