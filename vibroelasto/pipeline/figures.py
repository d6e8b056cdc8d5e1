"""PNG images of the products: B-mode, strain, relative stiffness, coherence, line plots.

Every image is ``(n_depths, n_lines)`` (depth down the rows), drawn with depth and lateral
axes in millimetres and a colour bar, by matplotlib's Agg backend on a figure of its own
(no pyplot state), and written through :func:`~vibroelasto._util.atomic.atomic_path` with the
product's provenance as PNG text chunks (``metadata``: ``{str: str}``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from vibroelasto._util.atomic import atomic_path
from vibroelasto.tracking.envelope import bmode_db

FIGSIZE_IN = (6.4, 4.8)


def _figure(figsize=FIGSIZE_IN):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)   # fixed layout: constrained layout doubles the time
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path, *, dpi: int, metadata: dict | None) -> Path:
    md = {str(k): str(v) for k, v in (metadata or {}).items()}
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, metadata=md)
    return Path(path)


def _edges(centres_mm: np.ndarray) -> np.ndarray:
    """Cell edges around (possibly uneven) centres, for pcolormesh."""
    c = np.asarray(centres_mm, dtype=float)
    if c.size == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    mid = (c[1:] + c[:-1]) / 2
    return np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])


def _image(path, image, *, depth_m, lateral_m, title, label, cmap, dpi, metadata, norm=None,
           vmin=None, vmax=None, note=None) -> Path:
    img = np.asarray(image, dtype=float)
    depth_mm = np.asarray(depth_m, dtype=float) * 1e3
    lat_mm = np.asarray(lateral_m, dtype=float) * 1e3
    if img.shape != (depth_mm.size, lat_mm.size):
        raise ValueError(f"image has shape {img.shape}, expected (n_depths={depth_mm.size}, "
                         f"n_lines={lat_mm.size})")
    fig = _figure()
    ax = fig.add_axes((0.12, 0.1, 0.66, 0.8))
    cax = fig.add_axes((0.82, 0.1, 0.03, 0.8))
    masked = np.ma.masked_invalid(img)
    kw = dict(norm=norm) if norm is not None else dict(vmin=vmin, vmax=vmax)
    ye, xe = _edges(depth_mm), _edges(lat_mm)
    if _uniform(depth_mm) and _uniform(lat_mm):   # imshow: far faster on 2000-row B-modes
        mesh = ax.imshow(masked, cmap=cmap, extent=(xe[0], xe[-1], ye[-1], ye[0]),
                         interpolation="nearest", aspect="auto", **kw)
    else:
        mesh = ax.pcolormesh(xe, ye, masked, cmap=cmap, shading="flat", rasterized=True, **kw)
        ax.set_ylim(ye[-1], ye[0])   # depth grows downwards
    ax.set_xlabel("lateral position (mm)")
    ax.set_ylabel("depth (mm)")
    ax.set_title(title, fontsize=10)
    bar = fig.colorbar(mesh, cax=cax, label=label)
    if norm is not None:  # log scale: plain numbers (0.5, 1, 2), not powers of ten
        from matplotlib.ticker import FuncFormatter

        decades = np.log10(norm.vmax / norm.vmin)
        shown = range(1, 10) if decades < 1 else (2, 3, 5) if decades < 2 else (2, 5)

        def minor(v, _):   # label fewer minor ticks the more decades, so none overlap
            lead = int(f"{v:.0e}"[0]) if v > 0 else 0
            return f"{v:.3g}" if lead in shown else ""

        bar.ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
        bar.ax.yaxis.set_minor_formatter(FuncFormatter(minor))
    if note:
        fig.text(0.01, 0.01, note, fontsize=7, color="0.3")
    if masked.count() == 0:
        ax.text(0.5, 0.5, "no finite values", transform=ax.transAxes, ha="center",
                va="center", color="0.3")
    return _save(fig, path, dpi=dpi, metadata=metadata)


def _uniform(centres) -> bool:
    d = np.diff(np.asarray(centres, dtype=float))
    return d.size == 0 or bool(np.allclose(d, d[0], rtol=1e-3, atol=0))


def _limits(values, lo_pct=2.0, hi_pct=98.0, *, positive=False):
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & ((v > 0) if positive else True)]
    if v.size == 0:
        return (1.0, 10.0) if positive else (0.0, 1.0)
    lo, hi = np.percentile(v, [lo_pct, hi_pct])
    if not hi > lo:
        lo, hi = (lo / 2, lo * 2) if positive else (lo - 0.5, lo + 0.5)
    return float(lo), float(hi)


def write_bmode(path, rf_frame, *, depth_m, lateral_m, dynamic_range_db: float = 50.0,
                title: str = "B-mode", dpi: int = 100, metadata=None) -> Path:
    """B-mode image of one RF frame (log-compressed envelope over ``dynamic_range_db``)."""
    db = bmode_db(rf_frame, dynamic_range_db=dynamic_range_db)
    return _image(path, db, depth_m=depth_m, lateral_m=lateral_m, title=title,
                  label="echo amplitude (dB)", cmap="gray", vmin=-dynamic_range_db, vmax=0.0,
                  dpi=dpi, metadata=metadata)


def write_strain(path, strain, *, depth_m, lateral_m, title: str = "axial strain",
                 dpi: int = 100, metadata=None, note=None, edge_rows: int = 0) -> Path:
    """Axial strain image ``(n_depths, n_lines)`` (dimensionless; shown in percent).

    The colour range is the 5th-95th percentile of the rows ``edge_rows`` away from the top
    and bottom (the ends of a line, where a slope estimate has fewer windows).
    """
    pct = np.asarray(strain, dtype=float) * 100.0
    inner = pct[edge_rows:pct.shape[0] - edge_rows] if pct.shape[0] > 2 * edge_rows + 2 \
        else pct
    lo, hi = _limits(inner, 5.0, 95.0)
    return _image(path, pct, depth_m=depth_m, lateral_m=lateral_m, title=title,
                  label="axial strain (%), + = extension", cmap="gray", vmin=lo, vmax=hi,
                  dpi=dpi, metadata=metadata, note=note)


def write_stiffness(path, relative_stiffness, *, depth_m, lateral_m,
                    title: str = "relative stiffness (elastogram)", dpi: int = 100,
                    metadata=None, note=None) -> Path:
    """Relative stiffness ``(n_elements, n_lines)`` on a logarithmic colour scale.

    Values that are not positive and finite are left blank (masked).
    """
    return write_positive(path, relative_stiffness, depth_m=depth_m, lateral_m=lateral_m,
                          title=title, label="relative stiffness (log scale)", dpi=dpi,
                          metadata=metadata, note=note)


def write_positive(path, image, *, depth_m, lateral_m, title: str, label: str,
                   cmap: str = "viridis", dpi: int = 100, metadata=None, note=None) -> Path:
    """A positive quantity ``(n_depths, n_lines)`` (stiffness, damping, mass) on a
    logarithmic colour scale from its 5th to 95th percentile; values that are not
    positive and finite are left blank (masked)."""
    from matplotlib.colors import LogNorm

    img = np.asarray(image, dtype=float)
    img = np.where(np.isfinite(img) & (img > 0), img, np.nan)
    lo, hi = _limits(img, 5.0, 95.0, positive=True)
    return _image(path, img, depth_m=depth_m, lateral_m=lateral_m, title=title,
                  label=label, cmap=cmap, norm=LogNorm(vmin=lo, vmax=hi), dpi=dpi,
                  metadata=metadata, note=note)


def write_coherence(path, coherence, *, depth_m, lateral_m,
                    title: str = "coherence over the identification band", dpi: int = 100,
                    metadata=None) -> Path:
    """Coherence image ``(n_elements, n_lines)`` on [0, 1]."""
    return _image(path, coherence, depth_m=depth_m, lateral_m=lateral_m, title=title,
                  label="coherence", cmap="magma", vmin=0.0, vmax=1.0, dpi=dpi,
                  metadata=metadata)


def write_curves(path, panels, *, title: str = "", dpi: int = 100, metadata=None,
                 figsize=(6.4, 4.8)) -> Path:
    """Line plots, one panel per entry of ``panels``.

    ``panels``: list of dicts with ``x`` (array), ``curves`` (list of ``(label, y)``),
    ``xlabel``, ``ylabel`` and optional ``logy`` (bool; a linear axis when no value is
    positive), ``xlim``, ``ylim``, ``band`` (an
    ``(lo, hi)`` span of x to shade), ``legend`` (bool, default True).
    """
    fig = _figure(figsize)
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
        if p.get("legend", True) and (len(p["curves"]) > 1 or p.get("band") is not None):
            ax.legend(fontsize=7, loc="best", framealpha=0.7)
    axes[-1].set_xlabel(panels[-1].get("xlabel", ""))
    if title:
        axes[0].set_title(title, fontsize=10)
    h = fig.get_figheight()
    fig.subplots_adjust(left=0.13, right=0.97, top=1 - 0.45 / h, bottom=0.5 / h,
                        hspace=0.25 if len(panels) > 1 else 0)
    return _save(fig, path, dpi=dpi, metadata=metadata)
