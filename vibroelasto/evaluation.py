"""Elastogram quality against ground truth: regions, per-region error, CNR, SNRe.

Pure functions on arrays (no other package provides them yet; docs/theory.md section 1):

* ``SNRe = |mean(strain)| / std(strain)`` over a uniform region;
* ``CNR = sqrt(2 (m_t - m_b)^2 / (s_t^2 + s_b^2))`` for target t and background b (means m,
  standard deviations s of log10 of the relative stiffness, the elastogram's logarithmic
  colour scale, over the positive values in each region); the background is the largest
  region of the modulus that covers most of the image, the target the region whose modulus
  differs most from it;
* the error of the relative stiffness in region r is ``median(a * E_r_est) / E_r - 1``, where
  the estimate is relative (its scale is arbitrary), so it is first scaled by the single
  factor ``a = exp(median(log E_true - log E_est))`` over all elements not on a boundary.
  One factor serves any per-line reference of the estimate (element 0, or the TF reference
  region of docs/identification.md) whose tissue has the same true modulus on every line,
  the assumption of both; it is not re-derived per line, so a scale error of one line
  (a stripe) counts as error.

Regions are the connected areas of equal true relative modulus on the estimate's grid;
an element whose axial extent crosses a boundary belongs to none (label -1).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The definitions of the figures below, as the report prints them.
DEFINITIONS = {
    "cnr": "CNR = sqrt(2 (m_t - m_b)^2 / (s_t^2 + s_b^2)), with m and s the mean and standard "
           "deviation of log10(relative stiffness) (the elastogram's logarithmic colour "
           "scale; positive values only) in the target region t (the region whose true "
           "modulus differs most from the background's) and the background b (the largest "
           "region of the modulus that covers most of the image).",
    "snr_e": "SNRe = |mean(strain)| / std(strain) over the background region of the strain "
             "image (a region of uniform true modulus).",
    "error": "Relative stiffness error of region r = median(a E_est) / E_true - 1 over the "
             "region's elements, with E_est scaled by the one factor a = exp(median(log E_true "
             "- log E_est)) over all elements (the estimate is relative: its scale is "
             "arbitrary). Elements whose extent crosses a boundary are left out.",
    "lost": "Lost tracking windows: the fraction of estimates (frames 1.., all lines and "
            "windows) the tracker flagged as outliers (low correlation or broken continuity); "
            "with track.replace_outliers on (the pipeline's default) they were replaced from "
            "their neighbours on the line, still flagged.",
}


@dataclass(frozen=True)
class Regions:
    """Connected regions of equal true modulus on an image grid.

    Attributes
    ----------
    labels : (n_depths, n_lines) int array, region index or -1 (boundary, no truth).
    values : (n_regions,) true relative modulus of each region.
    sizes : (n_regions,) number of pixels in each region.
    depth_range_m : (n_regions, 2) shallowest and deepest pixel centre of each region.
    """
    labels: np.ndarray
    values: np.ndarray
    sizes: np.ndarray
    depth_range_m: np.ndarray

    @property
    def background(self) -> int:
        """The largest region of the modulus that covers the most pixels in all."""
        totals = {}
        for v, n in zip(self.values, self.sizes):
            totals[v] = totals.get(v, 0) + n
        common = max(totals, key=totals.get)
        return int(max(np.nonzero(self.values == common)[0], key=lambda r: self.sizes[r]))

    @property
    def target(self) -> int | None:
        """The largest of the regions whose modulus differs most (in log) from the
        background's; None when every region has the background's modulus."""
        b = self.background
        contrast = np.abs(np.log(self.values / self.values[b]))
        if contrast.max() < 1e-6:
            return None
        best = np.nonzero(contrast >= contrast.max() - 1e-9)[0]
        return int(max(best, key=lambda r: self.sizes[r]))


def _edges(centres: np.ndarray) -> np.ndarray:
    c = np.asarray(centres, dtype=float)
    if c.size == 1:
        return np.array([c[0], c[0]])
    mid = (c[1:] + c[:-1]) / 2
    return np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])


def _sample(truth, truth_depth_m, depth_m):
    """Truth rows at ``depth_m``; row i of the truth holds for [d_i, d_{i+1})."""
    td = np.asarray(truth_depth_m, dtype=float)
    idx = np.clip(np.searchsorted(td, depth_m, side="right") - 1, 0, td.size - 1)
    return truth[idx]


def find_regions(relative_modulus, modulus_depth_m, depth_m, *, rtol: float = 1e-6) -> Regions:
    """Regions of equal true modulus on the grid of rows ``depth_m``.

    Parameters
    ----------
    relative_modulus : (n_truth_depths, n_lines) true relative Young's modulus.
    modulus_depth_m : (n_truth_depths,) increasing depth of its rows, in metres.
    depth_m : (n_depths,) increasing depth of the image rows (pixel centres), in metres.
    rtol : relative tolerance under which two moduli are the same material.
    """
    from scipy import ndimage

    truth = np.asarray(relative_modulus, dtype=float)
    td = np.asarray(modulus_depth_m, dtype=float)
    d = np.asarray(depth_m, dtype=float)
    if truth.ndim != 2 or truth.shape[0] != td.size:
        raise ValueError(f"relative_modulus has shape {truth.shape}, expected "
                         f"(len(modulus_depth_m)={td.size}, n_lines)")
    if np.any(np.diff(td) <= 0) or np.any(np.diff(d) < 0):
        raise ValueError("modulus_depth_m and depth_m must increase")
    e = _edges(d)
    inset = 0.01 * np.diff(e)   # the edges themselves belong to the neighbours
    centre, top, bottom = (_sample(truth, td, x) for x in (d, e[:-1] + inset, e[1:] - inset))
    key = np.round(np.log(np.maximum(centre, 1e-300)) / rtol)
    inside = (np.abs(top - centre) <= rtol * np.abs(centre)) & \
             (np.abs(bottom - centre) <= rtol * np.abs(centre)) & \
             (d[:, None] >= td[0]) & (d[:, None] <= td[-1])
    labels = np.full(centre.shape, -1, dtype=int)
    values, sizes, ranges = [], [], []
    for k in np.unique(key[inside]):
        comp, n = ndimage.label(inside & (key == k))
        for j in range(1, n + 1):
            m = comp == j
            labels[m] = len(values)
            values.append(float(np.median(centre[m])))
            sizes.append(int(m.sum()))
            rows = np.nonzero(m.any(axis=1))[0]
            ranges.append((float(d[rows[0]]), float(d[rows[-1]])))
    order = np.argsort([r[0] for r in ranges], kind="stable")  # shallowest first
    remap = np.full(len(values) + 1, -1)
    remap[order] = np.arange(len(values))
    labels = np.where(labels >= 0, remap[labels], -1)
    return Regions(labels=labels, values=np.asarray(values)[order],
                   sizes=np.asarray(sizes, dtype=int)[order],
                   depth_range_m=np.asarray(ranges, dtype=float).reshape(-1, 2)[order])


def best_scale(estimate, regions: Regions) -> float:
    """``exp(median(log truth - log estimate))`` over labelled, positive elements."""
    est = np.asarray(estimate, dtype=float)
    ok = (regions.labels >= 0) & np.isfinite(est) & (est > 0)
    if not ok.any():
        return float("nan")
    truth = regions.values[regions.labels[ok]]
    return float(np.exp(np.median(np.log(truth) - np.log(est[ok]))))


def region_errors(estimate, regions: Regions) -> list[dict]:
    """Per region: true value, median of the scaled estimate, relative error, pixel count."""
    est = np.asarray(estimate, dtype=float)
    scale = best_scale(est, regions)
    out = []
    for r, value in enumerate(regions.values):
        v = est[(regions.labels == r) & np.isfinite(est) & (est > 0)] * scale
        med = float(np.median(v)) if v.size else float("nan")
        out.append({"region": r, "depth_range_m": regions.depth_range_m[r].tolist(),
                    "true_relative_modulus": float(value), "estimated": med,
                    "relative_error": med / value - 1.0, "n_pixels": int(v.size)})
    return out


def cnr(target, background) -> float:
    """Contrast-to-noise ratio ``sqrt(2 (m_t - m_b)^2 / (s_t^2 + s_b^2))``."""
    t = np.asarray(target, dtype=float).ravel()
    b = np.asarray(background, dtype=float).ravel()
    t, b = t[np.isfinite(t)], b[np.isfinite(b)]
    if t.size < 2 or b.size < 2:
        return float("nan")
    denom = t.var(ddof=1) + b.var(ddof=1)
    diff2 = (t.mean() - b.mean()) ** 2
    if denom == 0:
        return float("inf") if diff2 > 0 else 0.0
    return float(np.sqrt(2.0 * diff2 / denom))


def snr_e(strain) -> float:
    """Elastographic SNR ``|mean(strain)| / std(strain)`` of a uniform region."""
    s = np.asarray(strain, dtype=float).ravel()
    s = s[np.isfinite(s)]
    if s.size < 2:
        return float("nan")
    sd = s.std(ddof=1)
    return float("inf") if sd == 0 else float(abs(s.mean()) / sd)


def elastogram_quality(relative_stiffness, element_depth_m, strain, strain_depth_m,
                       relative_modulus, modulus_depth_m) -> dict:
    """Per-region error and CNR (of log10 relative stiffness) of the elastogram, SNRe of
    the strain image's background (the definitions in the module docstring).

    Parameters
    ----------
    relative_stiffness : (n_elements, n_lines) array
        The elastogram (any scale: one factor is fitted).
    element_depth_m : (n_elements,) array
        Its rows' depths, in metres.
    strain, strain_depth_m : (n_windows, n_lines) array and (n_windows,), or None
        The strain image and its depths (None: no SNRe).
    relative_modulus, modulus_depth_m : (n_depths, n_lines) array and (n_depths,)
        The truth's relative Young's modulus and its depths.

    Returns
    -------
    dict
        ``regions`` (each with ``depth_range_m``, ``true_relative_modulus``, ``estimated``,
        ``relative_error``, ``n_pixels``), ``cnr``, ``snr_e``, ``background_region``,
        ``target_region``: plain numbers and lists (JSON-ready).

    Examples
    --------
    A three-layer truth (1 / 3 / 1) whose stiff layer reads 2.7, with 5 % noise:

    >>> import numpy as np
    >>> from vibroelasto.evaluation import elastogram_quality
    >>> depth = np.arange(0.5e-3, 40e-3, 1e-3)
    >>> truth = np.where((depth >= 13e-3) & (depth < 27e-3), 3.0, 1.0)[:, None] * np.ones(8)
    >>> noise = np.exp(0.05 * np.random.default_rng(0).standard_normal(truth.shape))
    >>> q = elastogram_quality(np.where(truth > 1, 2.7, 1.0) * noise, depth, None, depth,
    ...                        truth, depth)
    >>> [f"{r['relative_error']:+.1%}" for r in q["regions"]], round(q["cnr"], 1)
    (['+4.0%', '-6.8%', '+2.1%'], 20.6)
    """
    reg = find_regions(relative_modulus, modulus_depth_m, element_depth_m)
    out = {"regions": region_errors(relative_stiffness, reg), "cnr": None, "snr_e": None,
           "background_region": None, "target_region": None}
    if reg.values.size == 0:
        return out
    est = np.asarray(relative_stiffness, dtype=float)
    b, t = reg.background, reg.target
    out["background_region"] = b
    if t is not None:
        out["target_region"] = t
        with np.errstate(divide="ignore", invalid="ignore"):
            log_est = np.where(est > 0, np.log10(est), np.nan)   # the elastogram's scale
        out["cnr"] = cnr(log_est[reg.labels == t], log_est[reg.labels == b])
    if strain is not None:
        sreg = find_regions(relative_modulus, modulus_depth_m, strain_depth_m)
        if sreg.values.size:
            out["snr_e"] = snr_e(np.asarray(strain)[sreg.labels == sreg.background])
    return out
