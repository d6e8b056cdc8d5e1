"""PNG figures: stability charts (thesis Figs 3.5, 3.8, 4.8, 4.9), time responses (4.2-4.6,
4.10, 4.12) and absorption against excitation amplitude (4.13). Written through atomic_path."""
from __future__ import annotations

import numpy as np

from vibroelasto._util.atomic import atomic_path

from .params import SystemParams
from .stability import dr_dsubdivision, operational_range, pi_dsubdivision


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path):
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    _plt().close(fig)


def dr_chart(params: SystemParams, path, *, from_hz: float = 0.5, to_hz: float = 100.0,
             title: str = "") -> dict:
    """Gain and frequency against delay, branches 1-2 of the absorber and the combined system."""
    plt = _plt()
    rng = operational_range(params, "dr", from_hz=from_hz, to_hz=to_hz)
    f = np.geomspace(max(from_hz, 0.2), to_hz, 3000)
    curves = {"absorber": dr_dsubdivision(params, f, combined=False),
              "combined": dr_dsubdivision(params, f, combined=True)}
    gain_unit = "V s²/m" if params.actuator is not None else "kg"
    fig, (ax_g, ax_f) = plt.subplots(2, 1, figsize=(7.5, 7.5), sharex=True)
    styles = {("absorber", 1): "C0-", ("absorber", 2): "C0--", ("combined", 1): "C3-",
              ("combined", 2): "C3--"}
    for sysname, by_branch in curves.items():
        for b, (tau, g) in by_branch.items():
            lab = f"branch {b}, {sysname}"
            ax_g.plot(tau, g, styles[(sysname, b)], lw=1.3, label=lab)
            ax_f.plot(tau, np.where(np.isfinite(tau), f, np.nan), styles[(sysname, b)], lw=1.3,
                      label=lab)
    for lo, hi in rng.stable_intervals_hz:
        ax_f.axhspan(lo, hi, color="C2", alpha=0.12)
        ax_f.text(0.98, hi, f"operational {lo:.2f}-{hi:.2f} Hz", ha="right", va="bottom",
                  transform=ax_f.get_yaxis_transform(), fontsize=8, color="C2")
    # Show the region around the operational range: delays down to half its lowest frequency.
    f_lo = 0.5 * (rng.min_hz or 5.0)
    tau2, g1 = curves["absorber"][2][0], curves["absorber"][1][1]
    sel = f >= f_lo
    tmax = float(np.nanmax(tau2[sel])) if np.any(np.isfinite(tau2[sel])) else 0.5
    ax_g.set_xlim(0, 1.05 * tmax)
    gsel = g1[sel & (f <= 1.5 * (rng.max_hz or to_hz))]
    ax_g.set_ylim(0, 1.3 * float(np.nanmax(gsel)) if np.any(np.isfinite(gsel)) else 1.0)
    ax_f.set_ylim(0, min(to_hz, 2.5 * (rng.max_hz or to_hz)))
    ax_g.set_ylabel(f"gain g ({gain_unit})")
    ax_f.set_ylabel("frequency (Hz)")
    ax_f.set_xlabel("delay τ (s)")
    ax_g.legend(fontsize=8)
    ax_g.set_title(title or "DR stability chart (D-subdivision)")
    for ax in (ax_g, ax_f):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, path)
    return rng.as_dict()


def pi_chart(params: SystemParams, path, *, from_hz: float = 0.5, to_hz: float = 100.0,
             title: str = "") -> dict:
    """Ki against Kp and frequency against Kp: the absorber's tuning curve and the combined
    system's stability boundary (exact filters). Our sign convention: the thesis's Figs 3.8 and
    4.9 plot -Kp and -Ki."""
    plt = _plt()
    rng = operational_range(params, "pi", from_hz=from_hz, to_hz=to_hz)
    f = np.geomspace(max(from_hz, 0.5), to_hz, 3000)
    kp_a, ki_a = pi_dsubdivision(params, f, combined=False)
    kp_c, ki_c = pi_dsubdivision(params, f, combined=True)
    u = ("V s²/m", "V s/m") if params.actuator is not None else ("kg", "kg/s")
    fig, (ax_k, ax_f) = plt.subplots(2, 1, figsize=(7.5, 7.5), sharex=True)
    ax_k.plot(kp_a, ki_a, "C0-", label="absorber (tuning curve)")
    ax_k.plot(kp_c, ki_c, "C3-", label="combined (imaginary root)")
    ax_k.plot([0], [0], "k*", ms=10, label="passive point Kp = Ki = 0")
    ax_f.plot(kp_a, f, "C0-", label="absorber")
    ax_f.plot(kp_c, f, "C3-", label="combined")
    for lo, hi in rng.stable_intervals_hz:
        ax_f.axhspan(lo, hi, color="C2", alpha=0.12)
    ax_f.set_yscale("log")
    lim = np.nanpercentile(np.abs(np.concatenate([kp_a[f > 3], kp_c[f > 3]])), 95)
    ax_k.set_xlim(-1.2 * lim, 1.2 * lim)
    ki_lim = np.nanpercentile(np.abs(np.concatenate([ki_a[f > 3], ki_c[f > 3]])), 90) * 1.5
    ax_k.set_ylim(-ki_lim, ki_lim)
    ax_k.set_ylabel(f"Ki ({u[1]})")
    ax_f.set_ylabel("frequency (Hz)")
    ax_f.set_xlabel(f"Kp ({u[0]})")
    ax_k.legend(fontsize=8)
    iv = ", ".join(f"{lo:.2f}-{hi:.2f}" for lo, hi in rng.stable_intervals_hz)
    ax_k.set_title(title or f"PI stability chart; operational {iv} Hz (shaded)")
    for ax in (ax_k, ax_f):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, path)
    return rng.as_dict()


def time_response(motions: dict, path, *, title: str = "", force=None) -> None:
    """Probe (solid) and absorber (dotted) displacement per absorber, in mm, against time."""
    plt = _plt()
    n = len(motions) + (force is not None)
    fig, axes = plt.subplots(n, 1, figsize=(8, 1.9 * n + 0.8), sharex=True, squeeze=False)
    axes = axes[:, 0]
    i = 0
    if force is not None:
        t, fe = force
        axes[0].plot(t, fe, "k-", lw=0.6)
        axes[0].set_ylabel("force (N)")
        i = 1
    for name, m in motions.items():
        ax = axes[i]
        ax.plot(m.time_s, 1e3 * m.probe_displacement_m, "C0-", lw=0.8, label="probe xp")
        if name != "none":
            ax.plot(m.time_s, 1e3 * m.absorber_displacement_m, "C1:", lw=0.8, label="absorber xa")
        ax.set_ylabel(f"{name}\n(mm)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        i += 1
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(title)
    fig.tight_layout()
    _save(fig, path)


def absorption_amplitude(sweep, path, *, title: str = "") -> None:
    """Thesis Fig 4.13: probe amplitude with/without absorption, and absorption (%)."""
    plt = _plt()
    fig, (ax_a, ax_p) = plt.subplots(1, 2, figsize=(10, 4))
    ax_a.plot(sweep.amplitude_n, 1e3 * sweep.probe_none_m, "C3o-", label="no absorber")
    ax_a.plot(sweep.amplitude_n, 1e3 * sweep.probe_without_m, "C1^--",
              label="absorber, controller off")
    ax_a.plot(sweep.amplitude_n, 1e3 * sweep.probe_with_m, "C0s-", label="with absorption")
    ax_a.set_xlabel("force amplitude Fe (N)")
    ax_a.set_ylabel("probe amplitude (mm)")
    ax_a.legend(fontsize=8)
    ax_p.plot(sweep.amplitude_n, sweep.absorption_pct, "C2o-")
    ax_p.set_xlabel("force amplitude Fe (N)")
    ax_p.set_ylabel("absorption against no absorber (%)")
    for ax in (ax_a, ax_p):
        ax.grid(alpha=0.3)
    fig.suptitle(title or "Absorption against excitation amplitude (Coulomb friction)")
    fig.tight_layout()
    _save(fig, path)


def absorber_alone_response(motions: dict, path, *, title: str = "", notes: dict | None = None,
                            marks_s=()) -> None:
    """The absorber alone (probe held fixed), thesis Figs 4.2, 4.4, 4.5: absorber displacement
    in mm against time, one panel per entry of ``motions`` (label -> ProbeMotion). ``notes``
    (label -> text) is written in the panel; ``marks_s`` are times drawn as dashed lines
    (e.g. a retuning instant)."""
    plt = _plt()
    n = len(motions)
    fig, axes = plt.subplots(n, 1, figsize=(8, 1.9 * n + 0.8), sharex=True, squeeze=False)
    for ax, (name, m) in zip(axes[:, 0], motions.items()):
        ax.plot(m.time_s, 1e3 * m.absorber_displacement_m, "C1-", lw=0.8, label="absorber xa")
        for t in marks_s:
            ax.axvline(t, color="k", ls="--", lw=0.7)
        ax.set_ylabel("xa (mm)")
        note = f"    [{notes[name]}]" if notes and name in notes else ""
        ax.set_title(name + note, fontsize=9, loc="left")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title or "Absorber alone, probe held fixed", fontsize=10)
    fig.tight_layout()
    _save(fig, path)
