"""A simulated scan in one call: :func:`simulate` (what ``vibroelasto simulate`` does) and
the :class:`~vibroelasto.data.ScanConfig` of its options (:func:`scan_config`), with the
named set-ups (:data:`PRESETS`)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

from vibroelasto.errors import ConfigError

#: Named set-ups, each a validation set-up of docs/simulation.md: (what it is, options).
PRESETS = {
    "fem-inclusion": (
        "the 3x inclusion phantom as a 2-D continuum under a 64-line probe (19 mm, wider "
        "than the 12 mm inclusion), PI absorber, 2 s at 200 frames/s; identify it with "
        "`vibroelasto run FILE --set identify.method=fem`",
        dict(tissue="fem", phantom="inclusion", absorber="pi", duration_s=2.0,
             frame_rate_hz=200.0, n_lines=64)),
    "fem-three-layer": (
        "the three-layer phantom as a 2-D continuum, otherwise as fem-inclusion",
        dict(tissue="fem", phantom="three-layer", absorber="pi", duration_s=2.0,
             frame_rate_hz=200.0, n_lines=64)),
}


@dataclasses.dataclass(frozen=True)
class SimulationOptions:
    """The options of :func:`simulate` (and the flags of ``vibroelasto simulate``).

    Parameters
    ----------
    phantom : str or Phantom
        ``homogeneous``, ``three-layer``, ``inclusion``, a TOML phantom file, or a
        :class:`~vibroelasto.data.Phantom`.
    tissue : "chain" or "fem"
        One mass-spring-damper chain per line, or a 2-D plane-strain viscoelastic
        continuum (finite elements) whose axial and lateral motion move the scatterers.
    absorber : "none", "passive", "dr" or "pi"
        The vibration absorber in the probe.
    excitation : "noise", "sweep", "tone" or "multitone"
        The exciter's force: band-limited noise, a sweep (5-25 Hz over 10 s), a tone,
        or a 5-25 Hz multi-tone.
    frequency_hz : float
        The tone's frequency, in Hz.
    band_low_hz, band_high_hz : float
        The noise band's edges, in Hz.
    force_n : float
        The exciter force's amplitude, in N.
    duration_s : float
        The scan's length, in s.
    frame_rate_hz : float
        Frames per second.
    n_lines : int
        A-lines, 0.3 mm apart.
    snr_db : float
        Electronic noise: signal RMS over noise RMS, in dB.
    attenuation_db_per_cm_mhz : float
        Attenuation, in dB/(cm MHz) (soft tissue about 0.5).
    tgc : bool
        Compensate the attenuation with depth gain.
    out_of_plane_fraction : float
        Elevational probe motion over axial probe motion (decorrelates speckle).
    tune_hz : float or None
        The active absorber's tuning, in Hz (default: the tone, the sweep's instantaneous
        frequency, or 10 Hz).
    dtype : "int16" or "float32"
        The RF samples' type.
    probe_record : bool
        Also write the probe motion as ``/probe_displacement_m`` (an external tracker).
    probe_acceleration : bool
        Also write an accelerometer record ``/probe_acceleration_m_s2`` (the noise-free
        one goes to ``/truth``).
    accelerometer_noise_m_s2 : float, optional
        RMS of the accelerometer's white noise, in m/s^2 (default 0.05); only with
        ``probe_acceleration`` (given without it, it would do nothing: refused).
    probe_force : bool
        Also write a force-sensor record ``/probe_force_n``, the total force of the probe
        face on the tissue (the noise-free one goes to ``/truth``).
    force_noise_n : float, optional
        RMS of the force sensor's white noise, in N (default 0.001); only with
        ``probe_force`` (refused without it).
    probe_elevation_m : float, optional
        Length of the probe face across the imaging plane, in m (default 0.01), which the
        force is taken over; only with ``probe_force`` (refused without it).
    seed : int
        Seeds every random stream of the simulation.
    """
    phantom: object = "three-layer"
    tissue: str = "chain"
    absorber: str = "none"
    excitation: str = "sweep"
    frequency_hz: float = 10.0
    band_low_hz: float = 5.0
    band_high_hz: float = 30.0
    force_n: float = 0.5
    duration_s: float = 10.0
    frame_rate_hz: float = 100.0
    n_lines: int = 128
    snr_db: float = 40.0
    attenuation_db_per_cm_mhz: float = 0.0
    tgc: bool = False
    out_of_plane_fraction: float = 0.0
    tune_hz: float | None = None
    dtype: str = "int16"
    probe_record: bool = False
    probe_acceleration: bool = False
    accelerometer_noise_m_s2: float | None = None
    probe_force: bool = False
    force_noise_n: float | None = None
    probe_elevation_m: float | None = None
    seed: int = 0


def options(preset: str | None = None, **changes) -> SimulationOptions:
    """The :class:`SimulationOptions` of ``preset`` (a key of :data:`PRESETS`) with
    ``changes``; an unknown name is a :class:`ConfigError` naming it."""
    from vibroelasto._util.validate import check_option, with_options

    base = {}
    if preset is not None:
        base = PRESETS[check_option("preset", preset, tuple(PRESETS))][1]
    return with_options(SimulationOptions(), {**base, **changes},
                        what="simulate (SimulationOptions)")


def scan_config(opts: SimulationOptions):
    """The :class:`~vibroelasto.data.ScanConfig` of ``opts`` (a value out of range is a
    configuration error, raised by the parameter classes themselves)."""
    from vibroelasto.data.excitation import Excitation
    from vibroelasto.data.phantom import NAMED_PHANTOMS, Phantom, named_phantom
    from vibroelasto.data.phantom_toml import load_phantom
    from vibroelasto.data.rf import RFParams
    from vibroelasto.data.scan import ScanConfig

    from vibroelasto.data.scan import (ACCELEROMETER_NOISE_M_S2, FORCE_NOISE_N,
                                       PROBE_ELEVATION_M)

    o = opts
    if o.accelerometer_noise_m_s2 is not None and not o.probe_acceleration:
        raise ConfigError(f"accelerometer_noise_m_s2={o.accelerometer_noise_m_s2!r} (the "
                          "command's --accelerometer-noise) does nothing without an "
                          "accelerometer record: add probe_acceleration=True "
                          "(--probe-acceleration), or drop it")
    for name, flag in (("force_noise_n", "--force-noise"),
                       ("probe_elevation_m", "--probe-elevation-mm")):
        if getattr(o, name) is not None and not o.probe_force:
            raise ConfigError(f"{name}={getattr(o, name)!r} (the command's {flag}) does "
                              "nothing without a force record: add probe_force=True "
                              "(--probe-force), or drop it")
    noise = ACCELEROMETER_NOISE_M_S2 if o.accelerometer_noise_m_s2 is None \
        else o.accelerometer_noise_m_s2
    if isinstance(o.phantom, Phantom):
        phantom = o.phantom
    elif isinstance(o.phantom, (str, Path)) and str(o.phantom) in NAMED_PHANTOMS:
        phantom = named_phantom(str(o.phantom))
    elif isinstance(o.phantom, (str, Path)):
        phantom = load_phantom(o.phantom)
    else:
        raise ConfigError(f"phantom must be a name ({', '.join(NAMED_PHANTOMS)}), a TOML "
                          f"file or a Phantom, not {type(o.phantom).__name__}")
    exc = Excitation(kind=o.excitation, amplitude_n=o.force_n, frequency_hz=o.frequency_hz,
                     band_high_hz=o.band_high_hz, band_low_hz=o.band_low_hz)
    return ScanConfig(phantom=phantom, absorber=o.absorber, excitation=exc,
                      duration_s=o.duration_s, frame_rate_hz=o.frame_rate_hz,
                      n_lines=o.n_lines, seed=o.seed, absorber_tune_hz=o.tune_hz,
                      rf=RFParams(snr_db=o.snr_db, dtype=o.dtype,
                                  attenuation_db_per_cm_mhz=o.attenuation_db_per_cm_mhz,
                                  tgc=o.tgc, out_of_plane_fraction=o.out_of_plane_fraction),
                      write_probe_record=o.probe_record,
                      write_probe_acceleration=o.probe_acceleration,
                      accelerometer_noise_m_s2=noise, write_probe_force=o.probe_force,
                      force_noise_n=FORCE_NOISE_N if o.force_noise_n is None
                      else o.force_noise_n,
                      probe_elevation_m=PROBE_ELEVATION_M if o.probe_elevation_m is None
                      else o.probe_elevation_m, tissue=o.tissue)


def simulate(out_path, *, preset: str | None = None, progress=None, **changes):
    """Simulate a scan of a phantom with the vibrating hand-held probe, as ``vibroelasto
    simulate`` does, and open it.

    Parameters
    ----------
    out_path : path-like
        The native RF file to write (with the full ``/truth`` group), atomically.
    preset : str, optional
        A named set-up (:data:`PRESETS`: ``fem-inclusion``, ``fem-three-layer``) that the
        other options override.
    progress : bool, optional
        A progress bar (default: when stderr is a terminal).
    **changes
        Fields of :class:`SimulationOptions` by name (``n_lines=16``, ``duration_s=2``).

    Returns
    -------
    RFScan
        The scan written, open (close it, or use it in a ``with`` block).

    Examples
    --------
    >>> import vibroelasto as ve
    >>> scan = ve.simulate(tmp / "scan.h5", n_lines=4, duration_s=0.2, frame_rate_hz=50)
    >>> scan
    <RFScan 10 frames x 4 lines x 2078 samples | 0.0-40.0 mm deep, 1.2 mm wide | 50 frames/s, 5 MHz | native: scan.h5>
    >>> scan.close()
    """
    from vibroelasto.data.scan import simulate_scan
    from vibroelasto.io.native import read_native

    path = simulate_scan(scan_config(options(preset, **changes)), out_path, progress=progress)
    return read_native(path)
