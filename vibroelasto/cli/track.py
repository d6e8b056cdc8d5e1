"""``vibroelasto track``: RF file -> displacement.h5."""
from __future__ import annotations

import resource
import sys
import time
from pathlib import Path

from vibroelasto.cli._common import print_json
from vibroelasto.errors import ConfigError


def register(sub) -> None:
    from vibroelasto.tracking.params import TrackingParams

    d = TrackingParams()
    p = sub.add_parser(
        "track", help="axial displacement of every window of every line (displacement.h5)",
        description="Track the axial displacement of every window of every A-line of an RF "
                    "file (any supported format) with windowed normalized cross-correlation "
                    "and write displacement.h5 (displacement relative to frame 0, positive "
                    "away from the probe, peak correlation, outlier flags). Frames are "
                    "streamed in blocks, so memory does not grow with the number of frames.")
    p.add_argument("rf_file", type=Path, metavar="RF_FILE")
    p.add_argument("--out", type=Path, required=True, help="the displacement.h5 to write")
    p.add_argument("--window-mm", type=float, default=d.window_m * 1e3,
                   help="correlation window length, mm (default %(default)g)")
    p.add_argument("--overlap", type=float, default=d.overlap,
                   help="fraction of a window shared with the next, in [0, 1) "
                        "(default %(default)g)")
    p.add_argument("--search-mm", type=float, default=d.search_m * 1e3,
                   help="full-search half-range around the predicted displacement, mm "
                        "(default %(default)g)")
    p.add_argument("--max-search-mm", type=float, default=d.max_search_m * 1e3,
                   help="largest half-range the search widens to, mm (default %(default)g)")
    p.add_argument("--guided-mm", type=float, default=d.guided_m * 1e3,
                   help="guided-search half-range, mm (default %(default)g)")
    p.add_argument("--no-guided", action="store_true",
                   help="full search for every window (slower)")
    p.add_argument("--subsample", choices=("sinc", "cosine", "parabolic", "none"),
                   default=d.subsample, help="sub-sample estimator (default %(default)s)")
    p.add_argument("--mode", choices=("accumulate", "reference"), default=d.mode,
                   help="frame-to-frame with accumulation, or against frame 0 "
                        "(default %(default)s)")
    p.add_argument("--min-correlation", type=float, default=d.min_correlation,
                   help="flag estimates whose peak correlation is below this "
                        "(default %(default)g)")
    p.add_argument("--replace-outliers", action="store_true",
                   help="replace flagged estimates from their neighbours (still flagged)")
    p.add_argument("--chunk-frames", type=int, default=d.chunk_frames,
                   help="frames read per block (default %(default)d)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="machine-readable summary on stdout")
    p.set_defaults(handler=_track)


def params_from_args(args):
    from vibroelasto.tracking.params import TrackingParams

    try:
        return TrackingParams(
            window_m=args.window_mm * 1e-3, overlap=args.overlap,
            search_m=args.search_mm * 1e-3,
            max_search_m=max(args.max_search_mm, args.search_mm) * 1e-3,
            guided=not args.no_guided, guided_m=args.guided_mm * 1e-3,
            subsample=args.subsample, mode=args.mode, min_correlation=args.min_correlation,
            replace_outliers=args.replace_outliers, chunk_frames=args.chunk_frames)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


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
    from vibroelasto.tracking.product import DisplacementWriter
    from vibroelasto.io.hdf5 import provenance_attrs
    from vibroelasto.io.readers import read_rf
    from vibroelasto.tracking import _kernels
    from vibroelasto.tracking.track import _depth, iter_track_scan, scan_tracker

    params = params_from_args(args)
    with read_rf(args.rf_file) as scan:
        tracker = scan_tracker(scan, params)
        _kernels.warm_up()      # loads the compiled kernels (start-up, not tracking time)
        t0 = time.perf_counter()
        with DisplacementWriter(args.out, n_frames=scan.n_frames,
                                depth_m=_depth(tracker.grid, scan.start_depth_m),
                                time_s=scan.time_s, lateral_m=scan.lateral_positions_m,
                                frame_rate_hz=scan.frame_rate_hz, params=params,
                                probe_displacement_m=scan.probe_displacement_m,
                                provenance=provenance_attrs(scan.source)) as w:
            corr_sum = 0.0
            for first, disp, corr, out, rep in iter_track_scan(
                    scan, params, progress=False if args.no_progress else None,
                    tracker=tracker):
                w.write_block(first, disp, corr, out, rep)
                corr_sum += float(corr.sum(dtype="float64"))
        elapsed = time.perf_counter() - t0
        n_pairs = scan.n_frames - 1
        c = tracker.counts
        n_est = max(c["estimates"], 1)
        g = tracker.grid
        summary = {
            "input": str(args.rf_file), "output": str(args.out),
            "n_frames": scan.n_frames, "n_lines": scan.n_lines, "n_windows": g.n_windows,
            "window_samples": g.window, "step_samples": g.step,
            "search_samples": g.half, "guided_samples": g.guided_half,
            "subsample": params.subsample, "mode": params.mode,
            "mean_correlation": (corr_sum - scan.n_lines * g.n_windows) / n_est,
            "outlier_fraction": c["outliers"] / n_est,
            "recovered_fraction": c["recovered"] / n_est,
            "zero_variance_windows": c["zero_variance"],
            "tracking_s": elapsed, "frame_pairs_per_s": n_pairs / elapsed if elapsed else None,
            "peak_rss_mb": _peak_rss_mb(),
        }
    if args.json:
        print_json(summary)
    else:
        print(f"{args.out}: {scan.n_frames} frames x {scan.n_lines} lines x {g.n_windows} "
              f"windows ({g.window} samples, step {g.step}); {params.mode}, "
              f"{'guided' if params.guided else 'full'} search, {params.subsample}")
        print(f"  mean correlation {summary['mean_correlation']:.3f}, outliers "
              f"{100 * summary['outlier_fraction']:.2f} %, recovered "
              f"{100 * summary['recovered_fraction']:.2f} %")
        print(f"  tracked in {elapsed:.2f} s ({summary['frame_pairs_per_s']:.0f} frame pairs/s)")
    return 0
