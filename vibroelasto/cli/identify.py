"""``vibroelasto identify``: displacement.h5 -> results.h5."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from vibroelasto.cli._common import print_json
from vibroelasto.identification.api import METHODS, PROBES, IdentificationParams, identify


def register(sub) -> None:
    p = sub.add_parser(
        "identify", help="relative stiffness (and MSD parameters) from displacement.h5",
        description="Identify the tissue chain of every line from a displacement product: "
                    "transfer-function elasticity (tf) or mass-spring-damper identification "
                    "from a moving reference (msd-ls, msd-iv: the thesis iteration; msd-vp: "
                    "ratio-form Levenberg-Marquardt). Writes results.h5 atomically.")
    p.add_argument("displacement", type=Path, help="displacement.h5 from `vibroelasto track`")
    p.add_argument("--method", choices=METHODS, default="tf")
    p.add_argument("--out", type=Path, required=True, help="results.h5 to write")
    p.add_argument("--node-stride", type=int, default=1,
                   help="every N-th tracking window is a chain node (default 1)")
    p.add_argument("--band", type=float, nargs=2, metavar=("LO_HZ", "HI_HZ"),
                   help="tf: low band for stiffness (default: coherent bins up to 5 Hz)")
    p.add_argument("--max-band", type=float, default=5.0, metavar="HZ")
    p.add_argument("--min-coherence", type=float, default=0.9)
    p.add_argument("--reference", choices=("region", "element"), default="region",
                   help="tf: unit of relative stiffness per line: region (default) = median "
                        "compliance of the shallowest N well-tracked elements; element = "
                        "element 0 alone (the thesis's k_1 = 1)")
    p.add_argument("--n-reference", type=int, default=3, metavar="N",
                   help="tf, --reference region: elements in the reference region (default 3)")
    p.add_argument("--max-reference-outlier", type=float, default=0.05, metavar="FRACTION",
                   help="tf, --reference region: largest fraction of frames flagged by the "
                        "tracker at a node of a reference element (default 0.05)")
    p.add_argument("--viscosity", action="store_true",
                   help="tf: also fit damping and mass to the transfer functions")
    p.add_argument("--derivative", choices=("kalman", "consistent", "thesis"), default="kalman")
    p.add_argument("--cutoff", type=float, default=20.0, metavar="HZ",
                   help="msd: derivative estimator bandwidth (default 20 Hz)")
    p.add_argument("--probe", choices=PROBES, default="auto",
                   help="msd: probe acceleration unknown, from the file's record, from the "
                        "deepest node taken as fixed, or zero (stationary); auto (default): "
                        "the record if the file has one, else unknown restricted to the "
                        "probe's band(s) when they are found in the data (common-mode "
                        "spectrum), stationary when no probe motion is seen there, else free")
    p.add_argument("--probe-band", type=float, nargs=2, metavar=("LO_HZ", "HI_HZ"),
                   help="msd: band the unknown probe motion lies in (default with --probe auto: "
                        "detected from the data, else free per frame)")
    p.add_argument("--tol", type=float, default=None)
    p.add_argument("--max-iter", type=int, default=50)
    p.add_argument("--json", action="store_true", help="machine-readable summary on stdout")
    p.set_defaults(handler=_identify)


def _identify(args) -> int:
    from vibroelasto.tracking.product import read_displacement
    from vibroelasto.io.hdf5 import provenance_attrs
    from vibroelasto.identification.product import write_results

    params = IdentificationParams(
        method=args.method, node_stride=args.node_stride,
        band_hz=tuple(args.band) if args.band else None, max_band_hz=args.max_band,
        min_coherence=args.min_coherence, fit_viscosity=args.viscosity,
        reference=args.reference, n_reference=args.n_reference,
        max_reference_outlier=args.max_reference_outlier,
        derivative=args.derivative, cutoff_hz=args.cutoff, probe=args.probe,
        probe_band_hz=tuple(args.probe_band) if args.probe_band else None, tol=args.tol,
        max_iter=args.max_iter)
    disp = read_displacement(args.displacement)
    res = identify(disp, params)
    write_results(args.out, res, provenance=provenance_attrs(args.displacement))
    k = res.relative_stiffness
    summary = {"input": str(args.displacement), "output": str(args.out), "method": res.method,
               "n_elements": res.n_elements, "n_lines": res.n_lines,
               "relative_stiffness_median": _nanmed(k),
               "relative_stiffness_range": [_nanq(k, 5), _nanq(k, 95)],
               "coherence_median": _nanmed(res.coherence)}
    notes = []
    if res.converged is not None:
        summary["lines_converged"] = int(res.converged.sum())
        summary["iterations_median"] = float(np.median(res.n_iterations))
        summary["probe_used"] = res.parameters.get("probe_used")
        src = res.parameters.get("probe_band_source")
        summary["probe_band_source"] = src
        if src == "detected":
            summary["probe_band_hz"] = res.parameters.get("probe_band_detected_hz")
            notes.append(f"probe acceleration restricted to the band(s) found in the data: "
                         f"{res.parameters.get('probe_band_reason')} (evidence in results.h5 "
                         "attribute param_probe_band_evidence)")
        elif res.parameters.get("probe_band_reason"):
            notes.append(f"no probe band claimed: {res.parameters['probe_band_reason']}")
        if summary["probe_used"] == "stationary" and params.probe == "auto":
            notes.append("no probe motion above the noise in the common-mode spectrum: the "
                         "probe was taken as stationary (probe motion coherent with the force "
                         "cannot be seen there and would bias damping and mass; give a probe "
                         "record or --probe-band if the probe is known to move)")
        if summary["probe_used"] == "unknown" and src == "none":
            notes.append("the probe acceleration was left free at every frame, which is "
                         "nearly degenerate with the force (docs/identification.md): damping "
                         "and mass (and often stiffness) are unreliable at tracker noise, as "
                         "with a stationary probe or one moving only with the force; give "
                         "--probe-band, a probe record, or use --method tf for stiffness")
        rse = res.relative_se or {}
        worst = [np.nanmax(np.where(np.isfinite(rse[key]), rse[key], -np.inf), axis=1)
                 for key in ("damping", "mass") if key in rse]
        if worst and np.isfinite(np.max(worst)):
            bad = np.max(worst, axis=0) > 0.1
            summary["lines_mass_damping_unsupported"] = int(bad.sum())
            if bad.any():
                notes.append(f"on {int(bad.sum())} of {res.n_lines} lines the fit's relative "
                             "standard error of damping or mass exceeds 0.1 "
                             "(/relative_se): the data cannot support them there")
    summary["notes"] = notes
    if args.json:
        print_json(summary)
    else:
        print(f"{args.out}: {res.method}, {res.n_elements} elements x {res.n_lines} lines; "
              f"relative stiffness median {summary['relative_stiffness_median']:.3g}, "
              f"coherence median {summary['coherence_median']:.3g}")
        if res.converged is not None and not res.converged.all():
            print(f"  {int((~res.converged).sum())} of {res.n_lines} lines did not converge "
                  f"within {args.max_iter} iterations (history in /history)")
        for note in notes:
            print(f"  note: {note}")
    return 0


def _nanmed(a):
    a = np.asarray(a, float)
    return float(np.nanmedian(a)) if np.isfinite(a).any() else float("nan")


def _nanq(a, q):
    a = np.asarray(a, float)
    return float(np.nanpercentile(a, q)) if np.isfinite(a).any() else float("nan")
