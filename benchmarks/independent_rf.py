"""MSD and TF identification on RF that vibroelasto did not make: an independent cross-check.

This script simulates tissue, renders RF and writes ``rf.h5`` with its own code (NumPy,
SciPy, h5py; the chain integrator ``simulate_chain`` of ``tests/identification/_chain.py``,
which imports nothing from vibroelasto). vibroelasto is only run, as a user runs it:
``vibroelasto run SCAN --out DIR --set 'identify.method="M"'`` for M in msd-iv, msd-ls and
tf, every other setting at its default. The errors are computed here from ``results.h5``
against this script's own truth.

Physics of the generator
------------------------
- Tissue, per line: a 1-D chain of 40 masses 1 mm apart (rest depths 0..39 mm, node 0 at
  the skin); element i joins node i to node i+1 and the last one ties node 39 to a fixed
  boundary at 40 mm. Column area A = 1 cm^2, density 1000 kg/m^3, so every node has mass
  rho A L = 0.1 g (L = 1 mm). Young's modulus 15 kPa, three times that in the layer
  13.33-26.67 mm; element stiffness k = A / integral(dz / E) over the element (E A / L where
  the element lies in one layer; the two elements that straddle a face are the series
  combination of their two parts). Kelvin-Voigt damping b = k x 2 ms in every element.
- Force on node 0: a linear sweep 5-25 Hz over the whole scan (``scipy.signal.chirp``,
  starting at zero force), held constant over steps of an eighth of the frame interval and
  integrated exactly (matrix exponential of the zero-order-hold system) from rest; the
  motion is scaled so that the skin moves 0.2 mm RMS.
- Probe (hand-held, independent of the chain): p(t) = 0.3 mm sin(2 pi 1.7 t) + 0.05 mm
  sin(2 pi 11 t) + 0.02 mm sin(2 pi 19 t), absolute, + into the tissue.
- RF: 40 MHz sampling, c = 1540 m/s, samples from depth 0 to 42 mm; a 5 MHz Gaussian-
  modulated pulse of 60 % fractional bandwidth (-6 dB of the spectrum), exp(-t^2 /
  (2 sigma^2)) cos(2 pi f0 t) in two-way time. Per line its own scatterers, 15 per axial
  resolution cell (the pulse envelope's -6 dB length in depth, 0.23 mm), Gaussian
  amplitudes, rest depths uniform in [0, 40 mm). A scatterer at rest depth z moves by u(z),
  the linear interpolation of the chain's node displacements (0 at the boundary), and echoes
  at depth z + u(z) - p(t) from the moving probe face. Every echo is the analytic pulse
  evaluated at the samples within +-2 pulse lengths of its exact (unrounded) delay (the
  envelope there is 2^-16, -96 dB, 56 dB below the noise). No beam: lines independent, all
  lines the same chain motion. White electronic noise at 40 dB SNR (RMS over the tissue's
  0-40 mm); int16 (signal RMS 3000).
- 16 lines, 500 frames/s, 4 s (2000 frames); one seed for everything.

Three scan variants, the same RF: ``displacement`` writes ``/probe_displacement_m`` (the
probe motion, exact), ``disp+accel`` also ``/probe_acceleration_m_s2`` (its exact second
derivative plus white noise of 0.05 m/s^2 RMS), ``no record`` neither. No ``/truth``.

Rows of the table: scan variant x method. Regions are the three layers; an element counts
for a layer when both its nodes (``/node_depth_m``, converted to rest depth) lie in it.
Stiffness: ``/relative_stiffness`` scaled once per results file by exp(median over the
elements of all three regions and all lines of log(truth) - log(estimate)), then per region
median(estimate) x scale / truth - 1 (truth 1 / 3 / 1). Damping: median over a region of
``/damping / /stiffness`` (the loss time b/k) against 2 ms, as a relative error (TF writes no
damping by default). ``probe`` is the root attribute ``probe_model``, ``element``
the median node spacing; ``converged`` counts ``/line_converged`` lines (MSD).

Run: .venv/bin/python benchmarks/independent_rf.py [--tmp DIR] [--seed N]
(about 2 minutes on 2 cores; DIR keeps the scans and every run's products,
e.g. DIR/disp+accel_tf/elastogram.png).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
from scipy import signal

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.identification._chain import simulate_chain  # noqa: E402  (no vibroelasto inside)

METHODS = ("msd-iv", "msd-ls", "tf")
VARIANTS = ("displacement", "disp+accel", "no record")


@dataclass(frozen=True)
class Setup:
    """The generator's set-up (SI units); the module docstring says what each part is."""
    n_nodes: int = 40
    node_spacing_m: float = 1e-3
    area_m2: float = 1e-4
    density_kg_m3: float = 1000.0
    modulus_pa: float = 15e3
    layer_m: tuple = (0.04 / 3, 0.08 / 3)
    layer_ratio: float = 3.0
    loss_time_s: float = 2e-3
    sweep_hz: tuple = (5.0, 25.0)
    skin_rms_m: float = 0.2e-3
    substeps: int = 8
    probe_m_hz: tuple = ((0.3e-3, 1.7), (0.05e-3, 11.0), (0.02e-3, 19.0))
    accel_noise_m_s2: float = 0.05
    fs_hz: float = 40e6
    f0_hz: float = 5e6
    fractional_bandwidth: float = 0.6
    c_m_s: float = 1540.0
    rf_depth_m: float = 42e-3
    scatterers_per_cell: float = 15.0
    stencil_cells: float = 2.0
    snr_db: float = 40.0
    rf_rms: float = 3000.0          # int16 units
    n_lines: int = 16
    line_pitch_m: float = 3e-4
    frame_rate_hz: float = 500.0
    duration_s: float = 4.0

    @property
    def boundary_m(self):
        return self.n_nodes * self.node_spacing_m

    @property
    def n_frames(self):
        return int(round(self.frame_rate_hz * self.duration_s))

    @property
    def dz_m(self):                  # depth per sample
        return self.c_m_s / (2 * self.fs_hz)

    @property
    def sigma_s(self):               # envelope sigma: -6 dB half-width B f0 / 2 of the spectrum
        return np.sqrt(2 * np.log(2)) / (2 * np.pi * self.fractional_bandwidth * self.f0_hz / 2)

    @property
    def cell_m(self):                # -6 dB envelope length in depth
        return 2 * np.sqrt(2 * np.log(2)) * self.sigma_s * self.c_m_s / 2


def chain(s: Setup):
    """Mass (kg), damping (N s/m), stiffness (N/m) per node / element; element i spans
    [i, i+1] node spacings, the last one ending at the boundary."""
    top, bottom = s.layer_m
    edges = np.arange(s.n_nodes + 1) * s.node_spacing_m
    a, b = edges[:-1], edges[1:]
    stiff_len = np.clip(np.minimum(b, bottom) - np.maximum(a, top), 0, None)
    compliance = ((b - a - stiff_len) / s.modulus_pa
                  + stiff_len / (s.layer_ratio * s.modulus_pa)) / s.area_m2  # integral dz/(E A)
    k = 1.0 / compliance
    m = np.full(s.n_nodes, s.density_kg_m3 * s.area_m2 * s.node_spacing_m)
    return m, k * s.loss_time_s, k


def probe(s: Setup, t):
    """Probe displacement (m) and its exact second derivative (m/s^2), + into the tissue."""
    x = sum(a * np.sin(2 * np.pi * f * t) for a, f in s.probe_m_hz)
    acc = sum(-a * (2 * np.pi * f) ** 2 * np.sin(2 * np.pi * f * t) for a, f in s.probe_m_hz)
    return x, acc


def tissue_motion(s: Setup):
    """Absolute node displacements at the frames, (n_frames, n_nodes), metres."""
    dt = 1.0 / (s.frame_rate_hz * s.substeps)
    t = np.arange(s.n_frames * s.substeps) * dt
    force = signal.chirp(t, s.sweep_hz[0], s.duration_s, s.sweep_hz[1], method="linear",
                         phi=-90)                       # sin: zero force at t = 0
    x = simulate_chain(*chain(s), force, dt, every=s.substeps)
    return x * (s.skin_rms_m / x[:, 0].std())           # linear: scale to the skin's RMS


def render(s: Setup, nodes_m, probe_m, rng_scat, rng_noise):
    """RF (n_frames, n_lines, n_samples) int16 and the number of clipped samples."""
    n_samples = int(np.floor(s.rf_depth_m / s.dz_m)) + 1
    n_per = int(round(s.scatterers_per_cell * s.boundary_m / s.cell_m))
    z = rng_scat.uniform(0.0, s.boundary_m, (s.n_lines, n_per))
    amp = rng_scat.standard_normal((s.n_lines, n_per)).astype(np.float32)
    # u(z) = (1 - w) x[i] + w x[i+1] with node n_nodes the boundary (x = 0)
    pos = z / s.node_spacing_m
    i0 = np.minimum(pos.astype(int), s.n_nodes - 1)
    w = pos - i0
    x_aug = np.concatenate([nodes_m, np.zeros((len(nodes_m), 1))], axis=1)
    half = int(np.ceil(s.stencil_cells * s.cell_m / s.dz_m))
    offs = np.arange(-half + 1, half + 1)               # samples floor(tau) + offs
    offs_f = offs.astype(np.float32)
    sig_smp = np.float32(s.sigma_s * s.fs_hz)            # envelope sigma in samples
    omega = np.float32(2 * np.pi * s.f0_hz / s.fs_hz)    # carrier, rad per sample
    pad = half + int(np.ceil(5e-3 / s.dz_m))             # room for echoes beyond [0, 42 mm]
    n_row = n_samples + 2 * pad
    rows = (np.arange(s.n_lines) * n_row)[:, None] + pad
    rf = np.empty((s.n_frames, s.n_lines, n_samples), np.float32)
    for k in range(s.n_frames):
        depth = z + (1 - w) * x_aug[k, i0] + w * x_aug[k, i0 + 1] - probe_m[k]
        tau = depth / s.dz_m                             # exact delay, in samples
        base = np.floor(tau)
        frac = (tau - base).astype(np.float32)
        d = offs_f - frac[..., None]                     # sample minus delay, in samples
        v = amp[..., None] * np.exp(d * d / (-2 * sig_smp ** 2)) * np.cos(omega * d)
        idx = (rows + base.astype(np.int64))[..., None] + offs
        line = np.bincount(idx.ravel(), weights=v.ravel(), minlength=s.n_lines * n_row)
        rf[k] = line.reshape(s.n_lines, n_row)[:, pad:pad + n_samples]
    tissue = np.arange(n_samples) * s.dz_m < s.boundary_m
    rms = float(np.sqrt(np.mean(rf[..., tissue].astype(np.float64) ** 2)))
    noise_rms = rms * 10 ** (-s.snr_db / 20)
    for k in range(0, s.n_frames, 100):                  # blocks: bounded temporaries
        rf[k:k + 100] += rng_noise.standard_normal(rf[k:k + 100].shape, np.float32) * noise_rms
    rf *= s.rf_rms / rms
    clipped = int(np.count_nonzero(np.abs(rf) > 32767))
    return np.clip(np.rint(rf), -32768, 32767).astype(np.int16), clipped


def write_rf(path: Path, s: Setup, rf, records: dict) -> Path:
    """A native rf.h5 (docs/FORMATS.md, format version 1), written with plain h5py into a
    temporary file that is renamed onto ``path``."""
    tmp = path.with_name(path.name + ".part")
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = "vibroelasto.rf"
        f.attrs["format_version"] = 1
        for name, value in (("sampling_frequency_hz", s.fs_hz), ("center_frequency_hz", s.f0_hz),
                            ("speed_of_sound_m_s", s.c_m_s), ("frame_rate_hz", s.frame_rate_hz),
                            ("line_pitch_m", s.line_pitch_m), ("start_depth_m", 0.0)):
            f.attrs[name] = float(value)
        f.attrs["created_by"] = "benchmarks/independent_rf.py (not vibroelasto)"
        f.attrs["created_utc"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        f.attrs["source"] = ""
        f.create_dataset("rf", data=rf, chunks=(1,) + rf.shape[1:], fletcher32=True)
        lateral = (np.arange(s.n_lines) - (s.n_lines - 1) / 2) * s.line_pitch_m
        f.create_dataset("lateral_m", data=lateral, fletcher32=True, chunks=True)
        for name, data in records.items():
            f.create_dataset(name, data=np.asarray(data, np.float64), fletcher32=True,
                             chunks=True)
    os.replace(tmp, path)
    return path


def vibroelasto_run(scan: Path, out: Path, method: str) -> float:
    """The user's command; returns its wall time, s."""
    exe = Path(sys.executable).with_name("vibroelasto")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "vibroelasto"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd + ["run", str(scan), "--out", str(out), "--no-progress",
                              "--set", f'identify.method="{method}"'],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"vibroelasto run {scan} (method {method}) exited {r.returncode}:"
                           f"\n{r.stderr.strip()}")
    return time.perf_counter() - t0


def _attr(f, name):
    v = f.attrs.get(name)
    return v.decode() if isinstance(v, bytes) else v


def errors(results: Path, s: Setup, p0_m: float) -> dict:
    """Per-layer errors of one results.h5 against the generator's truth."""
    bounds = (0.0, *s.layer_m, s.boundary_m)
    truth_k = (1.0, s.layer_ratio, 1.0)
    with h5py.File(results, "r") as f:
        k_rel = f["relative_stiffness"][...]                  # (n_elements, n_lines)
        rest = f["node_depth_m"][...] + p0_m                  # frame 0: u = 0, probe at p0
        tau = f["damping"][...] / f["stiffness"][...] if "damping" in f else None
        out = {"method": _attr(f, "method"), "probe": _attr(f, "probe_model"),
               "element_m": float(np.median(np.diff(f["node_depth_m"][...]))),
               "converged": (f"{int(f['line_converged'][...].sum())}/"
                             f"{f['line_converged'].shape[0]}"
                             if "line_converged" in f else "-")}
    top, bot = rest[:-1], rest[1:]
    regions = [(top >= lo) & (bot <= hi) for lo, hi in zip(bounds[:-1], bounds[1:])]
    truth = np.full(len(top), np.nan)
    for r, m in enumerate(regions):
        truth[m] = truth_k[r]
    with np.errstate(invalid="ignore", divide="ignore"):
        logs = np.log(truth)[:, None] - np.log(np.where(k_rel > 0, k_rel, np.nan))
    scale = float(np.exp(np.nanmedian(logs)))
    out["k_err"] = [float(np.nanmedian(k_rel[m]) * scale / truth_k[r] - 1)
                    for r, m in enumerate(regions)]
    out["b_err"] = (None if tau is None else
                    [float(np.nanmedian(tau[m]) / s.loss_time_s - 1) for m in regions])
    out["n_elements"] = [int(m.sum()) for m in regions]
    return out


def _pct(v):
    return " / ".join("n/a" if not np.isfinite(x) else f"{100 * x:+.1f}%" for x in v)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tmp", type=Path, default=None, help="folder for scans and products")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    tmp = args.tmp or Path(tempfile.mkdtemp(prefix="independent_rf_"))
    tmp.mkdir(parents=True, exist_ok=True)
    s = Setup()
    t0 = time.perf_counter()
    rng_scat, rng_noise, rng_acc = (np.random.default_rng(q)
                                    for q in np.random.SeedSequence(args.seed).spawn(3))
    t = np.arange(s.n_frames) / s.frame_rate_hz
    nodes = tissue_motion(s)
    p, acc = probe(s, t)
    t_sim = time.perf_counter() - t0
    rf, clipped = render(s, nodes, p, rng_scat, rng_noise)
    t_render = time.perf_counter() - t0 - t_sim
    accel_record = acc + s.accel_noise_m_s2 * rng_acc.standard_normal(len(t))
    records = {"displacement": {"probe_displacement_m": p},
               "disp+accel": {"probe_displacement_m": p, "probe_acceleration_m_s2": accel_record},
               "no record": {}}
    scans = {v: write_rf(tmp / f"{v.replace(' ', '_')}.h5", s, rf, records[v]) for v in VARIANTS}
    print(f"chain simulated in {t_sim:.1f} s, RF {' x '.join(map(str, rf.shape))} rendered in "
          f"{t_render:.0f} s ({clipped} samples clipped to int16); skin RMS "
          f"{nodes[:, 0].std() * 1e3:.2f} mm, skin - probe RMS {(nodes[:, 0] - p).std() * 1e3:.2f}"
          f" mm; scans in {tmp}")
    print()
    print("| scan variant | method | stiffness error 1x / 3x / 1x | damping b/k error "
          "(truth 2 ms) | probe used | element | converged | elements per layer | run s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for v in VARIANTS:
        for method in METHODS:
            out = tmp / f"{v.replace(' ', '_')}_{method}"
            wall = vibroelasto_run(scans[v], out, method)
            e = errors(out / "results.h5", s, float(p[0]))
            el = e["element_m"]
            print(f"| {v} | {e['method']} | {_pct(e['k_err'])} | "
                  f"{'-' if e['b_err'] is None else _pct(e['b_err'])} | {e['probe'] or '-'} | "
                  f"{'-' if el is None else f'{float(el) * 1e3:.1f} mm'} | {e['converged']} | "
                  f"{' / '.join(map(str, e['n_elements']))} | {wall:.0f} |", flush=True)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
