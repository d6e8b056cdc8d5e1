"""The errors the toolkit raises for bad input and bad configuration, and the warning it
gives for a setting in an earlier form.

Every message names the file (where there is one), the field, the value and the rule,
and where it can, the fix. The command line turns an :class:`InputError` (an
:class:`OutputError` too) into exit code 1 and a :class:`ConfigError` into exit code 2,
each with one line on stderr.
"""
from __future__ import annotations


class InputError(ValueError):
    """An input file or array cannot be used as it is."""

    def __init__(self, message: str, *, path: object = None):
        self.path = None if path is None else str(path)
        super().__init__(f"{self.path}: {message}" if self.path else message)


class UnsupportedFormatError(InputError):
    """The file is of a kind no reader handles (or its suffix and content disagree)."""


class CorruptFileError(InputError):
    """The file is truncated, damaged or not what its name says."""


class SchemaError(InputError):
    """The file opens but a dataset or attribute is missing, misshapen or of the wrong type."""


class PhysicalRangeError(InputError):
    """A value is outside its physical range (a negative rate, a speed of sound of 10 m/s, NaN)."""


class OutputError(InputError):
    """A product could not be written although its path was fine: the disk or the quota
    is full, the file outgrew a size limit, an I/O error (exit code 1, like an input the
    run could not process: the same command succeeds once the file system allows it).
    Nothing half-written is left."""


class OutOfMemoryError(MemoryError):
    """A computation needed more memory than the machine has; the message says which and
    what setting to change (the command line: exit code 1, "out of memory: ...")."""


class ConfigError(ValueError):
    """A configuration or a command-line option is wrong (exit code 2)."""


class SettingDeprecationWarning(FutureWarning):
    """A setting written in the form of an earlier version: it is read, and the message
    names the form to write instead. The command line prints it as one ``note:`` line on
    stderr (other libraries' warnings only when debugging)."""
