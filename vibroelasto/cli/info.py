"""``vibroelasto info`` and ``vibroelasto convert``."""
from __future__ import annotations

import sys
from pathlib import Path

from vibroelasto.cli._common import (add_crop_arguments, add_reader_arguments, crop_overrides, check_out_file, config_arguments,
                                     load_config_from_args, open_input, open_scan, print_json,
                                     reader_options)


#: Frames read at a time by ``info --verify`` (the samples are streamed, never held whole).
VERIFY_CHUNK_FRAMES = 16


#: Each command's line in the top-level --help.
HELP = {"info": "what an RF file holds, validated",
        "convert": "any supported RF file to the native rf.h5"}


def register(sub) -> None:
    p = sub.add_parser("info", help=HELP["info"],
                       description="Open an RF file of any supported format, validate it and "
                                   "print its shape and acquisition metadata, from its headers "
                                   "alone (no sample is read); --verify also reads every "
                                   "frame, a block at a time.")
    p.add_argument("file", type=Path, help="an RF file, or a frame sequence: a folder, a "
                   "quoted glob ('dir/*.mhd') of files read as one scan in natural order")
    p.add_argument("--json", action="store_true", help="machine-readable summary on stdout")
    p.add_argument("--verify", action="store_true",
                   help="also read every frame, a block at a time (checksums, finite "
                        "samples); as long as reading the whole file")
    p.add_argument("--sidecar-template", type=Path, metavar="FILE.toml",
                   help="write a TOML sidecar with every metadata field the reader needs: "
                        "those the file holds filled in, those it lacks as commented lines "
                        "to fill in (docs/FORMATS.md, 'TOML sidecar')")
    add_reader_arguments(p)
    p.set_defaults(handler=_info)

    p = sub.add_parser("convert", help=HELP["convert"],
                       description="Convert an RF file of any supported format to the native "
                                   "HDF5 format, atomically (nothing is left on failure): the "
                                   "pipeline's ingest stage, with its [ingest] settings "
                                   "(dtype, chunk_frames, format, reader).")
    p.add_argument("input", type=Path)
    p.add_argument("output", type=Path)
    config_arguments(p)
    add_reader_arguments(p)
    add_crop_arguments(p)
    p.set_defaults(handler=_convert)


def summary(scan) -> dict:
    """The ``info --json`` fields of a scan."""
    out = {
        "file": scan.source,
        "format": scan.format,
        "n_frames": scan.n_frames,
        "n_lines": scan.n_lines,
        "n_samples": scan.n_samples,
        "dtype": str(scan.rf.dtype),
        **scan.metadata(),
        "duration_s": scan.n_frames / scan.frame_rate_hz,
        "depth_range_m": [float(scan.depth_m[0]), float(scan.depth_m[-1])],
        "lateral_range_m": [float(scan.lateral_positions_m[0]),
                            float(scan.lateral_positions_m[-1])],
        "has_probe_displacement": scan.probe_displacement_m is not None,
        "has_probe_acceleration": scan.probe_acceleration_m_s2 is not None,
        "has_probe_force": scan.probe_force_n is not None,
        "has_truth": scan.truth is not None,
        "defaults_used": list(scan.defaults_used),
        "notes": list(scan.notes),
        "sequence": [{"file": f, "n_frames": n} for f, n in scan.sequence],
    }
    return out


def _print_summary(s: dict) -> None:
    print(f"{s['file']}: {s['format']} RF, {s['n_frames']} frames x {s['n_lines']} lines x "
          f"{s['n_samples']} samples ({s['dtype']})")
    print(f"  sampling {s['sampling_frequency_hz'] / 1e6:g} MHz, centre "
          f"{s['center_frequency_hz'] / 1e6:g} MHz, c = {s['speed_of_sound_m_s']:g} m/s")
    print(f"  {s['frame_rate_hz']:g} frames/s ({s['duration_s']:.3g} s), line pitch "
          f"{s['line_pitch_m'] * 1e3:g} mm, depth {s['depth_range_m'][0] * 1e3:.3g}-"
          f"{s['depth_range_m'][1] * 1e3:.3g} mm")
    extras = [name for key, name in (("has_probe_displacement", "probe displacement record"),
                                     ("has_probe_acceleration", "probe acceleration record"),
                                     ("has_probe_force", "probe force record"),
                                     ("has_truth", "ground truth")) if s[key]]
    if extras:
        print("  also holds: " + ", ".join(extras))
    for d in s["defaults_used"]:
        print(f"  default used (not in the file): {d}")
    for n in s["notes"]:
        print(f"  warning: {n.split('=', 1)[1]}" if n.startswith("geometry=") else
              f"  note: {n}")
    if len(s["sequence"]) > 1:
        first, last = s["sequence"][0], s["sequence"][-1]
        print(f"  files: {first['file']} ... {last['file']}")


def _write_template(args) -> int:
    from vibroelasto._util.atomic import write_text_atomic
    from vibroelasto.io.sidecar import MISSING, missing_allowed, sidecar_template

    check_out_file(args, rf=args.file, path=args.sidecar_template,
                   flag="--sidecar-template", example="scan.toml")
    options = reader_options(args)
    with missing_allowed(), open_input(args.file, args, options=options) as scan:
        text = sidecar_template(scan, given=options)
        missing = [u.split("=")[0] for u in scan.defaults_used if u.endswith("=" + MISSING)]
        defaults = [u for u in scan.defaults_used if not u.endswith("=" + MISSING)]
    write_text_atomic(args.sidecar_template, text)
    if args.json:
        print_json({"file": str(args.file), "sidecar_template": str(args.sidecar_template),
                    "missing": missing, "defaults_used": defaults})
    else:
        print(f"wrote {args.sidecar_template}: "
              + (f"{len(missing)} field{'s' if len(missing) > 1 else ''} to fill in "
                 f"({', '.join(missing)})" if missing else "nothing missing")
              + (f"; {len(defaults)} from defaults, commented" if defaults else "")
              + f"; then: vibroelasto info {args.file} --sidecar {args.sidecar_template}")
    return 0


def _info(args) -> int:
    if args.sidecar_template is not None:
        return _write_template(args)
    with open_input(args.file, args) as scan:
        if args.verify:
            for _ in scan.iter_chunks(VERIFY_CHUNK_FRAMES):
                pass
        s = summary(scan)
    s["verified"] = bool(args.verify)
    s["checked_frames"] = "all" if args.verify else "none"
    if args.json:
        print_json(s)
    else:
        _print_summary(s)
    return 0


def _convert(args) -> int:
    from vibroelasto._util.atomic import disk_full_reason
    from vibroelasto._util.outputs import printable
    from vibroelasto.errors import InputError
    from vibroelasto.io.hdf5 import provenance_attrs
    from vibroelasto.pipeline import stages

    check_out_file(args, rf=args.input, path=args.output, flag="output", example="rf.h5")
    config = load_config_from_args(args, crop_overrides(args))
    with open_scan(args.input, args, config) as scan:
        try:
            stages.ingest(scan, args.output, config.ingest,
                          provenance=provenance_attrs(printable(args.input)),
                          progress=args.progress)
        except OSError as exc:
            reason = disk_full_reason(exc) or exc.strerror or exc
            raise InputError(f"cannot write {args.output} ({reason}); nothing was written",
                             path=args.input) from None
        s = summary(config.ingest.crop(scan))
    s["output"] = str(args.output)
    if args.json:
        print_json(s)
    else:
        print(f"wrote {args.output} ({s['n_frames']} frames, {s['n_lines']} lines, "
              f"{s['n_samples']} samples) from {args.input} [{s['format']}]", file=sys.stdout)
        for d in s["defaults_used"]:
            print(f"  default used (not in the file): {d}")
        for n in s["notes"]:
            if n.startswith("crop="):
                print(f"  cropped to {n.split('=', 1)[1]}")
    return 0
