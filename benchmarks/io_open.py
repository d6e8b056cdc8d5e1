"""Opening a ~2 GB native rf.h5 with `vibroelasto info`: time and peak memory.

Writes an int16 native file of about 2 GB in a temporary folder (removed at the end),
then runs, each in a fresh subprocess, (a) a baseline that builds the command line (every
subcommand registered) and opens nothing, (b) `vibroelasto info --json FILE` (opens the
file, reads its first and last frames), and (c) the io layer alone (read_rf, the same two
frames, the summary; no CLI). For each it prints the wall time of the whole process, the
import time, the time of the work itself, and the peak RSS (resource.getrusage,
RUSAGE_SELF in the child), with the ratios (b)/(a).

    .venv/bin/python benchmarks/io_open.py [--gb 2.0] [--dir /tmp] [--verify]

``--verify`` also times `info --verify` (reads every frame, checksums and finiteness).

Then, in this process, it reads every frame of a 1000 x 128 x 2048 int16 native file in
blocks of 16 frames through h5py's slicing (HDF5's filter pipeline checks the Fletcher-32
checksums) and through io/chunks.FrameChunks (direct chunk reads, our checksum check), and
prints both times and their ratio (and the time of read_rf + scan.iter_chunks, which also
checks finiteness); ``--read-only`` runs that figure alone.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CHILD = r"""
import json, resource, sys, time
mode, argv = sys.argv[1], json.loads(sys.argv[2])
t0 = time.perf_counter()
if mode == "open":            # the io layer alone: read_rf + the info summary, no CLI
    from vibroelasto.io import read_rf
    from vibroelasto.cli.info import summary
else:
    from vibroelasto.cli import build_parser, main
t1 = time.perf_counter()
rc = 0
if mode == "parser":          # the CLI with every subcommand registered, no file opened
    build_parser()
elif mode == "open":
    with read_rf(argv[0]) as scan:
        scan.frames(0, 1)
        scan.frames(scan.n_frames - 1, scan.n_frames)
        summary(scan)
else:
    rc = main(argv)
t2 = time.perf_counter()
sys.stdout.flush()
print(json.dumps({"rc": rc, "import_s": t1 - t0, "command_s": t2 - t1,
                  "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}),
      file=sys.stderr)
"""


def _run(mode, argv=()):
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", CHILD, mode, json.dumps(list(argv))],
                       capture_output=True,
                       text=True, check=False)
    wall = time.perf_counter() - t
    stats = json.loads(p.stderr.strip().splitlines()[-1])
    stats["wall_s"] = wall
    if stats["rc"] != 0:
        raise SystemExit(f"command {argv} failed: {p.stderr}")
    return stats


def _write(path: Path, gb: float, n_lines=128, n_samples=8192) -> tuple:
    from vibroelasto.io import NativeRFWriter
    from vibroelasto.testing import EXAMPLE_METADATA

    frame_bytes = n_lines * n_samples * 2
    n_frames = max(2, int(round(gb * 1e9 / frame_bytes)))
    rng = np.random.default_rng(0)
    block = rng.integers(-8000, 8000, size=(16, n_lines, n_samples), dtype=np.int16)
    t = time.perf_counter()
    with NativeRFWriter(path, n_frames=n_frames, n_lines=n_lines, n_samples=n_samples,
                        dtype="int16", metadata=EXAMPLE_METADATA) as w:
        for first in range(0, n_frames, len(block)):
            n = min(len(block), n_frames - first)
            w.write_frames(first, block[:n])
    return (n_frames, n_lines, n_samples), time.perf_counter() - t


def _read_figure(folder: Path, n_frames=1000, n_lines=128, n_samples=2048, block=16,
                 repeats=3) -> None:
    import h5py

    from vibroelasto.io import NativeRFWriter, read_rf
    from vibroelasto.io.chunks import FrameChunks
    from vibroelasto.testing import EXAMPLE_METADATA

    path = folder / "read.h5"
    rng = np.random.default_rng(1)
    frames = rng.integers(-8000, 8000, size=(block, n_lines, n_samples), dtype=np.int16)
    with NativeRFWriter(path, n_frames=n_frames, n_lines=n_lines, n_samples=n_samples,
                        dtype="int16", metadata=EXAMPLE_METADATA) as w:
        for first in range(0, n_frames, block):
            w.write_frames(first, frames[:min(block, n_frames - first)])
    with h5py.File(path, "r") as f, read_rf(path) as scan:
        ds = f["rf"]
        fast = FrameChunks(ds)
        fast[0:block]                      # compile / load the numba kernel outside the clock

        def blocks(src):
            for first in range(0, n_frames, block):
                src[first:first + block]

        ways = {"h5py slicing": lambda: blocks(ds), "FrameChunks": lambda: blocks(fast),
                "read_rf + iter_chunks":
                    lambda: [None for _ in scan.iter_chunks(block)]}
        best = dict.fromkeys(ways, np.inf)
        for _ in range(repeats):           # interleaved, best of each: the least disturbed
            for name, way in ways.items():
                t = time.perf_counter()
                way()
                best[name] = min(best[name], time.perf_counter() - t)
    size = n_frames * n_lines * n_samples * 2
    print(f"read all frames of a {n_frames} x {n_lines} x {n_samples} int16 native file "
          f"({size / 2**20:.0f} MiB) in blocks of {block}, best of {repeats}:")
    for name, s in best.items():
        print(f"  {name:22s} {s:7.3f} s ({size / 2**20 / s:6.0f} MiB/s)")
    print(f"  FrameChunks over h5py slicing: x{best['h5py slicing'] / best['FrameChunks']:.2f} "
          "faster")
    path.unlink()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gb", type=float, default=2.0, help="file size in GB (1e9 bytes)")
    ap.add_argument("--dir", default=tempfile.gettempdir(), help="where to write the file")
    ap.add_argument("--verify", action="store_true", help="also time info --verify")
    ap.add_argument("--read-only", action="store_true",
                    help="only the frame-reading figure (h5py slicing vs FrameChunks)")
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="vibroelasto-bench-", dir=args.dir))
    try:
        if not args.read_only:
            _open_figures(folder, args)
        _read_figure(folder)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _open_figures(folder: Path, args) -> None:
    path = folder / "big.h5"
    shape, write_s = _write(path, args.gb)
    size = path.stat().st_size
    print(f"file: {path} {size / 1e9:.2f} GB, shape {shape} int16, written in "
          f"{write_s:.1f} s ({size / 1e6 / write_s:.0f} MB/s)")
    base = _run("parser")
    info = _run("cli", ["info", "--json", str(path)])
    io_only = _run("open", [str(path)])
    rows = [("baseline: CLI, no file", base), ("info --json FILE", info),
            ("read_rf + summary only", io_only)]
    if args.verify:
        rows.append(("info --verify", _run("cli", ["info", "--verify", "--json",
                                                   str(path)])))
    print(f"{'':24s} {'wall s':>8s} {'import s':>9s} {'command s':>10s} {'peak RSS MiB':>13s}")
    for name, s in rows:
        print(f"{name:24s} {s['wall_s']:8.3f} {s['import_s']:9.3f} {s['command_s']:10.3f} "
              f"{s['peak_rss_mib']:13.1f}")
    print(f"info over baseline: wall x{info['wall_s'] / base['wall_s']:.2f} "
          f"(+{info['wall_s'] - base['wall_s']:.3f} s), peak RSS "
          f"x{info['peak_rss_mib'] / base['peak_rss_mib']:.2f} "
          f"(+{info['peak_rss_mib'] - base['peak_rss_mib']:.1f} MiB) for a "
          f"{size / 2**20:.0f} MiB file")


if __name__ == "__main__":
    main()
