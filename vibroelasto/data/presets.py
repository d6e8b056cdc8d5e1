"""The thesis's simulated set-ups as named presets (motion only, no RF).

- ``5.1.4-1mm``, ``5.1.4-0.2mm`` (MSD identification, thesis 5.1.4, Figs 5.4-5.9): a 6-node
  chain with ``k/m = 3e5 1/s^2`` and ``k/b = 500 1/s``, driven by white noise band-limited
  to 15 Hz; the probe vibrates at 15 Hz with 1 mm (no absorber) or 0.2 mm (absorber)
  amplitude.
- ``5.2.2`` (transfer-function elasticity, thesis 5.2.2, Fig 5.10): the same chain and
  force, the probe vibrating at 1 Hz with 1 mm amplitude.

The thesis's Figure 5.4 values are not legible in the reference text; we use
``m_i = 8e-5 kg`` (the thesis's initial guess for a uniform mass distribution, 5.1.4),
``k_i = 3e5 m_i = 24 N/m`` except elements 3 and 4, twice as stiff (a stiffer middle,
so that the identification has something to find), and ``b_i = k_i / 500``. The force is
scaled so that the skin node's RMS displacement is 0.4 mm (peaks near 1 mm, "close to the
amplitude of the probe", 5.1.4).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vibroelasto._util.validate import check_positive
from vibroelasto.data.chain import simulate_chain
from vibroelasto.data.excitation import Excitation, make_force

THESIS_PRESETS = {
    "5.1.4-1mm": (15.0, 1e-3, "thesis 5.1.4: 6-node chain, noise to 15 Hz, probe 15 Hz 1 mm"),
    "5.1.4-0.2mm": (15.0, 0.2e-3, "thesis 5.1.4: 6-node chain, noise to 15 Hz, probe 15 Hz "
                                  "0.2 mm (with vibration absorption)"),
    "5.2.2": (1.0, 1e-3, "thesis 5.2.2: 6-node chain, noise to 15 Hz, probe 1 Hz 1 mm"),
}
PRESET_MASS_KG = np.full(6, 8e-5)
PRESET_STIFFNESS_N_PER_M = 3e5 * PRESET_MASS_KG * np.array([1.0, 1.0, 2.0, 2.0, 1.0, 1.0])
PRESET_DAMPING_N_S_PER_M = PRESET_STIFFNESS_N_PER_M / 500.0
PRESET_SKIN_RMS_M = 0.4e-3


@dataclass(frozen=True)
class ChainMotion:
    """Motion of one chain seen from a vibrating probe.

    Attributes
    ----------
    name, description : str
    time_s : (n_samples,) s, ``k dt``.
    node_displacement_m : (n_samples, n_nodes) absolute, m, + deeper.
    relative_displacement_m : (n_samples, n_nodes) node minus probe (what ultrasound sees).
    probe_displacement_m : (n_samples,) m, + into the tissue.
    force_n : (n_samples,) force on node 1, N (constant over each sample).
    mass_kg, damping_n_s_per_m, stiffness_n_per_m : (n_nodes,) chain parameters.
    dt_s : float
    """
    name: str
    description: str
    time_s: np.ndarray
    node_displacement_m: np.ndarray
    relative_displacement_m: np.ndarray
    probe_displacement_m: np.ndarray
    force_n: np.ndarray
    mass_kg: np.ndarray
    damping_n_s_per_m: np.ndarray
    stiffness_n_per_m: np.ndarray
    dt_s: float


def thesis_preset(name: str, *, duration_s: float = 10.0, sample_rate_hz: float = 1000.0,
                  seed: int = 0, probe_amplitude_m: float | None = None) -> ChainMotion:
    """Simulate one of :data:`THESIS_PRESETS`.

    Parameters
    ----------
    name : str
        ``5.1.4-1mm``, ``5.1.4-0.2mm`` or ``5.2.2``.
    duration_s, sample_rate_hz : float
        Length (10 s) and sampling (1 kHz) of the record.
    seed : int
        Seeds the white noise.
    probe_amplitude_m : float, optional
        Override the probe amplitude (0 for a stationary probe).
    """
    if name not in THESIS_PRESETS:
        raise ValueError(f"preset {name!r} is not known; use one of {', '.join(THESIS_PRESETS)}")
    freq, amp, desc = THESIS_PRESETS[name]
    amp = amp if probe_amplitude_m is None else float(probe_amplitude_m)
    fs = check_positive("sample_rate_hz", sample_rate_hz)
    n = int(round(check_positive("duration_s", duration_s) * fs))
    dt = 1.0 / fs
    exc = Excitation(kind="noise", band_low_hz=0.0, band_high_hz=15.0, amplitude_n=1.0,
                     ramp_s=0.0)
    force = make_force(exc, n, dt, rng=np.random.default_rng(seed)).force_n
    resp = simulate_chain(PRESET_MASS_KG, PRESET_DAMPING_N_S_PER_M, PRESET_STIFFNESS_N_PER_M,
                          force, dt).node_displacement_m[:, 0, :]
    scale = PRESET_SKIN_RMS_M / np.sqrt(np.mean(resp[:, 0] ** 2))   # linear: scale force and x
    x = resp * scale
    t = np.arange(n) * dt
    probe = amp * np.sin(2 * np.pi * freq * t)
    return ChainMotion(name=name, description=desc, time_s=t, node_displacement_m=x,
                       relative_displacement_m=x - probe[:, None], probe_displacement_m=probe,
                       force_n=force * scale, mass_kg=PRESET_MASS_KG.copy(),
                       damping_n_s_per_m=PRESET_DAMPING_N_S_PER_M.copy(),
                       stiffness_n_per_m=PRESET_STIFFNESS_N_PER_M.copy(), dt_s=dt)
