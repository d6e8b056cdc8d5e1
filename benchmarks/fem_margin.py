"""How far the continuum's sides must be: the motion under the probe against margins.

The 2-D continuum (`FEMStepper`) ends laterally `margin_m` beyond each edge of the probe
face. For a laterally unbounded tissue the motion under the probe must not depend on it.
This drives the homogeneous phantom (15 kPa, 30 Pa s, 4 cm) under a 32-line probe with a
5-25 Hz sweep over 3 s (0.5 N over 100 cm^2) and prints the relative RMS difference of
`uz` on the grid under the probe (every 2 mm x every line, every 5 ms) from the widest
domain (12 depths each side, free sides), per second of the sweep, with free and with
absorbing (dashpot) sides.

    .venv/bin/python benchmarks/fem_margin.py [--lines 32] [--duration 3]
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=32)
    ap.add_argument("--duration", type=float, default=3.0)
    args = ap.parse_args(argv)

    from vibroelasto.data import Excitation, RFParams, make_force, named_phantom
    from vibroelasto.data.fem import FEMParams, FEMStepper

    ph = named_phantom("homogeneous")
    dt, pitch = 1e-3, RFParams().line_pitch_m
    n = int(round(args.duration / dt))
    force = make_force(Excitation(sweep_s=args.duration), n, dt,
                       rng=np.random.default_rng(0)).force_n
    grid = dict(grid_depth_m=np.linspace(0, ph.depth_m, 21),
                grid_lateral_m=(np.arange(args.lines) - (args.lines - 1) / 2) * pitch)
    depth = ph.depth_m
    cases = [(12, "free")] + [(k, s) for s in ("free", "absorbing") for k in (1, 2, 4, 8)]
    out = {}
    for k, sides in cases:
        t0 = time.perf_counter()
        st = FEMStepper(ph, aperture_m=args.lines * pitch, dt_s=dt, output_every=5,
                        params=FEMParams(margin_m=k * depth, sides=sides), force_area_m2=1e-2,
                        **grid)
        out[(k, sides)] = (st.advance(force).uz_m, st.n_free, time.perf_counter() - t0)
    ref = out[(12, "free")][0]
    per = int(round(1.0 / (5 * dt)))
    print(f"uz under a {args.lines}-line probe, homogeneous phantom, 5-25 Hz sweep over "
          f"{args.duration:g} s; relative RMS difference from 12 depths each side (free):")
    print("  margin    sides      unknowns  time     all    " +
          "  ".join(f"{s:d}-{s + 1:d} s" for s in range(int(args.duration))))
    for (k, sides), (u, n_free, t) in out.items():
        if (k, sides) == (12, "free"):
            continue
        parts = [np.sqrt(np.mean((u[i:i + per] - ref[i:i + per]) ** 2))
                 / np.sqrt(np.mean(ref[i:i + per] ** 2)) for i in range(0, len(u), per)]
        whole = np.sqrt(np.mean((u - ref) ** 2)) / np.sqrt(np.mean(ref ** 2))
        print(f"  {k:2d} depths {sides:10s} {n_free:8d}  {t:5.1f} s  {whole:6.1%}  "
              + "  ".join(f"{p:6.1%}" for p in parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
