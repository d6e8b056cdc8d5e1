"""The per-scan report page and the batch index page (content; the HTML helpers are in
:mod:`vibroelasto.pipeline.html`)."""
from __future__ import annotations

import os
from pathlib import Path

from vibroelasto.evaluation import DEFINITIONS
from vibroelasto.pipeline.html import esc, figure, table, write_page
from vibroelasto.pipeline.provenance import html_meta
from vibroelasto.plotting import DISPLACEMENT_SIGN, STRAIN_SIGN

CAPTIONS = {
    "elastogram.png": "Relative stiffness (elastogram), logarithmic colour scale; depth and "
                      "lateral position in mm.",
    "bmode.png": "B-mode: log-compressed envelope of the RF (Hilbert transform), in dB below "
                 "the brightest echo.",
    "displacement.png": "Axial displacement (um) from one frame to another, "
                        f"{DISPLACEMENT_SIGN}, relative to the probe.",
    "strain.png": "Axial strain (%), the least-squares slope along depth of the axial "
                  f"displacement from one frame to another; {STRAIN_SIGN}.",
    "coherence.png": "Coherence of each element's transfer function over the identification "
                     "band (1 = a linear, noise-free relation).",
    "transfer_functions.png": "Transfer-function magnitude and coherence of chosen lines, for "
                              "elements near the top, middle and bottom; shaded: the band used.",
    "probe_motion.png": "Probe-motion trace: the probe record or truth when the file has one, "
                        "and the deepest window's motion relative to the probe.",
    "damping.png": "Damping of each element relative to the reference stiffness (b / k_ref, "
                   "in s; viscosity x element length / modulus), logarithmic colour scale.",
    "uncertainty.png": "Standard error of each element's modulus (%), from the 2-D "
                       "inversion's curvature (Gauss-Newton, its edges and viscosities held, "
                       "inflated by the misfit); of the relative modulus where the scale is "
                       "not identified.",
    "viscosity.png": "Shear viscosity (Pa s) of the 2-D inversion, logarithmic colour scale.",
    "mass.png": "Mass of each node relative to the reference stiffness (m / k_ref, in s^2; "
                "density x element length^2 / modulus), at the node's depth, logarithmic "
                "colour scale.",
}


def motion_captions(fig: dict) -> dict:
    """The displacement and strain images' captions: the frames compared, what the
    displacement is relative to, the kernel in mm, the colour range and the sign rule
    (from the summary's ``strain`` and ``displacement`` figures)."""
    st = fig.get("strain") or {}
    if not st:
        return {}
    i, j = st.get("from_frame"), st.get("to_frame")
    which = (f"frame {j} (chosen automatically: the largest overall deformation from frame "
             f"{i})" if st.get("automatic_frame") else f"frame {j}")
    span = st.get("kernel_span_m")
    kernel = (f"{st.get('kernel_windows')} windows of {_fmt(st.get('window_m', 0) * 1e3)} mm "
              f"whose centres span {_fmt(span * 1e3)} mm" if span is not None else "")
    lim = st.get("limit_percent")
    rng = ("n/a" if lim is None else f"+-{_fmt(lim)} %" + (" (set)" if st.get("limit_set")
                                                            else " (98th percentile of |strain|)"))
    # what the motion is relative to, in the words of Displacements.relative_to
    ref = (fig.get("displacement") or {}).get("relative_to") or "reference not recorded"
    return {
        "displacement.png": f"Axial displacement (um) from frame {i} to {which}, {ref}; "
                            f"{DISPLACEMENT_SIGN}.",
        "strain.png": f"Axial strain (%) from frame {i} to {which}: the least-squares slope "
                      f"of the axial displacement along depth over a kernel of {kernel}; "
                      f"{STRAIN_SIGN}; colour range {rng}.",
    }


def _fmt(v, spec=".3g"):
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def _key_figures(fig: dict) -> str:
    s = fig.get("scan", {})
    rs, coh, tr = fig.get("relative_stiffness", {}), fig.get("coherence", {}), \
        fig.get("tracking", {})
    rows = [
        ("RF", f"{s.get('n_frames')} frames x {s.get('n_lines')} lines x "
               f"{s.get('n_samples')} samples at {_fmt(s.get('frame_rate_hz'))} frames/s "
               f"({_fmt(s.get('duration_s'))} s)"),
        ("input format", s.get("input_format", "n/a")),
        ("metadata the input lacked (documented defaults used)",
         ", ".join(s.get("defaults_used") or []) or "none"),
    ]
    ident = fig.get("identification") or {}
    if ident.get("run", True):
        rows += [
            ("identification method", fig.get("method") or "n/a"),
            ("relative stiffness, median [5th, 95th percentile]",
             f"{_fmt(rs.get('median'))} [{_fmt(rs.get('p5'))}, {_fmt(rs.get('p95'))}]"),
            ("coherence, median [5th, 95th percentile]",
             f"{_fmt(coh.get('median'))} [{_fmt(coh.get('p5'))}, {_fmt(coh.get('p95'))}]")]
    else:
        rows.append(("identification", ident.get("message") or "not run"))
    st = fig.get("strain") or {}
    if st:
        rows.append((f"axial strain, frame {st['from_frame']} to {st['to_frame']}, median "
                     "[5th, 95th percentile]",
                     f"{_fmt(_pct100(st.get('median')))} [{_fmt(_pct100(st.get('p5')))}, "
                     f"{_fmt(_pct100(st.get('p95')))}] % ({STRAIN_SIGN})"))
    rows += [
        ("lost tracking windows", _fmt(tr.get("lost_window_fraction"), ".2%")
         if tr.get("lost_window_fraction") is not None else "n/a"),
        ("median peak correlation", _fmt(tr.get("median_correlation"), ".4f")),
    ]
    q = tr.get("quality") or {}
    if q.get("flagged_fraction") is not None:
        rows.append(("estimates the tracker flagged (frame 0 excluded; no truth needed)",
                     _fmt(q["flagged_fraction"], ".2%")))
    if q.get("false_peak_fraction") is not None:
        rows.append(("false peaks among the unflagged windows (no truth needed)",
                     f"{_fmt(q['false_peak_fraction'], '.2%')} (more than "
                     f"{_fmt(q['false_peak_threshold_m'] * 1e6, '.0f')} um, a quarter "
                     "wavelength, from the median of their five neighbours along the line)"))
    if q.get("lateral_shift_max_m") is not None:
        rows.append(("lateral shift of the image from frame 0, largest",
                     f"{_fmt(q['lateral_shift_max_m'] * 1e3)} mm (phase correlation of the "
                     f"envelope every {q.get('lateral_stride_frames')} frames; least peak "
                     f"{_fmt(q.get('lateral_correlation_min'), '.2f')}: 1 = a pure shift)"))
    if q.get("forward_backward_rms_m") is not None:
        rows.append(("forward-backward consistency (no truth needed)",
                     f"RMS {_fmt(q['forward_backward_rms_m'] * 1e6, '.2f')} um, "
                     f"{_fmt(q['forward_backward_inconsistent_fraction'], '.2%')} beyond a "
                     f"quarter wavelength ({q.get('consistency_pairs')} frame pairs tracked "
                     "both ways)"))
        rows.append(("correlation after warping",
                     f"{_fmt(q['warped_correlation_mean'], '.3f')} (frame k+1 warped back by "
                     "the estimates, against frame k)"))
    conv = fig.get("convergence")
    if conv:
        rows.append(("MSD lines converged (median iterations)",
                     f"{conv['converged_lines']} of {conv['n_lines']} "
                     f"({_fmt(conv['median_iterations'])})"))
    if ident.get("message") and ident.get("run", True):
        rows.append(("how the identification ended",
                     ("" if ident.get("converged", True) else "NOT converged: ")
                     + ident["message"]))
    for note in ident.get("notes") or []:
        rows.append(("note", note))
    return table(("quantity", "value"), rows, left_columns=2)


def _pct100(v):
    return None if v is None else 100.0 * v


def _msd_section(msd: dict, images: dict) -> str:
    rows = [("probe model", f"{msd.get('probe_used')}: {msd.get('probe_reason')}"),
            ("identified from", msd.get("identified_from") or "n/a"),
            ("elements", f"{_fmt(None if msd.get('element_m') is None else msd['element_m'] * 1e3)}"
                         f" mm (node stride {msd.get('node_stride')}), mass model "
                         f"{msd.get('mass_model')}"),
            ("lines that did not converge",
             ", ".join(map(str, msd.get("lines_not_converged") or [])) or "none")]
    parts = [table(("quantity", "value"), rows, left_columns=2)]
    cols = [("stiffness_median", "stiffness k/k_ref"), ("stiffness_rse_median", "its RSE"),
            ("damping_median", "damping b/k_ref (s)"), ("damping_rse_median", "its RSE"),
            ("mass_median", "mass m/k_ref (s^2)"), ("mass_rse_median", "its RSE")]
    depth = msd.get("element_depth_m") or []
    body = []
    for e, d in enumerate(depth):
        row = [f"{d * 1e3:.1f}"]
        for key, _ in cols:
            v = (msd.get(key) or [None] * len(depth))[e]
            row.append(_fmt(v, ".2%" if key.endswith("rse_median") else ".3g"))
        body.append(tuple(row))
    parts.append(table(("element depth (mm)",) + tuple(name for _, name in cols), body,
                       left_columns=1))
    parts.append('<p class="def">Medians over lines. Mass column e is node e, the upper '
                 "node of element e. RSE: relative standard error from the fit's residual "
                 "(least-squares form, the effective number of independent samples taken "
                 "as twice the band-pass's bandwidth times the record length); a lower "
                 "bound that does not see errors common to the nodes.</p>")
    figs = [figure(images[n], CAPTIONS[n]) for n in ("damping.png", "mass.png") if n in images]
    if figs:
        parts.append('<div class="figs">' + "".join(figs) + "</div>")
    return "\n".join(parts)


def _truth_section(truth: dict) -> str:
    rows = []
    for r in truth["regions"]:
        lo, hi = r["depth_range_m"]
        role = ("background" if r["region"] == truth.get("background_region") else
                "target" if r["region"] == truth.get("target_region") else "")
        rows.append((r["region"], role, f"{lo * 1e3:.1f}-{hi * 1e3:.1f}",
                     _fmt(r["true_relative_modulus"]), _fmt(r["estimated"]),
                     _fmt(r["relative_error"], "+.1%") if r["relative_error"] is not None
                     else "n/a", r["n_pixels"]))
    parts = [table(("region", "role", "depth (mm)", "true relative modulus",
                    "estimated (scaled)", "error", "elements"), rows, left_columns=2),
             f'<p class="def">{esc(DEFINITIONS["error"])}</p>',
             f"<p>CNR = {_fmt(truth.get('cnr'))}</p>",
             f'<p class="def">{esc(DEFINITIONS["cnr"])}</p>',
             f"<p>SNRe = {_fmt(truth.get('snr_e'))}</p>",
             f'<p class="def">{esc(DEFINITIONS["snr_e"])}</p>']
    return "\n".join(parts)


def write_scan_report(path, *, summary: dict, images: dict, lines, config, input_path,
                      provenance: dict) -> Path:
    """One self-contained HTML page for a scan (images embedded)."""
    fig = summary["figures"]
    sections = [(None, f"<p>Input: <code>{esc(input_path)}</code><br>Written by "
                       f"{esc(provenance.get('created_by', ''))} "
                       f"({esc(provenance.get('code_version', ''))}) at "
                       f"{esc(provenance.get('created_utc', ''))} UTC</p>"),
                ("Key figures", _key_figures(fig)
                 + f'<p class="def">{esc(DEFINITIONS["lost"])}</p>')]
    main = [n for n in ("elastogram.png", "viscosity.png", "uncertainty.png", "bmode.png",
                        "displacement.png", "strain.png", "coherence.png") if n in images]
    captions = {**CAPTIONS, **motion_captions(fig)}
    sections.append(("Images", '<div class="figs">' + "".join(
        figure(images[n], captions[n]) for n in main) + "</div>"))
    if "transfer_functions.png" in images:
        sections.append((f"Transfer functions and coherence (lines {', '.join(map(str, lines))})",
                         figure(images["transfer_functions.png"],
                                CAPTIONS["transfer_functions.png"])))
    sections.append(("Probe motion", figure(images["probe_motion.png"],
                                            CAPTIONS["probe_motion.png"])))
    if fig.get("msd"):
        sections.append(("Mass-spring-damper parameters", _msd_section(fig["msd"], images)))
    if fig.get("truth"):
        sections.append(("Against the ground truth", _truth_section(fig["truth"])))
    if config is not None:
        from vibroelasto.pipeline.config import STAGE_SECTIONS
        from vibroelasto.pipeline.toml_out import dump_toml

        sections.append(("Configuration", "<pre>" + esc(dump_toml(
            config, comments=False, sections=STAGE_SECTIONS)) + "</pre>"))
    prov_rows = [(k, provenance[k]) for k in ("input_sha256", "config_sha256", "code_version",
                                              "versions_json") if k in provenance]
    sections.append(("Provenance", table(("item", "value"), prov_rows, left_columns=2)))
    return write_page(path, f"vibroelasto report: {Path(str(input_path)).name}", sections,
                      head_extra=html_meta(provenance))


def write_batch_index(path, entries) -> Path:
    """The batch index: one row per scan with its status, thumbnail and report link.

    ``entries``: dicts with ``scan``, ``input``, ``status`` (``ok``, ``failed``, ``pending``),
    ``error``, ``folder`` (the scan folder), ``figures``.
    """
    folder = Path(path).parent
    rows = []
    n_ok = sum(e["status"] == "ok" for e in entries)
    n_failed = sum(e["status"] == "failed" for e in entries)
    for e in entries:
        rel = Path(os.path.relpath(e["folder"], folder)).as_posix() if e.get("folder") else ""
        figs = e.get("figures") or {}
        shown = ("strain" if (figs.get("identification") or {}).get("run") is False
                 else "elastogram")
        thumb = (f'<a href="{esc(rel)}/report.html"><img src="{esc(rel)}/{shown}.png" '
                 f'width="200" alt="{shown} of {esc(e["scan"])}"></a>'
                 if e["status"] == "ok" else "")
        rs = (figs.get("relative_stiffness") or {}).get("median")
        lost = (figs.get("tracking") or {}).get("lost_window_fraction")
        lost = f"lost windows {_fmt(lost, '.2%') if lost is not None else 'n/a'}"
        ident = figs.get("identification") or {}
        if e["status"] != "ok":
            detail = esc(e.get("error") or "")
        elif ident.get("run") is False:
            detail = f"{lost}; {esc(ident.get('message', ''))}"
        else:
            detail = f"median relative stiffness {_fmt(rs)}, {lost}"
        link = (f'<a href="{esc(rel)}/report.html">{esc(e["scan"])}</a>'
                if e["status"] == "ok" else esc(e["scan"]))
        rows.append(f'<tr><td class="l">{link}<br><small>{esc(e["input"])}</small></td>'
                    f'<td class="l {esc(e["status"])}">{esc(e["status"])}</td>'
                    f"<td>{thumb}</td><td class=\"l\">{detail}</td></tr>")
    body = (f"<p>{len(entries)} scans: {n_ok} ok, {n_failed} failed, "
            f"{len(entries) - n_ok - n_failed} not run. The manifest is "
            "<code>manifest.jsonl</code>.</p><table><tr><th class=\"l\">scan</th>"
            "<th class=\"l\">status</th><th>elastogram (strain where not identified)</th>"
            "<th class=\"l\">figures or error"
            "</th></tr>" + "".join(rows) + "</table>")
    return write_page(path, "vibroelasto batch", [(None, body)])
