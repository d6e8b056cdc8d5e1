"""The absorber alone with the probe held fixed: the runs of thesis Figs 4.2, 4.4 and 4.5
(4.1.2.1, 4.1.3.1), each a free vibration from an initial absorber displacement, with the
analysed dominant extra root (settling 4/|Re|) of every tuning beside it.

The thesis simulates these figures with an ideal force actuator and no filters (its gains are
in kg: g = 0.069 kg at 10 Hz), so the named runs strip the actuator and the filters from the
parameter set they are given (``params.without_actuator().without_filters()``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vibroelasto._util.validate import check_option
from vibroelasto.errors import ConfigError

from .params import SystemParams
from .simulate import ProbeMotion, probe_motion
from .stability import dr_dominant_root, pi_dominant_root

FIGURES = ("fig4.2", "fig4.4", "fig4.5")


@dataclass(frozen=True)
class AbsorberAloneRuns:
    name: str
    motions: dict          # panel label -> ProbeMotion
    notes: dict            # panel label -> analysed root / settling text
    marks_s: tuple         # retuning instants, s


def _note(params, controller, f, gain_factor=1.0):
    try:
        r = (dr_dominant_root(params, f) if controller == "dr" else pi_dominant_root(params, f))
    except ConfigError:
        return "no extra root: tunes at once"
    if gain_factor != 1.0 or r.root.real >= 0:
        return "unstable"
    return f"extra root {r.root.real:.3g}{r.root.imag:+.3g}j 1/s, settling {r.settling_time_s:.3g} s"


def absorber_alone_runs(name: str, params: SystemParams, *, dt_s: float = 1e-4,
                        initial_displacement_m: float = 1e-3) -> AbsorberAloneRuns:
    """The panels of thesis Fig 4.2 (a passive, b DR at 10 Hz, c gain x 1.05, d DR at 6.5 Hz,
    below the range), 4.4 (PI at 6.5 and 2 Hz) or 4.5 (PI and DR retuned from 15 to 7.5 Hz at
    2 s), simulated with the probe held fixed."""
    check_option("name", name, FIGURES)
    p = params.without_actuator().without_filters()
    kw = dict(params=p, primary="fixed", initial_absorber_displacement_m=initial_displacement_m)
    motions, notes, marks = {}, {}, ()

    def run(label, absorber, f, n, **extra):
        m: ProbeMotion = probe_motion(np.zeros(n), dt_s, absorber=absorber,
                                      tune_frequency_hz=f, **kw, **extra)
        motions[label] = m

    if name == "fig4.2":
        n = int(round(0.5 / dt_s))
        run("(a) no control force (passive)", "passive", None, n)
        for label, f, gf in (("(b) DR tuned to 10 Hz", 10.0, 1.0),
                             ("(c) DR gain x 1.05", 10.0, 1.05),
                             ("(d) DR tuned to 6.5 Hz", 6.5, 1.0)):
            run(label, "dr", f, n, dr_gain_factor=gf, check_stability=False)
            notes[label] = _note(p, "dr", f, gf)
    elif name == "fig4.4":
        n = int(round(2.0 / dt_s))
        for label, f in (("(a) PI tuned to 6.5 Hz", 6.5), ("(b) PI tuned to 2 Hz", 2.0)):
            run(label, "pi", f, n)
            notes[label] = _note(p, "pi", f)
    else:
        n = int(round(4.0 / dt_s))
        f = np.where(np.arange(n) * dt_s < 2.0, 15.0, 7.5)
        for label, ab in (("(a) PI retuned 15 -> 7.5 Hz", "pi"),
                          ("(b) DR retuned 15 -> 7.5 Hz", "dr")):
            motions[label] = probe_motion(np.zeros(n), dt_s, absorber=ab,
                                          instantaneous_frequency_hz=f, **kw)
            notes[label] = _note(p, ab, 7.5)
        marks = (2.0,)
    return AbsorberAloneRuns(name=name, motions=motions, notes=notes, marks_s=marks)
