"""The 2-D identification from RF it did not make: continuum scans rendered here, run through
``vibroelasto run`` as a user runs it, scored against this script's own truth.

Generator (nothing imported from vibroelasto)
---------------------------------------------
- Continuum: tests/identification/_q1_continuum.py (plane-strain Kelvin-Voigt, Poisson's
  ratio 0.4995, inertia, density 1000 kg/m^3; Q1-P0 quadrilaterals assembled in numpy, 0.5 mm,
  on a block 100 mm wide and 70 mm deep, fixed bottom, free sides and skin). The probe face,
  38 mm wide, rigid, bonded (or slipping with ``--slip``), moves axially; at each of the
  ``--tones`` frequencies (default 10, evenly spaced 5-25 Hz, off the Welch bins) the block's
  harmonic field is solved for a unit probe motion. Background G = 10/3 kPa (E = 10.0 kPa),
  eta = 2 Pa s; a phantom multiplies both.
- Probe: p(t) = sum_k A cos(w_k t + phi_k), A = ``--amplitude-um`` per tone, random phases;
  the tissue's motion is the fields' sum with the same phasors. Absolute, + into the tissue;
  written as ``/probe_displacement_m`` (without ``--no-record``).
- RF: 40 MHz sampling, c = 1540 m/s, depth 0-42 mm (2183 samples); a 5 MHz Gaussian pulse of
  60 % fractional bandwidth, exp(-t^2 / 2 s^2) cos(2 pi f0 t) in two-way time (from a table
  at 1/64 sample); a Gaussian lateral beam of 1 mm FWHM, cut at 2.5 sigma; 50 scatterers per
  mm^2 (Gaussian amplitudes) at uniform rest positions over the lines' span plus 1.5 mm and
  0-45 mm deep. A scatterer at rest (x, z) echoes at lateral x + u_x and depth z + u_z - p:
  positions from the fields, bilinear between the Q1 nodes (exact for Q1). 128 lines 0.3 mm
  apart. White noise at ``--snr-db`` (30 dB) of the RMS echo; int16 at RMS 3000.
- 500 frames/s for ``--duration`` s (3 s).

Phantoms (``--phantom``): ``inclusion`` (3x, radius 6 mm, centre 20 mm deep), ``soft`` (the same,
0.33x), ``layers`` (3x between 13 and 27 mm).

Scores, from results.h5 against the generator's truth (the image's pixels: elements x lines):
- inclusion: contrast = median inside (within 0.7 r of the centre) over the median of the
  background (beyond r + 3 mm); CNR of log10 as the report's; below / above = the background's
  median deeper than centre + r + 2 mm over the one shallower than centre - r - 2 mm;
- layers: each layer's median (1 mm clear of the faces) scaled once by the best common
  factor against the truth (1 / 3 / 1), and the left half over the right half;
- edge rows: the first and last element rows' medians over the background's interior rows
  (outside the inclusion's rows, or within the same layer);
- E and eta: the background's median of ``/youngs_modulus_pa`` and ``/shear_viscosity_pa_s``
  where written (truth 10.0 kPa, 2 Pa s), with ``scale_source``.

Run: .venv/bin/python benchmarks/continuum_rf.py [--phantom inclusion|soft|layers] [--tmp DIR]
     [--set KEY=VALUE ...] (settings passed to ``vibroelasto run``; default: none, the defaults)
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

import h5py
import numba
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.identification import _q1_continuum as q1  # noqa: E402  (no vibroelasto inside)

FS, F0, BW, C = 40e6, 5e6, 0.6, 1540.0
N_LINES, PITCH = 128, 3e-4
RF_DEPTH, SCAT_DEPTH = 42e-3, 45e-3
BEAM_FWHM, BEAM_CUT = 1e-3, 2.5
DENSITY_MM2 = 50.0
G_BG, ETA_BG, NU = 10e3 / 3, 2.0, q1.NU
RADIUS, CENTRE = 6e-3, 20e-3
LAYER = (13e-3, 27e-3)
TABLE_STEP = 1.0 / 64


def phantom(name):
    if name == "inclusion":
        return q1.inclusion(G_BG, ETA_BG, 3.0, RADIUS, CENTRE)
    if name == "soft":
        return q1.inclusion(G_BG, ETA_BG, 1 / 3, RADIUS, CENTRE)
    return q1.layers(G_BG, ETA_BG, 3.0, *LAYER)


def truth_ratio(name, z, x):
    """The true G / G_background at depths z x laterals x (broadcast)."""
    if name == "layers":
        return np.where((z >= LAYER[0]) & (z < LAYER[1]), 3.0, 1.0) + 0 * x
    inside = x ** 2 + (z - CENTRE) ** 2 <= RADIUS ** 2
    return np.where(inside, 3.0 if name == "inclusion" else 1 / 3, 1.0)


@numba.njit(parallel=True, cache=True)
def _render(out, line_x, sx, stau, amp, lo, hi, table, half, inv_2s2):
    n_lines, n_s = out.shape
    n_tab = table.size
    for li in numba.prange(n_lines):
        row = out[li]
        row[:] = 0.0
        for k in range(lo[li], hi[li]):
            dx = sx[k] - line_x[li]
            wgt = amp[k] * np.exp(-dx * dx * inv_2s2)
            tau = stau[k]
            base = int(np.floor(tau))
            for o in range(-half, half + 1):
                n = base + o
                if n < 0 or n >= n_s:
                    continue
                t = (n - tau + half + 1) / TABLE_STEP
                i = int(t)
                if i < 0 or i >= n_tab - 1:
                    continue
                f = t - i
                row[n] += wgt * (table[i] * (1 - f) + table[i + 1] * f)


def generate(args, rng):
    t0 = time.perf_counter()
    freqs = np.linspace(5.0, 25.0, args.tones)
    fields, z, x = q1.solve(phantom(args.phantom), freqs, h_m=5e-4, bonded=not args.slip,
                            lateral=True)                    # (n_f, 2, nz+1, nx+1), relative
    t_solve = time.perf_counter() - t0
    n_frames = int(round(args.frame_rate * args.duration))
    span = (N_LINES - 1) / 2 * PITCH + 1.5e-3
    n_scat = int(DENSITY_MM2 * (2 * span * 1e3) * (SCAT_DEPTH * 1e3))
    sx0 = np.sort(rng.uniform(-span, span, n_scat))
    sz0 = rng.uniform(0.0, SCAT_DEPTH, n_scat)
    amp = rng.standard_normal(n_scat).astype(np.float64)
    phasor = args.amplitude_um * 1e-6 * np.exp(2j * np.pi * rng.uniform(size=freqs.size))
    # bilinear per scatterer (points, not a grid): (n_f, n_scat) complex for u_x, u_z - p
    from scipy.interpolate import RegularGridInterpolator
    pts = np.column_stack([sz0, sx0])
    cx = np.empty((freqs.size, n_scat), complex)
    cz = np.empty((freqs.size, n_scat), complex)
    for k in range(freqs.size):
        for comp, dst in ((0, cx), (1, cz)):
            f = fields[k, comp]
            dst[k] = (RegularGridInterpolator((z, x), f.real)(pts)
                      + 1j * RegularGridInterpolator((z, x), f.imag)(pts)) * phasor[k]
    line_x = (np.arange(N_LINES) - (N_LINES - 1) / 2) * PITCH
    sigma_b = BEAM_FWHM / (2 * np.sqrt(2 * np.log(2)))
    cut = BEAM_CUT * sigma_b
    lo = np.searchsorted(sx0, line_x - cut - 2e-4)
    hi = np.searchsorted(sx0, line_x + cut + 2e-4)
    dz = C / (2 * FS)
    n_samples = int(np.floor(RF_DEPTH / dz)) + 1
    sig_t = np.sqrt(2 * np.log(2)) / (2 * np.pi * BW * F0 / 2) * FS     # samples
    half = int(np.ceil(4 * sig_t))
    d = np.arange(0, 2 * half + 2 + TABLE_STEP, TABLE_STEP) - (half + 1)
    table = np.exp(-d ** 2 / (2 * sig_t ** 2)) * np.cos(2 * np.pi * F0 / FS * d)
    t = np.arange(n_frames) / args.frame_rate
    w = 2 * np.pi * freqs
    probe = (phasor[:, None] * np.exp(1j * w[:, None] * t)).real.sum(axis=0)
    rf = np.empty((n_frames, N_LINES, n_samples), np.float32)
    frame = np.empty((N_LINES, n_samples))
    for i in range(n_frames):
        e = np.exp(1j * w * t[i])
        ux = (e @ cx).real
        uz = (e @ cz).real                               # relative to the probe already
        _render(frame, line_x, sx0 + ux, (sz0 + uz) / dz, amp, lo, hi, table, half,
                1.0 / (2 * sigma_b ** 2))
        rf[i] = frame
    rms = float(np.sqrt(np.mean(rf[: min(50, n_frames)].astype(np.float64) ** 2)))
    for i in range(0, n_frames, 100):
        rf[i:i + 100] += rng.standard_normal(rf[i:i + 100].shape, np.float32) * (
            rms * 10 ** (-args.snr_db / 20))
    rf *= 3000.0 / rms
    rf = np.clip(np.rint(rf), -32768, 32767).astype(np.int16)
    t_render = time.perf_counter() - t0 - t_solve
    rel_rms = float(np.sqrt(np.mean(np.abs(cz) ** 2) / 2 * freqs.size))
    print(f"{args.phantom}: fields of {freqs.size} tones solved in {t_solve:.0f} s; RF "
          f"{' x '.join(map(str, rf.shape))} rendered in {t_render:.0f} s; probe RMS "
          f"{probe.std() * 1e6:.0f} um, motion relative to it {rel_rms * 1e6:.0f} um RMS",
          flush=True)
    np.savez(args.tmp / f"{args.phantom}{'_slip' if args.slip else ''}_truth.npz",
             frequency_hz=freqs, phasor=phasor)
    return rf, probe, line_x


def write(path, rf, probe, line_x, args):
    tmp = path.with_name(path.name + ".part")
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = "vibroelasto.rf"
        f.attrs["format_version"] = 1
        for k, v in (("sampling_frequency_hz", FS), ("center_frequency_hz", F0),
                     ("speed_of_sound_m_s", C), ("frame_rate_hz", args.frame_rate),
                     ("line_pitch_m", PITCH), ("start_depth_m", 0.0)):
            f.attrs[k] = float(v)
        f.attrs["created_by"] = "benchmarks/continuum_rf.py (not vibroelasto)"
        f.attrs["created_utc"] = time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime())
        f.attrs["source"] = ""
        f.create_dataset("rf", data=rf, chunks=(1,) + rf.shape[1:], fletcher32=True)
        f.create_dataset("lateral_m", data=line_x, fletcher32=True, chunks=True)
        if not args.no_record:
            f.create_dataset("probe_displacement_m", data=probe, fletcher32=True, chunks=True)
    os.replace(tmp, path)


def score(results, name):
    with h5py.File(results, "r") as f:
        arrays = [f[k][...] if k in f else None for k in (
            "relative_stiffness", "element_depth_m", "lateral_m", "youngs_modulus_pa",
            "shear_viscosity_pa_s")]
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
    out = {"method": attrs.get("method"), "scale_source": attrs.get("scale_source"),
           "regularization": attrs.get("regularization")}
    out.update(score_arrays(*arrays, name))
    return out


def score_arrays(rel, z, x, e, eta, name):
    """The scores (module docstring) of an image ``rel`` (n_elements, n_lines) at depths
    ``z`` and lines ``x``, with Young's modulus ``e`` and viscosity ``eta`` (or None)."""
    zz, xx = np.meshgrid(z, x, indexing="ij")
    truth = truth_ratio(name, zz, xx)
    out = {}
    log = np.log10(rel)
    if name == "layers":
        masks = [(zz >= 1e-3) & (zz <= LAYER[0] - 1e-3),
                 (zz >= LAYER[0] + 1e-3) & (zz <= LAYER[1] - 1e-3), zz >= LAYER[1] + 1e-3]
        s = np.exp(np.median(np.log(truth) - np.log(rel)))
        out["layers"] = [float(np.median(rel[mk]) * s) for mk in masks]
        out["left/right"] = float(np.median(rel[:, x < 0]) / np.median(rel[:, x > 0]))
        bg = masks[0] | masks[2]
        interior = masks[0] & (zz > z[0] + 3e-3)
        deep = masks[2] & (zz < z[-1] - 3e-3)
        out["first row/interior"] = float(np.median(rel[0]) / np.median(rel[interior]))
        out["last row/interior"] = float(np.median(rel[-1]) / np.median(rel[deep]))
    else:
        r = np.hypot(xx, zz - CENTRE)
        inside, bg = r <= 0.7 * RADIUS, r >= RADIUS + 3e-3
        mb = np.median(rel[bg])
        out["contrast"] = float(np.median(rel[inside]) / mb)
        lt, lb = log[inside], log[bg]
        out["cnr"] = float(np.sqrt(2 * (lt.mean() - lb.mean()) ** 2 / (lt.var() + lb.var())))
        above = bg & (zz < CENTRE - RADIUS - 2e-3)
        below = bg & (zz > CENTRE + RADIUS + 2e-3)
        out["below/above"] = float(np.median(rel[below]) / np.median(rel[above]))
        out["left/right"] = float(np.median(rel[bg & (xx < 0)]) / np.median(rel[bg & (xx > 0)]))
        interior = bg & (zz > z[0] + 3e-3) & (zz < z[-1] - 3e-3)
        out["first row/interior"] = float(np.median(rel[0]) / np.median(rel[interior]))
        out["last row/interior"] = float(np.median(rel[-1]) / np.median(rel[interior]))
    if e is not None:
        out["E_kPa"] = float(np.median(e[bg]) / 1e3)
        out["eta_Pa_s"] = None if eta is None else float(np.median(eta[bg]))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--phantom", choices=("inclusion", "soft", "layers"), default="inclusion")
    ap.add_argument("--tmp", type=Path, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tones", type=int, default=10)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--frame-rate", type=float, default=500.0)
    ap.add_argument("--amplitude-um", type=float, default=25.0)
    ap.add_argument("--snr-db", type=float, default=30.0)
    ap.add_argument("--slip", action="store_true")
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument("--reuse", action="store_true", help="reuse the scan in --tmp if there")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    tmp = args.tmp or Path(tempfile.mkdtemp(prefix="continuum_rf_"))
    tmp.mkdir(parents=True, exist_ok=True)
    args.tmp = tmp
    tag = f"{args.phantom}{'_slip' if args.slip else ''}"
    scan = tmp / f"{tag}.h5"
    if not (args.reuse and scan.exists()):
        rf, probe, line_x = generate(args, np.random.default_rng(args.seed))
        write(scan, rf, probe, line_x, args)
        del rf
    out = tmp / f"{tag}_run"
    exe = Path(sys.executable).with_name("vibroelasto")
    cmd = [str(exe), "run", str(scan), "--out", str(out), "--no-progress", "--force"]
    for s in args.set:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    print(r.stdout[-3000:], r.stderr[-3000:])
    if r.returncode != 0:
        sys.exit(f"vibroelasto run exited {r.returncode}")
    res = score(out / "results.h5", args.phantom)
    res["run_s"] = round(wall, 1)
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
