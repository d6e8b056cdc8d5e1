"""The image stage: PNG images, ``summary.json`` and ``report.html`` of one scan folder.

Reads ``rf.h5`` (a B-mode frame, the probe record, the truth), ``displacement.h5`` (strain,
tracking quality) and ``results.h5`` (the elastogram, coherence, transfer functions); the
images are the result objects' own ``.plot()`` (:mod:`vibroelasto.plotting`), saved by
:mod:`vibroelasto.pipeline.figures`; the figures against truth come from
:mod:`vibroelasto.evaluation`.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import vibroelasto.pipeline.figures as draw
from vibroelasto._util.atomic import write_text_atomic
from vibroelasto.pipeline.manifest import json_safe


def strain_frames(disp, p) -> tuple[int, int]:
    """``(from, to)``: the frames the strain and displacement images compare, each at most
    the last frame; ``p.strain_frame = -1``: the frame of largest overall deformation from
    ``p.strain_from_frame`` (:meth:`~vibroelasto.tracking.Displacements.peak_frame`)."""
    last = disp.n_frames - 1
    ref = min(p.strain_from_frame, last)
    if p.strain_frame >= 0:
        return ref, min(p.strain_frame, last)
    return ref, disp.peak_frame(reference=ref)


def strain_figures(disp, p, ref: int, frame: int, strain) -> dict:
    """What the strain image shows: its frames, the kernel (windows and the depth their
    centres span, in metres), the colour range (the limit set, or the automatic one) and
    the sign rule."""
    from vibroelasto.plotting import STRAIN_SIGN

    k = min(int(p.strain_windows), disp.n_windows)
    step = float(np.median(np.diff(disp.depth_m))) if disp.n_windows > 1 else 0.0
    edge = int(p.strain_windows) // 2
    inner = strain[edge:strain.shape[0] - edge] if strain.shape[0] > 2 * edge + 2 else strain
    v = np.abs(np.asarray(inner, dtype=float))
    v = v[np.isfinite(v)]
    auto = float(np.percentile(v, 98)) * 100 if v.size else None
    return {"from_frame": ref, "to_frame": frame, "automatic_frame": p.strain_frame < 0,
            "kernel_windows": k, "kernel_span_m": (k - 1) * step, "window_m":
            float(disp.params.window_m), "limit_percent": p.strain_limit_percent or auto,
            "limit_set": bool(p.strain_limit_percent), "sign": STRAIN_SIGN,
            **_finite_stats(strain)}


def displacement_figures(disp, ref: int, frame: int) -> dict:
    """What the displacement image shows: its frames, what the motion is relative to
    (``motion_reference`` of the product, the window and its depth in frame 0 for a
    reference node, and the caption's words, :attr:`~vibroelasto.tracking.Displacements.
    relative_to`) and the statistics of the image, in metres, + away from the probe."""
    node = disp.motion_reference == "node"
    window = int(disp.motion_reference_node) if node else None
    depth = float(disp.depth_m[window]) if node and 0 <= window < disp.n_windows else None
    image = np.asarray(disp.displacement_m[frame], dtype=float) \
        - np.asarray(disp.displacement_m[ref], dtype=float)
    return {"from_frame": ref, "to_frame": frame, "motion_reference": disp.motion_reference,
            "reference_window": window, "reference_depth_m": depth,
            "relative_to": disp.relative_to, **_finite_stats(image)}


def _report_lines(requested, n_lines: int) -> list[int]:
    if requested:
        return sorted({min(int(i), n_lines - 1) for i in requested})
    return sorted({int(round(f * (n_lines - 1))) for f in (0.25, 0.5, 0.75)})


def _finite_stats(a) -> dict:
    if a is None:
        return {"median": None, "p5": None, "p95": None}
    v = np.asarray(a, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"median": None, "p5": None, "p95": None}
    p5, med, p95 = np.percentile(v, [5, 50, 95])
    return {"median": float(med), "p5": float(p5), "p95": float(p95)}


def render_scan(out, p, *, provenance: dict, config=None, input_path=None, rf_path=None,
                displacement_path=None, results_path=None, not_identified: str = "") -> dict:
    """Write the images, ``summary.json`` and ``report.html`` of the scan folder ``out``.

    The products read default to ``out/rf.h5``, ``out/displacement.h5``,
    ``out/results.h5``; ``not_identified`` (the line saying why a scan was not identified)
    leaves ``results.h5`` unread and its images unwritten. Returns the summary (the key
    figures and the products written).
    """
    from vibroelasto.tracking.product import read_displacement
    from vibroelasto.io.native import read_native
    from vibroelasto.identification.product import read_results

    out = Path(out)
    md = {k: str(v) for k, v in provenance.items()}
    rf_path = out / "rf.h5" if rf_path is None else Path(rf_path)
    displacement_path = out / "displacement.h5" if displacement_path is None \
        else Path(displacement_path)
    results_path = out / "results.h5" if results_path is None else Path(results_path)
    written = {}
    with read_native(rf_path) as scan:
        # every product read (and checked) before any image is written
        disp = read_displacement(displacement_path)
        res = None if not_identified else read_results(results_path)
        bf = min(p.bmode_frame, scan.n_frames - 1)
        written["bmode.png"] = draw.write_image(
            out / "bmode.png", lambda **kw: scan.plot(
                frame=bf, dynamic_range_db=p.dynamic_range_db, **kw),
            depth_m=scan.depth_m, lateral_m=scan.lateral_positions_m, dpi=p.dpi, metadata=md)
        rf_depth_m = scan.depth_m
        probe_record = scan.probe_displacement_m
        truth = scan.truth
        truth_probe = None if truth is None else np.asarray(truth.probe_displacement_m)
        truth_img = None if truth is None else (np.asarray(truth.relative_modulus),
                                                np.asarray(truth.relative_modulus_depth_m))
        scan_info = {"n_frames": scan.n_frames, "n_lines": scan.n_lines,
                     "n_samples": scan.n_samples, "frame_rate_hz": scan.frame_rate_hz,
                     "duration_s": scan.n_frames / scan.frame_rate_hz,
                     "sampling_frequency_hz": scan.sampling_frequency_hz,
                     "center_frequency_hz": scan.center_frequency_hz,
                     "depth_range_m": [float(rf_depth_m[0]), float(rf_depth_m[-1])],
                     "bmode_frame": bf}
    from vibroelasto.pipeline.provenance import read_provenance

    rf_attrs = read_provenance(rf_path) or {}
    scan_info["input_format"] = str(rf_attrs.get("input_format", "native"))
    try:
        scan_info["defaults_used"] = json.loads(rf_attrs.get("reader_defaults_used", "[]"))
    except (TypeError, ValueError):
        scan_info["defaults_used"] = []

    ref, sf = strain_frames(disp, p)
    strain = disp.strain(sf, n_windows=p.strain_windows, reference=ref)   # (n_windows, n_lines)
    limit = {} if not p.strain_limit_percent else \
        {"vmin": -p.strain_limit_percent, "vmax": p.strain_limit_percent}
    extent_d = dict(depth_m=disp.depth_m, lateral_m=disp.lateral_m, dpi=p.dpi, metadata=md)
    written["displacement.png"] = draw.write_image(
        out / "displacement.png", lambda **kw: disp.plot(
            frame=sf, reference=ref, quantity="displacement", **kw), **extent_d)
    written["strain.png"] = draw.write_image(
        out / "strain.png", lambda **kw: disp.plot(
            frame=sf, reference=ref, n_windows=p.strain_windows, **limit, **kw), **extent_d)
    lines = _report_lines(p.report_lines, disp.n_lines if res is None else len(res.lateral_m))
    msd = None
    if res is not None:
        extent = dict(depth_m=res.element_depth_m, lateral_m=res.lateral_m, dpi=p.dpi,
                      metadata=md)
        absolute = getattr(res, "youngs_modulus_pa", None) is not None
        written["elastogram.png"] = draw.write_image(
            out / "elastogram.png", lambda **kw: res.plot(
                quantity="youngs_modulus_pa" if absolute else "relative_stiffness", **kw),
            **extent)
        if absolute and res.shear_viscosity_pa_s is not None:
            written["viscosity.png"] = draw.write_image(
                out / "viscosity.png", lambda **kw: res.plot(
                    quantity="shear_viscosity_pa_s", **kw), **extent)
        if getattr(res, "stiffness_error", None) is not None:
            written["uncertainty.png"] = draw.write_image(
                out / "uncertainty.png", lambda **kw: res.plot(
                    quantity="stiffness_error", **kw), **extent)
        written["coherence.png"] = draw.write_image(
            out / "coherence.png", lambda **kw: res.plot(
                quantity="coherence", title="coherence over the identification band", **kw),
            **extent)
        msd = _msd_products(out, res, p, md, written)
        tf_png = _transfer_plot(out, res, lines, p, md)
        if tf_png is not None:
            written["transfer_functions.png"] = tf_png
    written["probe_motion.png"] = _probe_plot(out, disp, probe_record, truth_probe, p, md)

    from vibroelasto.tracking import outlier_fraction

    figures = {
        "scan": scan_info,
        "method": None if res is None else str(res.method),
        "relative_stiffness": _finite_stats(None if res is None else res.relative_stiffness),
        "coherence": _finite_stats(None if res is None else res.coherence),
        "tracking": {"lost_window_fraction": outlier_fraction(disp.outlier),
                     "median_correlation": float(np.median(disp.correlation[1:])),
                     "quality": {} if disp.quality is None else disp.quality.as_dict()},
        "convergence": None if res is None or res.line_converged is None else {
            "converged_lines": int(np.sum(res.line_converged)),
            "n_lines": int(np.size(res.line_converged)),
            "median_iterations": None if res.line_iterations is None
            else float(np.median(res.line_iterations))},
        "identification": {"run": False, "message": not_identified} if res is None else
        {"run": True, "converged": bool(res.converged),
         "n_iterations": int(res.n_iterations), "message": res.message,
         "notes": list(res.notes)},
        "strain_frame": sf,
        "strain": strain_figures(disp, p, ref, sf, strain),
        "displacement": displacement_figures(disp, ref, sf),
        "motion_reference": disp.motion_reference,
        "msd": msd,
        "truth": None,
    }
    if truth_img is not None and res is not None:
        from vibroelasto.evaluation import elastogram_quality

        figures["truth"] = elastogram_quality(res.relative_stiffness, res.element_depth_m,
                                              strain, disp.depth_m, *truth_img)
    summary = json_safe({"provenance": provenance, "figures": figures,
                         "products": sorted(written) + ["report.html", "summary.json"]})
    from vibroelasto.pipeline.report import write_scan_report

    write_scan_report(out / "report.html", summary=summary, images=written, lines=lines,
                      config=config, input_path=input_path, provenance=provenance)
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def _row_stats(a) -> list:
    """The median over lines of each element (row) of an image; None where none is
    finite."""
    a = np.asarray(a, dtype=float)
    out = []
    for col in a:
        v = col[np.isfinite(col)]
        out.append(float(np.median(v)) if v.size else None)
    return out


def _msd_products(out, res, p, md, written) -> dict | None:
    """The damping and mass images of an MSD (or TF viscosity) result and its figures:
    per element the medians over lines of stiffness, damping, mass and their relative
    standard errors; the probe model and why; the lines that did not converge."""
    if res.damping is None:
        return None
    extent = dict(lateral_m=res.lateral_m, dpi=p.dpi, metadata=md)
    written["damping.png"] = draw.write_image(
        out / "damping.png", lambda **kw: res.plot(
            quantity="damping", title=f"damping b / k_ref ({res.method})", **kw),
        depth_m=res.element_depth_m, **extent)
    if res.mass is not None and np.isfinite(res.mass).any():
        written["mass.png"] = draw.write_image(
            out / "mass.png", lambda **kw: res.plot(
                quantity="mass", title=f"node mass m / k_ref ({res.method})", **kw),
            depth_m=res.node_depth_m[:-1], **extent)
    rse = res.relative_se or {}
    conv = res.line_converged
    medians = {f"{key}_rse_median": None if rse.get(key) is None else _row_stats(rse[key])
               for key in ("stiffness", "damping", "mass")}
    probe = res.probe
    return {
        "probe_used": None if probe is None else probe.model,
        "probe_reason": None if probe is None else probe.reason,
        "probe_record_used": None if probe is None else probe.record,
        "identified_from": res.identified_from or None,
        "mass_model": res.params.msd.mass_model if res.params.msd_method else None,
        "element_m": res.element_m,
        "node_stride": res.node_stride,
        "element_depth_m": np.asarray(res.element_depth_m).tolist(),
        "stiffness_median": _row_stats(res.stiffness),
        "damping_median": _row_stats(res.damping),
        "mass_median": _row_stats(res.mass) if res.mass is not None else None,
        **medians,
        "lines_not_converged": [] if conv is None else
        [int(i) for i in np.nonzero(~np.asarray(conv, dtype=bool))[0]],
    }


def _transfer_plot(out, res, lines, p, md):
    freq = getattr(res, "frequency_hz", None)
    mag = getattr(res, "transfer_magnitude", None)
    coh = getattr(res, "coherence_spectra", None)
    if freq is None or mag is None:
        return None
    freq = np.asarray(freq)
    mag = np.asarray(mag)
    n_el = mag.shape[0]
    picks = sorted({int(round(f * (n_el - 1))) for f in (0.1, 0.5, 0.9)})
    depth_mm = np.asarray(res.element_depth_m) * 1e3
    bands = getattr(res, "band_hz", None)   # (n_lines, 2) band used on each line, or None
    xlim = (0.0, float(min(freq.max(), 50.0)))   # the excitation band; beyond it, noise
    panels = []
    for line in lines:
        band = None
        if bands is not None and np.ndim(bands) == 2 and np.all(np.isfinite(bands[line])):
            band = (float(bands[line][0]), float(bands[line][1]))
        panels.append({"x": freq, "logy": True, "band": band, "xlim": xlim,
                       "legend": line == lines[0], "ylabel": f"|H| line {line}",
                       "curves": [(f"element at {depth_mm[e]:.1f} mm", mag[e, line])
                                  for e in picks]})
        if coh is not None:
            panels.append({"x": freq, "ylim": (0, 1.05), "ylabel": "coherence", "xlim": xlim,
                           "legend": False,
                           "curves": [(f"element at {depth_mm[e]:.1f} mm",
                                       np.asarray(coh)[e, line]) for e in picks]})
    panels[-1]["xlabel"] = "frequency (Hz)"
    return draw.write_curves(out / "transfer_functions.png", panels,
                             title="transfer functions and coherence of chosen lines",
                             dpi=p.dpi, metadata=md, figsize=(6.4, 2.0 * len(panels)))


def _probe_plot(out, disp, probe_record, truth_probe, p, md):
    t = np.asarray(disp.time_s)
    curves = []
    if probe_record is not None:
        curves.append(("recorded probe displacement", np.asarray(probe_record) * 1e3))
    if truth_probe is not None:
        curves.append(("true probe displacement (simulation)", truth_probe * 1e3))
    deep = np.median(disp.displacement_m[:, :, -1], axis=1) * 1e3
    if disp.motion_reference == "probe":
        curves.append(("deepest window relative to the probe, sign reversed "
                       "(= probe motion if the far end is fixed)", -deep))
    else:   # compensated motion: the deepest window's is no estimate of the probe's
        curves.append((f"deepest window {disp.relative_to}, sign reversed", -deep))
    return draw.write_curves(
        out / "probe_motion.png",
        [{"x": t, "curves": curves, "ylabel": "axial displacement (mm)",
          "xlabel": "time (s)", "legend": True}],
        title="probe motion (+ = into the tissue)", dpi=p.dpi, metadata=md)
