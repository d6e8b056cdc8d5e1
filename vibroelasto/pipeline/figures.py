"""PNG images of the products: the figures the result objects draw (their ``.plot()``, by
:mod:`vibroelasto.plotting`), saved; and the report's line plots.

Every figure is drawn by matplotlib's Agg backend on a figure of its own (no pyplot state)
and written through :func:`~vibroelasto._util.atomic.atomic_path` with the product's
provenance as PNG text chunks (``metadata``: ``{str: str}``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from vibroelasto._util.atomic import atomic_path
from vibroelasto import plotting


def _save(fig, path, *, dpi: int, metadata: dict | None) -> Path:
    md = {str(k): str(v) for k, v in (metadata or {}).items()}
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, metadata=md)
    return Path(path)


def write_image(path, draw, *, depth_m, lateral_m, dpi: int = 100, metadata=None) -> Path:
    """Save the image ``draw(ax=..., cax=...)`` draws (a result's ``.plot``, with its
    options bound) on a figure sized for its ``depth_m`` x ``lateral_m`` extent at true
    aspect (:func:`vibroelasto.plotting.figure_size_in`)."""
    fig, ax, cax = plotting.agg_axes(depth_m, lateral_m)
    draw(ax=ax, cax=cax)
    return _save(fig, path, dpi=dpi, metadata=metadata)


def write_curves(path, panels, *, title: str = "", dpi: int = 100, metadata=None,
                 figsize=(6.4, 4.8)) -> Path:
    """Line plots, one panel per entry of ``panels``.

    ``panels``: list of dicts with ``x`` (array), ``curves`` (list of ``(label, y)``),
    ``xlabel``, ``ylabel`` and optional ``logy`` (bool; a linear axis when no value is
    positive), ``xlim``, ``ylim``, ``band`` (an
    ``(lo, hi)`` span of x to shade), ``legend`` (True: always, even for one curve;
    False: never; default: where there are several curves or a band).
    """
    fig = plotting.agg_figure(figsize)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, p in zip(axes, panels):
        x = np.asarray(p["x"], dtype=float)
        for label, y in p["curves"]:
            ax.plot(x, np.asarray(y, dtype=float), label=label, linewidth=1.0)
        if p.get("logy") and any(np.any(np.asarray(y, dtype=float) > 0)
                                 for _, y in p["curves"]):
            ax.set_yscale("log")   # not when nothing is positive (all zero: a constant scan)
        if p.get("ylim") is not None:
            ax.set_ylim(*p["ylim"])
        if p.get("band") is not None:
            ax.axvspan(*p["band"], color="0.85", zorder=0, label="band used")
        ax.set_ylabel(p.get("ylabel", ""))
        ax.grid(True, linewidth=0.3)
        if p.get("xlim") is not None:
            ax.set_xlim(*p["xlim"])
        legend = p.get("legend")
        if legend or (legend is None and (len(p["curves"]) > 1 or p.get("band") is not None)):
            ax.legend(fontsize=7, loc="best", framealpha=0.7)
    axes[-1].set_xlabel(panels[-1].get("xlabel", ""))
    if title:
        axes[0].set_title(title, fontsize=10)
    h = fig.get_figheight()
    fig.subplots_adjust(left=0.13, right=0.97, top=1 - 0.45 / h, bottom=0.5 / h,
                        hspace=0.25 if len(panels) > 1 else 0)
    return _save(fig, path, dpi=dpi, metadata=metadata)
