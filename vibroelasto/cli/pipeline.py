"""``vibroelasto run``, ``batch``, ``demo``, ``image`` and ``config``."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from vibroelasto._util.outputs import escape_controls
from vibroelasto.cli._common import (add_crop_arguments, add_reader_arguments,
                                     config_arguments, crop_overrides, load_config_from_args,
                                     print_json, reader_overrides, seed_int)
from vibroelasto.errors import ConfigError, InputError


#: Each command's line in the top-level --help.
HELP = {"run": "the whole pipeline on one scan",
        "batch": "the pipeline over many scans (resumable)",
        "demo": "simulate the three-layer phantom and run the pipeline",
        "image": "images and report from results.h5 or displacement.h5",
        "config": "print the default or the effective configuration"}


def register(sub) -> None:
    p = sub.add_parser("run", help=HELP["run"],
                       description="Ingest, track, compensate, identify and image one RF file "
                                   "(any supported format). Writes DIR/rf.h5 (not for a "
                                   "native input, which is read in place), "
                                   "displacement.h5, compensated.h5, results.h5, "
                                   "elastogram.png (and the other images), report.html and "
                                   "summary.json. A stage whose products are current (same "
                                   "input, configuration and code) is skipped. A scan too "
                                   "short to identify (a pair, a few frames) gets the "
                                   "B-mode, displacement and strain images and the report, "
                                   "and one line saying why identification was not run.")
    p.add_argument("input", type=Path, help="RF file: .h5 (native or UFF), .uff, .rf, .mat, "
                                            ".npz, .mhd/.mha; or a frame sequence, a folder "
                                            "or a quoted glob of frame files read as one "
                                            "scan in natural order")
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument("--force", action="store_true", help="rerun every stage")
    _image_arguments(p)
    config_arguments(p)
    add_reader_arguments(p)
    add_crop_arguments(p)
    p.set_defaults(handler=_run)

    p = sub.add_parser("batch", help=HELP["batch"],
                       description="Run the pipeline over files, folders and glob patterns, "
                                   "one task per scan, each into DIR/<scan>/. "
                                   "DIR/manifest.jsonl records every attempt; a rerun skips "
                                   "finished scans; a failed scan is recorded with its error "
                                   "and the rest go on (exit 1 if any failed). "
                                   "DIR/index.html links every report.")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="files, folders or globs "
                                                                "(quote globs: 'data/*.h5')")
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument("--executor", choices=("serial", "processes", "dask"),
                   help="where scans run (default processes, or [batch].executor)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="worker processes (default: one per CPU core)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (implies "
                        "--executor dask); without it dask starts a local cluster")
    p.add_argument("--force", action="store_true",
                   help="rerun every scan and stage, even those already done")
    p.add_argument("--sequences", action="store_true",
                   help="each folder given or matched by a glob is one scan: its files are "
                        "the frames of a frame sequence (natural order), e.g. 'scans/*/'")
    _image_arguments(p)
    config_arguments(p)
    add_reader_arguments(p)
    add_crop_arguments(p)
    p.set_defaults(handler=_batch)

    p = sub.add_parser("demo", help=HELP["demo"],
                       description="Simulate the default three-layer phantom (a stiff layer "
                                   "between two soft ones) scanned with the hand-held probe "
                                   "and the PI vibration absorber, then run the whole "
                                   "pipeline on it. Run again with the same settings, it "
                                   "reuses the simulated scan and every current product, "
                                   "and says which stages it skipped.")
    p.add_argument("--out", type=Path, default=Path("demo_output"), metavar="DIR")
    p.add_argument("--absorber", choices=("none", "passive", "dr", "pi"), default="pi")
    p.add_argument("--seed", type=seed_int, default=1)
    p.add_argument("--lines", type=int, default=None, metavar="N",
                   help="A-lines of the simulated scan (default 64)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="length of the simulated scan in seconds (default 3; the 5-25 Hz "
                        "sweep spans it)")
    config_arguments(p)
    p.set_defaults(handler=_demo)

    p = sub.add_parser("image", help=HELP["image"],
                       description="Draw the images and the report from a scan folder's "
                                   "products: given results.h5 (with rf.h5, or the native "
                                   "input the run read in place, and displacement.h5 "
                                   "beside it), the elastogram, coherence, "
                                   "B-mode, displacement and strain images; given a "
                                   "displacement product (displacement.h5 or compensated.h5, "
                                   "with rf.h5 beside it), the B-mode, displacement and "
                                   "strain images.")
    p.add_argument("results", type=Path, help="results.h5 (its folder must hold rf.h5 and "
                                              "displacement.h5), or displacement.h5 (its "
                                              "folder must hold rf.h5)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="where the images go (default: the folder of the product given)")
    _image_arguments(p)
    config_arguments(p)
    p.set_defaults(handler=_image)

    p = sub.add_parser("config", help=HELP["config"],
                       description="Print the pipeline configuration as TOML: the defaults "
                                   "(--dump-defaults), or those of --config FILE with --set "
                                   "overrides applied, validated.")
    p.add_argument("--dump-defaults", action="store_true",
                   help="print every setting at its default, with its meaning")
    p.add_argument("--config", type=Path, metavar="FILE.toml")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="SECTION.KEY=VALUE")
    p.add_argument("--json", action="store_true", help="as JSON instead of TOML")
    p.set_defaults(handler=_config)


def _image_arguments(p) -> None:
    """The strain image's flags (each the [image] key it sets, which they override)."""
    p.add_argument("--strain-frames", type=int, nargs=2, metavar=("I", "J"),
                   help="strain and displacement from frame I to frame J (default: from "
                        "frame 0 to the frame of largest overall deformation; "
                        "image.strain_from_frame, image.strain_frame)")
    p.add_argument("--strain-windows", type=int, metavar="K",
                   help="tracking windows in each least-squares strain slope, the kernel "
                        "(default 5; image.strain_windows); the report states it in mm")
    p.add_argument("--strain-range", type=float, metavar="PCT",
                   help="strain colour range +-PCT %% (default: symmetric at the 98th "
                        "percentile of |strain|; image.strain_limit_percent)")


def _image_overrides(args) -> dict:
    extra = {}
    if args.strain_frames is not None:
        extra["image.strain_from_frame"], extra["image.strain_frame"] = args.strain_frames
        if min(args.strain_frames) < 0:
            raise ConfigError(f"--strain-frames {args.strain_frames[0]} "
                              f"{args.strain_frames[1]}: frames count from 0; give two "
                              "frame indices")
    if args.strain_windows is not None:
        extra["image.strain_windows"] = args.strain_windows
    if args.strain_range is not None:
        extra["image.strain_limit_percent"] = args.strain_range
    return extra


def _figures_lines(fig: dict) -> list[str]:
    s, rs = fig.get("scan", {}), fig.get("relative_stiffness", {})
    tr, coh = fig.get("tracking", {}), fig.get("coherence", {})
    ident = fig.get("identification") or {}
    st = fig.get("strain") or {}
    out = [f"  scan: {s.get('n_frames')} frames x {s.get('n_lines')} lines x "
           f"{s.get('n_samples')} samples, {s.get('duration_s', 0):.3g} s"]
    if ident.get("run", True):
        out.append(f"  relative stiffness ({fig.get('method')}): median {_g(rs.get('median'))} "
                   f"(5th to 95th percentile: {_g(rs.get('p5'))} to {_g(rs.get('p95'))}); "
                   f"coherence median {_g(coh.get('median'))}")
    if st:
        out.append(f"  axial strain, frame {st['from_frame']} to {st['to_frame']}: median "
                   f"{_g(_x100(st.get('median')))} % (5th to 95th percentile: "
                   f"{_g(_x100(st.get('p5')))} to {_g(_x100(st.get('p95')))} %, "
                   f"{st.get('sign')}), kernel {st.get('kernel_windows')} windows "
                   f"({_g(st.get('kernel_span_m', 0) * 1e3)} mm)")
    out += [f"  tracking: lost windows {_pct(tr.get('lost_window_fraction'))}, median "
           f"correlation {_g(tr.get('median_correlation'), '.4f')}"
           + (f", false peaks {_pct(tr['quality']['false_peak_fraction'], '.2%')} of the "
              "unflagged" if (tr.get("quality") or {}).get("false_peak_fraction") is not None
              else "")
           + (f", lateral shift up to {tr['quality']['lateral_shift_max_m'] * 1e3:.2g} mm"
              if (tr.get("quality") or {}).get("lateral_shift_max_m") is not None else "")]
    q = tr.get("quality") or {}
    if q.get("forward_backward_rms_m") is not None:
        out.append(f"  forward-backward RMS {q['forward_backward_rms_m'] * 1e6:.3g} um, "
                   f"{_pct(q.get('forward_backward_inconsistent_fraction'))} beyond a quarter "
                   "wavelength")
    conv = fig.get("convergence")
    if conv:
        out.append(f"  MSD: {conv['converged_lines']} of {conv['n_lines']} lines converged "
                   f"(median {_g(conv['median_iterations'])} iterations)")
    msd = fig.get("msd") or {}
    if msd.get("probe_used"):
        el = msd.get("element_m")
        out.append(f"  MSD from {msd.get('identified_from') or 'the displacement product'}: "
                   f"elements {_g(None if el is None else el * 1e3)} mm (node stride "
                   f"{msd.get('node_stride')}), mass model {msd.get('mass_model')}")
        out.append(f"  probe model: {msd['probe_used']} ({msd.get('probe_reason')})")
        bad = msd.get("lines_not_converged") or []
        if bad:
            out.append(f"  lines that did not converge: {', '.join(map(str, bad[:20]))}"
                       + (" ..." if len(bad) > 20 else ""))
    if ident.get("message") and ident.get("run", True) and not ident.get("converged", True):
        out.append(f"  identification NOT converged: {ident['message']}")
    for note in ident.get("notes") or []:
        out.append(f"  note: {note}")
    for d in s.get("defaults_used") or []:
        out.append(f"  default used (not in the input file): {d}")
    t = fig.get("truth")
    if t:
        errs = ", ".join(f"{r['true_relative_modulus']:g}x at "
                         f"{r['depth_range_m'][0] * 1e3:.0f}-{r['depth_range_m'][1] * 1e3:.0f}"
                         f" mm: {_pct(r['relative_error'], '+.1%')}" for r in t["regions"])
        out.append(f"  against truth: error per region {errs}")
        out.append(f"  CNR {_g(t.get('cnr'))}, SNRe {_g(t.get('snr_e'))} (definitions in "
                   "the report)")
    return out


def _g(v, spec=".3g"):
    return "n/a" if v is None else format(v, spec)


def _pct(v, spec=".2%"):
    return "n/a" if v is None else format(v, spec)


def _x100(v):
    return None if v is None else 100.0 * v


def stages_line(run: dict) -> str:
    """What ran and what was skipped, and why, of a :func:`run_scan` summary: ``ran:
    track, ...; skipped, up to date: ...; read in place: ingest; not run: ...``."""
    st = run["stages"]
    ran = [n for n, s in st.items() if s["ran"]]
    in_place = [n for n, s in st.items() if "in_place" in s]
    left_out = [n for n, s in st.items() if "not_run" in s]
    skipped = [n for n, s in st.items() if not s["ran"] and n not in in_place + left_out]
    return (f"ran: {', '.join(ran) or 'nothing'}"
            f"{'; skipped, up to date: ' + ', '.join(skipped) if skipped else ''}"
            f"{'; read in place (native input, no rf.h5): ' + ', '.join(in_place) if in_place else ''}"
            f"{'; not run: ' + ', '.join(left_out) if left_out else ''}")


def print_warnings(run: dict) -> None:
    """The reader's geometry warnings, one line each on stderr, as ``track`` prints them."""
    for w in run.get("warnings") or []:
        print(escape_controls(f"{run['input']}: warning: {w}"), file=sys.stderr)


def _run(args) -> int:
    from vibroelasto.pipeline.runner import run_scan

    # run_scan refuses an output folder that would touch an input (the input's files, the
    # configuration file, --sidecar, which the configuration carries) before any work
    config = load_config_from_args(args, {**reader_overrides(args), **crop_overrides(args),
                                          **_image_overrides(args)})
    t0 = time.perf_counter()
    run = run_scan(args.input, args.out, config, force=args.force,
                   progress=False if args.json else args.progress)
    run["elapsed_s"] = round(time.perf_counter() - t0, 3)
    print_warnings(run)
    if args.json:
        print_json(run)
        return 0
    print(f"{args.input} -> {args.out}/ in {run['elapsed_s']:.1f} s ({stages_line(run)})")
    for line in _figures_lines(run["figures"]):
        print(line)
    out = Path(args.out)
    if run["identification"]["run"]:
        print(f"  elastogram: {out / 'elastogram.png'}; report: {out / 'report.html'}")
    else:
        print(f"  images: {out / 'bmode.png'}, {out / 'displacement.png'}, "
              f"{out / 'strain.png'}; report: {out / 'report.html'}")
        print(run["identification"]["message"])
    return 0


def _batch(args) -> int:
    from vibroelasto.pipeline.batch import run_batch

    extra = {**reader_overrides(args), **crop_overrides(args)}
    if args.executor:
        extra["batch.executor"] = args.executor
    if args.workers is not None:
        extra["batch.workers"] = args.workers
    if args.scheduler:
        extra["batch.scheduler"] = args.scheduler
        if args.executor not in (None, "dask"):
            raise ConfigError(f"--scheduler needs --executor dask, not {args.executor}")
        extra["batch.executor"] = "dask"
    config = load_config_from_args(args, {**extra, **_image_overrides(args)})
    summary = run_batch(args.inputs, args.out, config,
                        progress=False if args.json else args.progress,
                        force=args.force, sequences=args.sequences)
    for note in summary.notes:
        print(escape_controls(f"vibroelasto batch: note: {note}"), file=sys.stderr)
    if args.json:
        print_json(summary.as_dict())
    else:
        print(f"batch of {summary.n_scans} scans into {summary.out}/ in "
              f"{summary.elapsed_s:.1f} s: {summary.n_ok} ok, {summary.n_skipped} already "
              f"done (skipped), {summary.n_failed} failed")
        for inp, err in summary.failed:
            print(escape_controls(f"  FAILED {inp}: {err}"), file=sys.stderr)
        for inp, why in summary.not_identified:
            print(f"  {inp}: {why}")
        print(f"  manifest: {summary.manifest}; index: {summary.index}")
    return 1 if summary.n_failed else 0


def _demo(args) -> int:
    from vibroelasto.pipeline.demo import run_demo

    config = load_config_from_args(args)
    changes = {k: v for k, v in (("n_lines", args.lines), ("duration_s", args.duration))
               if v is not None}
    out = run_demo(args.out, config, absorber=args.absorber, seed=args.seed,
                   progress=False if args.json else args.progress, **changes)
    if args.json:
        print_json(out)
        return 0
    if out["simulated"]:
        print(f"simulated {out['scan_file']} ({out['scan_description']}) in "
              f"{out['simulate_s']:.1f} s; pipeline in {out['pipeline_s']:.1f} s "
              f"({stages_line(out['run'])})")
    else:
        print(f"reused {out['scan_file']} ({out['scan_description']}; the same settings and "
              f"code); pipeline in {out['pipeline_s']:.1f} s ({stages_line(out['run'])})")
    if out["method_note"]:
        print(out["method_note"])
    for line in _figures_lines(out["run"]["figures"]):
        print(line)
    if out["elastogram"] is None:   # too short to identify: no elastogram was written
        print(out["run"]["identification"]["message"])
    else:
        print(f"elastogram: {out['elastogram']}")
    print(f"report:     {out['report']}  (open it in a browser)")
    return 0


def _image(args) -> int:
    from vibroelasto.pipeline import stages
    from vibroelasto.pipeline.provenance import read_provenance

    folder = args.results.parent
    # missing inputs are input errors (exit 1), as a missing file of any other command
    if not args.results.is_file():
        raise InputError("no such file", path=args.results)
    config = load_config_from_args(args, _image_overrides(args))

    def beside(names):
        for need in names:
            if not (folder / need).is_file():
                raise InputError(f"the image command needs {need} beside it in {folder}/ "
                                 "(as `vibroelasto run` writes them)", path=args.results)

    # every product's images need the RF (rf.h5, or the native input the run read in
    # place): before opening one
    rf = stages.scan_rf_file(folder, args.results)
    src = stages.image_sources(args.results, config.identify)
    beside([n for n in src["needs"] if n != "rf.h5"])
    from vibroelasto._util.outputs import check_output_folder
    from vibroelasto.pipeline.runner import OPTIONAL_PRODUCTS, PRODUCTS

    out = check_output_folder(args.out or folder,
                              inputs=[args.results, rf,
                                      src["displacement_path"], args.config],
                              products=PRODUCTS["image"] + OPTIONAL_PRODUCTS)
    out.mkdir(parents=True, exist_ok=True)
    from vibroelasto.io.hdf5 import provenance_attrs
    from vibroelasto.pipeline.provenance import PROVENANCE_KEYS

    recorded = read_provenance(args.results) or {}
    prov = {k: str(recorded[k]) for k in PROVENANCE_KEYS if k in recorded}
    prov.update(provenance_attrs(recorded.get("source", args.results), pipeline_stage="image"))
    summary = stages.image(folder, config.image, provenance=prov, config=config,
                           input_path=prov.get("source", args.results), out=out,
                           results_path=src["results_path"],
                           displacement_path=src["displacement_path"], rf_path=rf,
                           not_identified=src["not_identified"])
    if args.json:
        print_json({"out": str(out), **summary})
    else:
        print(f"wrote {', '.join(summary['products'])} in {out}/")
        if src["not_identified"]:
            print(src["not_identified"])
    return 0


def _config(args) -> int:
    from vibroelasto.pipeline.config import default_config, load_config
    from vibroelasto.pipeline.toml_out import dump_toml

    if args.dump_defaults and (args.config or args.overrides):
        raise ConfigError("--dump-defaults prints the defaults alone; leave out --config "
                          "and --set (or drop --dump-defaults to see their effect)")
    config = default_config() if args.dump_defaults else \
        load_config(args.config, overrides=args.overrides)
    if args.json:
        print_json(config.as_dict())
    else:
        sys.stdout.write(dump_toml(config))
    return 0

