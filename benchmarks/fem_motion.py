"""Speed and memory of the 2-D continuum's motion (`FEMStepper`), a scan's worth of frames.

Targets (issue 14, 2-core development machine): 32 lines x 2 s x 200 frames/s (1 ms force
steps: 2000 steps) well under 60 s with the assembly and the grid output; 128 lines x 10 s
x 100 frames/s under about 8 minutes and 2 GB. The load is the default 5-25 Hz sweep
(0.5 N over 100 cm^2), streamed 16 frames at a time as the scan does, onto the grid of the
lines x every 0.25 mm of depth. Baselines measured in the same run: the chains of the same
scan (`ChainStepper`, 40 elements per line), and the cost a frequency-domain synthesis
would have (one complex factorisation per frequency bin of the record, timed once).

    .venv/bin/python benchmarks/fem_motion.py [--lines 32] [--duration 2] [--fps 200]
        [--phantom three-layer]
"""
from __future__ import annotations

import argparse
import resource
import time

import numpy as np


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # Linux: kB


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=32)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--fps", type=float, default=200.0)
    ap.add_argument("--phantom", default="three-layer")
    args = ap.parse_args(argv)

    from vibroelasto.data import (ChainStepper, Excitation, RFParams, make_force, named_phantom,
                                  phantom_chains)
    from vibroelasto.data.fem import FEMStepper, _factor

    ph = named_phantom(args.phantom)
    pitch, dt, area = RFParams().line_pitch_m, 1e-3, 1e-2
    q = max(1, int(round(1 / (args.fps * dt))))
    n_steps = int(round(args.duration * args.fps)) * q
    lateral = (np.arange(args.lines) - (args.lines - 1) / 2) * pitch
    depth = np.arange(0.0, ph.depth_m + 1e-12, 0.25e-3)
    force = make_force(Excitation(), n_steps, dt, rng=np.random.default_rng(0)).force_n
    chunk = 16 * q

    t0, c0 = time.perf_counter(), time.process_time()
    st = FEMStepper(ph, aperture_m=args.lines * pitch, dt_s=dt, output_every=q,
                    grid_depth_m=depth, grid_lateral_m=lateral, force_area_m2=area)
    setup_s = time.perf_counter() - t0
    peak_um = 0.0
    for i in range(0, n_steps, chunk):
        u = st.advance(force[i:i + chunk])
        peak_um = max(peak_um, float(np.abs(u.uz_m).max()) * 1e6)
    fem_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    rss = _rss_mb()

    t0 = time.perf_counter()
    ch = phantom_chains(ph, lateral, n_elements=40, column_area_m2=1e-4)
    cs = ChainStepper(ch.mass_kg, ch.damping_n_s_per_m, ch.stiffness_n_per_m, dt, output_every=q)
    per = max(1, chunk // cs.block) * cs.block
    for i in range(0, n_steps, per):
        cs.advance(force[i:i + per] * (1e-4 / area))
    chain_s = time.perf_counter() - t0

    m = st.model
    w = 2 * np.pi * 25.0
    t0 = time.perf_counter()
    _factor(m.stiffness + 1j * w * m.damping - w ** 2 * m.mass)
    bin_s = time.perf_counter() - t0
    n_bins = n_steps // 2

    frames = n_steps // q
    out_mb = 2 * frames * depth.size * args.lines * 8 / 1e6
    print(f"{args.phantom}, {args.lines} lines x {args.duration:g} s x {args.fps:g} frames/s "
          f"({n_steps} steps of 1 ms; grid {depth.size} x {args.lines}):")
    print(f"  mesh: {m.mesh.t.shape[1]} triangles, {m.free.size} unknowns, element "
          f"{m.element_size_m * 1e3:.2f} mm (coarse {m.coarse_element_size_m * 1e3:.2f} mm), "
          f"domain {m.width_m * 1e3:.0f} x {ph.depth_m * 1e3:.0f} mm")
    print(f"  FEM: {fem_s:.1f} s wall ({cpu_s:.1f} s CPU), of which assembly + factorisation + "
          f"grid operator {setup_s:.1f} s; {(fem_s - setup_s) / n_steps * 1e3:.2f} ms per step; "
          f"peak RSS {rss:.0f} MB (streamed; all frames of uz and ux would be {out_mb:.0f} MB); "
          f"peak |uz| {peak_um:.0f} um")
    print(f"  baseline, chains (40 elements per line): {chain_s:.2f} s; FEM / chains = "
          f"{fem_s / chain_s:.0f}")
    print(f"  frequency-domain synthesis instead: {n_bins} bins x {bin_s:.2f} s per complex "
          f"factorisation = {n_bins * bin_s:.0f} s "
          f"(x {n_bins * bin_s / fem_s:.0f} the Newmark run)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
