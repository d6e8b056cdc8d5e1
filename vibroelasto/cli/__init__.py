"""The ``vibroelasto`` command.

One module of this package per command group (``info``, ``track``, ``identify``,
``controlsim``, ``simulate``, ``pipeline``), each with a ``register(subparsers)``
function; a subcommand's handler takes the parsed arguments and returns an exit code.
The stage commands run the pipeline's own stage functions
(:mod:`vibroelasto.pipeline.stages`) with the pipeline's configuration schema. Nothing
outside this package imports it. Exit codes: 0 success, 1 an input failed, 2 a usage or
configuration error, each failure with one clear line on stderr and no traceback.
"""
from __future__ import annotations

import importlib
import sys

from vibroelasto._util.version import __version__
from vibroelasto.cli._common import EXIT_INPUT, EXIT_OK, EXIT_USAGE, Parser
from vibroelasto.errors import ConfigError, InputError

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


def build_parser(argv=None) -> Parser:
    """The parser; with ``argv`` naming a known command, only that command's module is
    imported (``--help`` and unknown commands import them all)."""
    parser = Parser(prog="vibroelasto", description="Ultrasound vibro-elastography: RF "
                     "frames in; tracked motion, mechanical parameters and elastograms out.")
    parser.add_argument("--version", action="version", version=f"vibroelasto {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    first = next((a for a in (argv or ()) if not a.startswith("-")), None)
    modules = [m for m, names in COMMAND_MODULES.items() if first in names] or COMMAND_MODULES
    for name in modules:
        importlib.import_module(name).register(sub)
    return parser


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
