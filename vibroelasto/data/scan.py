"""Complete synthetic scans: phantom chains + excitation + vibrating probe + RF, with truth.

The exciter pushes the tissue with a total force ``F(t)`` spread uniformly over
``force_area_m2``; each A-line's column (cross-section ``column_area_m2``) is pushed at
the skin by ``F(t) column_area_m2 / force_area_m2``. The probe feels the reaction,
``-F(t)`` (positive into the tissue), and moves according to controlsim's probe + hand +
absorber model (or a motion the user gives). Every echo is timed from the moving probe.
An accelerometer on the probe may be simulated too: the probe's acceleration at the frame
instants plus white noise; and a force sensor between the exciter and the probe face: the
force the face applies to the tissue, ``F(t) / force_area_m2`` over the face's area
(``n_lines * line_pitch_m`` by ``probe_elevation_m``), at the frame instants plus white
noise.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vibroelasto._util.limits import check_ceiling, limit
from vibroelasto._util.validate import (check_nonnegative, check_option, check_positive,
                                        check_range)
from vibroelasto.data.chain import ChainStepper
from vibroelasto.data.excitation import Excitation, ForceSignal, make_force
from vibroelasto.data.phantom import ChainParameters, Phantom, named_phantom, phantom_chains
from vibroelasto.data.rf import RFParams, RFRenderer, make_scatterers
from vibroelasto.errors import ConfigError
from vibroelasto.io.container import PROBE_ACCELERATION_LIMIT_M_S2, PROBE_FORCE_LIMIT_N

ABSORBER_CHOICES = ("none", "passive", "dr", "pi")
TISSUE_CHOICES = ("chain", "fem")
#: Rows of the FEM truth grid per chain element (the grid's depth step is the element's
#: length over this, so that the chain's nodes are grid rows).
FEM_ROWS_PER_ELEMENT = 4
#: RMS of the accelerometer's white noise, m/s^2: a MEMS accelerometer's noise over the
#: bandwidth of the frames.
ACCELEROMETER_NOISE_M_S2 = 0.05
#: The noisiest accelerometer simulated (RMS, m/s^2: 10 g); far beyond any real one.
MAX_ACCELEROMETER_NOISE_M_S2 = 100.0
#: RMS of the force sensor's white noise, N: a small strain-gauge load cell (a few newtons
#: full scale) over the bandwidth of the frames.
FORCE_NOISE_N = 1e-3
#: The noisiest force sensor simulated (RMS, N); far beyond any real one.
MAX_FORCE_NOISE_N = 10.0
#: Length of the probe face across the imaging plane (elevation), m: a linear array's
#: elevational aperture is 4-10 mm; the face's other side is ``n_lines * line_pitch_m``.
PROBE_ELEVATION_M = 0.01
#: The range of elevations accepted, m (a needle's 0.1 mm to a 10 cm exciter plate).
PROBE_ELEVATION_RANGE_M = (1e-4, 0.1)
#: Tuning frequency of an active absorber when the excitation has no single frequency.
DEFAULT_TUNE_HZ = 10.0


@dataclass(frozen=True)
class ScanConfig:
    """Everything that defines a synthetic scan (all SI units).

    Parameters
    ----------
    phantom : Phantom
    absorber : str
        ``none``, ``passive``, ``dr`` or ``pi`` (controlsim); ignored when
        ``probe_displacement_m`` is given.
    excitation : Excitation
        Default: the 5-25 Hz sweep over 10 s, 0.5 N peak.
    duration_s, frame_rate_hz : float
        Scan length (10 s) and frames per second (100 Hz).
    n_lines : int
        A-lines, ``rf.line_pitch_m`` apart, centred on lateral 0 (128).
    seed : int
        Seeds the excitation noise, the scatterers, the electronic noise and the
        accelerometer noise (each its own stream).
    rf : RFParams
    n_elements : int
        Chain elements (= nodes) per line (40, i.e. 1 mm apart over 4 cm).
    column_area_m2 : float
        Cross-section of each line's tissue column (1 cm^2).
    force_area_m2 : float
        Area over which the exciter's force is spread (100 cm^2; an effective area of the
        exciter plate and the tissue it loads: with 0.5 N it gives tissue displacements of
        about 0.1-0.3 mm and, without an absorber, probe motion of about 0.1-0.5 mm).
    absorber_params : controlsim SystemParams or None
        None: Tables 3.1-3.4 (``thesis-ch3``).
    absorber_tune_hz : float or None
        Tuning of an active absorber; default: the tone's frequency, the sweep's
        instantaneous frequency (clipped to the absorber's stable range), or 10 Hz for
        noise, multi-tone and arrays.
    probe_displacement_m : (n_frames,) array or None
        A user-given probe motion at the frame instants (metres, + into the tissue).
    max_step_s : float
        Longest step of the piecewise-constant force (1 ms); the step is
        ``1 / (frame_rate_hz * q)`` with the smallest integer ``q`` that respects it.
    write_probe_record : bool
        Also write the probe motion as ``/probe_displacement_m`` (an "external tracker"
        record that the pipeline may use); it is always in ``/truth``.
    write_probe_acceleration : bool
        Also write an accelerometer record ``/probe_acceleration_m_s2``: the probe's
        acceleration at the frame instants (m/s^2, + into the tissue) plus white noise of
        RMS ``accelerometer_noise_m_s2``; the noise-free acceleration goes to
        ``/truth/probe_acceleration_m_s2``. Needs the simulated probe motion (not with
        ``probe_displacement_m``).
    accelerometer_noise_m_s2 : float
        RMS of the accelerometer's white noise, m/s^2, >= 0 (0.05: a MEMS accelerometer
        over the frames' bandwidth).
    write_probe_force : bool
        Also write a force-sensor record ``/probe_force_n``: the total force the probe face
        applies to the tissue at the frame instants (N, + pushing into the tissue; see
        :attr:`probe_force_per_exciter_n`) plus white noise of RMS ``force_noise_n``; the
        noise-free force goes to ``/truth/probe_force_n``.
    force_noise_n : float
        RMS of the force sensor's white noise, N, in [0, 10] (0.001: a small load cell over
        the frames' bandwidth).
    probe_elevation_m : float
        Length of the probe face across the imaging plane, m (0.01): the face is
        ``n_lines * line_pitch_m`` by this, and its force is the exciter's pressure over
        that area (for ``tissue="fem"``, a plane-strain model whose face force is per metre
        of elevation, the force per metre times this length).
    chunk_frames : int
        Frames simulated and written at a time (memory does not grow with the scan).
    tissue : str
        ``chain`` (default): one mass-spring-damper chain per line; ``fem``: the 2-D
        plane-strain viscoelastic continuum of :mod:`vibroelasto.data.fem` (the exciter's
        pressure ``F / force_area_m2`` on the probe face, the lines' aperture wide), whose
        axial and lateral motion both move the scatterers.
    fem : FEMParams or None
        The continuum's mesh and boundaries (``tissue="fem"``); default ``FEMParams`` with
        ``max_frequency_hz`` at least twice the excitation's highest frequency.

    Examples
    --------
    >>> from vibroelasto.data import ScanConfig, named_phantom
    >>> c = ScanConfig(phantom=named_phantom("inclusion"), n_lines=16, duration_s=1.0)
    >>> c.n_frames, c.lateral_m.size, f"{c.image_depth_m * 1e3:.0f} mm"
    (100, 16, '40 mm')
    """
    phantom: Phantom = field(default_factory=lambda: named_phantom("three-layer"))
    absorber: str = "none"
    excitation: Excitation = field(default_factory=Excitation)
    duration_s: float = 10.0
    frame_rate_hz: float = 100.0
    n_lines: int = 128
    seed: int = 0
    rf: RFParams = field(default_factory=RFParams)
    n_elements: int = 40
    column_area_m2: float = 1e-4
    force_area_m2: float = 1e-2
    absorber_params: object = None
    absorber_tune_hz: float | None = None
    probe_displacement_m: np.ndarray | None = None
    max_step_s: float = 1e-3
    write_probe_record: bool = False
    write_probe_acceleration: bool = False
    accelerometer_noise_m_s2: float = ACCELEROMETER_NOISE_M_S2
    write_probe_force: bool = False
    force_noise_n: float = FORCE_NOISE_N
    probe_elevation_m: float = PROBE_ELEVATION_M
    chunk_frames: int = 16
    tissue: str = "chain"
    fem: object = None

    def __post_init__(self):
        if not isinstance(self.phantom, Phantom):
            raise TypeError(f"phantom must be a Phantom, not {type(self.phantom).__name__}")
        check_option("absorber", self.absorber, ABSORBER_CHOICES)
        check_positive("duration_s", self.duration_s)
        check_positive("frame_rate_hz", self.frame_rate_hz)
        if int(self.n_lines) < 1:
            raise ConfigError(f"n_lines={self.n_lines} must be >= 1")
        if int(self.n_elements) < 1:
            raise ConfigError(f"n_elements={self.n_elements} must be >= 1")
        check_ceiling("frame_rate_hz", self.frame_rate_hz, "scan_frame_rate_hz",
                      fix="frames per second")
        check_ceiling("duration_s * frame_rate_hz (frames)", self.duration_s
                      * self.frame_rate_hz, "scan_frames", fix="a shorter scan")
        if self.n_frames < 2:
            raise ConfigError(f"duration_s * frame_rate_hz = {self.n_frames} frames; need >= 2")
        check_ceiling("n_lines", self.n_lines, "scan_lines")
        check_ceiling("n_elements", self.n_elements, "chain_elements")
        check_positive("column_area_m2", self.column_area_m2)
        check_positive("force_area_m2", self.force_area_m2)
        check_positive("max_step_s", self.max_step_s)
        check_ceiling("force steps (n_frames * steps_per_frame)",
                      self.n_frames * self.steps_per_frame, "force_steps",
                      fix="a shorter scan or a longer max_step_s")
        n_samples = self.rf.n_samples(self.image_depth_m)
        itemsize = 2 if self.rf.dtype == "int16" else 4
        check_ceiling("RF bytes (frames x lines x samples)",
                      self.n_frames * self.n_lines * n_samples * itemsize, "output_bytes",
                      fix="fewer frames, lines or samples")
        if self.absorber_tune_hz is not None:
            check_positive("absorber_tune_hz", self.absorber_tune_hz)
        if int(self.chunk_frames) < 1:
            raise ConfigError(f"chunk_frames={self.chunk_frames} must be >= 1")
        if self.probe_displacement_m is not None:
            p = np.asarray(self.probe_displacement_m, float)
            if p.shape != (self.n_frames,) or not np.all(np.isfinite(p)):
                raise ConfigError(f"probe_displacement_m must be {self.n_frames} finite values "
                                  f"(one per frame), got shape {p.shape}")
            object.__setattr__(self, "probe_displacement_m", p)
        object.__setattr__(self, "accelerometer_noise_m_s2", check_range(
            "accelerometer_noise_m_s2", self.accelerometer_noise_m_s2, 0,
            MAX_ACCELEROMETER_NOISE_M_S2, unit="m/s^2",
            fix="the RMS of the accelerometer's noise in m/s^2 (a record beyond "
                f"{PROBE_ACCELERATION_LIMIT_M_S2:g} m/s^2 is refused as one in other units)"))
        object.__setattr__(self, "force_noise_n", check_range(
            "force_noise_n", self.force_noise_n, 0, MAX_FORCE_NOISE_N, unit="N",
            fix="the RMS of the force sensor's noise in newtons (a record beyond "
                f"{PROBE_FORCE_LIMIT_N:g} N is refused as one in other units)"))
        object.__setattr__(self, "probe_elevation_m", check_range(
            "probe_elevation_m", self.probe_elevation_m, *PROBE_ELEVATION_RANGE_M, unit="m",
            fix="the probe face's length across the imaging plane, in metres (1 cm: 0.01)"))
        if self.write_probe_acceleration and self.probe_displacement_m is not None:
            raise ConfigError("write_probe_acceleration needs the simulated probe motion: a "
                              "probe_displacement_m given at the frame instants has no finer "
                              "motion to take the acceleration from; leave one of them out")
        check_nonnegative("seed", self.seed)
        check_option("tissue", self.tissue, TISSUE_CHOICES)
        if self.tissue == "fem":
            from vibroelasto.data.fem import FEMParams

            fem = FEMParams(max_frequency_hz=max(50.0, 2.0 * self.excitation.max_frequency_hz(
                self.frame_rate_hz))) if self.fem is None else self.fem
            if not isinstance(fem, FEMParams):
                raise ConfigError(f"fem must be a FEMParams, not {type(fem).__name__}")
            object.__setattr__(self, "fem", fem)
            # the continuum's stepper needs at least 10 steps per period of its highest
            # frequency: the force step shrinks to that where max_step_s is longer
            object.__setattr__(self, "max_step_s", min(
                self.max_step_s, 1.0 / (10.0 * fem.max_frequency_hz)))
            check_ceiling("force steps (n_frames * steps_per_frame)",
                          self.n_frames * self.steps_per_frame, "force_steps",
                          fix="a shorter scan or a lower excitation frequency")
        elif self.fem is not None:
            raise ConfigError("fem parameters are for tissue='fem'; the chain has none")
        elif self.excitation.kind != "array":
            # the force is held over each step: at least 10 steps per period of the
            # excitation's highest frequency (a 1 GHz tone sampled every millisecond was
            # simulated as whatever it aliased to)
            top = self.excitation.max_frequency_hz(self.frame_rate_hz)
            object.__setattr__(self, "max_step_s", min(self.max_step_s, 1.0 / (10.0 * top)))
            check_ceiling("force steps (n_frames * steps_per_frame)",
                          self.n_frames * self.steps_per_frame, "force_steps",
                          fix="a shorter scan or a lower excitation frequency")

    @property
    def n_frames(self) -> int:
        return int(round(self.duration_s * self.frame_rate_hz))

    @property
    def steps_per_frame(self) -> int:
        return max(1, int(np.ceil(1.0 / (self.frame_rate_hz * self.max_step_s) - 1e-9)))

    @property
    def dt_s(self) -> float:
        return 1.0 / (self.frame_rate_hz * self.steps_per_frame)

    @property
    def probe_face_width_m(self) -> float:
        """Width of the probe face in the imaging plane, m: the lines' aperture,
        ``n_lines * line_pitch_m`` (the continuum's loaded face)."""
        return self.n_lines * self.rf.line_pitch_m

    @property
    def probe_force_per_exciter_n(self) -> float:
        """The probe face's force on the tissue per newton of the exciter's force ``F``:
        the face's area over ``force_area_m2`` (the exciter's pressure ``F / force_area_m2``
        over ``probe_face_width_m`` by ``probe_elevation_m``), for the chains and the
        continuum alike (whose face :class:`~vibroelasto.data.fem.FEMModel` loads with the
        same pressure; the sum of its load vector over the face is the width)."""
        return self.probe_face_width_m * self.probe_elevation_m / self.force_area_m2

    @property
    def lateral_m(self) -> np.ndarray:
        return (np.arange(self.n_lines) - (self.n_lines - 1) / 2.0) * self.rf.line_pitch_m

    @property
    def image_depth_m(self) -> float:
        return self.phantom.depth_m if self.rf.depth_m is None else self.rf.depth_m


@dataclass(frozen=True)
class ScanMotion:
    """The mechanical part of a scan at the frame instants (no RF).

    Attributes
    ----------
    time_s : (n_frames,) s.
    node_displacement_m : (n_frames, n_lines, n_nodes) absolute, m, + deeper.
    probe_displacement_m : (n_frames,) absolute, m, + into the tissue.
    absorber_displacement_m : (n_frames,) m (zeros without an absorber or for a user motion).
    total_force_n : (n_frames,) exciter force on the tissue, N (the probe feels minus it).
    chains : ChainParameters
    probe_acceleration_m_s2 : (n_frames,) or None
        The probe's acceleration, m/s^2, + into the tissue (noise-free; see
        :func:`probe_acceleration_at_frames`); None for a user-given probe motion.
    probe_force_n : (n_frames,) or None
        The probe face's force on the tissue, N, + into the tissue (noise-free; the
        exciter's force at the frame instants, :func:`probe_force_at_frames`, times
        ``ScanConfig.probe_force_per_exciter_n``).
    """
    time_s: np.ndarray
    node_displacement_m: np.ndarray
    probe_displacement_m: np.ndarray
    absorber_displacement_m: np.ndarray
    total_force_n: np.ndarray
    chains: ChainParameters
    probe_acceleration_m_s2: np.ndarray | None = None
    probe_force_n: np.ndarray | None = None


def check_motion(what: str, displacement_m, config: ScanConfig) -> None:
    """Refuse a motion beyond the ``motion_m`` ceiling (before any RF is rendered from
    it): the chain, the probe model and the RF renderer assume small motion, and a motion
    of metres (an exciter force of kilonewtons) is no scan."""
    peak = float(np.max(np.abs(displacement_m))) if np.size(displacement_m) else 0.0
    if not np.isfinite(peak) or peak > limit("motion_m"):
        raise ConfigError(f"{what} moves {peak * 1e3:.4g} mm with the exciter's force of "
                          f"{config.excitation.amplitude_n:g} N, beyond the "
                          f"{limit('motion_m') * 1e3:g} mm the models are for (small "
                          "motion); lower the force (--force) (set VIBROELASTO_LIMIT_MOTION_M "
                          "to raise the ceiling)")


def _seeds(seed: int):
    excitation, scatterers, noise = np.random.SeedSequence(int(seed)).spawn(3)
    return (np.random.default_rng(excitation), np.random.default_rng(scatterers),
            int(noise.generate_state(1, dtype=np.uint64)[0]))


def _lateral_rng(seed: int) -> np.random.Generator:
    """The scatterers' lateral positions' own stream (2-D motion only): the fifth child of
    the scan's seed sequence (the first four are :func:`_seeds`' and the accelerometer's,
    which stay as they were)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(4,)))


def _accelerometer_rng(seed: int) -> np.random.Generator:
    """The accelerometer noise's own stream: the fourth child of the scan's seed sequence,
    ``SeedSequence(seed).spawn(4)[3]`` (the first three are :func:`_seeds`' streams, which
    stay as they were)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(3,)))


def _force_sensor_rng(seed: int) -> np.random.Generator:
    """The force sensor noise's own stream: the sixth child of the scan's seed sequence,
    ``SeedSequence(seed).spawn(6)[5]`` (the first five, :func:`_seeds`', the
    accelerometer's and the lateral scatterers', stay as they were)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(5,)))


def probe_acceleration_at_frames(probe_displacement_m, dt_s: float,
                                 steps_per_frame: int) -> np.ndarray:
    """The probe's acceleration at the frame instants, from its motion at every force step.

    Parameters
    ----------
    probe_displacement_m : (n_frames * steps_per_frame,) array
        Probe displacement at the force-step instants ``j dt_s``, metres, from rest at
        ``t = 0`` (as :func:`probe_motion_for` returns it).
    dt_s : float
        The force step, in s.
    steps_per_frame : int
        Force steps per frame (frame ``k`` is step ``k steps_per_frame``).

    Returns
    -------
    (n_frames,) array, m/s^2, + into the tissue.

    Notes
    -----
    A central second difference on the force-step grid (finer than the frames):
    ``a_k = (x[j+1] - 2 x[j] + x[j-1]) / dt^2`` at ``j = k steps_per_frame``, with
    ``x = 0`` before ``t = 0`` (the probe rests until the force starts). It is the
    triangle-weighted mean of the acceleration over ``[t_j - dt, t_j + dt]``: the force is
    held over each step and changes at ``t_j``, and the acceleration jumps with it, so the
    estimate is about the mean of the values on either side; for a component of frequency
    ``f`` the truncation error is a relative ``(2 pi f dt)^2 / 12`` (3.3e-4 at 10 Hz with the
    1 ms step). Only with one step per frame (1 kHz frames and faster at the default
    ``max_step_s``) is the step grid the frame grid, and the last frame has no step after
    it; there the one-sided ``(2 x[j] - 5 x[j-1] + 4 x[j-2] - x[j-3]) / dt^2`` (also
    second order).
    """
    q = int(steps_per_frame)
    x = np.concatenate([np.zeros(3), np.asarray(probe_displacement_m, float)])
    j = 3 + np.arange(0, x.size - 3, q)
    a = np.empty(j.size)
    inner = j + 1 < x.size
    ji = j[inner]
    a[inner] = (x[ji + 1] - 2.0 * x[ji] + x[ji - 1]) / dt_s ** 2
    je = j[~inner]
    a[~inner] = (2.0 * x[je] - 5.0 * x[je - 1] + 4.0 * x[je - 2] - x[je - 3]) / dt_s ** 2
    return a


def probe_force_at_frames(force_n, steps_per_frame: int) -> np.ndarray:
    """The exciter's force at the frame instants, from its value over every force step.

    Parameters
    ----------
    force_n : (n_frames * steps_per_frame,) array
        The force held over each step ``[j dt, (j + 1) dt)``, N (as :func:`make_force`
        samples it), 0 before ``t = 0``.
    steps_per_frame : int
        Force steps per frame (frame ``k`` is step ``k steps_per_frame``).

    Returns
    -------
    (n_frames,) array, N: ``(f[j - 1] + f[j]) / 2`` at ``j = k steps_per_frame``.

    Notes
    -----
    The probe face is pushed with the exciter's pressure, a prescribed force (not a
    prescribed motion), so the force it applies is that force (over its share of the
    area, :attr:`ScanConfig.probe_force_per_exciter_n`). The force steps at the frame
    instant; the mean of the values on either side is its triangle-weighted mean over one
    step either side, the accelerometer's weighting (:func:`probe_acceleration_at_frames`),
    and is in phase with the motion the held force drives to second order in the step (a
    held force lags its samples by half a step, so ``f[j]`` alone, ``/truth/total_force_n``,
    leads the motion by ``pi f dt``: 4.5 degrees at 25 Hz with the 1 ms step).
    """
    q = int(steps_per_frame)
    f = np.asarray(force_n, dtype=float)
    before = np.concatenate([[0.0], f[q - 1::q]])[:f[::q].size]    # f[kq - 1]; 0 at rest
    return 0.5 * (f[::q] + before)


def _tuning(config: ScanConfig, force: ForceSignal):
    """(tune_frequency_hz, instantaneous_frequency_hz) for an active absorber."""
    if config.absorber_tune_hz is not None:
        return config.absorber_tune_hz, None
    exc = config.excitation
    if exc.kind == "tone":
        return exc.frequency_hz, None
    if exc.kind == "sweep":
        return None, force.instantaneous_frequency_hz
    return DEFAULT_TUNE_HZ, None


def probe_motion_for(config: ScanConfig, total_force: ForceSignal):
    """Probe (and absorber) displacement at every force step, from controlsim.

    Returns ``(probe_displacement_m, absorber_displacement_m)``, each ``(T,)``.
    """
    from vibroelasto.controlsim import probe_motion

    force_on_probe = -total_force.force_n      # the reaction of the force on the tissue
    tune, inst = (None, None)
    if config.absorber in ("dr", "pi"):
        tune, inst = _tuning(config, total_force)
        if inst is not None:
            inst = _clip_to_stable_range(config, inst)
    motion = probe_motion(force_on_probe, total_force.time_s[1] - total_force.time_s[0],
                          absorber=config.absorber, params=config.absorber_params,
                          tune_frequency_hz=tune, instantaneous_frequency_hz=inst)
    return motion.probe_displacement_m, motion.absorber_displacement_m


def _clip_to_stable_range(config: ScanConfig, inst_hz: np.ndarray) -> np.ndarray:
    """A sweep retunes the absorber continuously; where it leaves the combined system's
    stable range (DR: about 7.7-23.9 Hz with Tables 3.1-3.4) the absorber stays tuned to
    the nearest stable frequency instead (0.1 % inside the edge)."""
    from vibroelasto.controlsim import named_parameters, operational_range

    params = named_parameters("thesis-ch3") if config.absorber_params is None \
        else config.absorber_params
    lo_f, hi_f = float(inst_hz.min()), float(inst_hz.max())
    ranges = operational_range(params, config.absorber, from_hz=min(0.5, lo_f * 0.5),
                               to_hz=max(100.0, hi_f * 1.2)).stable_intervals_hz
    if not ranges:
        raise ConfigError(f"the {config.absorber.upper()} absorber has no stable tuning range "
                          "with these parameters; use --absorber none or passive")
    mid = float(np.median(inst_hz))
    lo, hi = min(ranges, key=lambda r: 0.0 if r[0] <= mid <= r[1] else
                 min(abs(mid - r[0]), abs(mid - r[1])))
    return np.clip(inst_hz, lo * 1.001, hi * 0.999)


class _Simulation:
    """The state shared by simulate_motion and simulate_scan."""

    def __init__(self, config: ScanConfig):
        self.config = c = config
        self.rng_exc, self.rng_scat, self.noise_seed = _seeds(c.seed)
        self.chains = phantom_chains(c.phantom, c.lateral_m, n_elements=c.n_elements,
                                     column_area_m2=c.column_area_m2)
        q = c.steps_per_frame
        # the continuum first: its ceilings are held before the force is made
        if c.tissue == "fem":
            from vibroelasto.data.fem import FEMStepper
            from vibroelasto.data.rf import beam_weights, line_lateral_m

            n_pad = (len(beam_weights(c.rf)) - 1) // 2
            self.field_lateral_m = line_lateral_m(c.rf, c.n_lines, n_pad=n_pad)
            self.field_pad = n_pad
            dl = self.chains.element_length_m
            self.field_depth_m = np.arange(c.n_elements * FEM_ROWS_PER_ELEMENT + 1) * (
                dl / FEM_ROWS_PER_ELEMENT)
            self.stepper = FEMStepper(c.phantom, aperture_m=c.probe_face_width_m,
                                      dt_s=c.dt_s, output_every=q,
                                      grid_depth_m=self.field_depth_m,
                                      grid_lateral_m=self.field_lateral_m, params=c.fem,
                                      force_area_m2=c.force_area_m2,
                                      n_steps=c.n_frames * c.steps_per_frame)
        else:
            self.stepper = ChainStepper(self.chains.mass_kg, self.chains.damping_n_s_per_m,
                                        self.chains.stiffness_n_per_m, c.dt_s, output_every=q)
        self.force = make_force(c.excitation, c.n_frames * q, c.dt_s, rng=self.rng_exc)
        if c.probe_displacement_m is not None:
            self.probe_frames = c.probe_displacement_m
            self.absorber_frames = np.zeros(c.n_frames)
            self.probe_acceleration_frames = None
        else:
            probe, absorber = probe_motion_for(c, self.force)
            check_motion("the probe", probe, c)
            self.probe_frames = probe[::q].copy()
            self.absorber_frames = absorber[::q].copy()
            self.probe_acceleration_frames = probe_acceleration_at_frames(probe, c.dt_s, q)
        self.column_force_n = self.force.force_n * (c.column_area_m2 / c.force_area_m2)
        self.probe_force_frames = probe_force_at_frames(self.force.force_n, q) \
            * c.probe_force_per_exciter_n

    def accelerometer_record(self) -> np.ndarray:
        """``/probe_acceleration_m_s2``: the true acceleration plus white noise of RMS
        ``accelerometer_noise_m_s2``, from the accelerometer's own stream."""
        c = self.config
        noise = _accelerometer_rng(c.seed).standard_normal(c.n_frames)
        return self.probe_acceleration_frames + c.accelerometer_noise_m_s2 * noise

    def force_sensor_record(self) -> np.ndarray:
        """``/probe_force_n``: the true force of the probe face plus white noise of RMS
        ``force_noise_n``, from the force sensor's own stream."""
        c = self.config
        noise = _force_sensor_rng(c.seed).standard_normal(c.n_frames)
        return self.probe_force_frames + c.force_noise_n * noise

    def motion_chunks(self):
        """Yield ``(first_frame, node_displacement (F, L, n), field)`` in chunks of
        frames; ``field`` is the continuum's :class:`~vibroelasto.data.fem.GridDisplacement`
        on ``field_depth_m`` x ``field_lateral_m`` (``tissue="fem"``; the node displacement
        is then its axial part at the lines and the chain's node depths), else None."""
        c = self.config
        q = c.steps_per_frame
        if c.tissue == "fem":
            per = max(1, c.chunk_frames)
            for first in range(0, c.n_frames, per):
                stop = min(first + per, c.n_frames)
                field = self.stepper.advance(self.force.force_n[first * q:stop * q])
                check_motion("the tissue", field.uz_m, c)
                check_motion("the tissue (laterally)", field.ux_m, c)
                pad, n = self.field_pad, c.n_lines
                nodes = field.uz_m[:, :-1:FEM_ROWS_PER_ELEMENT, pad:pad + n]
                yield first, np.ascontiguousarray(nodes.transpose(0, 2, 1)), field
            return
        per = max(1, c.chunk_frames * q // self.stepper.block) * self.stepper.block // q
        for first in range(0, c.n_frames, per):
            stop = min(first + per, c.n_frames)
            disp = self.stepper.advance(self.column_force_n[first * q:stop * q])
            check_motion("the tissue", disp, c)
            yield first, disp, None


def simulate_motion(config: ScanConfig) -> ScanMotion:
    """The tissue and probe motion of a scan, all frames in memory (no RF)."""
    sim = _Simulation(config)
    disp = np.concatenate([d for _, d, _ in sim.motion_chunks()])
    q = config.steps_per_frame
    return ScanMotion(time_s=np.arange(config.n_frames) / config.frame_rate_hz,
                      node_displacement_m=disp, probe_displacement_m=sim.probe_frames,
                      absorber_displacement_m=sim.absorber_frames,
                      total_force_n=sim.force.force_n[::q].copy(), chains=sim.chains,
                      probe_acceleration_m_s2=sim.probe_acceleration_frames,
                      probe_force_n=sim.probe_force_frames)


def _config_attrs(config: ScanConfig) -> dict:
    rf = dataclasses.asdict(config.rf)
    exc = {k: v for k, v in dataclasses.asdict(config.excitation).items() if k != "samples_n"}
    return {
        "phantom": json.dumps(dataclasses.asdict(config.phantom)),
        "absorber": config.absorber if config.probe_displacement_m is None else "user",
        "excitation": json.dumps(exc),
        "rf_params": json.dumps(rf),
        "seed": int(config.seed),
        "duration_s": float(config.duration_s),
        "column_area_m2": float(config.column_area_m2),
        "force_area_m2": float(config.force_area_m2),
        "force_step_s": float(config.dt_s),
        "absorber_tune_hz": -1.0 if config.absorber_tune_hz is None else
        float(config.absorber_tune_hz),
    }


def simulate_scan(config: ScanConfig, out_path, *, progress=None,
                  provenance: dict | None = None) -> Path:
    """Simulate a scan and write it as a native RF file with the full ``/truth`` group.

    Frames are simulated and written ``config.chunk_frames`` at a time. The file appears
    atomically; the same configuration and seed give the same datasets.
    :func:`vibroelasto.simulate` builds the configuration from keywords and opens the file.

    Parameters
    ----------
    config : ScanConfig
        The phantom, probe, excitation, RF and timing.
    out_path : path-like
        The native RF file to write.
    progress : None, bool or callable
        None: a bar on a terminal; True/False; or ``progress(n_frames_done)``.
    provenance : dict, optional
        Further root attributes (strings), e.g. the key by which ``vibroelasto demo``
        recognises its own scan.

    Returns
    -------
    Path
        ``out_path``.

    Examples
    --------
    >>> from vibroelasto.data import ScanConfig, simulate_scan
    >>> from vibroelasto.io import read_native
    >>> path = simulate_scan(ScanConfig(n_lines=4, duration_s=0.2), tmp / "s.h5")
    >>> with read_native(path) as scan:
    ...     scan.shape, float(scan.truth.relative_modulus.max())
    ((20, 4, 2078), 3.0)
    """
    from vibroelasto.io.hdf5 import provenance_attrs
    from vibroelasto.io.native import NativeRFWriter
    from vibroelasto._util.progress import progress_bar

    c = config
    sim = _Simulation(c)
    rfp = c.rf
    n_samples = rfp.n_samples(c.image_depth_m)
    fem = c.tissue == "fem"
    scat = make_scatterers(rfp, n_lines=c.n_lines, tissue_depth_m=c.phantom.depth_m,
                           rng=sim.rng_scat,
                           lateral_rng=_lateral_rng(c.seed) if fem else None)
    renderer = RFRenderer(rfp, scat, node_spacing_m=sim.chains.element_length_m,
                          n_nodes=sim.chains.n_nodes, n_samples=n_samples)
    meta = {"sampling_frequency_hz": rfp.sampling_frequency_hz,
            "center_frequency_hz": rfp.center_frequency_hz,
            "speed_of_sound_m_s": rfp.speed_of_sound_m_s, "frame_rate_hz": c.frame_rate_hz,
            "line_pitch_m": rfp.line_pitch_m, "start_depth_m": rfp.start_depth_m}
    prov = provenance_attrs(f"vibroelasto simulate phantom={c.phantom.name}",
                            simulator="vibroelasto.data.simulate_scan", **(provenance or {}))
    ch = sim.chains
    mod_depth = np.arange(0.0, c.phantom.depth_m, 0.25e-3)
    callback = progress if callable(progress) else None
    bar = progress_bar(total=c.n_frames, desc="simulate", unit="frame",
                       enabled=None if progress is None or callback else bool(progress))
    with bar, NativeRFWriter(out_path, n_frames=c.n_frames, n_lines=c.n_lines,
                             n_samples=n_samples, dtype=rfp.dtype, metadata=meta,
                             provenance=prov) as w:
        truth_disp = w.create_truth_displacement(ch.n_nodes)
        if fem:
            shape = (c.n_frames, sim.field_depth_m.size, sim.field_lateral_m.size)
            axial, lateral = (w.file.create_dataset(
                f"truth/{name}", shape=shape, dtype="float32", chunks=(1,) + shape[1:],
                fletcher32=True) for name in ("axial_displacement_m",
                                               "lateral_displacement_m"))
        for first, disp, field in sim.motion_chunks():
            stop = first + len(disp)
            probe = sim.probe_frames[first:stop]
            if fem:
                block = renderer.frames_field(field.uz_m, field.ux_m, sim.field_depth_m,
                                              sim.field_lateral_m, probe, first_frame=first,
                                              noise_seed=sim.noise_seed,
                                              bottom_depth_m=c.phantom.depth_m)
                axial[first:stop] = field.uz_m.astype(np.float32)
                lateral[first:stop] = field.ux_m.astype(np.float32)
            else:
                block = renderer.frames(disp, probe, first_frame=first,
                                        noise_seed=sim.noise_seed)
            w.write_frames(first, block)
            truth_disp[first:stop] = disp.astype(np.float32)
            bar.update(len(disp))
            if callback is not None:
                callback(stop)
        w.write_array("lateral_m", c.lateral_m)
        if c.write_probe_record:
            w.write_array("probe_displacement_m", sim.probe_frames)
        if c.write_probe_acceleration:
            w.write_array("probe_acceleration_m_s2", sim.accelerometer_record())
        face = {"probe_elevation_m": float(c.probe_elevation_m),
                "probe_face_width_m": float(c.probe_face_width_m)}
        if c.write_probe_force:
            w.write_array("probe_force_n", sim.force_sensor_record()).attrs.update(face)
        q = c.steps_per_frame
        for name, arr in (("node_depth_m", ch.node_depth_m),
                          ("probe_displacement_m", sim.probe_frames),
                          ("mass_kg", ch.mass_kg), ("damping_n_s_per_m", ch.damping_n_s_per_m),
                          ("stiffness_n_per_m", ch.stiffness_n_per_m),
                          ("relative_modulus", c.phantom.relative_modulus(mod_depth, c.lateral_m)),
                          ("depth_m", mod_depth),
                          ("absorber_displacement_m", sim.absorber_frames),
                          ("total_force_n", sim.force.force_n[::q]),
                          ("column_force_n", sim.column_force_n[::q]),
                          ("lateral_m", c.lateral_m)):
            w.write_array(f"truth/{name}", np.asarray(arr, dtype=np.float64))
        if c.write_probe_acceleration:
            w.write_array("truth/probe_acceleration_m_s2", sim.probe_acceleration_frames)
        if c.write_probe_force:
            w.write_array("truth/probe_force_n", sim.probe_force_frames).attrs.update(face)
        if fem:
            w.write_array("truth/field_depth_m", sim.field_depth_m)
            w.write_array("truth/field_lateral_m", sim.field_lateral_m)
        g = w.file["truth"]
        g.attrs["tissue"] = c.tissue
        if fem:
            g.attrs["fem_params"] = json.dumps(dataclasses.asdict(c.fem))
        g.attrs["boundary_depth_m"] = float(ch.boundary_depth_m)
        g.attrs["node_spacing_m"] = float(ch.element_length_m)
        g.attrs["scatterers_per_column"] = int(scat.depth_m.shape[1])
        g.attrs["beam_weights"] = renderer.weights.astype(np.float64)
        g.attrs["noise_rms"] = float(renderer.noise_sigma * renderer.scale)
        g.attrs["rf_scale"] = float(renderer.scale)
        for k, v in _config_attrs(c).items():
            g.attrs[k] = v
        if c.write_probe_acceleration:
            g.attrs["accelerometer_noise_m_s2"] = float(c.accelerometer_noise_m_s2)
        if c.write_probe_force:
            g.attrs["force_noise_n"] = float(c.force_noise_n)
    return Path(out_path)
