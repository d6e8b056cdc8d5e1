"""``vibroelasto track``: RF file -> displacement.h5 (the pipeline's track stage)."""
from __future__ import annotations

import argparse
import resource
import sys
from pathlib import Path

from vibroelasto._util.outputs import escape_controls
from vibroelasto.cli._common import (SettingFlag, add_crop_arguments, add_reader_arguments,
                                     add_setting_flags, crop_overrides,
                                     check_out_file, config_arguments, load_config_from_args,
                                     open_scan, print_json, setting_overrides)

#: Shorthands for [track] settings; the defaults shown are the schema's.
FLAGS = (
    SettingFlag("--window-mm", "window_m", "correlation window length, mm", scale=1e-3,
                metavar="MM"),
    SettingFlag("--overlap", "overlap", "fraction of a window shared with the next, in [0, 1)",
                metavar="FRACTION"),
    SettingFlag("--search-mm", "search_m", "full-search half-range around the predicted "
                "displacement, mm", scale=1e-3, metavar="MM"),
    SettingFlag("--max-search-mm", "max_search_m", "largest half-range the search widens to, "
                "mm", scale=1e-3, metavar="MM"),
    SettingFlag("--guided-mm", "guided_m", "guided-search half-range, mm", scale=1e-3,
                metavar="MM"),
    SettingFlag("--min-correlation", "min_correlation", "flag estimates whose peak "
                "correlation is below this", metavar="RHO"),
    SettingFlag("--chunk-frames", "chunk_frames", "frames read per block", type=int,
                metavar="N"),
)


#: Each command's line in the top-level --help.
HELP = {"track": "axial displacement of every window of every line (displacement.h5)"}


def register(sub) -> None:
    from vibroelasto.tracking.params import ESTIMATORS, MODES, TrackingParams

    d = TrackingParams()
    p = sub.add_parser(
        "track", help=HELP["track"],
        description="Track the axial displacement of every window of every A-line of an RF "
                    "file (any supported format) with windowed normalized cross-correlation "
                    "and write displacement.h5 (displacement relative to frame 0, positive "
                    "away from the probe, peak correlation, outlier flags). Frames are "
                    "streamed in blocks, so memory does not grow with the number of frames. "
                    "The same stage as in `vibroelasto run`, with the same [track] settings "
                    "(`vibroelasto config --dump-defaults`); a flag is the --set of its key.")
    p.add_argument("rf_file", type=Path, metavar="RF_FILE")
    p.add_argument("--out", type=Path, required=True, help="the displacement.h5 to write")
    add_setting_flags(p, "track", FLAGS, d)
    p.add_argument("--guided", action=argparse.BooleanOptionalAction, default=None,
                   help="prior-guided search; --no-guided: full search for every window "
                        f"(slower) (default {'on' if d.guided else 'off'}; track.guided)")
    p.add_argument("--subsample", choices=tuple(ESTIMATORS),
                   help=f"sub-sample estimator (default {d.subsample}; track.subsample)")
    p.add_argument("--mode", choices=MODES,
                   help="frame-to-frame with accumulation, or against frame 0 "
                        f"(default {d.mode}; track.mode)")
    p.add_argument("--replace-outliers", action=argparse.BooleanOptionalAction, default=None,
                   help="replace flagged estimates from their neighbours (still flagged in "
                        f"/outlier) (default {'on' if d.replace_outliers else 'off'}; "
                        "track.replace_outliers)")
    config_arguments(p)
    add_reader_arguments(p)
    add_crop_arguments(p)
    p.set_defaults(handler=_track)


def track_overrides(args) -> dict:
    """The ``track.KEY`` settings the flags give (SI units). A search range above the
    largest one (of the configuration without the flags) raises that too, as the flag
    always did."""
    extra = setting_overrides(args, "track", FLAGS)
    for key in ("guided", "subsample", "mode", "replace_outliers"):
        if getattr(args, key) is not None:
            extra[f"track.{key}"] = getattr(args, key)
    if "track.search_m" in extra and "track.max_search_m" not in extra:
        largest = load_config_from_args(args).track.max_search_m
        extra["track.max_search_m"] = max(extra["track.search_m"], largest)
    return extra


def _peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MB: VmHWM on Linux (which, unlike
    ru_maxrss, does not carry the parent's memory over a fork and exec)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0 * 1024.0) if sys.platform == "darwin" else rss / 1024.0


def _track(args) -> int:
    from vibroelasto._util.outputs import printable
    from vibroelasto.io.hdf5 import provenance_attrs
    from vibroelasto.pipeline import stages

    from vibroelasto.io.container import settle_unstated
    from vibroelasto.io.sidecar import unstated_allowed

    check_out_file(args, rf=args.rf_file, example="displacement.h5")
    config = load_config_from_args(args, {**track_overrides(args), **crop_overrides(args)})
    params = config.track
    # the displacement needs neither the centre frequency nor the frame rate: a file that
    # does not state them is tracked (the one estimated, the other counting frames)
    with unstated_allowed():
        opened = open_scan(args.rf_file, args, config)
    with opened as raw:
        scan = config.ingest.crop(settle_unstated(raw))
        for note in scan.defaults_used:
            if "estimated" in note or "not stated" in note:
                print(escape_controls(f"{args.rf_file}: {note}"), file=sys.stderr)
        for note in scan.notes:
            if note.startswith("geometry="):
                print(escape_controls(f"{args.rf_file}: warning: {note.split('=', 1)[1]}"),
                      file=sys.stderr)
        report = stages.track(scan, args.out, params,
                              provenance=provenance_attrs(printable(scan.source)),
                              progress=args.progress,
                              frame_rate_stated="frame_rate_hz=unstated" not in raw.defaults_used)
    c, g, elapsed = report.counts, report.grid, report.tracking_s
    n_est = max(c["estimates"], 1)
    summary = {
        "input": str(args.rf_file), "output": str(args.out),
        "n_frames": report.n_frames, "n_lines": report.n_lines, "n_windows": g.n_windows,
        "window_samples": g.window, "step_samples": g.step,
        "search_samples": g.half, "guided_samples": g.guided_half,
        "subsample": params.subsample, "mode": params.mode,
        "replace_outliers": params.replace_outliers,
        "mean_correlation": report.mean_correlation,
        "outlier_fraction": c["outliers"] / n_est,
        "recovered_fraction": c["recovered"] / n_est,
        "zero_variance_windows": c["zero_variance"],
        "tracking_s": elapsed,
        "frame_pairs_per_s": (report.n_frames - 1) / elapsed if elapsed else None,
        "peak_rss_mb": _peak_rss_mb(),
        "quality": report.quality.as_dict(),
    }
    if args.json:
        print_json(summary)
    else:
        print(f"{args.out}: {report.n_frames} frames x {report.n_lines} lines x {g.n_windows} "
              f"windows ({g.window} samples, step {g.step}); {params.mode}, "
              f"{'guided' if params.guided else 'full'} search, {params.subsample}")
        print(f"  mean correlation {summary['mean_correlation']:.3f}, outliers "
              f"{100 * summary['outlier_fraction']:.2f} %"
              f"{' (replaced, still flagged)' if params.replace_outliers else ''}, recovered "
              f"{100 * summary['recovered_fraction']:.2f} %")
        q = report.quality.as_dict()
        print(f"  quality without truth: flagged {100 * q['flagged_fraction']:.2f} %, false "
              f"peaks {100 * q['false_peak_fraction']:.2f} % of the unflagged (more than "
              f"{q['false_peak_threshold_m'] * 1e6:.0f} um, a quarter wavelength, from the "
              f"median of their five neighbours), unflagged mean correlation "
              f"{q['unflagged_mean_correlation']:.3f}")
        print(f"  lateral shift of the image from frame 0: up to "
              f"{q['lateral_shift_max_m'] * 1e3:.3g} mm (phase correlation every "
              f"{q['lateral_stride_frames']} frames, least peak {q['lateral_correlation_min']:.2f})")
        print(f"  forward-backward: RMS {q['forward_backward_rms_m'] * 1e6:.2f} um, "
              f"{100 * q['forward_backward_inconsistent_fraction']:.2f} % beyond a quarter "
              f"wavelength; correlation after warping {q['warped_correlation_mean']:.3f} "
              f"({q['consistency_pairs']} frame pairs)")
        print(f"  tracked in {elapsed:.2f} s ({summary['frame_pairs_per_s']:.0f} frame pairs/s)")
    return 0
