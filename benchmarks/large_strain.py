"""Tracking at large strain: frame pairs of simulated speckle compressed by known amounts,
scored against the construction and without truth.

    .venv/bin/python benchmarks/large_strain.py [--quick] [--option NAME=VALUE ...]

Speckle: point scatterers (60 per mm^2) imaged by a 5 MHz Gaussian pulse (60 % bandwidth)
and a Gaussian beam (0.3 mm standard deviation), 40 MHz sampling, lines 0.2 mm apart
(``tests/tracking/speckle.py``, ``ScattererPhantom``); the post frame holds the same
scatterers with their depths scaled (uniform compression from the probe face by 1, 3 and
5 %) or compressed 5 % around a disc four times stiffer (radius 4 mm, centred), 30 dB SNR.

Per case: RMSE against the imposed displacement (all windows, as the product holds them:
replaced ones included; and the unflagged ones), the flagged share, undetected outliers
(unflagged windows more than a quarter wavelength from the median of the five around
them along the line, ``quality.false_peak_mask``; and, against the truth, unflagged
windows more than a quarter wavelength wrong), forward-backward inconsistency (the pair
tracked A->B and B->A, median over the windows unflagged both ways of
``|f(z) + b(z + f(z))|``, in samples) and the time of the two trackings.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.tracking.speckle import (C_M_S, F0_HZ, FS_HZ, GEOMETRY,  # noqa: E402
                                    ScattererPhantom, compression)
from vibroelasto.tracking import TrackingParams, track  # noqa: E402
from vibroelasto.tracking.quality import false_peak_mask  # noqa: E402
from vibroelasto.tracking.track import warm_up  # noqa: E402

DZ = C_M_S / (2 * FS_HZ)
QUARTER_M = 0.25 * C_M_S / F0_HZ


def cases(n_lines, n_samples):
    depth = n_samples * DZ
    mid = 0.5 * (n_lines - 1) * 0.2e-3
    return {"uniform 1 %": compression(0.01), "uniform 3 %": compression(0.03),
            "uniform 5 %": compression(0.05),
            "inclusion 5 %": compression(0.05, inclusion=(mid, 0.5 * depth, 4e-3, 0.25))}


def forward_backward(fwd, bwd):
    """Median over the windows unflagged both ways of |f(z) + b(z + f(z))|, samples."""
    z = fwd.depth_m / DZ
    f, b = fwd.displacement_m[1] / DZ, bwd.displacement_m[1] / DZ
    ok = ~fwd.outlier[1] & ~bwd.outlier[1]
    e = [np.abs(f[i] + np.interp(z + f[i], z, b[i]))[ok[i]] for i in range(len(f))]
    e = np.concatenate(e)
    return float(np.median(e)) if e.size else float("nan")


def score(pre, post, truth_m, params):
    t = time.perf_counter()
    fwd = track(np.stack([pre, post]).astype(np.float32), params=params, **GEOMETRY)
    bwd = track(np.stack([post, pre]).astype(np.float32), params=params, **GEOMETRY)
    elapsed = time.perf_counter() - t
    d, o = fwd.displacement_m[1], fwd.outlier[1]
    err = d - truth_m(fwd.depth_m)
    return {"rmse_um": 1e6 * float(np.sqrt(np.mean(err ** 2))),
            "rmse_unflagged_um": 1e6 * float(np.sqrt(np.mean(err[~o] ** 2))),
            "flagged_pct": 100 * float(o.mean()),
            "undetected_pct": 100 * float(false_peak_mask(fwd.displacement_m[1:],
                                                          fwd.outlier[1:], QUARTER_M).mean()),
            "wrong_unflagged_pct": 100 * float((np.abs(err) > QUARTER_M)[~o].sum() / o.size),
            "fb_median_samples": forward_backward(fwd, bwd), "time_s": elapsed}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="32 lines x 1536 samples")
    ap.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                    help="a TrackingParams field (Python literal)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    import ast
    kw = {k: ast.literal_eval(v) for k, v in (o.split("=", 1) for o in args.option)}
    params = TrackingParams(**kw)
    n_lines, n_samples = (32, 1536) if args.quick else (64, 2048)
    rng = np.random.default_rng(args.seed)
    phantom = ScattererPhantom(n_lines, n_samples, rng)
    pre = phantom.frame(rng=rng, snr_db=30)
    x = phantom.line_positions_m()
    warm_up()
    print(f"{n_lines} lines x {n_samples} samples, options {kw or 'defaults'}")
    for name, u in cases(n_lines, n_samples).items():
        post = phantom.frame(u, rng=rng, snr_db=30)
        s = score(pre, post, lambda z: u(x[:, None], z[None, :])[1], params)
        print(f"  {name:14s} " + ", ".join(f"{k} {v:.3g}" for k, v in s.items()), flush=True)


if __name__ == "__main__":
    main()
