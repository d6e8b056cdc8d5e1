"""End-to-end pipeline speed and memory, and batch throughput with 2 workers against 1.

    .venv/bin/python benchmarks/pipeline.py [--frames 1000] [--lines 128] [--batch-scans 4]

1. Simulates a three-layer scan of 1000 frames x 128 lines x 2048 samples (int16, 40 MHz,
   5 MHz; the simulation is not timed), then runs ``vibroelasto run`` on it in a child
   process and prints the wall time, the time of each stage and the child's peak resident
   memory. Target on the 2-core reference machine: under 20 s and under 1 GB.
2. Runs ``vibroelasto batch`` over ``--batch-scans`` copies of a smaller scan (300 frames x
   64 lines) with ``--executor processes --workers 1`` and then ``--workers 2`` (fresh output
   folders, so nothing is skipped) and prints scans per minute and the ratio.
"""
from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def simulate(path, *, frames, lines, frame_rate_hz=500.0, samples=2048, seed=7):
    from vibroelasto.data import Excitation, RFParams, ScanConfig, named_phantom, simulate_scan

    rf = RFParams()
    depth = (samples - 0.5) * rf.axial_step_m
    duration = frames / frame_rate_hz
    cfg = ScanConfig(phantom=named_phantom("three-layer"), absorber="pi",
                     excitation=Excitation(sweep_s=duration), duration_s=duration,
                     frame_rate_hz=frame_rate_hz, n_lines=lines, seed=seed,
                     rf=RFParams(depth_m=depth))
    t0 = time.perf_counter()
    simulate_scan(cfg, path, progress=False)
    return time.perf_counter() - t0


def cli(*args) -> tuple[dict, float]:
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "vibroelasto", *map(str, args), "--json",
                          "--no-progress"], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode not in (0,):
        sys.exit(f"vibroelasto {' '.join(map(str, args))} failed ({res.returncode}):\n"
                 f"{res.stderr}")
    return json.loads(res.stdout), wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--lines", type=int, default=128)
    ap.add_argument("--batch-scans", type=int, default=4)
    ap.add_argument("--skip-batch", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="vibroelasto-bench-"))
    try:
        scan = tmp / "scan.h5"
        sim_s = simulate(scan, frames=args.frames, lines=args.lines)
        from vibroelasto.io import read_rf

        with read_rf(scan) as s:
            shape = s.shape
        print(f"scan {shape[0]} frames x {shape[1]} lines x {shape[2]} samples "
              f"({scan.stat().st_size / 1e6:.0f} MB, simulated in {sim_s:.1f} s, not timed)")
        run, wall = cli("run", scan, "--out", tmp / "run")
        peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        print(f"pipeline end to end: {wall:.1f} s wall (child process, imports included), "
              f"{run['elapsed_s']:.1f} s in run_scan; peak RSS {peak_mb:.0f} MB")
        for name, st in run["stages"].items():
            print(f"  {name:<11s} {st['elapsed_s']:7.2f} s")
        verdict = "meets" if wall < 20 and peak_mb < 1024 else "MISSES"
        print(f"target < 20 s and < 1024 MB: {verdict} "
              f"(time {wall / 20:.2f} x target, memory {peak_mb / 1024:.2f} x target)")
        rerun, wall2 = cli("run", scan, "--out", tmp / "run")
        print(f"rerun with every stage current (skipped): {wall2:.1f} s wall")

        if args.skip_batch:
            return
        small = tmp / "small.h5"
        simulate(small, frames=300, lines=64, seed=8)
        inputs = tmp / "inputs"
        inputs.mkdir()
        for i in range(args.batch_scans):
            shutil.copy(small, inputs / f"scan{i}.h5")
        rates = {}
        for workers in (1, 2):
            summary, wall = cli("batch", inputs, "--out", tmp / f"batch{workers}",
                                "--executor", "processes", "--workers", workers)
            if summary["n_ok"] != args.batch_scans:
                sys.exit(f"batch with {workers} worker(s): {summary}")
            rates[workers] = args.batch_scans / wall * 60
            print(f"batch of {args.batch_scans} scans (300 frames x 64 lines), {workers} "
                  f"worker(s): {wall:.1f} s, {rates[workers]:.1f} scans/min")
        print(f"throughput 2 workers / 1 worker: {rates[2] / rates[1]:.2f}x")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
