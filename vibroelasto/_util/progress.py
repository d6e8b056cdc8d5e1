"""Progress bars for long work: tqdm on stderr, shown only when stdout and stderr are both
terminals (a piped or redirected run, or one whose output is read by a program, shows
none); :class:`StageProgress` is the one display of a run of several stages."""
from __future__ import annotations

import sys


def progress_enabled(enabled=None) -> bool:
    """``enabled`` as a bool: None means "when stdout and stderr are terminals"."""
    if enabled is None:
        return bool(sys.stdout.isatty() and sys.stderr.isatty())
    return bool(enabled)


def progress_bar(*, total=None, desc: str = "", unit: str = "it", enabled=None):
    """A tqdm bar (context manager with ``update(n)``); off unless stdout and stderr are
    terminals. ``enabled=True`` forces it on, ``False`` off; a :class:`StageProgress`
    gives the bar of its current stage (``desc`` the stage's name)."""
    if isinstance(enabled, StageProgress):
        return enabled.bar(desc, total=total, unit=unit)
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not progress_enabled(enabled),
                file=sys.stderr, dynamic_ncols=True, leave=False)


class StageProgress:
    """The progress of a run of ``names`` stages: each stage's bar is labelled
    ``[k/N] name`` (with ``prefix``, e.g. the scan of a batch), counts its work with an
    ETA where the stage knows how much there is, and :meth:`close` writes one closing
    line. Silent where :func:`progress_enabled` is false."""

    def __init__(self, names, *, enabled=None, prefix: str = ""):
        self.names = tuple(names)
        self.enabled = progress_enabled(enabled)
        self.prefix = prefix

    def label(self, name: str) -> str:
        k = self.names.index(name) + 1 if name in self.names else 0
        return f"{self.prefix}[{k}/{len(self.names)}] {name}"

    def bar(self, name: str, *, total=None, unit: str = "it"):
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=self.label(name), unit=unit, disable=not self.enabled,
                    file=sys.stderr, dynamic_ncols=True, leave=False)

    def write(self, line: str) -> None:
        """One line on stderr (between bars), when enabled."""
        if self.enabled:
            from tqdm.auto import tqdm

            tqdm.write(line, file=sys.stderr)


def step_callback(bar):
    """A ``progress(step, n_steps)`` callable that moves ``bar`` to ``step`` of
    ``n_steps`` (for work that counts its own steps, such as an iterative inversion)."""
    def progress(step, n_steps):
        if bar.total != n_steps:
            bar.total = n_steps
        bar.n = step
        bar.refresh()
    return progress


