"""Identification: accuracy of the thesis iteration vs our solver, and speed on an image.

Part A, thesis 5.1.4 set-up (6 masses, k/m = 3e5, k/b = 500, white noise to 15 Hz,
probe 15 Hz sine), 500 frames/s, 2000 frames, 0.3 um RMS tracking noise, several seeds:
max relative error of stiffness, damping, mass and iterations of each estimator/solver.
Part B, speed: 128 lines x 60 elements (61 nodes) x 2000 frames by TF and by MSD.
Part C, the default run with no probe record (probe band detected) on the thesis presets.

Run: .venv/bin/python benchmarks/identify.py [--quick] [--speed-only]

BLAS runs single-threaded here (set before NumPy loads): the per-line systems are small
(179 x 179 for 61 nodes), and a multi-threaded BLAS on a shared 2-core machine spends
more time spinning than computing (a 179 x 179 solve measured 0.3 ms single-threaded and
up to 200 ms multi-threaded under load). Lines are independent: parallelise across
processes (the pipeline's batch executors) rather than inside BLAS.
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.identification._chain import band_noise, simulate_chain, thesis_motion  # noqa: E402
from vibroelasto.identification import (BandpassFilter, IdentificationParams,  # noqa: E402
                                        KalmanSmoother, ThesisFilter, identify_array)
from vibroelasto.identification.msd import (probe_basis, solve_known, solve_thesis,  # noqa: E402
                                            solve_vp)


def _err(fit, truth):
    return [float(np.max(np.abs(getattr(fit, k) / truth[k] - 1)))
            for k in ("stiffness", "damping", "mass")]


def part_a(seeds, amplitudes=(1e-3, 0.2e-3)):
    print("A. thesis 5.1.4 set-up, 0.3 um noise, 500 frames/s, 2000 frames; "
          f"median over {len(seeds)} seeds of max |error| (k, b, m), iterations to "
          "delta_m < 4.5e-3, total iterations, time per line")
    for amp in amplitudes:
        print(f"  probe 15 Hz, {amp * 1e3:g} mm (thesis: {21 if amp == 1e-3 else 4} iterations)")
        rows = {}
        for seed in seeds:
            rel, probe, truth, dt = thesis_motion(probe_amplitude_m=amp, seed=seed)
            for est_name, est in (("thesis filter", ThesisFilter(15.0)),
                                  ("kalman 20 Hz", KalmanSmoother(20.0)),
                                  ("bandpass 2-20 Hz", BandpassFilter(20.0))):
                kin = est(rel, dt)
                sl = slice(kin.trim, -kin.trim)
                X, V, A = kin.x[sl], kin.v[sl], kin.a[sl]
                B = probe_basis(len(X), dt, (14.0, 16.0))
                acs = est(probe[:, None], dt).a[sl, 0]
                cases = {
                    "msd-ls free probe (thesis)": lambda: solve_thesis(X, V, A, solver="ls"),
                    "msd-ls probe band 14-16 Hz": lambda: solve_thesis(X, V, A, solver="ls",
                                                                      probe_basis=B),
                    "msd-iv probe band 14-16 Hz": lambda: solve_thesis(
                        X, V, A, solver="iv", probe_basis=B),
                    "msd-vp free probe": lambda: solve_vp(X, V, A),
                    "msd-vp probe band 14-16 Hz": lambda: solve_vp(X, V, A, probe_basis=B),
                    "known probe (linear)": lambda: solve_known(X, V, A, acs),
                    "known probe, iv": lambda: solve_known(X, V, A, acs, solver="iv"),
                }
                for name, fn in cases.items():
                    t0 = time.perf_counter()
                    fit = fn()
                    el = time.perf_counter() - t0
                    h = np.asarray(fit.history["delta_m"])
                    to_tol = int(np.argmax(h < 4.5e-3)) + 1 if (h < 4.5e-3).any() else -1
                    rows.setdefault((est_name, name), []).append(
                        _err(fit, truth) + [to_tol, fit.n_iterations, el])
        for (est_name, name), vals in rows.items():
            v = np.median(np.array(vals), axis=0)
            print(f"    {est_name:14s} {name:28s} k {v[0]:7.2%}  b {v[1]:8.1%}  m {v[2]:8.1%}"
                  f"  it(dm<4.5e-3) {v[3]:4.0f}  it {v[4]:3.0f}  {v[5] * 1e3:6.1f} ms")


def part_c(seeds):
    """Default runs (probe="auto", no probe record) on the thesis presets + 0.3 um noise."""
    from vibroelasto.data import thesis_preset
    from vibroelasto.identification.probe_band import detect_probe_band

    print("C. default run without a probe record (probe auto: band detected from the "
          f"common-mode spectrum), thesis presets, 1 kHz, 10 s, 0.3 um noise; median over "
          f"{len(seeds)} seeds of max |error| (k, b, m); bands found")
    for name, amp in (("5.1.4-1mm", None), ("5.1.4-0.2mm", None), ("5.2.2", None),
                      ("5.1.4-1mm", 0.0)):
        label = name if amp is None else f"{name}, stationary probe"
        rows = {}
        bands = []
        for seed in seeds:
            cm = thesis_preset(name, seed=seed, probe_amplitude_m=amp)
            rng = np.random.default_rng(100 + seed)
            y = cm.relative_displacement_m + 0.3e-6 * rng.standard_normal(
                cm.relative_displacement_m.shape)
            y = y[:, None, :]
            m, b, k = cm.mass_kg, cm.damping_n_s_per_m, cm.stiffness_n_per_m
            truth = {"stiffness": k[:5] / k[0], "damping": b[:5] / k[0], "mass": m[1:5] / k[0]}
            bands.append(detect_probe_band(y, 1 / cm.dt_s).bands_hz)
            for method in ("msd-vp", "msd-ls", "msd-iv"):
                res = identify_array(y, frame_rate_hz=1 / cm.dt_s, depth_m=np.arange(6) * 1e-3,
                                     params=IdentificationParams(method=method))
                e = [float(np.max(np.abs(res.stiffness[:, 0] / truth["stiffness"] - 1))),
                     float(np.max(np.abs(res.damping[:, 0] / truth["damping"] - 1))),
                     float(np.max(np.abs(res.mass[1:, 0] / truth["mass"] - 1)))]
                rows.setdefault(method, []).append(e)
        print(f"  {label}: bands {sorted(set(bands))}")
        for method, vals in rows.items():
            v = np.median(np.array(vals), axis=0)
            worst = np.max(np.array(vals), axis=0)
            print(f"    {method}  k {v[0]:7.2%}  b {v[1]:8.1%}  m {v[2]:8.1%}   (worst seed: "
                  f"k {worst[0]:.2%} b {worst[1]:.1%} m {worst[2]:.1%})")


def image_motion(n_lines=128, n_nodes=61, n_frames=2000, fs=500.0, seed=0):
    """Distinct chains for 8 lines, tiled to n_lines with independent tracking noise."""
    rng = np.random.default_rng(seed)
    dt = 1 / fs
    base = []
    for j in range(8):
        k = 250.0 * np.where((np.arange(n_nodes) // 20) == 1, 3.0, 1.0) * rng.uniform(0.9, 1.1,
                                                                                    n_nodes)
        m = 250.0 / 3e5 * np.ones(n_nodes)
        f = band_noise(n_frames + 300, dt, 15.0, rng)
        x = simulate_chain(m, k / 500, k, f, dt)[300:]
        base.append(x * 1e-3 / x[:, 0].std())
    x = np.stack([base[i % 8] for i in range(n_lines)], axis=1)
    t = np.arange(n_frames) * dt
    probe = 1e-3 * np.sin(2 * np.pi * 15 * t)
    return (x - probe[:, None, None] + 0.3e-6 * rng.standard_normal(x.shape)).astype(np.float32)


def part_b(n_lines):
    print(f"B. speed: {n_lines} lines x 60 elements x 2000 frames (500 frames/s), node "
          "stride 1 (every window a node), defaults otherwise")
    x = image_motion(n_lines=n_lines)
    depth = np.arange(61) * 0.6e-3
    t = np.arange(x.shape[0]) / 500.0
    probe = 1e-3 * np.sin(2 * np.pi * 15 * t)
    base = None
    one = {"node_stride": 1}
    for label, params, rec in (
            ("tf", IdentificationParams(method="tf", **one), None),
            ("msd-ls probe record", IdentificationParams(method="msd-ls", **one), probe),
            ("msd-iv probe record", IdentificationParams(method="msd-iv", **one), probe),
            ("msd-ls probe band", IdentificationParams(method="msd-ls", probe_band_hz=(14, 16),
                                                       **one), None),
            ("msd-iv probe band", IdentificationParams(method="msd-iv", probe_band_hz=(14, 16),
                                                       **one), None),
            ("msd-vp probe band", IdentificationParams(method="msd-vp", probe_band_hz=(14, 16),
                                                       **one), None),
            ("msd-iv auto band", IdentificationParams(method="msd-iv", **one), None)):
        t0 = time.perf_counter()
        res = identify_array(x, frame_rate_hz=500.0, depth_m=depth, params=params,
                             probe_displacement_m=rec)
        el = time.perf_counter() - t0
        base = base or el
        extra = ""
        if res.line_iterations is not None:
            extra = (f", median iterations {np.median(res.line_iterations):.0f}, converged "
                     f"{int(res.line_converged.sum())}/{n_lines}")
        print(f"  {label:18s} {el:7.2f} s  ({el / base:5.1f} x tf){extra}")


if __name__ == "__main__":
    quick = "--quick" in sys.argv
    if "--speed-only" not in sys.argv:
        part_a(seeds=range(2) if quick else range(5))
        part_c(seeds=range(2) if quick else range(5))
    part_b(n_lines=16 if quick else 128)
