"""The stage functions: one per stage, called by the pipeline's runner and by the
single-stage commands (``convert``, ``track``, ``compensate``, ``identify``, ``image``), so
a stage run alone and the same stage in ``vibroelasto run`` are the same code with the same
defaults (the configuration schema of :mod:`vibroelasto.pipeline.config`).

Each reads its input (an open scan or the previous product), runs the stage package's
function with its frozen parameter object, and writes its product atomically. Ingest,
track and compensate stream blocks of frames (memory does not grow with the number of
frames); identify holds the motion of the whole scan, ``(n_frames, n_lines, n_windows)``
float32 (about 60 MB for 1000 frames x 128 lines x 128 windows, a sixteenth of the int16 RF
it came from), since every line's time series and the common-mode probe band are needed
whole.
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vibroelasto._util.progress import progress_bar, step_callback


def ingest(scan, out_path, params, *, provenance: dict, progress=None) -> Path:
    """Write an open :class:`~vibroelasto.io.RFScan` as the native ``rf.h5``.

    ``params`` is an :class:`~vibroelasto.pipeline.config.IngestParams` (its ``dtype``,
    ``chunk_frames`` and crop, ``depth_range_m`` and ``lines``; the reader options were
    used to open ``scan``); ``provenance`` the product's attributes, completed here with
    the input format, the reader defaults the file needed, the crop (``crop``) and the
    reader's geometry warnings (``geometry_warnings``, a JSON list).
    """
    from vibroelasto.io.native import write_native

    scan = params.crop(scan)   # the cropped scan is what every product holds
    prov = {**provenance, "input_format": scan.format,
            "reader_defaults_used": json.dumps(list(scan.defaults_used)), **crop_attrs(scan),
            "geometry_warnings": json.dumps(geometry_warnings(scan))}
    with progress_bar(total=scan.n_frames, desc="ingest", unit="frame",
                      enabled=progress) as bar:
        return write_native(out_path, scan,
                            dtype=None if params.dtype == "auto" else params.dtype,
                            chunk_frames=params.chunk_frames, provenance=prov,
                            progress=bar.update)


def reads_in_place(input_path, scan, params) -> bool:
    """Whether the pipeline reads ``scan`` (opened from ``input_path`` with ``params``, an
    :class:`~vibroelasto.pipeline.config.IngestParams`) where it is, writing no ``rf.h5``:
    a native RF file (one file, not a frame sequence) opened without reader options or
    defaults, not cropped and kept in its sample type, whose copy would hold the same
    frames and metadata (docs/FORMATS.md, "Pipeline products")."""
    from vibroelasto.io.sequence import is_sequence

    return (scan.format == "native" and not is_sequence(input_path) and not params.reader
            and not scan.defaults_used and not params.depth_range_m and not params.lines
            and params.dtype in ("auto", str(scan.rf.dtype)))


def geometry_warnings(scan) -> list[str]:
    """The reader's warnings about a geometry no probe has that a default made
    (:func:`~vibroelasto.io.container.geometry_notes`), each one line."""
    return [n.split("=", 1)[1] for n in scan.notes if n.startswith("geometry=")]


def crop_attrs(scan) -> dict:
    """``{"crop": ...}`` for a scan cropped at reading (the last ``crop=`` note of
    :meth:`~vibroelasto.io.RFScan.crop`), else ``{}``: the attribute every product of a
    cropped scan records (docs/FORMATS.md, "Cropping at ingest")."""
    crop = [n for n in scan.notes if n.startswith("crop=")]
    return {"crop": crop[-1].split("=", 1)[1]} if crop else {}


@dataclass(frozen=True)
class TrackReport:
    """What the track stage measured: the sample grid, the tracker's counts, the sum of
    the peak correlations of frames 1.., the time spent tracking (reading, tracking,
    writing and closing the product; start-up and compilation excluded) and the
    truth-free quality figures (:class:`~vibroelasto.tracking.quality.TrackingQuality`)."""
    n_frames: int
    n_lines: int
    grid: object
    counts: dict
    correlation_sum: float
    tracking_s: float
    quality: object = None

    @property
    def mean_correlation(self) -> float:
        return self.correlation_sum / max(self.counts["estimates"], 1)


def track(scan, out_path, params, *, provenance: dict, progress=None,
          frame_rate_stated: bool = True) -> TrackReport:
    """Track an open scan into ``displacement.h5``, block by block of
    ``params.chunk_frames`` frames (the next block is read while one is tracked), as
    :func:`~vibroelasto.tracking.track_scan` does in memory.

    ``params`` is a :class:`~vibroelasto.tracking.TrackingParams`; ``provenance`` the
    product's attributes (completed with ``crop`` for a scan cropped at reading). The
    truth-free quality figures (:func:`~vibroelasto.tracking.quality.measure_quality`) go
    into the product as root attributes ``quality_<name>``, the image's lateral shift from
    frame 0 as ``/lateral_shift_m``; with ``params.lateral`` the lateral displacement of
    every window as ``/lateral_displacement_m``, block by block as the axial one.
    """
    from vibroelasto.tracking.product import DisplacementWriter
    from vibroelasto.tracking.quality import measure_quality, quality_tally
    from vibroelasto.tracking.track import (iter_track_scan, lateral_stream, scan_tracker,
                                            warm_up, window_depth_m)

    tracker = scan_tracker(scan, params)
    warm_up()         # loads the compiled kernels (start-up, not tracking time)
    tally = quality_tally(scan)
    t0 = time.perf_counter()
    corr_sum = 0.0
    lateral = (lateral_stream(scan, tracker.grid, params, float(scan.line_pitch_m))
               if params.lateral else None)
    with DisplacementWriter(out_path, n_frames=scan.n_frames,
                            depth_m=window_depth_m(tracker.grid, scan.start_depth_m),
                            time_s=scan.time_s, lateral_m=scan.lateral_positions_m,
                            frame_rate_hz=scan.frame_rate_hz, params=params,
                            probe_displacement_m=scan.probe_displacement_m,
                            probe_acceleration_m_s2=scan.probe_acceleration_m_s2,
                            probe_force_n=scan.probe_force_n,
                            provenance={**provenance, **crop_attrs(scan)}) as w:
        for first, disp, corr, out, rep in iter_track_scan(scan, params, progress=progress,
                                                           tracker=tracker):
            w.write_block(first, disp, corr, out, rep,
                          None if lateral is None else lateral.block(first, disp))
            corr_sum += float(corr.sum(dtype="float64"))
            tally.update(first, disp, corr, out)
        quality, shift = measure_quality(scan, params, tally)
        w.write_series("lateral_shift_m", shift)
        w.set_attributes({f"quality_{k}": v for k, v in quality.as_dict().items()})
        if not frame_rate_stated:
            w.set_attributes({"frame_rate_stated": False})
    # frame 0 holds correlation 1 at every window: not an estimate
    corr_sum -= scan.n_lines * tracker.grid.n_windows
    return TrackReport(n_frames=scan.n_frames, n_lines=scan.n_lines, grid=tracker.grid,
                       counts=tracker.counts, correlation_sum=corr_sum,
                       tracking_s=time.perf_counter() - t0, quality=quality)


def compensate(displacement_path, out_path, params, *, provenance: dict,
               progress=None) -> Path:
    """Write the motion of ``displacement.h5`` relative to the reference ``params`` (a
    :class:`~vibroelasto.compensation.CompensationParams`) chooses, block by block.

    The product keeps the probe records (they still describe the probe) and the lateral
    displacement where the tracking measured it (as tracked: the compensation is axial),
    and says what its motion is relative to in the attributes ``motion_reference`` (``node`` for
    reference-node, ``inertial`` for rigid-boundary and external) and
    ``motion_reference_node``.
    """
    from vibroelasto.errors import SchemaError
    from vibroelasto.compensation import (compensate_array, external_record,
                                                       motion_reference)
    from vibroelasto.tracking.product import DisplacementFile, require_frame_rate

    with DisplacementFile(displacement_path) as src:
        require_frame_rate(src, displacement_path)
        if src.motion_reference != "probe":
            raise SchemaError(f"is already compensated (motion relative to the "
                              f"{src.motion_reference}): compensate the tracked motion "
                              "(displacement.h5)", path=displacement_path)
        record = None
        if params.mode == "external":
            # the whole record checked once, then given block by block
            record = external_record(params, src.probe_displacement_m, src.n_frames)
            params = dataclasses.replace(params, probe_displacement_m=None)
        ref, node = motion_reference(params, src.depth_m.size)
        quality = {} if src.quality is None else src.quality.as_dict()
        attrs = {**provenance, "motion_reference": ref, "motion_reference_node": node,
                 **{f"quality_{k}": v for k, v in quality.items()}}
        with src.writer(out_path, probe_displacement_m=src.probe_displacement_m,
                        probe_acceleration_m_s2=src.probe_acceleration_m_s2,
                        probe_force_n=src.probe_force_n, provenance=attrs) as w, \
                progress_bar(total=src.n_frames, desc="compensate", unit="frame",
                             enabled=progress) as bar:
            for first, disp, corr, out, rep in src.iter_blocks(w.chunk_frames):
                bar.update(len(disp))
                rec = None if record is None else record[first:first + len(disp)]
                rel = compensate_array(disp, params, probe_displacement_m=rec)
                w.write_block(first, rel.astype(np.float32), corr, out, rep,
                              src.lateral(first, first + len(disp)))
    return Path(out_path)


def identify_input(params, compensation) -> str:
    """The product the pipeline's identify stage reads: ``compensated.h5``, except where
    the method needs the tracked motion (:func:`~vibroelasto.identification.api.
    needs_tracked_motion`: the MSD methods and the 2-D inversion) and the compensation is
    to a tissue node (the default reference-node compensation, made for the transfer
    functions): then ``displacement.h5``, as :func:`~vibroelasto.identification.identify`
    takes the motion a compensated one came from."""
    from vibroelasto.identification.api import needs_tracked_motion

    if needs_tracked_motion(params) and compensation.mode == "reference-node":
        return "displacement.h5"
    return "compensated.h5"


def identification_plan(displacement_path, params):
    """Whether the motion of a displacement product is long enough to identify with
    ``params`` (:func:`vibroelasto.pipeline.plan.identification_plan`, from its frames and
    frame rate)."""
    from vibroelasto.pipeline.plan import identification_plan as plan
    from vibroelasto.tracking.product import DisplacementFile

    with DisplacementFile(displacement_path) as src:
        return plan(src.n_frames, frame_rate_hz=src.frame_rate_hz, params=params)


def accepts_keyword(function, name: str) -> bool:
    """Whether ``function`` takes the keyword ``name`` (by name, not through ``**``)."""
    import inspect

    try:
        return name in inspect.signature(function).parameters
    except (TypeError, ValueError):
        return False


def identify(displacement_path, out_path, params, *, provenance: dict, progress=None):
    """Identify the motion of a displacement product with ``params`` (an
    :class:`~vibroelasto.identification.IdentificationParams`) and write ``results.h5``;
    returns the :class:`~vibroelasto.identification.IdentificationResult`, whose
    ``identified_from`` names the product.

    ``progress`` (as for the other stages: None, a bool or a run's
    :class:`~vibroelasto._util.progress.StageProgress`) shows a bar while the method runs;
    where the identification function takes a ``progress`` keyword, it is given a
    ``progress(step, n_steps)`` callable that moves the bar (with an ETA), else the bar
    shows the time spent."""
    from vibroelasto.identification import identify as identify_motion
    from vibroelasto.identification.product import write_results
    from vibroelasto.pipeline.plan import check_node_stride
    from vibroelasto.tracking.product import DisplacementFile, require_frame_rate

    with DisplacementFile(displacement_path) as src:
        require_frame_rate(src, displacement_path)
        motion = src.read()
    check_node_stride(params, motion.displacement_m.shape[2])
    with progress_bar(desc="identify", unit="step", enabled=progress) as bar:
        kw = {"progress": step_callback(bar)} \
            if not bar.disable and accepts_keyword(identify_motion, "progress") else {}
        result = identify_motion(motion, params, **kw)
    result = dataclasses.replace(result, identified_from=Path(displacement_path).name)
    write_results(out_path, result, provenance=provenance)
    return result


def scan_rf_file(folder, product) -> Path:
    """The RF file whose B-mode the images of a scan folder show: ``folder/rf.h5``, or,
    where the pipeline read a native input in place (no ``rf.h5``), the file the product's
    provenance names (``rf_file``), found and still the same (its SHA-256 the product's
    ``input_sha256``); an input error saying what to do otherwise."""
    from vibroelasto.errors import InputError
    from vibroelasto.pipeline.hashing import input_sha256
    from vibroelasto.pipeline.provenance import read_provenance

    folder, product = Path(folder), Path(product)
    if (folder / "rf.h5").is_file():
        return folder / "rf.h5"
    recorded = read_provenance(product) or {}
    rf = str(recorded.get("rf_file", ""))
    if not rf or rf == "rf.h5":
        raise InputError(f"the image command needs rf.h5 beside it in {folder}/ (as "
                         "`vibroelasto run` writes them)", path=product)
    rf = Path(rf)
    if not rf.is_file():
        raise InputError(f"the scan's RF file {rf}, which `vibroelasto run` read in place "
                         "(a native input is not copied into rf.h5), is not there: put it "
                         "back, or rerun `vibroelasto run` on it", path=product)
    if input_sha256(rf) != str(recorded.get("input_sha256", "")):
        raise InputError(f"the scan's RF file {rf} has changed since this product was "
                         "written (its SHA-256 is not the product's input_sha256): rerun "
                         "`vibroelasto run` on it", path=product)
    return rf


def image_sources(path, identify_params=None) -> dict:
    """What the image stage reads, given one product (as ``vibroelasto image`` is):
    ``results.h5`` with ``rf.h5`` and ``displacement.h5`` beside it, or a displacement
    product (``displacement.h5``, ``compensated.h5``) with ``rf.h5`` beside it, whose
    images are the B-mode, displacement and strain alone. Returns the keywords of
    :func:`image` (``results_path``, ``displacement_path``, ``not_identified``) and
    ``needs``, the files that must lie beside ``path``; an input error for any other
    file."""
    from vibroelasto.errors import InputError
    from vibroelasto.identification.product import FORMAT_NAME as RESULTS
    from vibroelasto.io.hdf5 import product_format
    from vibroelasto.tracking.product import FORMAT_NAME as DISPLACEMENT

    path = Path(path)
    fmt = product_format(path)
    if fmt == RESULTS:
        return {"results_path": path, "displacement_path": path.parent / "displacement.h5",
                "not_identified": "", "needs": ("rf.h5", "displacement.h5")}
    if fmt == DISPLACEMENT:
        plan = identification_plan(path, identify_params)
        why = plan.message or ("no elastogram: the input is a displacement product; give "
                               "results.h5 for the elastogram and coherence images")
        return {"results_path": None, "displacement_path": path, "not_identified": why,
                "needs": ("rf.h5",)}
    raise InputError(f"root attribute format={fmt!r}: the image command takes results.h5 "
                     f"(format {RESULTS!r}) or a displacement product such as displacement.h5 "
                     f"(format {DISPLACEMENT!r}), from a scan folder that `vibroelasto run` "
                     "wrote", path=path)


def image(folder, params, *, provenance: dict, config=None, input_path=None, out=None,
          results_path=None, displacement_path=None, plan=None, rf_path=None,
          not_identified: str = "", progress=None) -> dict:
    """Images, ``summary.json`` and ``report.html`` from a scan folder's products
    (``rf.h5``, or ``rf_path``: the native input read in place; ``displacement.h5``,
    ``results.h5``); ``params`` is an :class:`~vibroelasto.pipeline.config.ImageParams`.
    Returns the summary.

    Without identification (``plan`` an :class:`~vibroelasto.pipeline.plan.
    IdentificationPlan` that does not run, or ``not_identified`` a reason), ``results.h5``
    is not read: the images are the B-mode, displacement and strain, and the report says
    why there is no elastogram.
    """
    from vibroelasto.pipeline.imaging import render_scan

    folder = Path(folder)
    if plan is not None and not plan.run:
        not_identified = plan.message
    with progress_bar(desc="image", unit="image", enabled=progress):
        return render_scan(
            folder if out is None else Path(out), params, provenance=provenance,
            config=config, input_path=input_path,
            rf_path=folder / "rf.h5" if rf_path is None else rf_path,
            displacement_path=folder / "displacement.h5"
            if displacement_path is None else displacement_path,
            results_path=None if not_identified else
            folder / "results.h5" if results_path is None else results_path,
            not_identified=not_identified)
