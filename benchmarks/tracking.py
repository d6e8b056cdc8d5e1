"""Tracking speed, memory and accuracy figures, with ratios to baselines measured in the
same process.

    .venv/bin/python benchmarks/tracking.py [--quick] [--skip-e2e] [--figure PNG]
    .venv/bin/python benchmarks/tracking.py --only e2e --against ../baseline --rounds 4

Speed: frame pairs per second for frames of 128 lines x 2048 samples (float32), 64-sample
windows at 50 % overlap, full search +-16 samples and guided search +-3, beside a plain
vectorized numpy implementation (one einsum over a strided view, cumulative-sum energies)
and OpenCV matchTemplate run per window. Warm-up (numba compilation) is excluded.
End to end: the ``vibroelasto track`` command on a 1000-frame 128 x 2048 int16 file, its
own tracking time (start-up excluded) and the peak resident memory of its process.
Before and after: ``--against DIR`` measures the speed (and end to end) of this checkout
and of the checkout DIR (e.g. a worktree of the revision before a change), each round in
fresh processes, alternating (this, DIR, this, DIR, ...): on a shared machine the two
then see the same load; best and median over the rounds are printed for each.
Memory: a numpy copy of 64 frames (GB/s, read + write) measured beside, and the rate it
would allow if a pair cost only the read of its new frame: how far from the bandwidth
limit the tracker runs.
Accuracy: the bias of each sub-sample estimator over fractional shifts 0..1 sample, and
the jitter against the Walker-Trahey bound.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# the checkout whose package is measured (``--against`` runs this script on another one)
PACKAGE = Path(os.environ.get("VIBROELASTO_BENCH_PACKAGE", ROOT)).resolve()
sys.path.insert(0, str(PACKAGE))

from tests.tracking.speckle import (BANDWIDTH, C_M_S, F0_HZ, FS_HZ,  # noqa: E402
                                    WarpedSpeckle, shifted_pair)
from vibroelasto.tracking import TrackingParams, track  # noqa: E402
from vibroelasto.tracking import _kernels as K  # noqa: E402
from vibroelasto.tracking.track import FrameTracker  # noqa: E402

DZ = C_M_S / (2 * FS_HZ)
W, STEP, N_LINES, N_SAMPLES = 64, 32, 128, 2048
GEOMETRY = {"sampling_frequency_hz": FS_HZ, "speed_of_sound_m_s": C_M_S}


def frame_tracker(params, n_lines, n_samples):
    """A FrameTracker of the measured checkout (checkouts before version 0.1.0's renaming
    call the sample grid fs_hz and c_m_per_s)."""
    try:
        return FrameTracker(params, n_lines, n_samples, **GEOMETRY)
    except TypeError:
        return FrameTracker(params, n_lines, n_samples, fs_hz=FS_HZ, c_m_per_s=C_M_S)


def numpy_pair(pre, post, half):
    """Plain vectorized NCC full search: one einsum over a strided view, cumulative-sum
    energies, parabolic refinement. Returns the shift of every window (samples)."""
    n = pre.shape[1]
    starts = np.arange(half, n - W - half + 1, STEP)
    a = np.lib.stride_tricks.sliding_window_view(pre, W, axis=1)[:, starts]
    a = a - a.mean(axis=-1, keepdims=True)
    ea = np.einsum("lwi,lwi->lw", a, a)
    seg = np.lib.stride_tricks.sliding_window_view(post, W + 2 * half, axis=1)[:, starts - half]
    b = np.lib.stride_tricks.sliding_window_view(seg, W, axis=2)        # (l, w, lags, W)
    num = np.einsum("lwi,lwki->lwk", a, b, optimize=False)
    cs = np.concatenate([np.zeros((post.shape[0], 1)), np.cumsum(post, axis=1)], axis=1)
    cs2 = np.concatenate([np.zeros((post.shape[0], 1)), np.cumsum(post.astype(np.float64) ** 2,
                                                                 axis=1)], axis=1)
    p = starts[:, None] - half + np.arange(2 * half + 1)[None, :]
    sb = cs[:, p + W] - cs[:, p]
    eb = cs2[:, p + W] - cs2[:, p] - sb * sb / W
    rho = num / np.sqrt(np.maximum(ea[..., None] * eb, 1e-30))
    k = np.clip(np.argmax(rho, axis=-1), 1, 2 * half - 1)
    r0 = np.take_along_axis(rho, k[..., None], -1)[..., 0]
    rm = np.take_along_axis(rho, k[..., None] - 1, -1)[..., 0]
    rp = np.take_along_axis(rho, k[..., None] + 1, -1)[..., 0]
    return k - half + 0.5 * (rm - rp) / np.minimum(rm - 2 * r0 + rp, -1e-12)


def opencv_pair(pre, post, half):
    """OpenCV matchTemplate (TM_CCOEFF_NORMED) per window, integer peak + parabola."""
    try:
        import cv2
    except ImportError:
        raise ImportError("the OpenCV baseline needs the bench extra: "
                          "pip install -e '.[bench]'") from None

    n = pre.shape[1]
    out = []
    for li in range(pre.shape[0]):
        for s in range(half, n - W - half + 1, STEP):
            r = cv2.matchTemplate(post[li:li + 1, s - half:s + W + half],
                                  pre[li:li + 1, s:s + W], cv2.TM_CCOEFF_NORMED)[0]
            k = min(max(int(np.argmax(r)), 1), 2 * half - 1)
            den = r[k - 1] - 2 * r[k] + r[k + 1]
            out.append(k - half + (0.5 * (r[k - 1] - r[k + 1]) / den if den < 0 else 0.0))
    return np.array(out)


def moving_frames(n_frames, rng, *, n_lines=N_LINES, n_samples=N_SAMPLES, snr_db=30):
    """Frames of a medium vibrated by the probe: 1 mm at 15 Hz, 500 frames/s; tissue
    motion relative to the probe grows linearly with depth (-probe displacement at the
    bottom)."""
    ws = WarpedSpeckle(n_lines, n_samples, rng)
    z = np.clip(ws.fine_z, 0, n_samples) / n_samples
    frames = np.empty((n_frames, n_lines, n_samples), np.float32)
    for k in range(n_frames):
        probe = 1e-3 * np.sin(2 * np.pi * 15 * k / 500)
        frames[k] = ws.frame(-probe / DZ * z[None, :], rng, snr_db=snr_db)
    return frames


def rate(fn, frames, min_s=1.0, group=10):
    """Frame pairs per second of ``fn(pre, post)`` over consecutive pairs (the frames are
    one period of the motion, so the pair (last, first) is consecutive too), timed in
    groups of ``group`` pairs for at least ``min_s`` seconds.

    Returns (best, median) over the groups: on a machine shared with other work the
    best group is the rate at a quiet moment, the median the typical one."""
    fn(frames[0], frames[1])        # warm-up
    rates, t_start, i = [], time.perf_counter(), 0
    while True:
        t0 = time.perf_counter()
        for _ in range(group):
            i += 1
            fn(frames[(i - 1) % len(frames)], frames[i % len(frames)])
        rates.append(group / (time.perf_counter() - t0))
        if time.perf_counter() - t_start >= min_s and len(rates) >= 3:
            return max(rates), float(np.median(rates))


def tracker_fn(guided, frames, block=16):
    """A callable tracking the next ``block`` frames of the (periodic) sequence, the way
    the streaming tracker does (one kernel call per block of frames)."""
    p = TrackingParams(window_m=W * DZ, overlap=0.5, search_m=16 * DZ, guided=guided,
                       guided_m=3 * DZ)
    t = frame_tracker(p, frames.shape[1], frames.shape[2])
    t.start(frames[0])
    out = t.new_outputs(block)
    idx = {"i": 1}

    def fn():
        i = idx["i"]
        sel = np.arange(i, i + block) % len(frames)
        t.step_block(frames[sel], *out)
        idx["i"] = i + block
    return fn


def rate_blocks(fn, block, min_s):
    """(best, median) frame pairs per second over calls of ``fn`` (``block`` pairs each);
    the frame gather (a copy) is included."""
    fn()
    rates, t_start = [], time.perf_counter()
    while True:
        t0 = time.perf_counter()
        fn()
        rates.append(block / (time.perf_counter() - t0))
        if time.perf_counter() - t_start >= min_s and len(rates) >= 3:
            return max(rates), float(np.median(rates))


PERIOD = 100      # frames: 3 periods of 15 Hz at 500 frames/s, so frame 100 = frame 0


def copy_bandwidth(frames, min_s=1.0):
    """(best, median) GB/s of a numpy copy of 64 frames (64 MiB of float32, more than the
    caches hold): bytes read plus bytes written per second, the memory-bandwidth limit of
    this machine as one thread of numpy sees it."""
    src = np.concatenate([frames] * (-(-64 // len(frames))))[:64]
    dst = np.empty_like(src)
    np.copyto(dst, src)
    rates, t_start = [], time.perf_counter()
    while True:
        t0 = time.perf_counter()
        np.copyto(dst, src)
        rates.append(2 * src.nbytes / (time.perf_counter() - t0) / 1e9)
        if time.perf_counter() - t_start >= min_s and len(rates) >= 3:
            return max(rates), float(np.median(rates))


def memory_line(res, frames) -> str:
    """The tracker's rates against the memory bound: each pair must at least read its new
    frame (the previous one is the last pair's) and write its outputs."""
    pair_bytes = frames[0].nbytes
    best, med = res["copy_gbs"]
    bound = best * 1e9 / pair_bytes
    parts = [f"{name} {res[name][0] * pair_bytes / 1e9:.2f} GB/s ({res[name][0] / bound:.1%})"
             for name in ("guided", "full") if name in res]
    return (f"  memory: numpy copy {best:.1f} GB/s ({med:.1f}); one {pair_bytes / 2**20:.0f} MiB "
            f"frame read per pair bounds the rate at {bound:.0f} pairs/s; the tracker reads "
            + ", ".join(parts))


def speed(args, frames):
    import numba

    res = {}
    short = 1.0 if args.quick else 3.0
    res["numpy"] = rate(lambda a, b: numpy_pair(a, b, 16), frames, short, group=3)
    import importlib.util

    # OpenCV is the bench extra's; without it the numpy baseline stands alone (said so)
    has_cv2 = importlib.util.find_spec("cv2") is not None
    if has_cv2:
        res["opencv"] = rate(lambda a, b: opencv_pair(a, b, 16), frames, short, group=1)
    for name, guided in (("full", False), ("guided", True)):
        res[name] = rate_blocks(tracker_fn(guided, frames), 16, short)
        threads = numba.get_num_threads()
        numba.set_num_threads(1)         # one thread: the per-core rate
        res[name + "_1thread"] = rate_blocks(tracker_fn(guided, frames), 16, short)
        numba.set_num_threads(threads)
    res["copy_gbs"] = copy_bandwidth(frames, short)
    print("speed, 128 lines x 2048 samples float32, 64-sample windows, 50 % overlap, frame "
          "pairs/s in memory, best (median) over groups of pairs:")
    print(f"  numpy einsum full +-16   {res['numpy'][0]:8.1f} ({res['numpy'][1]:.1f})")
    if has_cv2:
        print(f"  OpenCV per window +-16   {res['opencv'][0]:8.1f} ({res['opencv'][1]:.1f})")
    else:
        print("  OpenCV per window +-16   not measured: cv2 is not installed "
              "(pip install -e '.[bench]')")
    for name, lab in (("full", "full search +-16"), ("guided", "guided +-3")):
        b, m = res[name]
        print(f"  vibroelasto {lab:13s}{b:8.1f} ({m:.1f})   best x{b / res['numpy'][0]:.1f} "
              + (f"numpy, x{b / res['opencv'][0]:.1f} OpenCV; " if has_cv2 else "numpy; ")
              + f"median x{m / res['numpy'][1]:.1f} "
              f"numpy; 1 thread {res[name + '_1thread'][0]:.1f} ({res[name + '_1thread'][1]:.1f})")
    print(memory_line(res, frames))
    print(f"  (numba threads: {numba.get_num_threads()}, load average "
          f"{os.getloadavg()[0]:.2f} at the end)")
    return res


def end_to_end(args, res, base):
    """The track command on a 1000-frame int16 file: its tracking rate and peak RSS."""
    from vibroelasto.io.native import NativeRFWriter

    n_frames = 200 if args.quick else 1000
    period = PERIOD
    meta = dict(sampling_frequency_hz=FS_HZ, center_frequency_hz=F0_HZ,
                speed_of_sound_m_s=C_M_S, frame_rate_hz=500.0, line_pitch_m=3e-4,
                start_depth_m=0.0)
    scale = 8000 / np.abs(base).max()
    with tempfile.TemporaryDirectory(dir=args.tmp) as tmp:
        rf = Path(tmp) / "scan.h5"
        with NativeRFWriter(rf, n_frames=n_frames, n_lines=N_LINES, n_samples=N_SAMPLES,
                            dtype="int16", metadata=meta) as w:
            for i in range(0, n_frames, period):
                w.write_frames(i, base[:min(period, n_frames - i)] * scale)
        for flags in ([], ["--no-guided"]):
            cmd = [sys.executable, "-c", "import sys; from vibroelasto.cli import main; "
                   "sys.exit(main())", "track", str(rf), "--out", str(Path(tmp) / "d.h5"),
                   "--window-mm", str(W * DZ * 1e3), "--overlap", "0.5", "--search-mm",
                   str(16 * DZ * 1e3), "--guided-mm", str(3 * DZ * 1e3), "--json",
                   # replacement on, as the default is now (a flag every version takes)
                   "--replace-outliers", "--no-progress", *flags]
            runs = [json.loads(_run(cmd)) for _ in range(args.e2e_runs)]
            rates = sorted(r["frame_pairs_per_s"] for r in runs)
            s = max(runs, key=lambda r: r["frame_pairs_per_s"])
            rss_mb = max(r["peak_rss_mb"] for r in runs)        # measured by the command
            name = "e2e_full" if flags else "e2e_guided"
            res[name] = s["frame_pairs_per_s"]
            res[name + "_rss_mb"] = rss_mb
            med = float(np.median(rates))
            print(f"end to end ({'full' if flags else 'guided'}), vibroelasto track on "
                  f"{n_frames} x {N_LINES} x {N_SAMPLES} int16: {rates[-1]:.0f} frame pairs/s "
                  f"best of {len(rates)}, median {med:.0f} (best x"
                  f"{rates[-1] / res['numpy'][0]:.1f} numpy best, median x"
                  f"{med / res['numpy'][1]:.1f} numpy median), tracking {s['tracking_s']:.2f} "
                  f"s, peak RSS {rss_mb:.0f} MB, outliers {100 * s['outlier_fraction']:.3f} %")


def _run(cmd):
    proc = subprocess.run(cmd, capture_output=True,
                          env=dict(os.environ, PYTHONPATH=str(PACKAGE)))
    if proc.returncode:
        raise RuntimeError(proc.stderr.decode())
    return proc.stdout.decode()


def bias(args, figure):
    """Mean error of each estimator at fractional shifts 0..1 sample (noise-free speckle)."""
    rng = np.random.default_rng(2)
    shifts = np.linspace(0, 1, 21)
    n_lines = 32 if args.quick else 128
    curves = {}
    for est in ("parabolic", "cosine", "sinc"):
        p = TrackingParams(window_m=W * DZ, search_m=16 * DZ, guided=False, subsample=est)
        curves[est] = []
        for d in shifts:
            a, b = shifted_pair((n_lines, N_SAMPLES), d, np.random.default_rng(rng.integers(1 << 30)))
            r = track(np.stack([a, b]).astype(np.float32), **GEOMETRY, params=p)
            curves[est].append(float((r.displacement_m[1, :, 2:-2] / DZ - d).mean()))
    print(f"bias (mean error, samples) over {len(shifts)} shifts, 5 MHz, 60 % bandwidth, 40 MHz:")
    for est, c in curves.items():
        print(f"  {est:9s} max |bias| {np.max(np.abs(c)):.5f}")
    if figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from vibroelasto._util.atomic import atomic_path

        fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
        for est, c in curves.items():
            ax.plot(shifts, c, marker="o", ms=3, label=est)
        ax.axhspan(-0.005, 0.005, color="0.9", label="target |bias| < 0.005")
        ax.set_xlabel("imposed shift (samples)")
        ax.set_ylabel("mean error (samples)")
        ax.set_title("Sub-sample estimator bias, 64-sample windows, speckle")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        with atomic_path(figure) as tmp:
            fig.savefig(tmp, format="png")
        plt.close(fig)
        print(f"  figure: {figure}")
    return curves


def walker_trahey_samples(rho, snr):
    """Walker-Trahey jitter bound, in samples, for a 64-sample window."""
    t = W / FS_HZ
    var = 3 / (2 * F0_HZ ** 3 * np.pi ** 2 * t * (BANDWIDTH ** 3 + 12 * BANDWIDTH)) * (
        (1 / rho ** 2) * (1 + 1 / snr ** 2) ** 2 - 1)
    return np.sqrt(var) * FS_HZ


def jitter(args):
    n_lines = 64 if args.quick else 256
    print("jitter (RMS error) vs the Walker-Trahey bound, 64-sample windows:")
    for snr_db in (30, 10):
        rng = np.random.default_rng(3)
        d = rng.uniform(0, 1, n_lines)
        a, b = shifted_pair((n_lines, N_SAMPLES), d, rng, snr_db=snr_db)
        p = TrackingParams(window_m=W * DZ, search_m=16 * DZ, guided=False)
        r = track(np.stack([a, b]).astype(np.float32), **GEOMETRY, params=p)
        err = r.displacement_m[1, :, 2:-2] / DZ - d[:, None]
        rho = float(r.correlation[1, :, 2:-2].mean())
        snr = 10 ** (snr_db / 20)
        # the bound holds for jitter, not false peaks: those (further than half an RF
        # period, fs / (2 f0) = 4 samples) are counted apart
        false = np.abs(err) > FS_HZ / (2 * F0_HZ)
        rms = float(np.sqrt((err[~false] ** 2).mean()))
        for lab, rr in (("measured rho", rho), ("rho = 1", 1.0)):
            bound = walker_trahey_samples(rr, snr)
            print(f"  {snr_db} dB: RMS {rms:.4f} samples, bound ({lab} {rr:.4f}) "
                  f"{bound:.4f}, ratio {rms / bound:.2f}; false peaks "
                  f"{100 * false.mean():.2f} %")


def speed_json(args):
    """One round of :func:`against`: the in-memory rates (and one end-to-end run per
    search mode unless ``--skip-e2e``) of this process's package, as JSON on stdout."""
    frames = moving_frames(PERIOD, np.random.default_rng(0))
    short = 1.0 if args.quick else 3.0
    res = {name: rate_blocks(tracker_fn(guided, frames), 16, short)
           for name, guided in (("full", False), ("guided", True))}
    # the numpy baseline: the same in both checkouts, so it shows the load of the round
    res["numpy"] = rate(lambda a, b: numpy_pair(a, b, 16), frames, short, group=3)
    res["copy_gbs"] = copy_bandwidth(frames, short)
    if not args.skip_e2e:
        import contextlib
        import io

        args.e2e_runs = 1
        with contextlib.redirect_stdout(io.StringIO()):
            end_to_end(args, res, frames)
    print(json.dumps(res))


def against(args):
    """This checkout and ``args.against``, alternating round by round (fresh processes)."""
    roots = {"this": PACKAGE, "against": Path(args.against).resolve()}
    runs = {k: [] for k in roots}
    for r in range(args.rounds):
        for label, root in roots.items():
            cmd = [sys.executable, str(Path(__file__).resolve()), "--speed-json"]
            cmd += ["--quick"] * args.quick + ["--skip-e2e"] * (
                args.skip_e2e or args.only == "speed")
            cmd += ["--tmp", args.tmp] if args.tmp else []
            env = dict(os.environ, VIBROELASTO_BENCH_PACKAGE=str(root))
            out = subprocess.run(cmd, capture_output=True, env=env)
            if out.returncode:
                raise RuntimeError(out.stderr.decode())
            runs[label].append(json.loads(out.stdout.decode().splitlines()[-1]))
            print(f"  round {r + 1} {label:7s} " + ", ".join(
                f"{k} {v[0] if isinstance(v, list) else v:.0f}"
                for k, v in runs[label][-1].items() if not k.endswith("rss_mb")), flush=True)
    print(f"frame pairs/s over {args.rounds} alternating rounds, best (median); in memory: "
          "per round the best and median group (load average "
          f"{os.getloadavg()[0]:.2f} at the end):")
    for label, root in roots.items():
        parts = []
        for key in ("guided", "full", "e2e_guided", "e2e_full", "numpy", "copy_gbs"):
            if key not in runs[label][0]:
                continue
            v = [r[key] for r in runs[label]]
            best = max(x[0] if isinstance(x, list) else x for x in v)
            med = float(np.median([x[1] if isinstance(x, list) else x for x in v]))
            parts.append(f"{key} {best:.0f} ({med:.0f})")
        print(f"  {label:7s} {root}: " + ", ".join(parts))
        ratio = {k: float(np.median([r[k][1] / r["numpy"][1] for r in runs[label]]))
                 for k in ("guided", "full")}
        print(f"          median of the rounds' median ratios to numpy: guided "
              f"x{ratio['guided']:.1f}, full x{ratio['full']:.1f}")
    last = runs["this"][-1]
    print(memory_line(last, moving_frames(1, np.random.default_rng(0))))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames, for a smoke run")
    ap.add_argument("--skip-e2e", action="store_true", help="no 1000-frame file run")
    ap.add_argument("--only", choices=("speed", "e2e", "bias", "jitter"))
    ap.add_argument("--figure", type=Path, help="write the bias curves to this PNG")
    ap.add_argument("--tmp", default=None, help="folder for the temporary RF file")
    ap.add_argument("--e2e-runs", type=int, default=3,
                    help="runs of the command per search mode (best and median printed)")
    ap.add_argument("--against", metavar="DIR",
                    help="also measure the checkout DIR, alternating with this one "
                         "(speed, and end to end unless --skip-e2e or --only speed)")
    ap.add_argument("--rounds", type=int, default=4, help="alternating rounds of --against")
    ap.add_argument("--speed-json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    K.warm_up()
    if args.speed_json:
        return speed_json(args)
    if args.against:
        return against(args)
    res = {}
    if args.only in (None, "speed", "e2e"):
        frames = moving_frames(PERIOD, np.random.default_rng(0))
        res = speed(args, frames)
        if not args.skip_e2e and args.only in (None, "e2e"):
            end_to_end(args, res, frames)
        del frames
    if args.only in (None, "bias"):
        bias(args, args.figure)
    if args.only in (None, "jitter"):
        jitter(args)


if __name__ == "__main__":
    main()
