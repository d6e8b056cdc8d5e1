"""The batch runner: many scans, one folder each, an append-only manifest, resumable.

``run_batch(inputs, out_dir, config)``:

1. expands the inputs (files, folders, glob patterns) into scans, each with its own folder
   ``out_dir/<name>/`` (the file's stem, made unique);
2. skips a scan whose last manifest record is ``ok`` with the same input hash,
   configuration hash and code version, and whose outputs all exist;
3. runs the others on the chosen executor, one task per scan; each task opens its own
   files and returns a record, ``ok`` or ``failed`` with its error (one bad file never
   stops the batch);
4. appends each record to ``manifest.jsonl`` as it arrives (flush + fsync), and writes
   ``index.html`` linking every scan's report (every 10 s while it runs, and at the end).

A batch killed at any point (even SIGKILL) leaves finished scans complete and recorded,
and no half-written product under its final name; rerunning the same command finishes the
rest without recomputing them (the stages of an interrupted scan that did finish are
skipped too).
"""
from __future__ import annotations

import datetime as _dt
import glob
import hashlib
import os
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from vibroelasto._util.atomic import disk_full_reason, output_of, remove_own_temporaries
from vibroelasto._util.outputs import check_output_folder, escape_controls, printable
from vibroelasto.errors import ConfigError, InputError, OutputError
from vibroelasto.io.sequence import expand_pattern
from vibroelasto.pipeline.config import PipelineConfig
from vibroelasto.pipeline.hashing import code_version, config_sha256, input_sha256
from vibroelasto.pipeline.manifest import Manifest
from vibroelasto.pipeline.runner import ALL_PRODUCTS

#: Suffixes a folder's files must have to join a batch (explicit files always join).
INPUT_SUFFIXES = (".h5", ".hdf5", ".hdf", ".uff", ".rf", ".mat", ".npz", ".mhd", ".mha")
INDEX_NAME = "index.html"
INDEX_EVERY_S = 10.0   # the index is rewritten at most this often while a batch runs


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def expand_inputs(inputs, *, exclude=(), sequences: bool = False) -> list[Path]:
    """Files, folders (their files with a known RF suffix, recursively) and glob patterns,
    in the order given, each file once. A name that is none of these is kept, so that the
    batch reports it as a failed scan. With ``sequences`` every folder given or matched is
    one scan, its files the frames of a frame sequence (docs/FORMATS.md); the files a glob
    matches beside those folders are left out (none is a sequence)."""
    exclude = {Path(e).resolve() for e in exclude}
    seen, out = set(), []

    def add(p: Path):
        r = p.resolve()
        if r in seen or any(r == e or e in r.parents for e in exclude):
            return
        seen.add(r)
        out.append(p)

    for item in inputs:
        s = str(item)
        p = Path(s)
        if p.is_dir() and sequences:
            add(p)
        elif p.is_dir():
            for f in sorted(p.rglob("*")):
                if f.is_file() and f.suffix.lower() in INPUT_SUFFIXES \
                        and not any(part.startswith(".") for part in f.relative_to(p).parts):
                    add(f)
        elif p.exists() or not glob.has_magic(s):
            add(p)
        else:   # the sequences' own walk: it never follows a loop of folder links
            matches = sorted(expand_pattern(s, folders=sequences))
            if not matches:
                raise ConfigError(f"pattern {s!r} matches no file")
            if sequences:   # only folders are sequences: a loose file beside them is none
                folders = [m for m in matches if m.is_dir()]
                if not folders:
                    raise ConfigError(
                        f"pattern {s!r} matches {len(matches)} file(s) and no folder: with "
                        "--sequences each folder is one scan; leave out --sequences to run "
                        "each file as a scan")
                matches = folders
            for m in matches:
                add(m)
    if not out:
        raise ConfigError(f"no input files found in {', '.join(map(str, inputs))}; give "
                          f"files, folders (with {', '.join(INPUT_SUFFIXES)} files) or globs")
    return out


def input_folders(inputs, *, sequences: bool = False) -> list[Path]:
    """The folders whose files are the batch's inputs, which the batch folder may not lie
    inside: every folder given (its files are read recursively; with ``sequences`` it is a
    sequence), a recursive glob's (``**``) leading folders, and with ``sequences`` every
    folder a glob matches."""
    folders = []
    for item in map(str, inputs):
        if os.path.isdir(item):
            folders.append(Path(item))
        elif glob.has_magic(item) and not os.path.exists(item):
            if "**" in Path(item).parts:
                folders.append(item)      # the output rule takes the pattern's folder
            if sequences:
                folders += [m for m in expand_pattern(item, folders=True) if m.is_dir()]
    return folders


#: Names the batch folder itself uses: no scan folder may take them.
RESERVED_NAMES = ("index.html", "manifest.jsonl", ".vibroelasto-lock")


def _folder_name(stem: str) -> str:
    """A scan folder name for a file stem that is safe beside the batch's own files: bytes
    that are not UTF-8 become ``_``, a leading ``.`` (the toolkit's hidden files: the lock,
    temporary files) becomes ``_``, and a name the batch folder uses (``index.html``,
    ``manifest.jsonl``) gets ``-scan`` appended."""
    name = stem.encode("utf-8", "surrogateescape").decode("utf-8", "replace") \
        .replace("\ufffd", "_")
    if name.startswith("."):
        name = "_" + name[1:]
    if name.casefold() in {r.casefold() for r in RESERVED_NAMES}:
        name += "-scan"
    return name or "_"


def scan_names(paths) -> list[str]:
    """A folder name per input: its stem made safe (:func:`_folder_name`), with a short
    path hash when names repeat."""
    stems = [_folder_name(p.stem or p.name) for p in paths]
    counts = {}
    for s in stems:
        counts[s.casefold()] = counts.get(s.casefold(), 0) + 1
    return [s if counts[s.casefold()] == 1 else
            f"{s}-{hashlib.sha256(os.fsencode(str(p.resolve()))).hexdigest()[:8]}"
            for s, p in zip(stems, paths)]


@dataclass(frozen=True)
class ScanTask:
    """One scan of a batch: everything a worker needs (picklable)."""
    input: str
    scan: str
    folder: str
    batch_folder: str
    config: PipelineConfig
    previous: dict | None = None
    progress: bool = False
    force: bool = False


def _outputs_rel(task: ScanTask, names=ALL_PRODUCTS) -> dict:
    return {p: f"{task.scan}/{p}" for p in names}


def _done(task: ScanTask, sha: str) -> bool:
    prev = task.previous
    if not prev or prev.get("status") != "ok":
        return False
    if (prev.get("input_sha256"), prev.get("config_sha256"), prev.get("code_version")) != \
            (sha, config_sha256(task.config, "image"), code_version()):
        return False
    batch = Path(task.batch_folder)
    return all((batch / rel).is_file() for rel in (prev.get("outputs") or {}).values()) \
        and bool(prev.get("outputs"))


def process_scan(task: ScanTask) -> dict:
    """Run (or skip) one scan; never raises for a bad input: returns its record.

    ``status`` is ``ok``, ``failed`` (with ``error``) or ``skipped`` (already done; a
    skipped scan adds no manifest record).
    """
    from vibroelasto._util.progress import StageProgress
    from vibroelasto.pipeline.runner import STAGES, run_scan

    started, t0 = _now(), time.perf_counter()
    record = {"input": task.input, "scan": task.scan, "input_sha256": None,
              "config_sha256": config_sha256(task.config, "image"),
              "code_version": code_version(), "outputs": {}, "status": "failed",
              "error": None, "started_utc": started}
    try:
        sha = input_sha256(task.input)
        record["input_sha256"] = sha
        if not task.force and _done(task, sha):
            return {**task.previous, "status": "skipped"}
        # the scan's stages on the batch's display (a serial batch, on a terminal)
        display = StageProgress(STAGES, enabled=True, prefix=f"{task.scan}: ") \
            if task.progress else False
        run = run_scan(task.input, task.folder, task.config, progress=display,
                       input_sha256=sha, force=task.force)
        record.update(status="ok", outputs=_outputs_rel(task, run["outputs"]),
                      figures=run["figures"], stages=run["stages"])
    except FileNotFoundError as exc:
        record["error"] = f"InputError: {exc.filename or task.input}: no such file"
    except (InputError, ValueError, OSError, ImportError) as exc:
        reason = disk_full_reason(exc)
        where = output_of(exc) if reason is not None else None
        record["error"] = (f"OutputError: cannot write {where or 'a product'} ({reason})"
                           if reason is not None and not isinstance(exc, OutputError)
                           else f"{type(exc).__name__}: {' '.join(str(exc).split())}")
    except Exception as exc:  # a bug, not bad input: keep the traceback's last frames
        tb = traceback.format_exc(limit=-3).strip().replace("\n", " | ")
        record["error"] = f"internal error {type(exc).__name__}: {exc} [{tb}]"
    if record["status"] == "failed":
        remove_own_temporaries()   # those a writer could not remove (its file failed to close)
        _remove_if_empty(Path(task.folder))
    record["finished_utc"] = _now()
    record["elapsed_s"] = round(time.perf_counter() - t0, 3)
    return record


def _remove_if_empty(folder: Path) -> None:
    """Remove a failed scan's folder if nothing but its lock file was written there."""
    from vibroelasto.pipeline.runner import LOCK_NAME

    try:
        if [p.name for p in folder.iterdir()] == [LOCK_NAME]:
            (folder / LOCK_NAME).unlink()
        folder.rmdir()  # only succeeds when nothing was written there
    except OSError:
        pass


@dataclass(frozen=True)
class BatchSummary:
    n_scans: int
    n_ok: int
    n_failed: int
    n_skipped: int
    elapsed_s: float
    out: str
    manifest: str
    index: str
    failed: tuple   # (input, error) pairs
    workers: int = 0
    notes: tuple = ()   # what the batch changed of what was asked (workers capped, ...)
    #: (input, message) pairs: the scans imaged but too short to identify, and why
    not_identified: tuple = ()

    def as_dict(self) -> dict:
        return {k: (list(map(list, v)) if k in ("failed", "not_identified") else list(v)
                    if k == "notes" else v) for k, v in self.__dict__.items()}


def run_batch(inputs, out_dir, config: PipelineConfig, *, progress: bool | None = None,
              executor: str | None = None, workers: int | None = None,
              scheduler: str | None = None, force: bool = False,
              sequences: bool = False) -> BatchSummary:
    """Run the pipeline over ``inputs`` into ``out_dir``, as ``vibroelasto batch`` does
    (see the module docstring): a folder per scan, a manifest that makes a rerun resume,
    and a failed input reported while the others go on.

    Parameters
    ----------
    inputs : list of path-like
        RF files, folders and glob patterns (:func:`expand_inputs`).
    out_dir : path-like
        The batch folder (created).
    config : PipelineConfig
        The configuration of every scan (:func:`~vibroelasto.pipeline.load_config`).
    progress : bool, optional
        The batch's bar (default: when stdout and stderr are terminals), and per scan: in
        a serial batch the run's display (``scan: [k/5] stage`` bars), else one line of
        each stage's time as each scan finishes.
    executor, workers, scheduler : optional
        Default: the configuration's ``[batch]`` (``serial``, ``processes`` or ``dask``;
        worker processes; a Dask scheduler's address).
    force : bool
        Rerun every scan and stage even when done.
    sequences : bool
        Each folder is one scan of frame files.

    Returns
    -------
    BatchSummary
        What ran, what failed and why, and the batch's index page.

    Examples
    --------
    >>> from vibroelasto.data import ScanConfig, simulate_scan
    >>> from vibroelasto.pipeline import load_config, run_batch
    >>> scans = [simulate_scan(ScanConfig(n_lines=4, duration_s=2.0, seed=s), tmp / f"s{s}.h5")
    ...          for s in (1, 2)]
    >>> b = run_batch(scans, tmp / "batch", load_config(overrides=["image.dpi=30"]),
    ...               executor="serial", progress=False)
    >>> b.n_scans, b.n_ok, b.n_failed
    (2, 2, 0)
    """
    from vibroelasto.pipeline.runner import config_inputs, folder_lock

    from vibroelasto.pipeline.executors import default_workers

    t0 = time.perf_counter()
    out = check_output_folder(out_dir, inputs=input_folders(inputs, sequences=sequences))
    # inputs that name no scan are refused before the output folder is made
    paths = expand_inputs(inputs, exclude=[out], sequences=sequences)
    # nor may an input be a file the batch writes into its folder; each scan's folder is
    # checked as run_scan checks it (runner.check_run_folder), as the scan starts
    check_output_folder(out, inputs=[*paths, *config_inputs(config)], products=RESERVED_NAMES)
    out.mkdir(parents=True, exist_ok=True)
    b = config.batch
    executor = b.executor if executor is None else executor
    workers = b.workers if workers is None else workers
    scheduler = b.scheduler if scheduler is None else scheduler
    notes = []
    cores = default_workers()
    if workers > cores and not (executor == "dask" and scheduler):
        notes.append(f"workers={workers} capped at {cores}, the CPU cores this process may "
                     "use (more workers than cores only share them, with one scan's memory "
                     "each)")
        workers = cores
    with folder_lock(out, what="a batch"):
        return _run_batch_locked(paths, out, config, progress=progress, executor=executor,
                                 workers=workers, scheduler=scheduler, force=force, t0=t0,
                                 sequences=sequences, notes=tuple(notes))


def _run_batch_locked(paths, out, config, *, progress, executor, workers, scheduler, force,
                      t0, sequences, notes=()) -> BatchSummary:
    from vibroelasto._util.progress import progress_bar, progress_enabled
    from vibroelasto.pipeline.executors import run_tasks
    from vibroelasto.pipeline.runner import stage_times_line
    from vibroelasto.pipeline.report import write_batch_index
    from vibroelasto.pipeline.runner import remove_stale_temporaries

    remove_stale_temporaries(out, keep=paths)   # an index.html a killed batch was writing
    manifest = Manifest(out)
    last = manifest.last_by_input()
    shown = progress_enabled(progress)
    in_process = shown and executor == "serial"   # the scans' own displays
    tasks = [ScanTask(input=str(p), scan=name, folder=str(out / name),
                      batch_folder=str(out), config=config, previous=last.get(str(p)),
                      force=force, progress=in_process)
             for p, name in zip(paths, scan_names(paths))]
    status = {t.input: (last.get(t.input) or {}) for t in tasks}
    n_ok = n_failed = n_skipped = 0
    failed, not_identified = [], []

    def write_index():
        entries = [{"scan": t.scan, "input": printable(t.input), "folder": t.folder,
                    "status": status[t.input].get("status", "pending"),
                    "error": status[t.input].get("error"),
                    "figures": status[t.input].get("figures")} for t in tasks]
        return write_batch_index(out / INDEX_NAME, entries)

    last_index = time.monotonic()
    results = run_tasks(process_scan, tasks, executor=executor, workers=workers,
                        scheduler=scheduler)
    try:
        with progress_bar(total=len(tasks), desc="batch", unit="scan",
                          enabled=shown) as bar:
            for task, rec in results:
                done_before = rec.get("status") == "skipped"
                if done_before:
                    n_skipped += 1
                    rec = {**rec, "status": "ok"}
                else:
                    rec = {"input": task.input, "scan": task.scan, **rec}
                    manifest.append(rec)
                    if rec["status"] == "ok":
                        n_ok += 1
                    else:
                        n_failed += 1
                        failed.append((task.input, rec.get("error")))
                status[task.input] = rec
                if shown and not in_process and not done_before and rec.get("stages"):
                    bar.write(escape_controls(f"{task.scan}: {stage_times_line(rec['stages'])}"),
                              file=sys.stderr)
                ident = (rec.get("figures") or {}).get("identification") or {}
                if rec["status"] == "ok" and ident.get("run") is False:
                    not_identified.append((task.input, ident.get("message", "")))
                bar.update(1)
                if time.monotonic() - last_index > INDEX_EVERY_S:   # a live index, throttled
                    write_index()
                    last_index = time.monotonic()
    except BaseException:   # Ctrl-C: stop the workers, then sweep what they were writing
        close = getattr(results, "close", None)
        if close is not None:
            close()
        for t in tasks:
            remove_stale_temporaries(t.folder, keep=paths)
        raise
    index = write_index()
    return BatchSummary(n_scans=len(tasks), n_ok=n_ok, n_failed=n_failed, n_skipped=n_skipped,
                        elapsed_s=round(time.perf_counter() - t0, 3), out=str(out),
                        manifest=str(manifest.path), index=str(index), failed=tuple(failed),
                        workers=workers, notes=tuple(notes),
                        not_identified=tuple(not_identified))
