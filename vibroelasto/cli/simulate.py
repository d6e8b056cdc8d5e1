"""``vibroelasto simulate``: a synthetic scan with ground truth."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from vibroelasto.cli._common import check_out_file, print_json, seed_int

#: The flags' destinations, by option of :class:`~vibroelasto.data.simulate.
#: SimulationOptions` (the same name where absent).
DEST = {"frequency_hz": "frequency", "band_high_hz": "band", "band_low_hz": "band_low",
        "force_n": "force", "duration_s": "duration", "frame_rate_hz": "frame_rate",
        "n_lines": "lines", "snr_db": "snr", "attenuation_db_per_cm_mhz": "attenuation",
        "out_of_plane_fraction": "out_of_plane", "tune_hz": "tune",
        "accelerometer_noise_m_s2": "accelerometer_noise", "force_noise_n": "force_noise",
        "probe_elevation_m": "probe_elevation_mm"}
#: Flags given in other units than their option's: the factor to SI.
TO_SI = {"probe_elevation_m": 1e-3}


class _Preset(argparse.Action):
    """``--preset NAME``: set its flags; flags after it override them, a flag before it
    that it would change is refused (it would be lost silently)."""

    def __call__(self, parser, namespace, value, option_string=None):
        from vibroelasto.data.simulate import PRESETS

        _, values = PRESETS[value]
        for option, v in values.items():
            key = DEST.get(option, option)
            if getattr(namespace, key) != parser.get_default(key):
                flag = "--" + key.replace("_", "-")
                parser.error(f"{flag} comes before --preset {value}, which sets it: put "
                             f"--preset first, and the flags that change it after it")
            setattr(namespace, key, v)
        setattr(namespace, self.dest, value)


#: Each command's line in the top-level --help.
HELP = {"simulate": "simulate a scan of a phantom with a vibrating hand-held probe"}


def register(sub) -> None:
    from vibroelasto.data.simulate import PRESETS

    p = sub.add_parser(
        "simulate", help=HELP["simulate"],
        description="Simulate tissue motion, the hand-held probe's vibration (controlsim) and "
                    "RF speckle, and write a native rf.h5 with the full /truth group. Defaults: "
                    "4 cm deep, 128 lines 0.3 mm apart, 5 MHz pulse (60 % bandwidth) sampled at "
                    "40 MHz, 100 frames/s, 0.5 N exciter force. See docs/simulation.md.")
    p.add_argument("--preset", choices=tuple(PRESETS), action=_Preset, default=None,
                   help="a named set-up, which flags after it override: " + "; ".join(
                       f"{k}: {d}" for k, (d, _) in PRESETS.items()).replace("%", "%%"))
    p.add_argument("--phantom", default="three-layer",
                   help="homogeneous, three-layer, inclusion, or a TOML phantom file "
                        "(default three-layer)")
    p.add_argument("--tissue", default="chain", choices=("chain", "fem"),
                   help="chain: one mass-spring-damper chain per line (default); fem: a 2-D "
                        "plane-strain viscoelastic continuum (finite elements) whose axial "
                        "and lateral motion move the scatterers")
    p.add_argument("--absorber", default="none", choices=("none", "passive", "dr", "pi"),
                   help="vibration absorber in the probe (default none)")
    p.add_argument("--excitation", default="sweep", choices=("noise", "sweep", "tone", "multitone"),
                   help="exciter force: band-limited noise (5-30 Hz), 5-25 Hz sweep over 10 s, "
                        "tone, or 5-25 Hz multi-tone (default sweep)")
    p.add_argument("--frequency", type=float, default=10.0, metavar="HZ",
                   help="tone frequency, Hz (default 10)")
    p.add_argument("--band", type=float, default=30.0, metavar="HZ",
                   help="noise band's upper edge, Hz (default 30)")
    p.add_argument("--band-low", type=float, default=5.0, metavar="HZ",
                   help="noise band's lower edge, Hz (default 5)")
    p.add_argument("--force", type=float, default=0.5, metavar="N",
                   help="exciter force amplitude, N (default 0.5)")
    p.add_argument("--duration", type=float, default=10.0, metavar="S",
                   help="scan length, s (default 10)")
    p.add_argument("--frame-rate", type=float, default=100.0, metavar="HZ",
                   help="frames per second (default 100)")
    p.add_argument("--lines", type=int, default=128, metavar="N", help="A-lines (default 128)")
    p.add_argument("--snr", type=float, default=40.0, metavar="DB",
                   help="electronic noise: signal RMS over noise RMS, dB (default 40)")
    p.add_argument("--attenuation", type=float, default=0.0, metavar="DB_PER_CM_MHZ",
                   help="attenuation, dB/(cm MHz) (default 0; soft tissue about 0.5)")
    p.add_argument("--tgc", action="store_true", help="compensate the attenuation with depth gain")
    p.add_argument("--out-of-plane", type=float, default=0.0, metavar="FRACTION",
                   help="elevational probe motion over axial probe motion (default 0): "
                        "decorrelates speckle as the probe vibrates")
    p.add_argument("--tune", type=float, default=None, metavar="HZ",
                   help="tune an active absorber to this frequency (default: the tone, the "
                        "sweep's instantaneous frequency, or 10 Hz)")
    p.add_argument("--dtype", default="int16", choices=("int16", "float32"))
    p.add_argument("--probe-record", action="store_true",
                   help="also write the probe motion as /probe_displacement_m (an external "
                        "tracker record)")
    p.add_argument("--probe-acceleration", action="store_true",
                   help="also write an accelerometer record /probe_acceleration_m_s2: the "
                        "probe's acceleration at the frame instants plus white noise of RMS "
                        "--accelerometer-noise (the noise-free one goes to /truth)")
    p.add_argument("--accelerometer-noise", type=float, default=None, metavar="M_S2",
                   help="RMS of the accelerometer's white noise, m/s^2 (default 0.05, a MEMS "
                        "accelerometer over the frames' bandwidth); only with "
                        "--probe-acceleration")
    p.add_argument("--probe-force", action="store_true",
                   help="also write a force-sensor record /probe_force_n: the total force the "
                        "probe face applies to the tissue at the frame instants, N (the "
                        "exciter's pressure over the face, --lines x 0.3 mm by "
                        "--probe-elevation-mm), plus white noise of RMS --force-noise (the "
                        "noise-free one goes to /truth)")
    p.add_argument("--force-noise", type=float, default=None, metavar="N",
                   help="RMS of the force sensor's white noise, N (default 0.001, a small "
                        "load cell over the frames' bandwidth); only with --probe-force")
    p.add_argument("--probe-elevation-mm", type=float, default=None, metavar="MM",
                   help="length of the probe face across the imaging plane, mm (default "
                        "10), which the force is taken over; only with --probe-force")
    p.add_argument("--seed", type=seed_int, default=0, metavar="N", help="random seed (default 0)")
    p.add_argument("--out", type=Path, required=True, help="output rf.h5")
    p.add_argument("--json", action="store_true", help="machine-readable summary on stdout")
    p.set_defaults(handler=_simulate)


def config_from_args(args):
    """The :class:`ScanConfig` of the command's flags (a value out of range is a
    configuration error, exit 2, raised by the parameter classes themselves), built as
    :func:`vibroelasto.simulate` builds it."""
    import dataclasses

    from vibroelasto.data.simulate import SimulationOptions, scan_config

    def value(name):
        v = getattr(args, DEST.get(name, name))
        return v * TO_SI[name] if name in TO_SI and v is not None else v

    return scan_config(SimulationOptions(**{
        f.name: value(f.name) for f in dataclasses.fields(SimulationOptions)}))


def _simulate(args) -> int:
    import numpy as np

    from vibroelasto.data.scan import simulate_scan
    from vibroelasto.io.native import read_native

    from vibroelasto.data.phantom import NAMED_PHANTOMS

    check_out_file(args, None if args.phantom in NAMED_PHANTOMS else args.phantom,
                   example="scan.h5")
    config = config_from_args(args)
    t0 = time.perf_counter()
    path = simulate_scan(config, args.out)
    elapsed = time.perf_counter() - t0
    with read_native(path) as scan:
        t = scan.truth
        probe = t.probe_displacement_m
        skin = t.node_displacement_m.read(0, scan.n_frames)[:, :, 0]
        summary = {
            "file": str(path), "phantom": config.phantom.name, "tissue": config.tissue,
            "absorber": args.absorber,
            "excitation": args.excitation, "n_frames": scan.n_frames, "n_lines": scan.n_lines,
            "n_samples": scan.n_samples, "dtype": str(scan.rf.dtype), **scan.metadata(),
            "probe_rms_m": float(np.sqrt(np.mean(probe ** 2))),
            "probe_peak_m": float(np.max(np.abs(probe))),
            "skin_rms_m": float(np.sqrt(np.mean(skin ** 2))),
            "relative_modulus_range": [float(t.relative_modulus.min()),
                                       float(t.relative_modulus.max())],
            "probe_acceleration_record": scan.probe_acceleration_m_s2 is not None,
            "probe_force_record": scan.probe_force_n is not None,
            "seconds": elapsed,
        }
        if t.probe_acceleration_m_s2 is not None:
            acc = t.probe_acceleration_m_s2
            summary["probe_acceleration_rms_m_s2"] = float(np.sqrt(np.mean(acc ** 2)))
            summary["accelerometer_noise_m_s2"] = config.accelerometer_noise_m_s2
        if t.probe_force_n is not None:
            summary["probe_force_rms_n"] = float(np.sqrt(np.mean(t.probe_force_n ** 2)))
            summary["force_noise_n"] = config.force_noise_n
            summary["probe_face_m"] = [config.probe_face_width_m, config.probe_elevation_m]
    if args.json:
        print_json(summary)
    else:
        print(f"{path}: {summary['n_frames']} frames x {summary['n_lines']} lines x "
              f"{summary['n_samples']} samples of the {summary['phantom']} phantom "
              f"({config.tissue}), absorber "
              f"{args.absorber}, {args.excitation} excitation ({elapsed:.1f} s)")
        print(f"  probe motion RMS {summary['probe_rms_m'] * 1e3:.3g} mm (peak "
              f"{summary['probe_peak_m'] * 1e3:.3g} mm); skin RMS "
              f"{summary['skin_rms_m'] * 1e3:.3g} mm")
        if "probe_acceleration_rms_m_s2" in summary:
            print(f"  accelerometer record /probe_acceleration_m_s2: probe acceleration RMS "
                  f"{summary['probe_acceleration_rms_m_s2']:.3g} m/s^2, noise RMS "
                  f"{summary['accelerometer_noise_m_s2']:.3g} m/s^2")
        if "probe_force_rms_n" in summary:
            width, elevation = summary["probe_face_m"]
            print(f"  force record /probe_force_n: probe face force RMS "
                  f"{summary['probe_force_rms_n']:.3g} N over {width * 1e3:.3g} x "
                  f"{elevation * 1e3:.3g} mm, noise RMS {summary['force_noise_n']:.3g} N")
    return 0
