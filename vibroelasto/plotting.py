"""Images of the package's results, drawn one way everywhere: the ``.plot()`` methods of
:class:`~vibroelasto.io.RFScan`, :class:`~vibroelasto.tracking.Displacements` and
:class:`~vibroelasto.identification.IdentificationResult`, and the PNGs the pipeline
writes (:mod:`vibroelasto.pipeline.figures`, which saves these figures).

Every image is ``(n_depths, n_lines)``, drawn with depth growing downwards and lateral
position across, both in millimetres at true aspect (1 mm is as long on both axes), with
a colour bar in the quantity's units. matplotlib is imported only when something is drawn.
"""
from __future__ import annotations

import textwrap

import numpy as np

#: The largest image area of a new figure, inches (width, height); a figure is sized so
#: that its image fills one side at true aspect.
IMAGE_IN = (4.8, 5.6)
#: Margins of a new figure around the image, inches: left, right (colour bar, its
#: label), bottom, top (title).
MARGINS_IN = (0.8, 1.25, 0.55, 0.55)
#: The thinnest side an image is drawn with, inches (a 1 mm deep, 40 mm wide strip).
MIN_SIDE_IN = 0.8
#: The sign words of every image, caption and guide (docs/FORMATS.md, "Sign
#: convention"): axial displacement is positive away from the probe (deeper); axial
#: strain, its slope along depth, is negative where the tissue is compressed.
DISPLACEMENT_SIGN = "+ = away from the probe"
STRAIN_SIGN = "compression negative"


def bmode_db(rf_frame, *, dynamic_range_db: float = 50.0) -> np.ndarray:
    """Log-compressed envelope of one RF frame, in dB below its maximum.

    Parameters
    ----------
    rf_frame : (n_lines, n_samples) array
        One frame of RF A-lines.
    dynamic_range_db : float
        Values below ``-dynamic_range_db`` are clipped to it.

    Returns
    -------
    (n_samples, n_lines) array in [-dynamic_range_db, 0] dB (image orientation).
    """
    from scipy.signal import hilbert

    rf = np.asarray(rf_frame, dtype=np.float64)
    if rf.ndim != 2:
        raise ValueError(f"rf_frame has shape {rf.shape}, expected (n_lines, n_samples)")
    if not dynamic_range_db > 0:
        raise ValueError(f"{dynamic_range_db=} must be > 0")
    envelope = np.abs(hilbert(rf, axis=-1))   # analytic-signal magnitude along each line
    peak = envelope.max()
    if peak <= 0:
        return np.full(rf.shape[::-1], -float(dynamic_range_db))
    db = 20.0 * np.log10(np.maximum(envelope / peak, 10 ** (-dynamic_range_db / 20)))
    return db.T


def edges(centres) -> np.ndarray:
    """Cell edges around (possibly uneven) centres."""
    c = np.asarray(centres, dtype=float)
    if c.size == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    mid = (c[1:] + c[:-1]) / 2
    return np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])


def _uniform(centres) -> bool:
    d = np.diff(np.asarray(centres, dtype=float))
    return d.size == 0 or bool(np.allclose(d, d[0], rtol=1e-3, atol=0))


def _extent_mm(depth_m, lateral_m):
    """``(lateral edges, depth edges, lateral known)``: the lateral axis in mm, or line
    numbers where the lines' positions are unknown (all equal)."""
    z = edges(np.asarray(depth_m, dtype=float) * 1e3)
    lat = np.asarray(lateral_m, dtype=float) * 1e3
    known = lat.size < 2 or bool(np.ptp(lat) > 0)
    x = edges(lat if known else np.arange(lat.size, dtype=float))
    return x, z, known


def figure_size_in(depth_m, lateral_m) -> tuple:
    """``(figure (w, h), image (w, h))`` in inches for an image at true aspect."""
    x, z, known = _extent_mm(depth_m, lateral_m)
    width, depth = abs(x[-1] - x[0]), abs(z[-1] - z[0])
    if not known or width <= 0 or depth <= 0:
        w, h = IMAGE_IN[0], IMAGE_IN[0] * 0.75
    else:
        scale = min(IMAGE_IN[0] / width, IMAGE_IN[1] / depth)
        w, h = max(width * scale, MIN_SIDE_IN), max(depth * scale, MIN_SIDE_IN)
    left, right, bottom, top = MARGINS_IN
    return (w + left + right, h + bottom + top), (w, h)


def _new_axes(figure, depth_m, lateral_m):
    """The image and colour-bar axes of a new figure made by ``figure(figsize)``."""
    (fw, fh), (w, h) = figure_size_in(depth_m, lateral_m)
    left, _, bottom, _ = MARGINS_IN
    fig = figure((fw, fh))
    ax = fig.add_axes((left / fw, bottom / fh, w / fw, h / fh))
    cax = fig.add_axes(((left + w + 0.12) / fw, bottom / fh, 0.14 / fw, h / fh))
    return ax, cax


def agg_figure(figsize):
    """A figure of its own on matplotlib's Agg canvas (no pyplot state: safe in worker
    processes and threads), ``figsize`` inches."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)   # fixed layout: constrained layout doubles the time
    FigureCanvasAgg(fig)
    return fig


def agg_axes(depth_m, lateral_m):
    """``(figure, image axes, colour-bar axes)`` of an :func:`agg_figure` sized for an
    image at true aspect."""
    ax, cax = _new_axes(agg_figure, depth_m, lateral_m)
    return ax.figure, ax, cax


def _pyplot_axes(depth_m, lateral_m):
    import matplotlib.pyplot as plt

    return _new_axes(lambda size: plt.figure(figsize=size), depth_m, lateral_m)


def limits(values, lo_pct: float = 2.0, hi_pct: float = 98.0, *, positive: bool = False):
    """``(lo, hi)``: percentiles of the finite (and, with ``positive``, positive) values."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & ((v > 0) if positive else True)]
    if v.size == 0:
        return (1.0, 10.0) if positive else (0.0, 1.0)
    lo, hi = np.percentile(v, [lo_pct, hi_pct])
    if not hi > lo:
        lo, hi = (lo / 2, lo * 2) if positive else (lo - 0.5, lo + 0.5)
    return float(lo), float(hi)


def _log_ticks(bar, norm) -> None:
    """Plain numbers (0.5, 1, 2) on a log colour bar, not powers of ten; fewer minor
    labels the more decades, so none overlap."""
    from matplotlib.ticker import FuncFormatter

    decades = np.log10(norm.vmax / norm.vmin)
    shown = range(1, 10) if decades < 1 else (2, 3, 5) if decades < 2 else (2, 5)

    def minor(v, _):
        lead = int(f"{v:.0e}"[0]) if v > 0 else 0
        return f"{v:.3g}" if lead in shown else ""

    bar.ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
    bar.ax.yaxis.set_minor_formatter(FuncFormatter(minor))


def draw_image(image, *, depth_m, lateral_m, ax=None, cax=None, title: str | None = None,
               label: str = "", cmap: str = "viridis", log: bool = False, vmin=None,
               vmax=None, robust: bool = False, symmetric: bool = False,
               edge_rows: int = 0, note: str | None = None):
    """Draw ``image`` ``(n_depths, n_lines)`` with depth down, in mm at true aspect.

    Parameters
    ----------
    image : (n_depths, n_lines) array
        NaN and infinite values are left blank (with ``log``, values that are not
        positive too).
    depth_m, lateral_m : (n_depths,), (n_lines,) arrays
        The centres of the rows and columns, in metres. Lines whose positions are all
        equal (unknown) are drawn by number instead.
    ax, cax : matplotlib Axes, optional
        Where to draw the image and its colour bar; default a new pyplot figure sized for
        the image (``ax`` given without ``cax``: the colour bar beside ``ax``).
    title, label : str
        The axes' title and the colour bar's label (with units).
    cmap : str
    log : bool
        A logarithmic colour scale, from the 5th to the 95th percentile of the positive
        values unless ``vmin``, ``vmax`` are given.
    vmin, vmax : float, optional
        The colour range.
    robust : bool
        The colour range from the 5th to the 95th percentile (of the rows ``edge_rows``
        away from the top and bottom).
    symmetric : bool
        A colour range symmetric about 0, +- the 98th percentile of ``|image|`` (of the
        rows ``edge_rows`` away from the top and bottom).
    edge_rows : int
        Rows at the top and bottom left out of the automatic colour range (where a
        kernel runs off the image).
    note : str, optional
        A line of small text under the image.

    Returns
    -------
    matplotlib Axes

    Examples
    --------
    >>> import numpy as np
    >>> from vibroelasto.plotting import draw_image
    >>> depth = np.arange(40) * 1e-3                  # 40 rows, 1 mm apart
    >>> lateral = (np.arange(20) - 9.5) * 1e-3        # 20 lines, 1 mm apart
    >>> ax = draw_image(np.ones((40, 20)), depth_m=depth, lateral_m=lateral, log=True,
    ...                 label="relative stiffness")
    >>> ax.get_aspect(), [float(v) for v in ax.get_ylim()]   # 1 mm = 1 mm; depth down
    (1.0, [39.5, -0.5])
    """
    img = np.asarray(image, dtype=float)
    depth = np.asarray(depth_m, dtype=float)
    lateral = np.asarray(lateral_m, dtype=float)
    if img.shape != (depth.size, lateral.size):
        raise ValueError(f"image has shape {img.shape}, expected (n_depths={depth.size}, "
                         f"n_lines={lateral.size})")
    if ax is None:
        ax, cax = _pyplot_axes(depth, lateral)
    kw = {}
    if log:
        from matplotlib.colors import LogNorm

        img = np.where(np.isfinite(img) & (img > 0), img, np.nan)
        lo, hi = limits(img, 5.0, 95.0, positive=True)
        kw["norm"] = LogNorm(vmin=lo if vmin is None else vmin, vmax=hi if vmax is None
                             else vmax)
    else:
        if robust and (vmin is None or vmax is None):
            inner = img[edge_rows:img.shape[0] - edge_rows] \
                if img.shape[0] > 2 * edge_rows + 2 else img
            lo, hi = limits(inner, 5.0, 95.0)
            vmin = lo if vmin is None else vmin
            vmax = hi if vmax is None else vmax
        elif symmetric and (vmin is None or vmax is None):
            inner = img[edge_rows:img.shape[0] - edge_rows] \
                if img.shape[0] > 2 * edge_rows + 2 else img
            v = inner[np.isfinite(inner)]
            top = float(np.percentile(np.abs(v), 98)) if v.size else 1.0
            top = top if top > 0 else 1.0
            vmin, vmax = (-top if vmin is None else vmin), (top if vmax is None else vmax)
        kw.update(vmin=vmin, vmax=vmax)
    masked = np.ma.masked_invalid(img)
    xe, ze, known = _extent_mm(depth, lateral)
    lat_mm = lateral * 1e3 if known else np.arange(lateral.size, dtype=float)
    if _uniform(depth) and _uniform(lat_mm):   # imshow: far faster on 2000-row B-modes
        mesh = ax.imshow(masked, cmap=cmap, extent=(xe[0], xe[-1], ze[-1], ze[0]),
                         interpolation="nearest", aspect="equal" if known else "auto", **kw)
    else:
        mesh = ax.pcolormesh(xe, ze, masked, cmap=cmap, shading="flat", rasterized=True,
                             **kw)
        ax.set_ylim(ze[-1], ze[0])   # depth grows downwards
        ax.set_aspect("equal" if known else "auto")
    ax.set_xlabel("lateral position (mm)" if known else "line")
    ax.set_ylabel("depth (mm)")
    if title:
        # about 13 characters of 9 pt per inch of the figure (a title may reach over the
        # margins)
        ax.set_title("\n".join(textwrap.wrap(title, max(30, int(ax.figure.get_figwidth()
                                                                 * 13)))), fontsize=9)
    if cax is None:
        from mpl_toolkits.axes_grid1 import make_axes_locatable

        cax = make_axes_locatable(ax).append_axes("right", size="4%", pad=0.08)
    bar = ax.figure.colorbar(mesh, cax=cax, label=label)
    if log:
        _log_ticks(bar, kw["norm"])
    if note:
        ax.figure.text(0.01, 0.01, note, fontsize=7, color="0.3")
    if masked.count() == 0:
        ax.text(0.5, 0.5, "no finite values", transform=ax.transAxes, ha="center",
                va="center", color="0.3")
    return ax
