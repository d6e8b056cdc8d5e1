"""``vibroelasto controlsim tune|range|chart|simulate``."""
from __future__ import annotations

import math
from pathlib import Path

from vibroelasto.cli._common import check_out_file, print_json, seed_int
from vibroelasto.errors import ConfigError

_PARAMS_HELP = ("parameter set: a TOML file (docs/FORMATS.md, 'controlsim parameter files') or "
                "a named set: thesis-ch3 (Tables 3.1-3.4, default) or thesis-ch4 (Tables 4.1-4.2)")

#: The command's line in the top-level --help.
HELP = {"controlsim": "hand-held probe absorber: tuning, ranges, charts, runs"}


def register(sub) -> None:
    p = sub.add_parser("controlsim", help=HELP["controlsim"],
                       description="The hand-held probe and its active vibration absorber "
                                   "(delayed resonator or PI): tuning, operational frequency "
                                   "range, stability charts and time-domain simulation.")
    cs = p.add_subparsers(dest="controlsim_command", metavar="SUBCOMMAND")
    cs.required = True

    t = cs.add_parser("tune", help="controller gains for a tuning frequency",
                      description="DR gain and delay, or PI gains, that make the absorber "
                                  "resonate at --frequency-hz. Refuses a frequency outside the "
                                  "combined system's operational range.")
    _common(t)
    t.add_argument("--controller", choices=("dr", "pi"), required=True)
    t.add_argument("--frequency-hz", type=float, required=True, metavar="F")
    t.add_argument("--no-range-check", action="store_true",
                   help="tune even outside the operational range")
    t.set_defaults(handler=_tune)

    r = cs.add_parser("range", help="operational frequency range",
                      description="Stable intervals of tuning frequency, each confirmed by "
                                  "counting right-half-plane roots (argument principle for DR, "
                                  "eigenvalues for PI).")
    _common(r)
    r.add_argument("--controller", choices=("dr", "pi"), required=True)
    r.add_argument("--absorber-only", action="store_true",
                   help="the absorber with the primary held fixed (default: combined system)")
    _scan(r)
    r.set_defaults(handler=_range)

    c = cs.add_parser("chart", help="stability chart or absorption figure (PNG)",
                      description="Write a PNG: the D-subdivision stability chart of a "
                                  "controller (--kind stability), or the absorption against "
                                  "excitation amplitude with Coulomb friction (--kind amplitude, "
                                  "thesis Fig 4.13).")
    _common(c)
    c.add_argument("--controller", choices=("dr", "pi"), required=True)
    c.add_argument("--kind", choices=("stability", "amplitude"), default="stability")
    c.add_argument("--out", type=Path, required=True, metavar="FILE.png")
    c.add_argument("--frequency-hz", type=float, default=10.0, metavar="F",
                   help="tone frequency for --kind amplitude (default 10)")
    c.add_argument("--friction-n", type=float, default=0.05,
                   help="Coulomb friction for --kind amplitude (default 0.05 N)")
    _scan(c)
    c.set_defaults(handler=_chart)

    s = cs.add_parser("simulate", help="time-domain run of the probe with its absorber",
                      description="Simulate the probe (and hand) with each absorber under an "
                                  "excitation force; print residual amplitudes and absorption; "
                                  "optionally write a PNG of the time responses.")
    _common(s)
    s.add_argument("--absorber", choices=("none", "passive", "dr", "pi"), action="append",
                   help="repeatable (default: all four)")
    s.add_argument("--excitation", default="tone",
                   choices=("tone", "frequency-step", "amplitude-step", "sweep", "amplitude-ramp",
                            "noise", "free", "fig4.2", "fig4.4", "fig4.5", "fig4.10a", "fig4.10b", "fig4.10c", "fig4.10d"),
                   help="fig4.10a-d are the thesis's scenarios (use --params thesis-ch4); "
                        "fig4.2/fig4.4/fig4.5 the absorber-alone runs (need --absorber-only; "
                        "ideal actuator, no filters, as the thesis); "
                        "free: no force (free vibration from --initial-absorber-mm), the "
                        "controller tuned to --frequency-hz and retuned to --to-frequency-hz "
                        "at --change-at-s")
    s.add_argument("--frequency-hz", type=float, default=10.0, metavar="F",
                   help="tone frequency, first frequency of a step/sweep (default 10)")
    s.add_argument("--to-frequency-hz", type=float, metavar="F2",
                   help="second frequency of a step or end of a sweep")
    s.add_argument("--amplitude-n", type=float, default=1.0)
    s.add_argument("--to-amplitude-n", type=float, help="second amplitude of a step or ramp")
    s.add_argument("--change-at-s", type=float, default=0.0,
                   help="time of the step, or start of the sweep/ramp (s)")
    s.add_argument("--duration-s", type=float, default=10.0)
    s.add_argument("--dt-s", type=float, default=1e-4, help="sample interval (s)")
    s.add_argument("--seed", type=seed_int, default=0, help="noise seed")
    s.add_argument("--out", type=Path, metavar="FILE.png", help="write the time responses")
    s.add_argument("--absorber-only", action="store_true",
                   help="hold the probe fixed: the absorber alone (thesis Figs 4.2, 4.4, 4.5); "
                        "the force acts on the absorber mass; default absorbers passive, dr, pi")
    s.add_argument("--initial-absorber-mm", type=float, default=None, metavar="X0",
                   help="initial absorber displacement in mm (default 1 with --excitation "
                        "free, else 0)")
    s.add_argument("--dr-gain-factor", type=float, default=1.0,
                   help="multiply the tuned DR gain (Fig 4.2c: 1.05)")
    s.add_argument("--no-range-check", action="store_true",
                   help="simulate even an unstable tuning (Fig 4.2d: DR at 6.5 Hz)")
    s.set_defaults(handler=_simulate)


def _common(p):
    p.add_argument("--params", default="thesis-ch3", metavar="FILE.toml|NAME", help=_PARAMS_HELP)
    p.add_argument("--json", action="store_true", help="machine-readable summary on stdout")
    p.add_argument("--branch", type=int, default=1, help="DR delay branch (default 1)")
    p.add_argument("--pi-method", choices=("exact", "approximate"), default="exact",
                   help="PI gains from the exact 2x2 solve or the thesis's eqs 3.8-3.13; "
                        "'approximate' also analyses stability with the approximated filters")


def _scan(p):
    p.add_argument("--from-hz", type=float, default=0.5, metavar="A")
    p.add_argument("--to-hz", type=float, default=100.0, metavar="B")
    p.add_argument("--grid-hz", type=float, default=0.25,
                   help="scan step before bisection (default 0.25 Hz)")


def _params(args):
    from vibroelasto.controlsim.paramfile import resolve_parameters

    if getattr(args, "out", None) is not None:   # before any work: not the parameter file
        check_out_file(args, args.params, example="figure.png")
    return resolve_parameters(args.params)


def _emit(args, obj, lines):
    if args.json:
        print_json(obj)
    else:
        print("\n".join(lines))


def _tune(args) -> int:
    from vibroelasto.controlsim.stability import check_in_range
    from vibroelasto.controlsim.tuning import tune_dr, tune_pi

    params = _params(args)
    f = args.frequency_hz
    if not (math.isfinite(f) and f > 0):
        raise ConfigError(f"--frequency-hz={f} must be a finite frequency > 0")
    act = params.actuator is not None
    if args.controller == "dr":
        t = tune_dr(params, f, branch=args.branch)
        if not args.no_range_check:
            check_in_range(params, "dr", f, f, branch=args.branch)
        obj = {"controller": "dr", "frequency_hz": f, "gain": t.gain, "delay_s": t.delay_s,
               "branch": args.branch, "gain_unit": "V s^2/m" if act else "kg"}
        lines = [f"DR tuned to {f:g} Hz (branch {args.branch}): gain {t.gain:.6g} "
                 f"{obj['gain_unit']}, delay {t.delay_s:.6g} s"]
    else:
        t = tune_pi(params, f, method=args.pi_method)
        if not args.no_range_check:
            check_in_range(params, "pi", f, f, pi_method=args.pi_method)
        obj = {"controller": "pi", "frequency_hz": f, "kp": t.kp, "ki": t.ki,
               "method": args.pi_method, "kp_unit": "V s^2/m" if act else "kg",
               "ki_unit": "V s/m" if act else "kg/s"}
        lines = [f"PI tuned to {f:g} Hz ({args.pi_method}): Kp {t.kp:.6g} {obj['kp_unit']}, "
                 f"Ki {t.ki:.6g} {obj['ki_unit']}"]
    _emit(args, obj, lines)
    return 0


def _range(args) -> int:
    from vibroelasto.controlsim.stability import operational_range

    params = _params(args)
    rng = operational_range(params, args.controller, absorber_only=args.absorber_only,
                            from_hz=args.from_hz, to_hz=args.to_hz, grid_hz=args.grid_hz,
                            branch=args.branch, pi_method=args.pi_method)
    obj = rng.as_dict()
    iv = ", ".join(f"{lo:.4g}-{hi:.4g} Hz" for lo, hi in rng.stable_intervals_hz) or "none"
    who = "absorber alone" if args.absorber_only else "combined system"
    _emit(args, obj, [f"{args.controller.upper()} operational range ({who}, scanned "
                      f"{args.from_hz:g}-{args.to_hz:g} Hz): {iv}"])
    return 0


def _chart(args) -> int:
    import vibroelasto.controlsim.figures as figures
    from vibroelasto.controlsim.stability import check_scan

    check_scan(args.from_hz, args.to_hz, args.grid_hz)   # as range's, also where unused
    params = _params(args)
    if args.kind == "stability":
        fn = figures.dr_chart if args.controller == "dr" else figures.pi_chart
        rng = fn(params, args.out, from_hz=args.from_hz, to_hz=args.to_hz)
        obj = {"png": str(args.out), "kind": "stability", **rng}
    else:
        import numpy as np

        from vibroelasto.controlsim.analysis import absorption_vs_amplitude

        amps = np.linspace(0.1, 1.0, 10)
        sw = absorption_vs_amplitude(params, amps, frequency_hz=args.frequency_hz,
                                     controller=args.controller, friction_n=args.friction_n)
        figures.absorption_amplitude(sw, args.out, title=(
            f"{args.controller.upper()}, {args.frequency_hz:g} Hz tone, Coulomb friction "
            f"{args.friction_n:g} N"))
        obj = {"png": str(args.out), "kind": "amplitude", "amplitude_n": sw.amplitude_n,
               "probe_none_m": sw.probe_none_m, "probe_without_m": sw.probe_without_m, "probe_with_m": sw.probe_with_m,
               "absorption_pct": sw.absorption_pct}
    _emit(args, obj, [f"wrote {args.out}"])
    return 0


def _excitation(args):
    import vibroelasto.controlsim.excitation as ex

    e, dt, d = args.excitation, args.dt_s, args.duration_s
    f1, a1 = args.frequency_hz, args.amplitude_n
    f2 = args.to_frequency_hz if args.to_frequency_hz is not None else f1
    a2 = args.to_amplitude_n if args.to_amplitude_n is not None else a1
    if e.startswith("fig4.10"):
        exc, t_read = ex.scenario(e, dt_s=dt)
        return exc, t_read
    if e == "free":
        exc = ex.frequency_step(f1, f2, step_time_s=args.change_at_s if args.to_frequency_hz
                                else d, amplitude_n=0.0, duration_s=d, dt_s=dt)
        return exc, exc.time_s[-1]
    make = {
        "tone": lambda: ex.tone(f1, amplitude_n=a1, duration_s=d, dt_s=dt),
        "frequency-step": lambda: ex.frequency_step(f1, f2, step_time_s=args.change_at_s,
                                                    amplitude_n=a1, duration_s=d, dt_s=dt),
        "amplitude-step": lambda: ex.amplitude_step(f1, a1, a2, step_time_s=args.change_at_s,
                                                    duration_s=d, dt_s=dt),
        "sweep": lambda: ex.linear_sweep(f1, f2, start_s=args.change_at_s, amplitude_n=a1,
                                         duration_s=d, dt_s=dt),
        "amplitude-ramp": lambda: ex.amplitude_ramp(f1, a1, a1, a2, start_s=args.change_at_s,
                                                    duration_s=d, dt_s=dt),
        "noise": lambda: ex.band_noise(band_hz=f2 if args.to_frequency_hz else 25.0, rms_n=a1,
                                       duration_s=d, dt_s=dt, seed=args.seed),
    }[e]
    exc = make()
    return exc, exc.time_s[-1]


def _simulate(args) -> int:
    from vibroelasto.controlsim.analysis import amplitude_at
    from vibroelasto.controlsim.simulate import probe_motion

    if args.dr_gain_factor != 1.0 and not args.absorber_only:
        raise ConfigError(f"--dr-gain-factor={args.dr_gain_factor:g} applies to the absorber "
                          "alone: add --absorber-only (the combined runs use the tuned gain)")
    params = _params(args)
    if args.excitation in ("fig4.2", "fig4.4", "fig4.5"):
        return _absorber_alone_figure(args, params)
    exc, t_read = _excitation(args)
    if args.absorber_only:
        return _simulate_absorber_only(args, params, exc, t_read)
    absorbers = args.absorber or ["none", "passive", "dr", "pi"]
    if exc.frequency_hz is None and any(a in ("dr", "pi") for a in absorbers):
        raise ConfigError("--excitation noise has no frequency to tune DR/PI to; "
                          "use --absorber none or passive")
    motions, amp = {}, {}
    f_read = (float(exc.frequency_hz[min(exc.frequency_hz.size - 1, int(t_read / exc.dt_s))])
              if exc.frequency_hz is not None else 1.0)
    for ab in absorbers:
        m = probe_motion(exc.force_n, exc.dt_s, absorber=ab, params=params,
                         instantaneous_frequency_hz=exc.frequency_hz if ab in ("dr", "pi")
                         else None, branch=args.branch, pi_method=args.pi_method)
        motions[ab] = m
        amp[ab] = amplitude_at(m.probe_displacement_m, exc.dt_s, t_read, f_read)
    obj = {"excitation": args.excitation, "read_time_s": float(t_read),
           "probe_amplitude_m": amp, "absorption_vs_none_pct": {}, "absorption_vs_passive_pct": {}}
    for ab in absorbers:   # no absorption to speak of where the reference does not move
        if "none" in amp and ab != "none":
            obj["absorption_vs_none_pct"][ab] = (100 * (1 - amp[ab] / amp["none"])
                                                 if amp["none"] > 0 else None)
        if "passive" in amp and ab not in ("none", "passive"):
            obj["absorption_vs_passive_pct"][ab] = (100 * (1 - amp[ab] / amp["passive"])
                                                    if amp["passive"] > 0 else None)
    if args.out is not None:
        from vibroelasto.controlsim.figures import time_response

        time_response(motions, args.out, title=f"excitation {args.excitation}",
                      force=(exc.time_s, exc.force_n))
        obj["png"] = str(args.out)
    lines = [f"probe amplitude at {t_read:.3g} s:"] + [
        f"  {ab:8s} {1e3 * a:.5g} mm" for ab, a in amp.items()]
    _emit(args, obj, lines)
    return 0


def _simulate_absorber_only(args, params, exc, t_read) -> int:
    from vibroelasto.controlsim.analysis import amplitude_at
    from vibroelasto.controlsim.simulate import probe_motion
    from vibroelasto.controlsim.stability import dr_dominant_root, pi_dominant_root

    absorbers = args.absorber or ["passive", "dr", "pi"]
    if "none" in absorbers:
        raise ConfigError("--absorber-only needs an absorber: passive, dr or pi, not none")
    if exc.frequency_hz is None and any(a in ("dr", "pi") for a in absorbers):
        raise ConfigError("--excitation noise has no frequency to tune DR/PI to; "
                          "use --absorber passive")
    x0_mm = args.initial_absorber_mm
    if x0_mm is None:
        x0_mm = 1.0 if args.excitation == "free" else 0.0
    f_end = float(exc.frequency_hz[-1]) if exc.frequency_hz is not None else 1.0
    motions, amp, analysed, notes = {}, {}, {}, {}
    for ab in absorbers:
        m = probe_motion(exc.force_n, exc.dt_s, absorber=ab, params=params, primary="fixed",
                         instantaneous_frequency_hz=exc.frequency_hz if ab in ("dr", "pi")
                         else None, branch=args.branch, pi_method=args.pi_method,
                         initial_absorber_displacement_m=1e-3 * x0_mm,
                         dr_gain_factor=args.dr_gain_factor,
                         check_stability=not args.no_range_check)
        f_start = float(exc.frequency_hz[0]) if exc.frequency_hz is not None else f_end
        label = (ab if ab == "passive" else f"{ab} tuned to {f_end:g} Hz" if f_start == f_end
                 else f"{ab} retuned {f_start:g} -> {f_end:g} Hz")
        motions[label] = m
        amp[ab] = amplitude_at(m.absorber_displacement_m, exc.dt_s, t_read, f_end)
        if ab == "pi" or (ab == "dr" and args.dr_gain_factor == 1.0):
            try:
                r = (dr_dominant_root(params, f_end, branch=args.branch) if ab == "dr" else
                     pi_dominant_root(params, f_end, method=args.pi_method))
            except ConfigError:  # no extra root: an ideal, unfiltered PI tunes at once
                analysed[ab] = {"frequency_hz": f_end, "root_1_per_s": None,
                                "settling_time_s": 0.0, "confirmed": True}
                notes[label] = "no extra root (ideal actuator, no filters): tunes at once"
                continue
            if r.root.real >= 0:
                notes[label] = f"unstable: rightmost root {r.root.real:.3g}{r.root.imag:+.3g}j 1/s"
                continue
            analysed[ab] = {"frequency_hz": f_end, "root_1_per_s": [r.root.real, r.root.imag],
                            "settling_time_s": r.settling_time_s, "confirmed": r.confirmed}
            notes[label] = (f"analysed extra root {r.root.real:.3g}{r.root.imag:+.3g}j 1/s, "
                            f"settling 4/|Re| = {r.settling_time_s:.3g} s")
    obj = {"excitation": args.excitation, "primary": "fixed", "read_time_s": float(t_read),
           "initial_absorber_m": 1e-3 * x0_mm, "dr_gain_factor": args.dr_gain_factor,
           "absorber_amplitude_m": amp, "dominant_root": analysed}
    if args.out is not None:
        from vibroelasto.controlsim.figures import absorber_alone_response

        marks = ([args.change_at_s] if args.to_frequency_hz is not None and
                 args.excitation in ("free", "frequency-step") else [])
        absorber_alone_response(motions, args.out, notes=notes, marks_s=marks, title=(
            f"Absorber alone (probe fixed), {args.params}, excitation {args.excitation}"))
        obj["png"] = str(args.out)
    lines = [f"absorber amplitude at {t_read:.3g} s (probe held fixed):"] + [
        f"  {ab:8s} {1e3 * a:.5g} mm" for ab, a in amp.items()] + [
        f"  {ab}: dominant extra root {v['root_1_per_s'][0]:.4g} 1/s, settling "
        f"{v['settling_time_s']:.4g} s" if v["root_1_per_s"] else f"  {ab}: no extra root"
        for ab, v in analysed.items()]
    _emit(args, obj, lines)
    return 0


def _absorber_alone_figure(args, params) -> int:
    import numpy as np

    from vibroelasto.controlsim.absorber_alone import absorber_alone_runs

    if not args.absorber_only:
        raise ConfigError(f"--excitation {args.excitation} is an absorber-alone run: add "
                          "--absorber-only")
    x0 = 1e-3 * (1.0 if args.initial_absorber_mm is None else args.initial_absorber_mm)
    runs = absorber_alone_runs(args.excitation, params, dt_s=args.dt_s,
                               initial_displacement_m=x0)
    amp = {k: float(np.max(np.abs(m.absorber_displacement_m[-max(2, m.time_s.size // 10):])))
           for k, m in runs.motions.items()}
    obj = {"excitation": args.excitation, "primary": "fixed", "initial_absorber_m": x0,
           "absorber_peak_last_tenth_m": amp, "analysed": runs.notes}
    if args.out is not None:
        from vibroelasto.controlsim.figures import absorber_alone_response

        absorber_alone_response(runs.motions, args.out, notes=runs.notes, marks_s=runs.marks_s,
                                title=f"Thesis {args.excitation.replace('fig', 'Fig ')}: absorber "
                                      "alone, probe fixed (ideal actuator, no filters)")
        obj["png"] = str(args.out)
    _emit(args, obj, [f"{k}: peak |xa| over the last tenth {1e3 * a:.4g} mm"
                      + (f"  [{runs.notes[k]}]" if k in runs.notes else "")
                      for k, a in amp.items()])
    return 0
