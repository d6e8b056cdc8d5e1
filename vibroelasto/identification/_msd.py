"""Methods ``msd-ls``, ``msd-iv`` and ``msd-vp``: mass-spring-damper chains identified from
the motion relative to the moving probe (thesis 5.1.3; docs/theory.md, "Mass-spring-damper
identification"): their options (:class:`MSDParams`), the choice of the probe model
(:func:`choose_probe`) and the driver. The solvers are in
:mod:`vibroelasto.identification.msd`.

- ``msd-ls``: the thesis iteration (5.1.3.1), each step a least-squares solve;
- ``msd-iv``: the thesis iteration, each step an instrumental-variables solve;
- ``msd-vp``: variable projection on the ratio form (each equation divided by its mass,
  the probe acceleration eliminated by projection, Levenberg-Marquardt on the rest).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vibroelasto._util.limits import check_ceiling
from vibroelasto._util.validate import (check_integer, check_option, check_positive,
                                        check_range)
from vibroelasto.errors import ConfigError, InputError, SchemaError
import vibroelasto.identification.msd as _solvers
from vibroelasto.identification import _tf
from vibroelasto.identification.derivatives import (ESTIMATORS, GAUSSIAN_RATE,
                                                    default_cutoff_hz, make_estimator)
from vibroelasto.identification.probe_band import detect_probe_band
from vibroelasto.identification.result import IdentificationResult, ProbeChoice
from vibroelasto.io.container import PROBE_MOTION_RECORD_FIELDS

METHODS = ("msd-ls", "msd-iv", "msd-vp")
PROBES = ("auto", "unknown", "external", "rigid-boundary", "stationary")
MASS_MODELS = _solvers.MASS_MODELS
NORMALISATION = _tf.NORMALISATION


@dataclass(frozen=True)
class MSDParams:
    """Options of the MSD methods ``msd-ls``, ``msd-iv``, ``msd-vp`` (section
    ``[identify.msd]``).

    Parameters
    ----------
    node_stride : int or None
        Every ``node_stride``-th tracking window is a node of the chain. None (default):
        the smallest stride whose elements are at least ``element_m`` long (the inertial
        and viscous terms MSD needs grow with the element while the tracking error of its
        two nodes does not; docs/identification.md); on a column too short for 4 such
        nodes, the longest elements that still leave 3 interior nodes.
    element_m : float
        ``node_stride=None``: the shortest element, in metres.
    derivative : "bandpass", "kalman", "consistent" or "thesis"
        Derivative estimator (docs/identification.md): ``bandpass`` (default), one
        zero-phase band-pass on every signal of the equation with exact derivatives, so
        the equation still holds and a tracker's drift is gone.
    cutoff_hz : float or None
        The derivative estimator's bandwidth, in Hz; None: for ``bandpass``, 1.2 x the
        upper edge of the band the tissue moves in (where the spectrum of the lines' total
        compressions falls to 20 dB above its high-frequency floor; :func:`signal_band_hz`),
        between 10 Hz and an eighth of the frame rate; for the others their default
        (kalman 20 Hz, consistent 30, thesis 15).
    highpass_hz : float
        ``derivative="bandpass"``: its high-pass corner, in Hz.
    mass_model : "averaged", "consistent" or "lumped"
        How each node's inertia is spread over its two elements
        (:class:`~vibroelasto.identification.msd.Layout`): the mean of the consistent and
        lumped mass matrices (default; exact to 0.1 % for elements spanning 1 to 8 masses
        of a chain, where the other two are off by up to 4 % in opposite directions), the
        consistent mass matrix of bar elements, or the thesis's masses lumped at the nodes.
    probe : "auto", "unknown", "external", "rigid-boundary" or "stationary"
        The probe acceleration is unknown (estimated per frame), taken from the file's
        probe record (the accelerometer's ``/probe_acceleration_m_s2`` as it is, else
        ``/probe_displacement_m`` differentiated by the derivative estimator), from the
        deepest node taken as fixed in space, or zero ("stationary"); "auto" (default) is
        "stationary" for motion already relative to a reference fixed in space,
        "external" when a probe record is present, else "unknown" with the probe's band(s)
        found from the common-mode spectrum of the nodes' motion
        (:func:`~vibroelasto.identification.probe_band.detect_probe_band`) when the
        evidence is strong, "stationary" when the spectrum shows no common-mode motion
        above the noise at all, free at every frame otherwise. The result's ``probe``
        (:class:`~vibroelasto.identification.ProbeChoice`) says which and why.
    probe_band_hz : (lo, hi) or None
        Unknown probe: restrict its acceleration to this band, in Hz (where the probe is
        known to move); None leaves it free at every frame, as the thesis (or, with
        ``probe="auto"``, restricts it to the detected band(s)).
    tol : float or None
        Stopping rule on delta_m, delta_b, delta_k (thesis eq. 5.12); None: 4.5e-3 for the
        thesis iteration (the thesis's tolerance), 1e-5 for msd-vp.
    max_iter : int
        Most iterations per line.
    iv_far_nodes : int
        ``msd-iv``: how many of the nodes at least 2 away from each equation give its
        instruments (the nearest on each side first;
        :func:`~vibroelasto.identification.msd.spatial_instruments`).
    iv_lag_s : float
        ``msd-iv``: the instruments also shifted by +- this, in seconds (0: unshifted
        only). With a probe record, the record's span (its filtered acceleration shifted
        by multiples of 2 ms up to +-16 ms) is projected out of the instruments: a
        tracker's error that grows with the motion relative to the probe reaches every
        node through the probe's part of that motion (docs/identification.md); not where
        that leaves the instruments weak (a probe that moves with the tissue).

    Examples
    --------
    >>> from vibroelasto.identification import IdentificationParams, MSDParams
    >>> p = IdentificationParams(method="msd-vp", msd=MSDParams(probe="external"))
    >>> p.msd.probe, p.msd.node_stride_for(0.75e-3)     # elements of at least 7.5 mm
    ('external', 10)
    """
    node_stride: int | None = None
    element_m: float = 7.5e-3
    derivative: str = "bandpass"
    cutoff_hz: float | None = None
    highpass_hz: float = 2.0
    mass_model: str = "averaged"
    probe: str = "auto"
    probe_band_hz: tuple | None = None
    tol: float | None = None
    max_iter: int = 50
    iv_far_nodes: int = 3
    iv_lag_s: float = 0.01

    def __post_init__(self):
        check_option("derivative", self.derivative, ESTIMATORS)
        check_option("probe", self.probe, PROBES)
        if self.node_stride is not None:
            check_integer("node_stride", self.node_stride, minimum=1)
        check_option("mass_model", self.mass_model, MASS_MODELS)
        check_integer("max_iter", self.max_iter, minimum=1)
        check_ceiling("max_iter", self.max_iter, "identify_iterations")
        check_integer("iv_far_nodes", self.iv_far_nodes, minimum=1)
        check_range("iv_lag_s", self.iv_lag_s, 0.0, 1.0)
        if self.tol is not None:
            check_range("tol", self.tol, 1e-14, 1.0, fix="a relative tolerance (below 1e-14 "
                        "no double-precision fit can meet it)")
        for name in ("highpass_hz", "element_m"):
            check_positive(name, getattr(self, name))
        # the filters' lengths grow as 1 / frequency: below these a filter is longer than
        # any scan (and its allocation unbounded); vibro-elastography's band is 5-25 Hz
        check_range("highpass_hz", self.highpass_hz, 0.1, 1e4, unit="Hz")
        if self.cutoff_hz is not None:
            check_range("cutoff_hz", self.cutoff_hz, 1.0, 1e5, unit="Hz",
                        fix="the derivative's low-pass corner, above the tissue's band")
        _tf.check_band("probe_band_hz", self.probe_band_hz)
        if self.derivative == "bandpass" and self.cutoff_hz is not None and \
                self.highpass_hz >= self.cutoff_hz:
            raise ConfigError(f"highpass_hz={self.highpass_hz:g} must be below "
                              f"cutoff_hz={self.cutoff_hz:g}")

    def cutoff_for(self, frame_rate_hz: float, motion=None) -> float:
        """The derivative estimator's bandwidth at ``frame_rate_hz``, in Hz (from the
        ``motion``'s band when it is given and the rule needs it)."""
        if self.cutoff_hz is not None:
            return float(self.cutoff_hz)
        c = default_cutoff_hz(self.derivative, frame_rate_hz)
        if self.derivative == "bandpass" and motion is not None:
            top = signal_band_hz(motion, frame_rate_hz)
            if np.isfinite(top):
                c = min(max(1.2 * top, 10.0), frame_rate_hz / GAUSSIAN_RATE)
        return float(c)

    def node_stride_for(self, window_step_m: float) -> int:
        """The node stride used on windows ``window_step_m`` apart (before the rule for a
        short column)."""
        if self.node_stride is not None:
            return int(self.node_stride)
        return max(1, int(np.ceil(self.element_m / window_step_m - 1e-6)))


def signal_band_hz(x, frame_rate_hz: float, *, snr_db: float = 20.0) -> float:
    """The upper edge of the band the tissue moves in, in Hz (NaN when none stands out).

    The total compression of each line, ``x_0 - x_{n-1}`` (which holds no probe motion),
    pooled over lines: Welch spectrum with 1 s segments (at most a quarter of the record);
    the floor is its median above a quarter of the frame rate (tracking jitter); the edge
    is the highest frequency below that whose power is ``snr_db`` above the floor.
    """
    from scipy import signal

    d = np.asarray(x[:, :, 0] - x[:, :, -1], dtype=float)
    n = d.shape[0]
    nper = int(min(max(16, round(frame_rate_hz)), max(16, n // 4)))
    if n < 2 * nper:
        return float("nan")
    f, p = signal.welch(d - d.mean(axis=0), fs=frame_rate_hz, nperseg=nper, axis=0)
    p = p.mean(axis=1)
    hi = f >= frame_rate_hz / 4
    floor = float(np.median(p[hi])) if hi.any() else 0.0
    above = np.nonzero((p > floor * 10 ** (snr_db / 10)) & ~hi & (f > 0))[0]
    return float(f[above[-1]]) if above.size and floor > 0 else float("nan")


def check_input(x, fs: float, p: MSDParams):
    """The derivative estimator ``p`` asks for at ``fs``, checked against the record:
    its band below the frame rate's limit, its edge frames fewer than a quarter of it."""
    if p.probe_band_hz is not None and p.probe_band_hz[1] > fs / 2:
        raise InputError(f"probe_band_hz upper edge {p.probe_band_hz[1]:g} Hz is above "
                         f"the Nyquist frequency {fs / 2:g} Hz of frame_rate_hz={fs:g}")
    n_frames = x.shape[0]
    cutoff = p.cutoff_for(fs, x)          # the tissue's band: one Welch pass
    limit = fs / GAUSSIAN_RATE if p.derivative in ("bandpass", "consistent") else fs / 2
    if cutoff > limit or cutoff >= fs / 2:
        raise InputError(f"cutoff_hz={cutoff:g} of the {p.derivative} derivative "
                         f"estimator is above {limit:g} Hz, the most it allows at "
                         f"{fs:g} frames/s: lower cutoff_hz or record faster")
    if p.derivative == "bandpass" and p.highpass_hz >= cutoff:
        raise InputError(f"highpass_hz={p.highpass_hz:g} is not below the band-pass's "
                         f"upper corner {cutoff:g} Hz at {fs:g} frames/s: lower "
                         "highpass_hz or record faster")
    est = make_estimator(p.derivative, cutoff, highpass_hz=p.highpass_hz)
    if p.derivative == "bandpass":
        edge = est.edge_frames(1 / fs)
        if n_frames <= 4 * edge:
            raise InputError(f"{n_frames} frames ({n_frames / fs:.3g} s) are too few for "
                             f"the band-pass's {p.highpass_hz:g} Hz high-pass, which "
                             f"spoils {edge} frames ({edge / fs:.3g} s) at each end: "
                             f"record more than {4 * edge / fs:.3g} s, or raise "
                             "highpass_hz (identify.msd.highpass_hz)")
    return est


def _record_kind(records) -> str:
    return ("the accelerometer record /probe_acceleration_m_s2"
            if "probe_acceleration_m_s2" in records else
            "the probe displacement record /probe_displacement_m")


def choose_probe(p: MSDParams, motion_reference: str, records: dict, x, fs: float
                 ) -> ProbeChoice:
    """The probe model for motion ``x`` relative to ``motion_reference`` ("probe" or
    "inertial": motion relative to a tissue node is refused before this), with the probe
    motion ``records`` the motion carries (:data:`~vibroelasto.io.container.
    PROBE_MOTION_RECORD_FIELDS`)."""
    mode = p.probe
    given = None if p.probe_band_hz is None else (tuple(p.probe_band_hz),)
    source = "given" if given else "none"
    if mode == "auto":
        if motion_reference == "inertial":
            return ProbeChoice("stationary", "the motion is relative to a reference fixed in "
                               "space (external or rigid-boundary compensation)",
                               band_source=source)
        if records:
            return ProbeChoice("external", f"the file carries {_record_kind(records)}",
                               record=_used_record(records), band_source=source)
        why = "the file carries no record of the probe's motion"
        if given is not None or x.shape[2] < 4:
            return ProbeChoice("unknown", why, band_source=source, bands_hz=given or ())
        dec = detect_probe_band(x, fs, max_hz=fs / 2)
        found = dict(detection=dec.reason, evidence=dec.evidence)
        if dec.claimed:
            return ProbeChoice(
                "unknown", why + "; its motion was found in the band(s) " + ", ".join(
                    f"{lo:g}-{hi:g} Hz" for lo, hi in dec.bands_hz),
                band_source="detected", bands_hz=tuple(dec.bands_hz),
                tones_hz=tuple(dec.tones_hz), **found)
        if "peaks" in dec.evidence and not dec.evidence["peaks"]:
            # no common-mode motion beyond the noise anywhere: the probe is taken as
            # stationary (its motion coherent with the force, if any, is invisible to the
            # spectrum and is then read as tissue; see docs/identification.md)
            return ProbeChoice("stationary", why + "; the common-mode spectrum of the nodes "
                               "shows no probe motion above the noise", **found)
        return ProbeChoice("unknown", why + "; free at every frame (" + dec.reason + ")",
                           **found)
    if motion_reference == "inertial" and mode == "external":
        raise ConfigError("probe='external' adds the probe's acceleration, but this motion is "
                          "already relative to a reference fixed in space (external or "
                          "rigid-boundary compensation): use probe='stationary', or identify "
                          "the tracked motion (displacement.h5)")
    if mode == "external" and not records:
        raise SchemaError("probe='external' needs a probe record, and the displacement file has "
                          "neither /probe_acceleration_m_s2 nor /probe_displacement_m: use "
                          "probe='unknown' or 'rigid-boundary'")
    if mode == "external":
        return ProbeChoice("external", f"probe='external': {_record_kind(records)}",
                           record=_used_record(records))
    if mode == "unknown":
        why = "probe='unknown': estimated at every frame"
        if given is not None:
            why += f", within {given[0][0]:g}-{given[0][1]:g} Hz"
        return ProbeChoice("unknown", why, band_source=source, bands_hz=given or ())
    return ProbeChoice(mode, {"stationary": "probe='stationary': taken as not moving",
                              "rigid-boundary": "probe='rigid-boundary': the deepest node is "
                                                "taken as fixed in space"}[mode])


def _used_record(records) -> str:
    return "acceleration" if "probe_acceleration_m_s2" in records else "displacement"


def _record_span(signal, fs):
    """``signal`` shifted by multiples of 2 ms up to +-16 ms, (n_obs, n_shifts)."""
    step = max(1, int(round(0.002 * fs)))
    reach = max(step, int(round(0.016 * fs)))
    return np.stack([_solvers._shift(signal[:, None], L)[:, 0]
                     for L in range(-reach, reach + 1, step)], axis=1)


def _notes(probe: ProbeChoice, p: MSDParams, rse: dict, n_lines: int) -> tuple:
    """The sentences a user should read beside an MSD result."""
    notes = []
    if probe.band_source == "detected":
        notes.append(f"probe acceleration restricted to the band(s) found in the data: "
                     f"{probe.detection} (evidence in the result's probe.evidence; results.h5 "
                     "attribute probe_evidence)")
    elif probe.detection:
        notes.append(f"no probe band claimed: {probe.detection}")
    if probe.model == "stationary" and p.probe == "auto" and probe.detection:
        notes.append("no probe motion above the noise in the common-mode spectrum: the "
                     "probe was taken as stationary (probe motion coherent with the force "
                     "cannot be seen there and would bias damping and mass; give a probe "
                     "record or probe_band_hz if the probe is known to move)")
    if probe.model == "unknown" and probe.band_source == "none":
        notes.append("the probe acceleration was left free at every frame, which is nearly "
                     "degenerate with the force (docs/identification.md): damping and mass "
                     "(and often stiffness) are unreliable at tracker noise, as with a "
                     "stationary probe or one moving only with the force; give "
                     "probe_band_hz, a probe record, or use method='tf' for stiffness")
    worst = [np.nanmax(np.where(np.isfinite(rse[key]), rse[key], -np.inf), axis=0)
             for key in ("damping", "mass")]
    if np.isfinite(np.max(worst)):
        bad = int((np.max(worst, axis=0) > 0.1).sum())
        if bad:
            notes.append(f"on {bad} of {n_lines} lines the fit's relative standard error "
                         "of damping or mass exceeds 0.1 (relative_se): the data cannot "
                         "support them there")
    return tuple(notes)


def identify(m, params, est) -> IdentificationResult:
    """An MSD method (``params.method``) on the prepared motion ``m``
    (:class:`~vibroelasto.identification.api.Motion`), with the derivative estimator
    ``est`` that :func:`check_input` made."""
    p = params.msd
    method = params.method
    x, fs = m.x, m.frame_rate_hz
    n_frames, n_lines, n_nodes = x.shape
    dt = 1.0 / fs
    cutoff = est.cutoff_hz
    kin = est(x, dt)
    tr = kin.trim
    sl = slice(tr, n_frames - tr)
    # the records of the probe's motion: a force record says nothing of how the probe moves
    records = {k: v for k, v in m.records.items() if k in PROBE_MOTION_RECORD_FIELDS}
    probe = choose_probe(p, m.motion_reference, records, x, fs)
    acs = acs_lines = None
    exclude = None
    if probe.model == "external":
        if "probe_acceleration_m_s2" in records:
            acs = est.smooth(records["probe_acceleration_m_s2"], dt)[sl]
        else:
            acs = est(records["probe_displacement_m"][:, None], dt).a[sl, 0]
        if method == "msd-iv":
            # a tracker's error grows with the motion relative to the probe, whose probe
            # part is common to every node and so reaches the instruments; with the probe
            # known, that part is projected out of them
            exclude = _record_span(acs, fs)
    elif probe.model == "stationary":
        acs = np.zeros(n_frames - 2 * tr)
    elif probe.model == "rigid-boundary":
        acs_lines = -kin.a[sl, :, -1]                            # a_cs = -a_{boundary, r}
    n_used = n_frames - 2 * tr
    lay = _solvers.Layout(n_nodes, p.mass_model)
    known = probe.model != "unknown"
    solver = "iv" if method == "msd-iv" else "ls"
    lag = int(round(p.iv_lag_s * fs))
    iv = {"n_far": p.iv_far_nodes, "lags": (0, lag, -lag) if lag else (0,),
          "exclude": exclude}
    instruments = None
    if solver == "iv":
        instruments = (f"x, v, a of the {p.iv_far_nodes} nearest nodes at least 2 away from "
                       f"each row, shifted by 0 and +-{lag} frames"
                       + ("; the probe record's span projected out of them where they keep "
                          "10 % of the regressors' variance" if exclude is not None else ""))
    if not known and n_nodes < 4:
        raise InputError(f"each line has {n_nodes} nodes; with the probe acceleration unknown "
                         "the MSD methods need at least 4 (2 interior equations per frame): "
                         "use more windows, a smaller node_stride, probe='external', or "
                         "method='tf'")
    if solver == "iv" and n_nodes < 4:
        raise InputError(f"each line has {n_nodes} nodes; msd-iv needs at least 4 (its "
                         "instruments are nodes 2 or more away from each equation): use more "
                         "windows, a smaller node_stride, or method='msd-ls'")
    basis = None
    if not known and probe.bands_hz:
        basis = _solvers.probe_basis(n_used, dt, probe.bands_hz, tones_hz=probe.tones_hz)
    n_c = 0 if known else (n_used if basis is None else basis.shape[1])
    n_eq = n_used * lay.nr
    n_unknown = lay.n_params + n_c
    if n_eq < n_unknown + 1:
        raise InputError(f"too few frames: {n_frames} frames ({n_used} after the derivative "
                         f"filter's {tr} edge frames each side) give {n_eq} equations for "
                         f"{n_unknown} unknowns ({lay.n_params} chain parameters + {n_c} probe "
                         "accelerations); record more frames")
    tol = p.tol if p.tol is not None else (1e-5 if method == "msd-vp" else 4.5e-3)
    n_el = n_nodes - 1
    mass = np.full((n_el, n_lines), np.nan)
    mrows = slice(1, n_nodes - 1)
    damping = np.empty((n_el, n_lines))
    stiffness = np.empty((n_el, n_lines))
    probe_acc = np.full((n_frames, n_lines), np.nan)
    rse = {key: np.full((n_el, n_lines), np.nan) for key in ("mass", "damping", "stiffness")}
    hist = {key: np.full((n_lines, p.max_iter), np.nan)
            for key in ("delta_m", "delta_b", "delta_k", "cost")}
    converged = np.zeros(n_lines, dtype=bool)
    n_it = np.zeros(n_lines, dtype=int)
    # the residual's samples are correlated over about 1 / (2 x bandwidth): the standard
    # errors of the fits (which count every sample) scaled to the independent ones
    band = cutoff - (p.highpass_hz if p.derivative == "bandpass" else 0.0)
    se_scale = float(np.sqrt(max(1.0, fs / (2.0 * band))))
    for line in range(n_lines):
        X, V, A = kin.x[sl, line], kin.v[sl, line], kin.a[sl, line]
        a_known = None if not known else (acs if acs is not None else acs_lines[:, line])
        if method == "msd-vp":
            fit = _solvers.solve_vp(X, V, A, tol=tol, max_iter=p.max_iter,
                                    probe_acceleration=a_known, probe_basis=basis,
                                    mass_model=p.mass_model)
        elif known:
            fit = _solvers.solve_known(X, V, A, a_known, solver=solver,
                                       mass_model=p.mass_model, iv=iv)
        else:
            fit = _solvers.solve_thesis(X, V, A, solver=solver, tol=tol, max_iter=p.max_iter,
                                        probe_basis=basis, mass_model=p.mass_model, iv=iv)
        mass[mrows, line] = fit.mass
        damping[:, line] = fit.damping
        stiffness[:, line] = fit.stiffness
        probe_acc[sl, line] = fit.probe_acceleration
        rse["mass"][mrows, line] = se_scale * fit.relative_se["mass"]
        rse["damping"][:, line] = se_scale * fit.relative_se["damping"]
        rse["stiffness"][:, line] = se_scale * fit.relative_se["stiffness"]
        for key in hist:
            h = fit.history[key][:p.max_iter]
            hist[key][line, :len(h)] = h
        converged[line] = fit.converged
        n_it[line] = fit.n_iterations
    bad = np.nonzero(~converged)[0]
    message = (f"all {n_lines} lines converged" if not bad.size else
               f"{bad.size} of {n_lines} lines did not converge within {p.max_iter} "
               f"iterations (history): lines {', '.join(map(str, bad[:20]))}"
               + (" ..." if bad.size > 20 else ""))
    spectra = _tf.spectra(x, fs, params.tf)
    return IdentificationResult(
        method=method, params=params, relative_stiffness=stiffness.copy(),
        coherence=spectra.coherence, element_depth_m=m.element_depth_m,
        lateral_m=m.lateral_m, node_depth_m=m.node_depth_m, band_hz=spectra.band_edges,
        normalisation=NORMALISATION, converged=bool(converged.all()),
        n_iterations=int(n_it.max()) if n_it.size else 0, message=message,
        notes=_notes(probe, p, rse, n_lines), probe=probe, node_stride=m.node_stride,
        motion_reference=m.motion_reference, mass=mass, damping=damping,
        stiffness=stiffness, relative_se=rse, probe_acceleration=probe_acc,
        line_converged=converged, line_iterations=n_it, history=hist, cutoff_hz=cutoff,
        instruments=instruments)
