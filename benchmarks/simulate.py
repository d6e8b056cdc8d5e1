"""Speed and memory of `simulate_scan`: 1000 frames x 128 lines x 4 cm at 40 MHz, 5 MHz.

Target (issue 4): under 30 s on the 2-core development machine, peak memory under 1 GB.
Baseline measured in the same process: writing the same number of int16 frames (random
bytes, no physics) through NativeRFWriter, i.e. the cost of the file alone.

Also the RF of 2-D (axial + lateral) motion (issue 14): `RFRenderer.frames_field` over the
same frames and lines in chunks of 16, against the column renderer (`RFRenderer.frames`)
on the same axial motion in the same run (target: 400 frames x 32 lines well under 20 s).

And the whole scan of the 2-D continuum (issue 14, `tissue="fem"`): `--fem` simulates the
inclusion phantom, 2 s at 200 frames/s on 32 lines (target under 60 s, bar 120 s) and
10 s at 100 frames/s on 128 lines (target under 10 minutes and 2 GB; the second with
`--fem-full`), against the chain scan of the same configuration in the same run.

    .venv/bin/python benchmarks/simulate.py [--frames 1000] [--lines 128] [--fem [--fem-full]]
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


def _render_2d(rf, n_lines: int, n_frames: int, chunk: int = 16):
    """Seconds to render ``n_frames`` frames of ``n_lines`` lines in chunks of ``chunk``:
    ``(frames_field, frames)``. The axial motion is a 10 Hz standing wave of 0.1 mm at the
    skin, 0 at the bottom, seen by both renderers; the field adds a lateral shear of
    30 um; the probe moves by 50 um at 10 Hz; 200 frames/s."""
    from vibroelasto.data import RFRenderer, make_scatterers

    depth, n_nodes = 0.04, 40
    sc = make_scatterers(rf, n_lines=n_lines, tissue_depth_m=depth,
                         rng=np.random.default_rng(0), lateral_rng=np.random.default_rng(1))
    n_samples = rf.n_samples(depth)
    chain = RFRenderer(rf, sc, node_spacing_m=depth / n_nodes, n_nodes=n_nodes,
                       n_samples=n_samples)
    field = RFRenderer(rf, sc, n_samples=n_samples)
    grid_depth = np.linspace(0.0, depth, n_nodes + 1)          # the chain's nodes + bottom
    grid_lateral = np.linspace(-0.5, 0.5, 33) * n_lines * rf.line_pitch_m
    shape = np.cos(np.pi / 2 * grid_depth / depth)
    field_s = chain_s = 0.0
    for first in range(-chunk, n_frames, chunk):   # the first chunk compiles and is not timed
        t = (max(first, 0) + np.arange(min(chunk, n_frames - max(first, 0)))) / 200.0
        phase = np.sin(2 * np.pi * 10 * t)
        uz = 1e-4 * phase[:, None, None] * shape[None, :, None] * np.ones(grid_lateral.size)
        ux = 3e-5 * np.cos(2 * np.pi * 10 * t)[:, None, None] * (grid_depth / depth)[:, None] * \
            np.ones(grid_lateral.size)
        nodes = np.repeat(uz[:, :n_nodes, :1].transpose(0, 2, 1), n_lines, axis=1)
        probe = 5e-5 * phase
        t0 = time.perf_counter()
        field.frames_field(uz, ux, grid_depth, grid_lateral, probe, first_frame=max(first, 0))
        t1 = time.perf_counter()
        chain.frames(nodes, probe, first_frame=max(first, 0))
        if first >= 0:
            field_s += t1 - t0
            chain_s += time.perf_counter() - t1
    return field_s, chain_s


def _fem_rows(full: bool) -> int:
    """The continuum's scans beside the chain's, each in a fresh process (its peak memory
    its own): wall seconds and peak RSS."""
    import subprocess

    exe = str(Path(sys.executable).with_name("vibroelasto"))
    sizes = [(32, 2.0, 200.0)] + ([(128, 10.0, 100.0)] if full else [])
    with tempfile.TemporaryDirectory() as tmp:
        for lines, duration, fps in sizes:
            row = {}
            for tissue in ("chain", "fem"):
                cmd = ["/usr/bin/time", "-f", "%M %e", exe, "simulate", "--tissue", tissue,
                       "--phantom", "inclusion", "--absorber", "pi", "--duration",
                       str(duration), "--frame-rate", str(fps), "--lines", str(lines),
                       "--seed", "8", "--out", str(Path(tmp) / f"{tissue}.h5")]
                done = subprocess.run(cmd, check=True, capture_output=True, text=True)
                kb, wall = done.stderr.strip().splitlines()[-1].split()
                row[tissue] = (float(wall), float(kb) / 1024.0)
            (fw, fm), (cw, cm) = row["fem"], row["chain"]
            print(f"FEM scan {lines} lines x {duration:g} s x {fps:g} frames/s (inclusion, PI): "
                  f"{fw:.1f} s, peak {fm:.0f} MB; chain scan of the same: {cw:.1f} s, "
                  f"{cm:.0f} MB; ratio {fw / cw:.1f}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--lines", type=int, default=128)
    ap.add_argument("--fem", action="store_true", help="only the continuum's rows")
    ap.add_argument("--fem-full", action="store_true",
                    help="with --fem: also 128 lines x 10 s x 100 frames/s (minutes)")
    args = ap.parse_args(argv)
    if args.fem:
        return _fem_rows(args.fem_full)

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
    field_s, chain_s = _render_2d(rf, args.lines, args.frames)

    print(f"scan: {args.frames} frames x {args.lines} lines x {n_samples} samples (int16), "
          f"three-layer phantom, 5-25 Hz sweep, PI absorber; file {size_mb:.0f} MB")
    print(f"simulate_scan: {sim_s:.1f} s wall (target < 30 s), {cpu_s:.1f} s CPU over all "
          f"threads (wall is noisy when other jobs share the cores); numba warm-up {warm_s:.1f} s")
    print(f"baseline (same frames written with no physics): {base_s:.1f} s; "
          f"ratio {sim_s / base_s:.1f}")
    print(f"peak memory (max RSS of the process): {rss1:.0f} MB (target < 1024 MB); "
          f"{rss0:.0f} MB before the scan")
    print(f"RF of 2-D motion (frames_field, {args.frames} frames x {args.lines} lines, chunks "
          f"of 16): {field_s:.1f} s wall; column renderer (frames) on the same axial motion: "
          f"{chain_s:.1f} s; ratio {field_s / chain_s:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
