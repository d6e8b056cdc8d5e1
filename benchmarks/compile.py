"""Start-up: the time to compile each Numba kernel, to load it from the cache, and the
time of the commands' start-up.

Each kernel's first call runs in a fresh process whose ``NUMBA_CACHE_DIR`` is an empty
temporary folder (``compile``: what a fresh clone's first run pays), then again in another
fresh process with the same folder (``cached``: every later run). The module's import is
timed apart from the call (``import``: Numba itself is most of it). Then ``vibroelasto
--help`` and ``vibroelasto track`` of a 2-frame file, each the best and median of
``--runs`` fresh processes (kernels cached), beside ``python -c pass`` (the interpreter's
own start) measured the same way.

    .venv/bin/python benchmarks/compile.py [--runs 5] [--only KERNEL ...]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# kernel -> (its module, a first call on tiny arrays); each snippet may use numpy as np
KERNELS = {
    "tracking NCC (_kernels.track_lines)": (
        "vibroelasto.tracking._kernels", "M.warm_up()"),
    "regularised (_regularised.dp_line, _rho_lines)": (
        "vibroelasto.tracking._regularised",
        "r = np.random.default_rng(0); pre = r.standard_normal((3, 512)).astype(np.float32);"
        "M.regularise_line(pre, pre.copy(), 8 + 32 * np.arange(12), window=64, step=32,"
        " centre=0.0, half=8, min_rho=0.5, jump=2.0, centre_line=1)"),
    "lateral (lateral_motion.pair_lateral)": (
        "vibroelasto.tracking.lateral_motion",
        "r = np.random.default_rng(0); rf = r.standard_normal((2, 8, 256)).astype(np.float32);"
        "M.lateral_displacement(rf, np.zeros((2, 8, 6), np.float32),"
        " starts=8 + 32 * np.arange(6), window=32, axial_step_m=1e-5, line_pitch_m=3e-4)"),
    "probe motion (controlsim._kernel.run)": (
        "vibroelasto.controlsim.simulate",
        "M.probe_motion(np.zeros(200), 1e-3, absorber='pi', tune_frequency_hz=10.0)"),
    "checksum (io._fletcher.fletcher32_bytes)": (
        "vibroelasto.io.chunks", "M.fletcher32(np.arange(64, dtype=np.uint8))"),
    "RF synthesis (data._kernels: render_columns, mix_lines)": (
        "vibroelasto.data.simulate",
        "import tempfile, os; d = tempfile.mkdtemp();"
        "M.simulate(os.path.join(d, 'a.h5'), duration_s=0.05, n_lines=4, progress=False)"),
}

CHILD = """
import sys, time, json, importlib
t0 = time.perf_counter()
import numpy as np
M = importlib.import_module({module!r})
t1 = time.perf_counter()
{call}
t2 = time.perf_counter()
print(json.dumps({{"import": t1 - t0, "call": t2 - t1}}))
"""


def first_call(module: str, call: str, cache_dir: str) -> dict:
    """``{"import": s, "call": s}`` of the kernel's first call in a fresh process."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", CHILD.format(module=module, call=call)],
                         capture_output=True, text=True, env=env, cwd=ROOT)
    if out.returncode:
        raise RuntimeError(f"{module}: {out.stderr.strip().splitlines()[-1]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def kernels(names) -> None:
    print("Numba kernels, first call in a fresh process (s): compile = empty cache, "
          "cached = the cache it filled; import = the module's import (Numba included)")
    print(f"  {'kernel':58s} {'import':>7s} {'compile':>8s} {'cached':>7s}")
    total_c = total_k = 0.0
    for name in names:
        module, call = KERNELS[name]
        with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
            cold = first_call(module, call, cache)
            warm = first_call(module, call, cache)
        total_c += cold["call"]
        total_k += warm["call"]
        print(f"  {name:58s} {cold['import']:7.2f} {cold['call']:8.2f} {warm['call']:7.2f}",
              flush=True)
    print(f"  {'all':58s} {'':7s} {total_c:8.2f} {total_k:7.2f}")


def timed(cmd, runs: int, env=None) -> tuple[float, float]:
    """(best, median) wall seconds of ``cmd`` over ``runs`` fresh processes."""
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(cmd, capture_output=True, check=True, env=env, cwd=ROOT)
        ts.append(time.perf_counter() - t0)
    return min(ts), statistics.median(ts)


def start_up(runs: int) -> None:
    sys.path.insert(0, str(ROOT))
    from vibroelasto.io.native import write_native   # noqa: E402 (the measured checkout)
    from vibroelasto.testing import small_scan

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    exe = [sys.executable, "-m", "vibroelasto"]
    with tempfile.TemporaryDirectory() as d:
        rf, out = Path(d) / "two.h5", Path(d) / "d.h5"
        write_native(rf, small_scan(n_frames=2, n_lines=128, n_samples=2048))
        track = ["sh", "-c", f'rm -f "{out}" && exec "$0" "$@"', *exe, "track", str(rf),
                 "--out", str(out)]
        # the first run fills the kernel cache (the checkout's own, as a user's would be)
        subprocess.run(track, capture_output=True, check=True, env=env, cwd=ROOT)
        rows = {"python -c pass": timed([sys.executable, "-c", "pass"], runs, env),
                "vibroelasto --help": timed(exe + ["--help"], runs, env),
                "vibroelasto track --help": timed(exe + ["track", "--help"], runs, env),
                "vibroelasto track (2 frames)": timed(track, runs, env)}
    print(f"start-up, wall s over {runs} fresh processes, best (median), kernels cached; "
          f"2 frames of 128 lines x 2048 samples "
          f"(load average {os.getloadavg()[0]:.2f}):")
    for k, (best, med) in rows.items():
        print(f"  {k:30s} {best:6.2f} ({med:.2f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="fresh processes per start-up figure")
    ap.add_argument("--only", nargs="+", choices=list(KERNELS), metavar="KERNEL",
                    help="these kernels only (and no start-up figures)")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} at the start")
    kernels(args.only or list(KERNELS))
    if not args.only:
        start_up(args.runs)


if __name__ == "__main__":
    main()
