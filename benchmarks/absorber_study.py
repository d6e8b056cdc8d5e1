"""What the vibration absorber buys: elastogram quality with each absorber (thesis 5.2.3).

    .venv/bin/python benchmarks/absorber_study.py [--lines 32] [--duration 4] [--fps 200]
        [--tissue chain|fem]

Simulates the three-layer phantom (10 kPa, 30 kPa middle layer from 13 to 27 mm, 10 kPa)
with the same excitation, scatterers and noise (same seed) for each absorber: ``none``,
``passive``, ``dr``, ``pi``, and a clamped probe (no probe motion) as the reference the
thesis compares with. Each scan goes through the default pipeline; the table gives, per
absorber, the RMS probe displacement (truth), the relative-stiffness error of each layer,
the CNR of the stiff layer against the soft background, and the fraction of lost tracking
windows (tracked once more without the pipeline's outlier replacement, so that the
tracker's own losses are counted). Definitions: see the report of any scan (docs/pipeline.md).
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

ABSORBERS = ("none", "passive", "dr", "pi", "clamped")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=32)
    ap.add_argument("--duration", type=float, default=4.0, help="seconds")
    ap.add_argument("--fps", type=float, default=200.0, help="frames per second")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--excitation", choices=("sweep", "tone"), default="sweep",
                    help="5-25 Hz sweep over the scan (default) or a single tone")
    ap.add_argument("--tone-hz", type=float, default=10.0,
                    help="tone frequency (Hz); the active absorbers are tuned to it")
    ap.add_argument("--keep", type=Path, help="keep the scan folders here")
    ap.add_argument("--tissue", choices=("chain", "fem"), default="chain",
                    help="the tissue model (fem: the 2-D continuum, issue 14)")
    args = ap.parse_args()

    import h5py

    from vibroelasto.data import Excitation, simulate_scan
    from vibroelasto.pipeline.config import load_config
    from vibroelasto.pipeline.demo import demo_scan_config
    from vibroelasto.pipeline.runner import run_scan

    tmp = Path(tempfile.mkdtemp(prefix="vibroelasto-absorbers-")) if args.keep is None \
        else args.keep
    rows = []
    try:
        n_frames = int(round(args.duration * args.fps))
        for absorber in ABSORBERS:
            changes = dict(n_lines=args.lines, duration_s=args.duration,
                           frame_rate_hz=args.fps, tissue=args.tissue)
            if args.excitation == "tone":
                changes["excitation"] = Excitation(kind="tone", frequency_hz=args.tone_hz)
            if absorber == "clamped":
                # a still probe has no accelerometer record to simulate
                changes["probe_displacement_m"] = np.zeros(n_frames)
                changes["write_probe_acceleration"] = False
            sc = demo_scan_config(absorber="none" if absorber == "clamped" else absorber,
                                  seed=args.seed, **changes)
            folder = tmp / absorber
            folder.mkdir(parents=True, exist_ok=True)
            t0 = time.perf_counter()
            scan = simulate_scan(sc, folder / "scan.h5", progress=False)
            t1 = time.perf_counter()
            run = run_scan(scan, folder, progress=False)
            # the raw tracker's lost windows: the same scan tracked without replacement
            raw = run_scan(scan, folder / "raw", load_config(
                overrides={"track.replace_outliers": False}), progress=False)
            t2 = time.perf_counter()
            with h5py.File(scan) as f:
                probe = f["truth/probe_displacement_m"][...]
            fig = run["figures"]
            truth = fig["truth"] or {}
            rows.append({"absorber": absorber,
                         "probe_rms_um": float(np.std(probe) * 1e6),
                         "errors": [r["relative_error"] for r in truth.get("regions", [])],
                         "cnr": truth.get("cnr"),
                         "lost": raw["figures"]["tracking"]["lost_window_fraction"],
                         "flagged": fig["tracking"]["lost_window_fraction"],
                         "sim_s": t1 - t0, "run_s": t2 - t1})
            print(f"{absorber}: simulated in {t1 - t0:.1f} s, pipeline {t2 - t1:.1f} s",
                  flush=True)
    finally:
        if args.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)

    exc = "5-25 Hz sweep" if args.excitation == "sweep" else f"{args.tone_hz:g} Hz tone"
    print(f"\nthree-layer phantom, {args.lines} lines, {args.duration:g} s at {args.fps:g} "
          f"frames/s, {exc}, seed {args.seed}; default pipeline (identify: "
          "transfer functions)")
    head = (f"{'absorber':<9s} {'probe RMS':>10s} {'err top':>8s} {'err mid':>8s} "
            f"{'err bottom':>10s} {'CNR':>6s} {'lost windows':>13s} {'flagged':>8s}")
    print(head)
    print("-" * len(head))
    for r in rows:
        e = (r["errors"] + [None] * 3)[:3]
        f = [("n/a" if x is None else f"{x:+.1%}") for x in e]
        cnr = "n/a" if r["cnr"] is None else f"{r['cnr']:.2f}"
        lost = "n/a" if r["lost"] is None else f"{r['lost']:.3%}"
        flagged = "n/a" if r["flagged"] is None else f"{r['flagged']:.2%}"
        print(f"{r['absorber']:<9s} {r['probe_rms_um']:7.1f} um {f[0]:>8s} {f[1]:>8s} "
              f"{f[2]:>10s} {cnr:>6s} {lost:>13s} {flagged:>8s}")
    print("\nerror: median of the scaled estimate over the layer / true value - 1 (one scale "
          "factor for the whole image); CNR = sqrt(2 (m_t - m_b)^2 / (s_t^2 + s_b^2)) of log10 "
          "relative stiffness, stiff layer against the largest soft layer; lost windows: "
          "estimates the tracker flags as outliers (tracked without replacement); flagged: the "
          "same in the default pipeline, which replaces flagged estimates from their "
          "neighbours and so flags more of those that follow.")


if __name__ == "__main__":
    main()
