"""Run the five stages on one scan, skipping those whose products are current.

A stage is skipped when every product it writes exists and records, in its provenance,
the same input hash, the same configuration hash (its own section and the upstream ones)
and the same code version, and no stage before it ran; otherwise it runs and rewrites its
products atomically (so the products of a scan always come from one chain of runs). A
folder holds one scan; temporary files a killed writer left in it are removed first (only
those of a dead process: docs/FORMATS.md, "Temporary files"). The input may not be one of
the products, nor the folder inside the input (docs/FORMATS.md, "Output paths").

Products in the scan folder:

=============  ==========================================================
ingest         ``rf.h5`` (native RF, with the input's truth and probe record);
               none for a native input that is already valid: the stages
               read it in place, and their products name it (``rf_file``)
track          ``displacement.h5`` (tissue motion relative to the probe)
compensate     ``compensated.h5`` (motion relative to the chosen reference)
identify       ``results.h5`` (relative stiffness, coherence, ...)
image          ``elastogram.png``, ``bmode.png``, ``displacement.png``, ``strain.png``,
               ``coherence.png``, ``probe_motion.png``, ``report.html``,
               ``summary.json`` (and ``transfer_functions.png`` for the
               transfer-function method)
=============  ==========================================================

A scan too short for its identification method (a pair, a few frames:
:func:`~vibroelasto.pipeline.plan.identification_plan`) is ingested, tracked and imaged;
compensate and identify are not run (their products, and the elastogram and coherence
images, are not written; those an earlier run left in the folder are removed), and the run's
``identification`` says why.
"""
from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path

from vibroelasto.errors import ConfigError, InputError
from vibroelasto._util.atomic import remove_stale_temporaries as _remove_stale
from vibroelasto._util.outputs import output_folder
import vibroelasto.pipeline.stages as stages
from vibroelasto.pipeline.config import PipelineConfig, default_config
from vibroelasto.io.sequence import is_sequence
from vibroelasto.pipeline.hashing import input_sha256 as input_content_sha256
from vibroelasto.pipeline.provenance import StageKey, read_provenance

STAGES = ("ingest", "track", "compensate", "identify", "image")
PRODUCTS = {
    "ingest": ("rf.h5",),
    "track": ("displacement.h5",),
    "compensate": ("compensated.h5",),
    "identify": ("results.h5",),
    "image": ("elastogram.png", "bmode.png", "displacement.png", "strain.png", "coherence.png",
              "probe_motion.png", "report.html", "summary.json"),
}
ALL_PRODUCTS = tuple(p for s in STAGES for p in PRODUCTS[s])
#: Products the image stage writes for some methods only (MSD, transfer functions).
OPTIONAL_PRODUCTS = ("transfer_functions.png", "damping.png", "mass.png", "viscosity.png",
                     "uncertainty.png")
#: The stages left out when a scan is too short to identify, and the products that then
#: exist for no scan (the image stage's come from results.h5).
IDENTIFICATION_STAGES = ("compensate", "identify")
IDENTIFICATION_PRODUCTS = ("compensated.h5", "results.h5", "elastogram.png", "coherence.png") \
    + OPTIONAL_PRODUCTS


def params(config: PipelineConfig, section: str):
    """The section's frozen parameter object."""
    return config.section(section)


# -- the stages (pipeline/stages.py): each reads the previous product and writes its own --
def stage_ingest(ctx, key: StageKey) -> bool:
    """Write ``rf.h5``, or, for a native input that is already valid
    (:func:`~vibroelasto.pipeline.stages.reads_in_place`), write nothing and have the
    next stages read the input itself (an ``rf.h5`` an earlier run left is removed).
    Returns whether ``rf.h5`` was written."""
    from vibroelasto.io.readers import read_rf

    p = params(ctx.config, "ingest")
    with read_rf(ctx.input, format=p.format or None, **p.reader) as scan:
        ctx.warnings = stages.geometry_warnings(scan)
        if stages.reads_in_place(ctx.input, scan, p):
            (ctx.out / "rf.h5").unlink(missing_ok=True)
            ctx.rf_path = ctx.input.resolve()
            return False
        stages.ingest(scan, ctx.out / "rf.h5", p, provenance=key.attrs(),
                      progress=ctx.progress)
    return True


def stage_track(ctx, key: StageKey) -> None:
    from vibroelasto.io.native import read_native

    with read_native(ctx.rf_path) as scan:
        stages.track(scan, ctx.out / "displacement.h5", params(ctx.config, "track"),
                     provenance=ctx.attrs(key), progress=ctx.progress)


def stage_compensate(ctx, key: StageKey) -> None:
    stages.compensate(ctx.out / "displacement.h5", ctx.out / "compensated.h5",
                      params(ctx.config, "compensate"), provenance=ctx.attrs(key),
                      progress=ctx.progress)


def stage_identify(ctx, key: StageKey) -> None:
    p = params(ctx.config, "identify")
    from vibroelasto.tracking.product import DisplacementFile

    with DisplacementFile(ctx.out / "displacement.h5") as src:     # method "auto": per scan
        picked = p.for_scan(src.lateral_m.size)
    stages.identify(ctx.out / stages.identify_input(picked, params(ctx.config, "compensate")),
                    ctx.out / "results.h5", p, provenance=ctx.attrs(key),
                    progress=ctx.progress)


def stage_image(ctx, key: StageKey) -> None:
    stages.image(ctx.out, params(ctx.config, "image"), provenance=ctx.attrs(key),
                 config=ctx.config, input_path=ctx.input, plan=ctx.plan,
                 rf_path=ctx.rf_path, progress=ctx.progress)


STAGE_FUNCTIONS = {"ingest": stage_ingest, "track": stage_track,
                   "compensate": stage_compensate, "identify": stage_identify,
                   "image": stage_image}


class _Context:
    def __init__(self, input_path, out, config, progress):
        self.input, self.out, self.config, self.progress = input_path, out, config, progress
        self.plan = None    # the identification plan, once the motion is tracked
        self.rf_path = out / "rf.h5"   # or the native input, read in place
        self.warnings = []             # the reader's geometry warnings

    @property
    def in_place(self) -> bool:
        return self.rf_path != self.out / "rf.h5"

    def attrs(self, key: StageKey) -> dict:
        """The provenance of a product after ingest: the key's, and ``rf_file``, the RF
        file the stages read (``rf.h5``, or the native input's absolute path)."""
        return {**key.attrs(), "rf_file": str(self.rf_path) if self.in_place else "rf.h5"}


def remove_stale_temporaries(folder, *, keep=()) -> list[Path]:
    """Delete the temporary files killed writers left in ``folder``: only those whose
    process is dead (same host), never a live writer's, never one of ``keep`` (the
    inputs), never a file that only looks like one
    (:func:`vibroelasto._util.atomic.remove_stale_temporaries`)."""
    return _remove_stale(folder, keep=keep)


LOCK_NAME = ".vibroelasto-lock"
#: Every name a run may write into its folder: the products and the lock file.
RUN_PRODUCTS = ALL_PRODUCTS + OPTIONAL_PRODUCTS + (LOCK_NAME,)


@contextlib.contextmanager
def folder_lock(folder, *, what: str = "a pipeline run"):
    """Hold an exclusive lock on ``folder`` (released when the process ends, even killed);
    a second process that asks for it gets a :class:`ConfigError` at once."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock (runs into one folder must not overlap)
        yield
        return
    folder = Path(folder)
    fh = open(folder / LOCK_NAME, "a+")
    try:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"{folder}: another process is writing into this folder "
                              f"({what}); wait for it to finish or choose another --out") \
                from None
        yield
    finally:
        fh.close()


def stage_is_current(out, stage: str, key: StageKey) -> bool:
    """Every product of ``stage`` in ``out`` exists and records ``key`` (for the image
    stage also the optional ones its ``summary.json`` lists, such as the transfer plot)."""
    out = Path(out)
    names = list(PRODUCTS[stage])
    if stage == "image":   # the identification's images where summary.json lists them
        names = [n for n in names if n not in IDENTIFICATION_PRODUCTS]
    if stage == "image" and (out / "summary.json").is_file():
        try:
            names += json.loads((out / "summary.json").read_text(encoding="utf-8")).get(
                "products", [])
        except (OSError, ValueError):
            return False
    return all(key.matches(read_provenance(out / p)) for p in dict.fromkeys(names))


def run_scan(input_path, out_dir, config: PipelineConfig | None = None, *,
             force: bool = False, progress: bool | None = None,
             input_sha256: str | None = None) -> dict:
    """The whole pipeline on one input; returns what ran and the key figures.

    Parameters
    ----------
    input_path : path-like
        Any supported RF file, or a frame sequence (a folder or a glob pattern: its files
        read as one scan, docs/FORMATS.md "Frame sequences").
    out_dir : path-like
        The scan's folder (created); holds every product.
    config : PipelineConfig, optional
        Default: every section at its defaults.
    force : bool
        Run every stage even when its products are current.
    progress : bool or StageProgress, optional
        One progress display for the run (default: when stdout and stderr are
        terminals): each stage that runs shows ``[k/5] name`` with a bar (and an ETA where
        the stage counts its work: frames, or the identification's steps), and a closing
        line gives each stage's time (:func:`stage_times_line`). A
        :class:`~vibroelasto._util.progress.StageProgress` is used as given (a batch's,
        naming the scan).
    input_sha256 : str, optional
        The input's hash when the caller has it already.

    Returns
    -------
    dict with ``input``, ``out``, ``input_sha256``, ``config_sha256`` (of the last stage),
    ``code_version``, ``stages`` (``{name: {"ran": bool, "elapsed_s": float}}``; a stage
    left out for a scan too short to identify adds ``"not_run": reason``, an ingest that
    read a native input in place ``"in_place": reason``), ``rf_file`` (the RF file the
    stages read: ``out/rf.h5`` or the native input), ``warnings`` (the reader's geometry
    warnings, one line each),
    ``identification`` (``{"run": bool, "message": str}``: the one line saying why it was
    not run, "" when it ran), ``outputs`` (the products written) and ``figures`` (from
    ``summary.json``).

    Examples
    --------
    >>> from vibroelasto.data import ScanConfig, simulate_scan
    >>> from vibroelasto.pipeline import load_config, run_scan
    >>> scan = simulate_scan(ScanConfig(n_lines=4, duration_s=2.0), tmp / "scan.h5")
    >>> config = load_config(overrides=["image.dpi=30"])
    >>> run = run_scan(scan, tmp / "out", config, progress=False)
    >>> [name for name, s in run["stages"].items() if s["ran"]]   # a native scan: read in place
    ['track', 'compensate', 'identify', 'image']
    >>> run["stages"]["ingest"]["in_place"]
    'native input, read in place (no rf.h5 written)'
    >>> again = run_scan(scan, tmp / "out", config, progress=False)   # products current
    >>> any(s["ran"] for s in again["stages"].values())
    False
    """
    config = default_config() if config is None else config
    input_path = Path(input_path)
    out, found = check_run_folder(input_path, out_dir, config)
    if not input_path.is_file() and not is_sequence(input_path):
        raise InputError("no such file" if not input_path.exists() else "is not a file",
                         path=input_path)
    with output_folder(out, leftovers=(LOCK_NAME,)), folder_lock(out):
        return _run_locked(input_path, out, config, force=force, progress=progress,
                           input_sha256=input_sha256,
                           keep=[input_path, *(f for f, _ in found.files)])


def config_inputs(config: PipelineConfig) -> list:
    """The files a run reads besides its RF input, as ``(path, role)``: the configuration
    file (``config.source``) and a sidecar the configuration names
    (``[ingest] reader.sidecar``, ``--sidecar``)."""
    out = []
    if config.source != "defaults":
        out.append((Path(config.source), f"the configuration file {config.source}"))
    side = params(config, "ingest").reader.get("sidecar")
    if side:
        out.append((Path(side), f"the sidecar {side}"))
    return out


def check_run_folder(input_path, out_dir, config: PipelineConfig):
    """Refuse a run's output folder by the output rule (docs/FORMATS.md, "Output paths";
    :func:`vibroelasto.io.inputs.check_rf_output_folder`): not inside the input (a frame
    sequence's folder), and none of the files the run reads, by path, hard link or symbolic
    link (every file of the input: a header's data files, a sequence's members, the sidecar
    beside it; the configuration file and a sidecar it names), one of the products the run
    writes there. A :class:`~vibroelasto.errors.ConfigError` (exit 2) before any work.
    Returns the folder and the input's files (:class:`~vibroelasto.io.inputs.InputFiles`)."""
    from vibroelasto.io.inputs import check_rf_output_folder, input_files

    found = input_files(input_path)
    return check_rf_output_folder(out_dir, input_path, inputs=config_inputs(config),
                                  products=RUN_PRODUCTS, found=found), found


def _run_locked(input_path, out, config, *, force, progress, input_sha256, keep) -> dict:
    remove_stale_temporaries(out, keep=keep)   # a dead writer's only, never an input
    try:
        sha = input_sha256 or input_content_sha256(input_path)
    except OSError as exc:
        raise InputError(f"cannot be read ({exc.strerror})", path=input_path) from None
    from vibroelasto._util.progress import StageProgress

    display = progress if isinstance(progress, StageProgress) else \
        StageProgress(STAGES, enabled=progress)
    ctx = _Context(input_path, out, config, display)
    stages = {}
    key = None
    for name in STAGES:
        if name == IDENTIFICATION_STAGES[0]:
            ctx.plan = stages_plan(out / "displacement.h5", config)
            if not ctx.plan.run:   # an earlier run's (another input or configuration)
                for p in IDENTIFICATION_PRODUCTS:
                    (out / p).unlink(missing_ok=True)
        if name in IDENTIFICATION_STAGES and not ctx.plan.run:
            stages[name] = {"ran": False, "elapsed_s": 0.0, "not_run": ctx.plan.reason}
            continue
        key = StageKey.for_stage(config, name, input_sha256=sha, source=input_path)
        upstream_ran = any(s["ran"] for s in stages.values())
        if not force and not upstream_ran and stage_is_current(out, name, key):
            stages[name] = {"ran": False, "elapsed_s": 0.0}
            if name == "ingest":   # the warnings the reader gave when rf.h5 was written
                ctx.warnings = recorded_warnings(out / "rf.h5")
            continue
        t0 = time.perf_counter()
        ran = STAGE_FUNCTIONS[name](ctx, key) is not False
        stages[name] = {"ran": ran, "elapsed_s": round(time.perf_counter() - t0, 4)}
        if not ran:
            stages[name]["in_place"] = IN_PLACE
    display.write(display.prefix + stage_times_line(stages))
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    written = [p for s in STAGES for p in PRODUCTS[s]
               if (p not in IDENTIFICATION_PRODUCTS or ctx.plan.run)
               and not (p == "rf.h5" and ctx.in_place)]
    written += [p for p in summary.get("products", []) if p not in written]
    return {"input": str(input_path), "out": str(out), "input_sha256": sha,
            "config_sha256": key.config_sha256, "code_version": key.code_version,
            "stages": stages, "rf_file": str(ctx.rf_path), "warnings": list(ctx.warnings),
            "identification": {"run": ctx.plan.run, "message": ctx.plan.message},
            "outputs": {p: str(out / p) for p in written},
            "figures": summary.get("figures", {})}


def stage_times_line(stages: dict) -> str:
    """The closing line of a run's progress: each stage's time, or why it took none
    (``track 3.2 s, compensate 0.4 s, ...; skipped, up to date: ...``)."""
    ran = [f"{n} {s['elapsed_s']:.1f} s" for n, s in stages.items() if s["ran"]]
    others = {"read in place": [n for n, s in stages.items() if "in_place" in s],
              "not run": [n for n, s in stages.items() if "not_run" in s]}
    others["skipped, up to date"] = [n for n, s in stages.items() if not s["ran"] and not any(
        n in v for v in others.values())]
    total = sum(s["elapsed_s"] for s in stages.values())
    return "; ".join([f"stages: {', '.join(ran) or 'none ran'} (total {total:.1f} s)"]
                     + [f"{k}: {', '.join(v)}" for k, v in others.items() if v])


#: What a run says of an ingest that wrote no rf.h5.
IN_PLACE = "native input, read in place (no rf.h5 written)"


def recorded_warnings(rf_path) -> list[str]:
    """The geometry warnings an ``rf.h5`` records (``geometry_warnings``), or none."""
    try:
        return [str(w) for w in json.loads((read_provenance(rf_path) or {}).get(
            "geometry_warnings", "[]"))]
    except (TypeError, ValueError):
        return []


def stages_plan(displacement_path, config: PipelineConfig):
    """The :func:`~vibroelasto.pipeline.plan.identification_plan` of a tracked scan with
    ``config``'s identification."""
    return stages.identification_plan(displacement_path, params(config, "identify"))
