"""The identification on continua: TF (and MSD) from RF through ``vibroelasto simulate`` and
``vibroelasto run``, on 2-D finite-element phantoms (``--tissue fem``) beside their 1-D chain
twins (``--tissue chain``, the same phantom, excitation, probe and seed).

    .venv/bin/python benchmarks/continuum.py [--lines 64] [--duration 2] [--method tf|msd-iv|fem]
        [--line-average N]

Printed per scan: the simulation's time, the error of each truth region of the report (the
region's median relative stiffness against its true relative modulus), the CNR (target
region against the background region), the contrast (target over background, estimated
and true), and the lateral spread: the RMS over each region's element rows of the standard
deviation across lines of log10(relative stiffness) (0 for an image without stripes;
0.1 is a factor 1.26 from line to line).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

EXE = str(Path(sys.executable).with_name("vibroelasto"))


def _run(args):
    subprocess.run([EXE, *args], check=True, stdout=subprocess.DEVNULL)


def lateral_spread(results: Path, regions) -> list[float]:
    with h5py.File(results, "r") as f:
        rel = f["relative_stiffness"][...]
        z = f["element_depth_m"][...]
    out = []
    for r in regions:
        lo, hi = r["depth_range_m"]
        rows = np.log10(np.clip(rel[(z >= lo) & (z <= hi)], 1e-6, None))
        out.append(float(np.sqrt(np.mean(np.std(rows, axis=1) ** 2))) if rows.size else np.nan)
    return out


def centre_ratio(results: Path, rf: Path, phantom: str, background: float) -> float:
    """The relative stiffness at the element nearest the first inclusion's centre, scaled
    as the report scales the image (``evaluation.best_scale``), over the background
    region's scaled estimate (NaN for a phantom without inclusions)."""
    from vibroelasto.data import load_phantom
    from vibroelasto.data.phantom import named_phantom
    from vibroelasto.evaluation import best_scale, find_regions

    inc = (load_phantom(phantom) if phantom.endswith(".toml") else named_phantom(phantom)).inclusions
    if not inc:
        return float("nan")
    with h5py.File(results, "r") as f:
        rel = f["relative_stiffness"][...]
        z, x = f["element_depth_m"][...], f["lateral_m"][...]
    with h5py.File(rf, "r") as f:
        truth, truth_z = f["truth/relative_modulus"][...], f["truth/depth_m"][...]
    scale = best_scale(rel, find_regions(truth, truth_z, z))
    c = inc[0]
    return float(scale * rel[np.argmin(np.abs(z - c.depth_m)), np.argmin(np.abs(x - c.lateral_m))]
                 / background)


def scan(tmp: Path, phantom: str, tissue: str, args) -> dict:
    stem = Path(phantom).stem
    rf = tmp / f"{stem}-{tissue}.h5"
    t0 = time.perf_counter()
    _run(["simulate", "--tissue", tissue, "--phantom", phantom, "--absorber", "pi",
          "--duration", str(args.duration), "--frame-rate", str(args.frame_rate), "--lines",
          str(args.lines), "--seed", str(args.seed), "--out", str(rf)])
    t_sim = time.perf_counter() - t0
    out = tmp / f"{stem}-{tissue}"
    t0 = time.perf_counter()
    _run(["run", str(rf), "--out", str(out), "--set", f"identify.method={args.method}",
          *(["--set", f"identify.tf.line_average={args.line_average}"]
            if args.line_average else [])])
    t_run = time.perf_counter() - t0
    s = json.loads((out / "summary.json").read_text())["figures"]["truth"]
    regions = s["regions"]
    spread = lateral_spread(out / "results.h5", regions)
    bg, tg = regions[s["background_region"]], regions[s["target_region"]]
    centre = centre_ratio(out / "results.h5", rf, phantom, bg["estimated"])
    return {"sim_s": t_sim, "centre": centre, "run_s": t_run, "regions": regions, "spread": spread, "cnr": s["cnr"],
            "contrast": tg["estimated"] / bg["estimated"],
            "true_contrast": tg["true_relative_modulus"] / bg["true_relative_modulus"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lines", type=int, default=64)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--frame-rate", type=float, default=200.0)
    ap.add_argument("--seed", type=int, default=8)
    ap.add_argument("--method", default="tf")
    ap.add_argument("--line-average", type=int, default=0,
                    help="identify.tf.line_average: lines either side averaged (TF)")
    ap.add_argument("--phantoms", nargs="+", default=["three-layer", "inclusion"],
                    help="built-in names or phantom TOML files")
    ap.add_argument("--tissues", nargs="+", default=["chain", "fem"], choices=("chain", "fem"))
    args = ap.parse_args(argv)
    print(f"input: RF simulated by `vibroelasto simulate` ({args.lines} lines, "
          f"{args.duration:g} s at {args.frame_rate:g} frames/s, PI absorber, seed "
          f"{args.seed}), identified by `vibroelasto run` (method {args.method}, "
          f"line_average {args.line_average})")
    with tempfile.TemporaryDirectory() as d:
        for phantom in args.phantoms:
            for tissue in args.tissues:
                r = scan(Path(d), phantom, tissue, args)
                regs = "; ".join(
                    f"{g['true_relative_modulus']:g}x at {g['depth_range_m'][0] * 1e3:.0f}-"
                    f"{g['depth_range_m'][1] * 1e3:.0f} mm: {100 * g['relative_error']:+.1f} % "
                    f"(spread {sp:.3f})" for g, sp in zip(r["regions"], r["spread"]))
                centre = "" if not np.isfinite(r["centre"]) else \
                    f", at the inclusion's centre {r['centre']:.2f}"
                print(f"{Path(phantom).stem:12s} {tissue:5s} simulated in {r['sim_s']:5.1f} s, run in "
                      f"{r['run_s']:5.1f} s; contrast {r['contrast']:.2f} (true "
                      f"{r['true_contrast']:g}){centre}, CNR {r['cnr']:.2f}; {regs}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
