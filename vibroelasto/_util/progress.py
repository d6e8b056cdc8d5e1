"""Progress bars for long work: tqdm on stderr, silent when stderr is not a terminal."""
from __future__ import annotations

import sys


def progress_bar(*, total=None, desc: str = "", unit: str = "it", enabled: bool | None = None):
    """A tqdm bar (context manager with ``update(n)``); off unless stderr is a TTY.

    ``enabled=True`` forces it on, ``False`` off.
    """
    from tqdm.auto import tqdm

    if enabled is None:
        enabled = sys.stderr.isatty()
    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled, file=sys.stderr,
                dynamic_ncols=True, leave=False)
