"""MSD identification end to end: simulated RF through ``vibroelasto run``, against the truth.

Every row starts from an RF file (``rf.h5`` with its ``/truth``) and goes through the
command a user runs, ``vibroelasto run SCAN --out DIR --set 'identify.method="..."'``, with
every other setting at its default; the errors are read from the products it writes
(``summary.json``: stiffness per region after one global scale, as the command prints;
``results.h5``: the damping). Scans (seeded, 32 lines unless said):

- three-layer (1x / 3x / 1x, 13 mm each), PI absorber, 500 frames/s, 4 s, from
  ``vibroelasto simulate`` itself: its default sweep (5-25 Hz over 10 s, so 5-13 Hz in
  these 4 s) and a full 5-25 Hz sweep in the 4 s; with the probe displacement record
  (``--probe-record``), the accelerometer record (``--probe-acceleration``, 0.05 m/s^2 of
  noise) or neither;
- the thesis set-ups of 5.1.4 (6 masses, k/m = 3e5 1/s^2, k/b = 500 1/s, the middle two
  elements twice as stiff, white-noise force to 15 Hz, probe 15 Hz sine of 1 mm and of
  0.2 mm) and 5.2.2 (the same, probe 1 Hz, 1 mm) rendered to RF: a 45 mm column of
  6 elements 7.5 mm long (so k/m = E / (rho L^2) = 3e5 with E = 16.9 kPa), the probe
  motion given, 500 frames/s, 4 s, with the probe record and without it;
- the demo's scan (``vibroelasto demo``: 64 lines, 200 frames/s, 3 s, 5-25 Hz sweep, its
  accelerometer record).

Damping is compared scale-free, as the loss time ``b / k`` of each element (``/damping``
over ``/stiffness``, both relative to ``k_0``) against ``eta / E`` of its region, median
per region.

Run: .venv/bin/python benchmarks/msd_rf.py [--tmp DIR] [--quick]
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vibroelasto.evaluation import find_regions  # noqa: E402

EXE = [sys.executable, "-m", "vibroelasto"]
METHODS = ("msd-ls", "msd-iv", "tf")


def sh(args, **kw):
    r = subprocess.run(EXE + [str(a) for a in args], capture_output=True, text=True, **kw)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, args))} failed ({r.returncode}):\n{r.stderr}")
    return r.stdout


def simulate_cli(path, *extra, lines=32):
    if not path.exists():
        sh(["simulate", "--absorber", "pi", "--frame-rate", 500, "--duration", 4,
            "--lines", lines, "--out", path, *extra])
    return path


def simulate_thesis(path, probe_hz, probe_m, *, lines=32, seed=0, record=True):
    """The thesis's 6-mass chain (5.1.4, 5.2.2) as a layered column rendered to RF."""
    if path.exists():
        return path
    from vibroelasto.data import simulate_scan
    from vibroelasto.data.excitation import Excitation
    from vibroelasto.data.phantom import Layer, Phantom
    from vibroelasto.data.scan import ScanConfig

    L = 7.5e-3
    E = 3e5 * 1000.0 * L * L                       # k/m = E / (rho L^2) = 3e5 1/s^2
    tau = 1 / 500.0                                # k/b = 500 1/s: eta = E tau
    ph = Phantom(name=f"thesis chain, probe {probe_hz:g} Hz {probe_m * 1e3:g} mm",
                 depth_m=6 * L, youngs_modulus_pa=E, viscosity_pa_s=E * tau,
                 layers=(Layer(2 * L, 4 * L, 2 * E, viscosity_pa_s=2 * E * tau),))
    fs, dur = 500.0, 4.0
    t = np.arange(int(fs * dur)) / fs
    cfg = ScanConfig(phantom=ph, n_elements=6, frame_rate_hz=fs, duration_s=dur,
                     n_lines=lines, seed=seed,
                     excitation=Excitation(kind="noise", band_low_hz=0.5, band_high_hz=15.0,
                                           amplitude_n=1.0),
                     probe_displacement_m=probe_m * np.sin(2 * np.pi * probe_hz * t),
                     write_probe_record=record)
    simulate_scan(cfg, path, progress=False)
    return path


def run(scan, out, method):
    if not (out / "summary.json").exists():
        sh(["run", scan, "--out", out, "--set", f'identify.method="{method}"'])
    return out


def errors(scan, out):
    """(stiffness error per region, damping (b/k) error per region, parameters)."""
    fig = json.loads((out / "summary.json").read_text())["figures"]
    k_err = [r["relative_error"] for r in fig["truth"]["regions"]]
    with h5py.File(out / "results.h5") as f, h5py.File(scan) as s:
        params = {k: (v.decode() if isinstance(v, bytes) else v)
                  for k, v in f.attrs.items() if k.startswith("probe_")}
        if "damping" not in f:
            return k_err, None, params
        tau_est = f["damping"][...] / f["stiffness"][...]              # (el, lines)
        el_depth = f["element_depth_m"][...]
        t = s["truth"]
        reg = find_regions(t["relative_modulus"][...], t["depth_m"][...], el_depth)
        tau_chain = t["damping_n_s_per_m"][...] / t["stiffness_n_per_m"][...]
        node_depth = t["node_depth_m"][...]
        tau_true = np.stack([np.interp(el_depth, node_depth, tau_chain[line])
                             for line in range(tau_chain.shape[0])], axis=1)
        b_err = []
        for r in range(len(reg.values)):
            m = reg.labels == r
            b_err.append(float(np.median(tau_est[m]) / np.median(tau_true[m]) - 1))
    return k_err, b_err, params


def pct(v):
    return " / ".join("n/a" if x is None or not np.isfinite(x) else f"{100 * x:+.0f}%"
                      if abs(x) >= 0.095 else f"{100 * x:+.1f}%" for x in v)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tmp", type=Path, default=None)
    ap.add_argument("--quick", action="store_true", help="fewer scans")
    args = ap.parse_args()
    tmp = args.tmp or Path(tempfile.mkdtemp(prefix="msd_rf_"))
    tmp.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    scans = []
    for seed in ((1,) if args.quick else (1, 2)):
        for sweep, flags in (("default sweep (5-13 Hz in 4 s)", []),
                             ("5-25 Hz sweep in 4 s", None)):
            for rec, rflags in (("displacement record", ["--probe-record"]),
                                ("accelerometer record", ["--probe-acceleration"]),
                                ("no record", [])):
                name = f"tl_s{seed}_{'full' if flags is None else 'def'}_{rec.split()[0]}"
                path = tmp / f"{name}.h5"
                if flags is None:
                    if path.exists():
                        pass
                    else:
                        _full_sweep(path, seed, rflags)
                else:
                    simulate_cli(path, "--seed", seed, *rflags)
                scans.append((f"three-layer, PI, {sweep}, seed {seed}", rec, path))
    if not args.quick:
        for label, hz, amp in (("thesis 5.1.4, probe 15 Hz 1 mm", 15.0, 1e-3),
                               ("thesis 5.1.4, probe 15 Hz 0.2 mm", 15.0, 0.2e-3),
                               ("thesis 5.2.2, probe 1 Hz 1 mm", 1.0, 1e-3)):
            path = tmp / f"thesis_{hz:g}_{amp * 1e3:g}.h5"
            simulate_thesis(path, hz, amp)
            scans.append((label, "displacement record", path))
            path = tmp / f"thesis_{hz:g}_{amp * 1e3:g}_norecord.h5"
            simulate_thesis(path, hz, amp, record=False)
            scans.append((label, "no record", path))
        demo = tmp / "demo"
        if not (demo / "simulated_scan.h5").exists():
            sh(["demo", "--out", demo])
        scans.append(("demo (64 lines, 200 frames/s, 3 s)", "accelerometer record",
                      demo / "simulated_scan.h5"))
    print(f"scans simulated in {time.perf_counter() - t0:.0f} s (in {tmp})")
    print()
    print("| scan | probe | method | stiffness per layer | damping b/k per layer | probe model "
          "used | elements |")
    print("|---|---|---|---|---|---|---|")
    for label, rec, path in scans:
        for method in METHODS:
            out = run(path, tmp / f"{path.stem}_{method}", method)
            k_err, b_err, p = errors(path, out)
            el = p.get("element_m")
            print(f"| {label} | {rec} | {method} | {pct(k_err)} | "
                  f"{'-' if b_err is None else pct(b_err)} | {p.get('probe_model', '-')} | "
                  f"{'-' if el is None else f'{float(el) * 1e3:.1f} mm'} |", flush=True)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


def _full_sweep(path, seed, rflags):
    """The three-layer scan of ``vibroelasto simulate`` with the sweep over the scan's 4 s."""
    from vibroelasto.data import simulate_scan
    from vibroelasto.data.excitation import Excitation
    from vibroelasto.data.phantom import named_phantom
    from vibroelasto.data.scan import ScanConfig

    cfg = ScanConfig(phantom=named_phantom("three-layer"), absorber="pi",
                     excitation=Excitation(sweep_s=4.0), duration_s=4.0, frame_rate_hz=500.0,
                     n_lines=32, seed=seed,
                     write_probe_record="--probe-record" in rflags,
                     write_probe_acceleration="--probe-acceleration" in rflags)
    simulate_scan(cfg, path, progress=False)


if __name__ == "__main__":
    main()
