"""What every command shares: exit codes, the parser class, JSON output, the
configuration flags (``--config``, ``--set``) and the reader-option flags."""
from __future__ import annotations

import argparse
import functools
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from vibroelasto.cli._boundary import EXIT_INPUT, EXIT_OK, EXIT_USAGE  # noqa: F401 (the codes)
from vibroelasto.errors import ConfigError, InputError


#: Longest usage-error message echoed whole (argparse quotes the bad value in full).
MAX_MESSAGE_CHARS = 400


class Parser(argparse.ArgumentParser):
    """argparse that exits 2 with one line (its default, kept explicit), a long value it
    echoes cut short."""

    def error(self, message):
        message = " ".join(message.split())
        if len(message) > MAX_MESSAGE_CHARS:
            message = f"{message[:MAX_MESSAGE_CHARS - 60]}... ({len(message)} characters)"
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


#: Largest random seed (NumPy's SeedSequence takes any, HDF5 attributes 64 bits).
MAX_SEED = 2 ** 63 - 1


def seed_int(text: str) -> int:
    """argparse type of a ``--seed``: an integer in [0, 2**63 - 1]."""
    shown = text if len(text) <= 40 else f"{text[:20]}... ({len(text)} characters)"
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be an integer from 0 to {MAX_SEED} "
                                         f"(2**63 - 1), not {shown}")
    return value


def print_json(obj) -> None:
    """Print a JSON summary on stdout (the ``--json`` output of every command)."""
    # ensure_ascii escapes every control character but DEL, which the standard output
    # would write as \x7f (not JSON): written as JSON writes the others
    text = json.dumps(obj, indent=2, sort_keys=False, default=_json_default)
    sys.stdout.write(text.replace("\x7f", "\\u007f") + "\n")


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"cannot write {type(o).__name__} as JSON")


def config_arguments(p) -> None:
    """``--config``, ``--set``, ``--json`` and ``--no-progress``: the flags of every stage
    command, read by :func:`load_config_from_args`."""
    p.add_argument("--config", type=Path, metavar="FILE.toml",
                   help="configuration file (see `vibroelasto config --dump-defaults`)")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="SECTION.KEY=VALUE",
                   help="override one setting, e.g. --set track.window_m=0.002 (repeatable; "
                        "wins over the file)")
    p.add_argument("--json", action="store_true", help="machine-readable summary on stdout")
    p.add_argument("--no-progress", dest="progress", action="store_false", default=None,
                   help="no progress bars (they show only on a terminal anyway)")


def check_out_file(args, *inputs, rf=None, example: str = "", flag: str = "--out",
                   path=None):
    """Refuse the command's output file before any work starts (the rules of
    :mod:`vibroelasto._util.outputs`): ``inputs`` are the files it reads, ``rf`` its RF
    input (every file that consists of: :func:`vibroelasto.io.inputs.check_rf_output_file`);
    its ``--config`` and ``--sidecar`` (where it has them) count as inputs too."""
    from vibroelasto._util.outputs import check_output_file

    inputs = [*inputs, *(getattr(args, name, None) for name in ("config", "sidecar"))]
    path = args.out if path is None else path
    if rf is None:
        return check_output_file(path, inputs=inputs, flag=flag, example=example)
    from vibroelasto.io.inputs import check_rf_output_file

    return check_rf_output_file(path, rf, inputs=inputs, flag=flag, example=example)


def load_config_from_args(args, extra=None):
    """The pipeline configuration: defaults < ``--config`` < ``extra`` < ``--set``."""
    from vibroelasto.pipeline.config import load_config

    overrides = dict(extra or {})
    if args.overrides:
        from vibroelasto.pipeline.config import parse_override

        overrides.update(parse_override(o) for o in args.overrides)
    return load_config(args.config, overrides=overrides)


#: Flags of earlier versions that gave a length in metres: flag -> (field, the flag now).
_METRE_FLAGS = {"--line-pitch": ("line_pitch_m", "--line-pitch-mm"),
                "--start-depth": ("start_depth_m", "--start-depth-mm")}


def add_reader_arguments(p) -> None:
    """The reader-option flags of every command that reads an RF input (``info``,
    ``convert``, ``track``, ``run``, ``batch``): one definition, so that each takes the
    same ones. The metadata flags are those of
    :data:`vibroelasto.io.sidecar.FIELD_FLAGS` (lengths in mm, the rest SI)."""
    from vibroelasto.io.readers import FORMATS
    from vibroelasto.io.sidecar import FIELD_FLAGS

    g = p.add_argument_group("reader options (docs/FORMATS.md, 'Reader options'; lengths "
                             "in mm, everything else in SI units)")
    g.add_argument("--format", choices=FORMATS, help="skip format detection")
    g.add_argument("--sidecar", type=Path, metavar="FILE.toml",
                   help="reader options from a TOML file (default: INPUT with suffix .toml, "
                        "if present)")
    g.add_argument("--option", "-O", action="append", default=[], metavar="KEY=VALUE",
                   help="a reader option in SI units, repeatable; tables with a dot, e.g. "
                        "variables.sampling_frequency_hz=fs or scale.sampling_frequency_hz=1e6")
    g.add_argument("--rf-variable", metavar="NAME", help="variable holding the RF (.mat, .npz)")
    for option, (flag, metavar, scale) in FIELD_FLAGS.items():
        unit = "mm" if scale == 1e-3 else metavar.replace("_PER_", "/").lower()
        g.add_argument(flag, type=float, dest=option, metavar=metavar,
                       help=f"set {option}, in {unit}")
    for flag, (option, now) in _METRE_FLAGS.items():
        g.add_argument(flag, type=float, dest=f"{option}_metres", metavar="M",
                       help=f"deprecated: {now} (this one takes metres)")


def _value(text: str):
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def reader_options(args) -> dict:
    """The keyword options for :func:`read_rf` from the parsed flags."""
    opts: dict = {}
    for item in args.option:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--option {item!r} must be KEY=VALUE")
        if "." in key:
            table, _, sub = key.partition(".")
            opts.setdefault(table, {})
            if not isinstance(opts[table], dict):
                raise ConfigError(f"--option {item!r}: {table} is not a table")
            opts[table][sub] = _value(text.strip())
        else:
            opts[key] = _value(text.strip())
    if args.sidecar is not None:
        opts["sidecar"] = args.sidecar
    if args.rf_variable is not None:
        opts["rf_variable"] = args.rf_variable
    from vibroelasto.io.sidecar import FIELD_FLAGS

    for option, (flag, _, scale) in FIELD_FLAGS.items():
        if getattr(args, option, None) is not None:
            opts[option] = getattr(args, option) * scale
    for flag, (option, now) in _METRE_FLAGS.items():
        value = getattr(args, f"{option}_metres", None)
        if value is None:
            continue
        if getattr(args, option, None) is not None:
            raise ConfigError(f"{flag} and {now} both set {option}: give {now} alone")
        import warnings

        from vibroelasto.errors import SettingDeprecationWarning

        warnings.warn(f"{flag} {value:g} (metres) is read as {now} {value * 1e3:g}; "
                      f"{flag} goes in a later release (lengths on the command line are in "
                      "mm, flags named -mm)", SettingDeprecationWarning, stacklevel=2)
        opts[option] = value
    if args.format is not None:
        opts["format"] = args.format
    return opts


def reader_overrides(args) -> dict:
    """The reader-option flags as configuration settings (``ingest.format``,
    ``ingest.reader.KEY``), for the commands that read through the pipeline's ingest
    stage (``run``, ``batch``), so that they enter the configuration's hash."""
    out = {}
    for key, value in reader_options(args).items():
        if key == "format":
            out["ingest.format"] = value
        elif isinstance(value, dict):
            out.update({f"ingest.reader.{key}.{k}": v for k, v in value.items()})
        else:
            out[f"ingest.reader.{key}"] = str(value) if isinstance(value, Path) else value
    return out


def open_input(path, args, *, options: dict | None = None):
    """:func:`read_rf` with the command's reader options (or ``options``); an OS error is
    an input error."""
    from vibroelasto.io.readers import read_rf

    try:
        return read_rf(path, **(reader_options(args) if options is None else options))
    except OSError as exc:
        raise InputError(f"cannot be read ({exc.strerror or exc})", path=path) from None


def open_scan(path, args, config):
    """Open an RF input as the ingest stage does: the ``[ingest]`` format and reader
    options of ``config``, updated with the command's reader-option flags."""
    options = {**config.ingest.reader, **reader_options(args)}
    if config.ingest.format and "format" not in options:
        options["format"] = config.ingest.format
    return open_input(path, args, options=options)


@dataclass(frozen=True)
class SettingFlag:
    """A command-line shorthand for one key of a configuration section: ``--flag VALUE``
    sets ``SECTION.KEY = VALUE * scale`` (as ``--set`` would) when given."""
    flag: str
    key: str
    help: str
    type: type = float
    scale: float = 1.0          # flag units -> SI (1e-3 for a flag in mm)
    nargs: int | None = None
    metavar: str | tuple | None = None
    deprecated: str = ""        # the flag that replaces this one (a length in metres)

    @property
    def dest(self) -> str:
        return self.flag.lstrip("-").replace("-", "_")


def add_setting_flags(p, section: str, flags, defaults) -> None:
    """Add ``flags`` (:class:`SettingFlag`) to parser ``p``, their help showing the default
    of ``defaults`` (the section's parameter object) in the flag's units."""
    for f in flags:
        if f.deprecated:
            p.add_argument(f.flag, dest=f.dest, type=f.type, nargs=f.nargs, metavar=f.metavar,
                           help=f"deprecated: {f.deprecated} (this one takes metres)")
            continue
        d = functools.reduce(getattr, f.key.split("."), defaults)
        shown = "unset" if d is None else (f"{d / f.scale:g}" if isinstance(d, float) else d)
        p.add_argument(f.flag, dest=f.dest, type=f.type, nargs=f.nargs, metavar=f.metavar,
                       help=f"{f.help} (default {shown}; {section}.{f.key})")


def setting_overrides(args, section: str, flags) -> dict:
    """``{"SECTION.KEY": value}`` for the ``flags`` given on the command line (SI units)."""
    out = {}
    for f in flags:
        value = getattr(args, f.dest)
        if value is not None and f.deprecated:
            import warnings

            from vibroelasto.errors import SettingDeprecationWarning

            if getattr(args, f.deprecated.lstrip("-").replace("-", "_")) is not None:
                raise ConfigError(f"{f.flag} and {f.deprecated} both set {section}.{f.key}: "
                                  f"give {f.deprecated} alone")
            warnings.warn(f"{f.flag} {value:g} (metres) is read as {f.deprecated} "
                          f"{value * 1e3:g}; {f.flag} goes in a later release (lengths on "
                          "the command line are in mm, flags named -mm)",
                          SettingDeprecationWarning, stacklevel=2)
        if value is not None:
            # scaled only where the flag has other units (an integer stays an integer)
            si = (lambda v: v * f.scale) if f.scale != 1.0 else (lambda v: v)
            out[f"{section}.{f.key}"] = [si(v) for v in value] if f.nargs else si(value)
    return out


#: The crop flags of the commands that ingest (``convert``, ``track``, ``run``, ``batch``):
#: shorthands for ``ingest.depth_range_m`` (in mm, as every length on the command line)
#: and ``ingest.lines``.
CROP_FLAGS = (
    SettingFlag("--depth-range-mm", "depth_range_m", "keep the samples from depth A to B, mm",
                scale=1e-3, nargs=2, metavar=("A", "B")),
    SettingFlag("--lines", "lines", "keep lines I to J - 1 (0-based)", type=int, nargs=2,
                metavar=("I", "J")),
)


def add_crop_arguments(p) -> None:
    """``--depth-range-mm A B`` and ``--lines I J``: the crop at ingest."""
    from vibroelasto.pipeline.config import IngestParams

    g = p.add_argument_group("crop at ingest (what every product then holds)")
    add_setting_flags(g, "ingest", CROP_FLAGS, IngestParams())


def crop_overrides(args) -> dict:
    """``ingest.depth_range_m`` and ``ingest.lines`` from the crop flags given."""
    return setting_overrides(args, "ingest", CROP_FLAGS)
