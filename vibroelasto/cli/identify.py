"""``vibroelasto identify``: displacement.h5 -> results.h5 (the pipeline's identify stage),
and ``vibroelasto compensate``: displacement.h5 -> compensated.h5 (its compensate stage)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from vibroelasto.cli._common import (SettingFlag, add_setting_flags, check_out_file,
                                     config_arguments, load_config_from_args, print_json,
                                     setting_overrides)
from vibroelasto.identification.api import (MASS_MODELS, METHODS, PROBES, REFERENCES,
                                           IdentificationParams)
from vibroelasto.identification.derivatives import ESTIMATORS

#: Shorthands for [identify] settings; the defaults shown are the schema's.
FLAGS = (
    SettingFlag("--node-stride", "node_stride", "every N-th tracking window is a chain node "
                "(default: 4 for tf; for msd the elements of at least --msd-element)",
                type=int, metavar="N"),
    SettingFlag("--msd-element", "msd_element_m", "msd: shortest element when --node-stride "
                "is not given, metres", metavar="M"),
    SettingFlag("--band", "band_hz", "tf: low band for stiffness (default: coherent bins up "
                "to --max-band)", nargs=2, metavar=("LO_HZ", "HI_HZ")),
    SettingFlag("--max-band", "max_band_hz", "tf: highest frequency of the band rule",
                metavar="HZ"),
    SettingFlag("--min-coherence", "min_coherence", "tf: least median coherence of a band "
                "bin", metavar="C"),
    SettingFlag("--n-reference", "n_reference", "tf, --reference region: elements in the "
                "reference region", type=int, metavar="N"),
    SettingFlag("--max-reference-outlier", "max_reference_outlier", "tf, --reference region: "
                "largest fraction of frames flagged by the tracker at a node of a reference "
                "element", metavar="FRACTION"),
    SettingFlag("--cutoff", "cutoff_hz", "msd: derivative estimator bandwidth (default: "
                "bandpass from the tissue's band, see docs/identification.md)", metavar="HZ"),
    SettingFlag("--highpass", "highpass_hz", "msd, --derivative bandpass: high-pass corner",
                metavar="HZ"),
    SettingFlag("--probe-band", "probe_band_hz", "msd: band the unknown probe motion lies in "
                "(default with --probe auto: detected from the data, else free per frame)",
                nargs=2, metavar=("LO_HZ", "HI_HZ")),
    SettingFlag("--tol", "tol", "msd: stopping tolerance on the relative changes",
                metavar="TOL"),
    SettingFlag("--max-iter", "max_iter", "msd: most iterations per line", type=int,
                metavar="N"),
)


def register(sub) -> None:
    d = IdentificationParams()
    p = sub.add_parser(
        "identify", help="relative stiffness (and MSD parameters) from displacement.h5",
        description="Identify the tissue chain of every line from a displacement product: "
                    "transfer-function elasticity (tf) or mass-spring-damper identification "
                    "from a moving reference (msd-ls, msd-iv: the thesis iteration; msd-vp: "
                    "ratio-form Levenberg-Marquardt). Writes results.h5 atomically. The same "
                    "stage as in `vibroelasto run` (which gives it compensated.h5), with the "
                    "same [identify] settings (`vibroelasto config --dump-defaults`); a flag "
                    "is the --set of its key.")
    p.add_argument("displacement", type=Path, help="displacement.h5 from `vibroelasto track` "
                                                   "(or compensated.h5)")
    p.add_argument("--out", type=Path, required=True, help="results.h5 to write")
    p.add_argument("--method", choices=METHODS,
                   help=f"identification method (default {d.method}; identify.method)")
    add_setting_flags(p, "identify", FLAGS, d)
    p.add_argument("--reference", choices=REFERENCES,
                   help="tf: unit of relative stiffness per line: region = median "
                        "compliance of the shallowest N well-tracked elements; element = "
                        "element 0 alone (the thesis's k_1 = 1) "
                        f"(default {d.reference}; identify.reference)")
    p.add_argument("--viscosity", action="store_true", default=None,
                   help="tf: also fit damping and mass to the transfer functions "
                        "(identify.fit_viscosity)")
    p.add_argument("--derivative", choices=tuple(ESTIMATORS),
                   help=f"msd: derivative estimator (default {d.derivative}; "
                        "identify.derivative)")
    p.add_argument("--mass-model", choices=MASS_MODELS,
                   help="msd: each node's inertia spread over its elements by the mean of "
                        "the consistent and lumped mass matrices (averaged), the consistent "
                        "one, or lumped at the node (the thesis) "
                        f"(default {d.mass_model}; identify.mass_model)")
    p.add_argument("--probe", choices=PROBES,
                   help="msd: probe acceleration unknown, from the file's record, from the "
                        "deepest node taken as fixed, or zero (stationary); auto: "
                        "the record if the file has one, else unknown restricted to the "
                        "probe's band(s) when they are found in the data (common-mode "
                        "spectrum), stationary when no probe motion is seen there, else free "
                        f"(default {d.probe}; identify.probe)")
    config_arguments(p)
    p.set_defaults(handler=_identify)

    p = sub.add_parser(
        "compensate", help="motion relative to a chosen reference (compensated.h5)",
        description="Write the motion of a displacement product relative to the reference "
                    "the [compensate] settings choose: the node nearest the probe "
                    "(reference-node, the default), a node fixed in space (rigid-boundary) "
                    "or the file's probe record (external). The same stage as in "
                    "`vibroelasto run`; streamed block by block of frames.")
    p.add_argument("displacement", type=Path, help="displacement.h5 from `vibroelasto track`")
    p.add_argument("--out", type=Path, required=True, help="compensated.h5 to write")
    config_arguments(p)
    p.set_defaults(handler=_compensate)


def identify_overrides(args) -> dict:
    """The ``identify.KEY`` settings the flags give."""
    extra = setting_overrides(args, "identify", FLAGS)
    for name, key in (("method", "method"), ("reference", "reference"),
                      ("viscosity", "fit_viscosity"), ("derivative", "derivative"),
                      ("mass_model", "mass_model"), ("probe", "probe")):
        if getattr(args, name) is not None:
            extra[f"identify.{key}"] = getattr(args, name)
    return extra


def _compensate(args) -> int:
    from vibroelasto._util.outputs import printable
    from vibroelasto.io.hdf5 import provenance_attrs
    from vibroelasto.pipeline import stages

    check_out_file(args, args.displacement, example="compensated.h5")
    config = load_config_from_args(args)
    stages.compensate(args.displacement, args.out, config.compensate,
                      provenance=provenance_attrs(printable(args.displacement),
                                                  pipeline_stage="compensate"))
    summary = {"input": str(args.displacement), "output": str(args.out),
               "mode": config.compensate.mode}
    if args.json:
        print_json(summary)
    else:
        print(f"{args.out}: motion of {args.displacement} relative to the "
              f"{config.compensate.mode} reference")
    return 0


def _identify(args) -> int:
    from vibroelasto._util.outputs import printable
    from vibroelasto.io.hdf5 import provenance_attrs
    from vibroelasto.pipeline import stages

    check_out_file(args, args.displacement, example="results.h5")
    config = load_config_from_args(args, identify_overrides(args))
    params = config.identify
    res = stages.identify(args.displacement, args.out, params,
                          provenance=provenance_attrs(printable(args.displacement)))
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
        summary["probe_reason"] = res.parameters.get("probe_reason")
        summary["element_m"] = res.parameters.get("element_m")
        summary["lines_not_converged"] = [int(i) for i in np.nonzero(~res.converged)[0]]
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
        if res.converged is not None:
            el = summary.get("element_m")
            print(f"  probe model: {summary['probe_used']} ({summary['probe_reason']}); "
                  f"elements {float(el) * 1e3:.3g} mm")
            if not res.converged.all():
                bad = summary["lines_not_converged"]
                print(f"  {len(bad)} of {res.n_lines} lines did not converge within "
                      f"{params.max_iter} iterations (history in /history): lines "
                      f"{', '.join(map(str, bad[:20]))}{' ...' if len(bad) > 20 else ''}")
        for note in notes:
            print(f"  note: {note}")
    return 0


def _nanmed(a):
    a = np.asarray(a, float)
    return float(np.nanmedian(a)) if np.isfinite(a).any() else float("nan")


def _nanq(a, q):
    a = np.asarray(a, float)
    return float(np.nanpercentile(a, q)) if np.isfinite(a).any() else float("nan")
