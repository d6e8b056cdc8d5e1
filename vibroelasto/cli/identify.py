"""``vibroelasto identify``: displacement.h5 -> results.h5 (the pipeline's identify stage),
and ``vibroelasto compensate``: displacement.h5 -> compensated.h5 (its compensate stage)."""
from __future__ import annotations

from pathlib import Path

from vibroelasto.cli._common import (SettingFlag, add_setting_flags, check_out_file,
                                     config_arguments, load_config_from_args, print_json)
from vibroelasto.errors import ConfigError

# The identification package (SciPy) and NumPy are imported where a command uses them, so
# that the top-level --help, which reads HELP alone, stays light.

#: Each command's line in the top-level --help.
HELP = {"identify": "relative stiffness (and MSD parameters) from displacement.h5",
        "compensate": "motion relative to a chosen reference (compensated.h5)"}

#: Shorthands for [identify.*] options, each put into the section of the method in effect
#: (a flag of another method is refused, naming it); the defaults shown are the schema's.
FLAGS = (
    SettingFlag("--node-stride", "tf.node_stride", "tf, msd: every N-th tracking window "
                "is a chain node (tf default 4; msd default: the elements of at least "
                "--msd-element-mm)", type=int, metavar="N"),
    SettingFlag("--msd-element-mm", "msd.element_m", "msd: shortest element when "
                "--node-stride is not given, mm", scale=1e-3, metavar="MM"),
    SettingFlag("--msd-element", "msd.element_m", "msd: shortest element, metres",
                metavar="M", deprecated="--msd-element-mm"),
    SettingFlag("--band", "tf.band_hz", "tf, fem: low band for stiffness (default: "
                "coherent bins up to --max-band)", nargs=2, metavar=("LO_HZ", "HI_HZ")),
    SettingFlag("--max-band", "tf.max_band_hz", "tf, fem: highest frequency of the band "
                "rule", metavar="HZ"),
    SettingFlag("--min-coherence", "tf.min_coherence", "tf, fem: least median coherence "
                "of a band bin", metavar="C"),
    SettingFlag("--n-reference", "tf.n_reference", "tf (--reference region), fem: "
                "elements in the reference region", type=int, metavar="N"),
    SettingFlag("--max-reference-outlier", "tf.max_reference_outlier", "tf (--reference "
                "region), fem: largest fraction of frames flagged by the tracker at a node "
                "of a reference element", metavar="FRACTION"),
    SettingFlag("--cutoff", "msd.cutoff_hz", "msd: derivative estimator bandwidth "
                "(default: bandpass from the tissue's band, see docs/identification.md)",
                metavar="HZ"),
    SettingFlag("--highpass", "msd.highpass_hz", "msd, --derivative bandpass: high-pass "
                "corner", metavar="HZ"),
    SettingFlag("--probe-band", "msd.probe_band_hz", "msd: band the unknown probe motion "
                "lies in (default with --probe auto: detected from the data, else free per "
                "frame)", nargs=2, metavar=("LO_HZ", "HI_HZ")),
    SettingFlag("--tol", "msd.tol", "msd: stopping tolerance on the relative changes",
                metavar="TOL"),
    SettingFlag("--max-iter", "msd.max_iter", "msd, fem: most iterations (msd: per line)",
                type=int, metavar="N"),
)
#: The choice flags: (attribute, option).
CHOICES = (("reference", "reference"), ("viscosity", "fit_viscosity"),
           ("derivative", "derivative"), ("mass_model", "mass_model"), ("probe", "probe"))


def register(sub) -> None:
    from vibroelasto.identification._msd import MASS_MODELS, PROBES
    from vibroelasto.identification._tf import REFERENCES
    from vibroelasto.identification.derivatives import ESTIMATORS
    from vibroelasto.identification.params import METHODS, IdentificationParams

    d = IdentificationParams()
    p = sub.add_parser(
        "identify", help=HELP["identify"],
        description="Identify the tissue chain of every line from a displacement product: "
                    "transfer-function elasticity (tf), mass-spring-damper identification "
                    "from a moving reference (msd-ls, msd-iv: the thesis iteration by least "
                    "squares or instrumental variables; msd-vp: variable projection on the "
                    "ratio form), or the 2-D inversion (fem). Writes results.h5 atomically. "
                    "The same stage as in `vibroelasto run`, with the same [identify] "
                    "settings (`vibroelasto config --dump-defaults`); a flag is the --set of "
                    "its key in the section of the method in effect ([identify.tf], "
                    "[identify.msd] or [identify.fem]). The MSD methods and fem read the "
                    "tracked motion (displacement.h5), not motion compensated to a node.")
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
                        f"(default {d.tf.reference}; identify.tf.reference)")
    p.add_argument("--viscosity", action="store_true", default=None,
                   help="tf: also fit damping and mass to the transfer functions "
                        "(identify.tf.fit_viscosity)")
    p.add_argument("--derivative", choices=tuple(ESTIMATORS),
                   help=f"msd: derivative estimator (default {d.msd.derivative}; "
                        "identify.msd.derivative)")
    p.add_argument("--mass-model", choices=MASS_MODELS,
                   help="msd: each node's inertia spread over its elements by the mean of "
                        "the consistent and lumped mass matrices (averaged), the consistent "
                        "one, or lumped at the node (the thesis) "
                        f"(default {d.msd.mass_model}; identify.msd.mass_model)")
    p.add_argument("--probe", choices=PROBES,
                   help="msd: probe acceleration unknown, from the file's record, from the "
                        "deepest node taken as fixed, or zero (stationary); auto: "
                        "the record if the file has one, else unknown restricted to the "
                        "probe's band(s) when they are found in the data (common-mode "
                        "spectrum), stationary when no probe motion is seen there, else free "
                        f"(default {d.msd.probe}; identify.msd.probe)")
    config_arguments(p)
    p.set_defaults(handler=_identify)

    p = sub.add_parser(
        "compensate", help=HELP["compensate"],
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
    """The ``identify.SECTION.KEY`` settings the flags give, each in the section of the
    method in effect (``--method``, else the configuration's): a flag of another method is
    a configuration error naming the flag."""
    given = {}
    for f in FLAGS:
        value = getattr(args, f.dest)
        if value is not None:
            given[f.flag] = (f.key.split(".")[-1], list(value) if f.nargs else value)
    for name, option in CHOICES:
        if getattr(args, name) is not None:
            given["--" + name.replace("_", "-")] = (option, getattr(args, name))
    extra = {} if args.method is None else {"identify.method": args.method}
    if not given:
        return extra
    from vibroelasto.identification.params import route

    method = args.method or load_config_from_args(args).identify.method
    for flag, (option, value) in given.items():
        try:
            sec, opt = route(method, option)
        except ConfigError as exc:
            raise ConfigError(f"{flag}: {exc}") from None
        extra[f"identify.{sec}.{opt}"] = value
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
    import numpy as np

    from vibroelasto._util.outputs import printable
    from vibroelasto.io.hdf5 import provenance_attrs
    from vibroelasto.pipeline import stages

    check_out_file(args, args.displacement, example="results.h5")
    config = load_config_from_args(args, identify_overrides(args))
    res = stages.identify(args.displacement, args.out, config.identify,
                          provenance=provenance_attrs(printable(args.displacement)))
    k = res.relative_stiffness
    summary = {"input": str(args.displacement), "output": str(args.out), "method": res.method,
               "n_elements": res.n_elements, "n_lines": res.n_lines,
               "relative_stiffness_median": _nanmed(k),
               "relative_stiffness_range": [_nanq(k, 5), _nanq(k, 95)],
               "coherence_median": _nanmed(res.coherence)}
    notes = list(res.notes)
    if res.probe is not None:
        summary["lines_converged"] = int(res.line_converged.sum())
        summary["iterations_median"] = float(np.median(res.line_iterations))
        summary["probe_used"] = res.probe.model
        summary["probe_reason"] = res.probe.reason
        summary["element_m"] = res.element_m
        summary["lines_not_converged"] = [int(i) for i in np.nonzero(~res.line_converged)[0]]
        summary["probe_band_source"] = res.probe.band_source
        if res.probe.band_source == "detected":
            summary["probe_band_hz"] = [list(b) for b in res.probe.bands_hz]
    summary["converged"] = res.converged
    summary["message"] = res.message
    summary["notes"] = notes
    if args.json:
        print_json(summary)
    else:
        print(f"{args.out}: {res.method}, {res.n_elements} elements x {res.n_lines} lines; "
              f"relative stiffness median {summary['relative_stiffness_median']:.3g}, "
              f"coherence median {summary['coherence_median']:.3g}")
        if res.probe is not None:
            print(f"  probe model: {res.probe.model} ({res.probe.reason}); elements "
                  f"{res.element_m * 1e3:.3g} mm")
        if not res.converged:
            print(f"  {res.message}")
        for note in notes:
            print(f"  note: {note}")
    return 0


def _nanmed(a):
    import numpy as np

    a = np.asarray(a, float)
    return float(np.nanmedian(a)) if np.isfinite(a).any() else float("nan")


def _nanq(a, q):
    import numpy as np

    a = np.asarray(a, float)
    return float(np.nanpercentile(a, q)) if np.isfinite(a).any() else float("nan")
