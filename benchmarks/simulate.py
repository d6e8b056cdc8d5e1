"""Speed and memory of `simulate_scan`: 1000 frames x 128 lines x 4 cm at 40 MHz, 5 MHz.

Target (issue 4): under 30 s on the 2-core development machine, peak memory under 1 GB.
Baseline measured in the same process: writing the same number of int16 frames (random
bytes, no physics) through NativeRFWriter, i.e. the cost of the file alone.

    .venv/bin/python benchmarks/simulate.py [--frames 1000] [--lines 128]
"""
from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # Linux: kB


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--lines", type=int, default=128)
    args = ap.parse_args(argv)

    from vibroelasto.data import RFParams, ScanConfig, named_phantom, simulate_scan
    from vibroelasto.io.native import NativeRFWriter

    rf = RFParams(sampling_frequency_hz=40e6, center_frequency_hz=5e6, depth_m=0.04)
    fps = 100.0
    config = ScanConfig(phantom=named_phantom("three-layer"), duration_s=args.frames / fps,
                        frame_rate_hz=fps, n_lines=args.lines, rf=rf, absorber="pi")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()   # compile the numba kernels (cached after the first run)
        simulate_scan(ScanConfig(n_lines=4, duration_s=0.05, rf=rf), Path(tmp) / "warm.h5",
                      progress=False)
        warm_s = time.perf_counter() - t0
        rss0 = _rss_mb()

        t0, c0 = time.perf_counter(), time.process_time()
        out = simulate_scan(config, Path(tmp) / "scan.h5", progress=False)
        sim_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
        rss1 = _rss_mb()
        size_mb = out.stat().st_size / 1e6

        n_samples = rf.n_samples(0.04)
        meta = dict(sampling_frequency_hz=40e6, center_frequency_hz=5e6, speed_of_sound_m_s=1540,
                    frame_rate_hz=fps, line_pitch_m=3e-4, start_depth_m=0.0)
        block = np.random.default_rng(0).integers(-3000, 3000, (16, args.lines, n_samples),
                                                  dtype=np.int16)
        t0 = time.perf_counter()
        with NativeRFWriter(Path(tmp) / "base.h5", n_frames=args.frames, n_lines=args.lines,
                            n_samples=n_samples, dtype="int16", metadata=meta) as w:
            for first in range(0, args.frames, 16):
                w.write_frames(first, block[:min(16, args.frames - first)])
        base_s = time.perf_counter() - t0

    print(f"scan: {args.frames} frames x {args.lines} lines x {n_samples} samples (int16), "
          f"three-layer phantom, 5-25 Hz sweep, PI absorber; file {size_mb:.0f} MB")
    print(f"simulate_scan: {sim_s:.1f} s wall (target < 30 s), {cpu_s:.1f} s CPU over all "
          f"threads (wall is noisy when other jobs share the cores); numba warm-up {warm_s:.1f} s")
    print(f"baseline (same frames written with no physics): {base_s:.1f} s; "
          f"ratio {sim_s / base_s:.1f}")
    print(f"peak memory (max RSS of the process): {rss1:.0f} MB (target < 1024 MB); "
          f"{rss0:.0f} MB before the scan")
    return 0


if __name__ == "__main__":
    sys.exit(main())
