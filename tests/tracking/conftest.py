"""Shared fixtures: a scan whose probe vibrates, built from tests/tracking/speckle.py."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from tests.tracking.speckle import C_M_S, FS_HZ, WarpedSpeckle

DZ_M = C_M_S / (2 * FS_HZ)     # axial sample spacing c / (2 fs)


@dataclass
class VibratingScan:
    rf: np.ndarray              # (n_frames, n_lines, n_samples) float32
    truth_samples: object       # callable(depth_samples) -> (n_frames, n_windows) displacement
    frame_rate_hz: float
    n_samples: int


def vibrating_scan(*, n_frames=100, n_lines=12, n_samples=1536, amplitude_m=1e-3,
                   frequency_hz=15.0, frame_rate_hz=500.0, snr_db=20.0, seed=0):
    """The probe vibrates ``amplitude_m`` at ``frequency_hz``; relative to the probe the
    tissue at depth z moves by -probe(t) z / depth (none at the probe face, the whole
    probe motion at the bottom): the tissue motion relative to the probe of a fixed
    medium squeezed by the probe. Scatterers move; RF is resampled from a 16x reference."""
    rng = np.random.default_rng(seed)
    ws = WarpedSpeckle(n_lines, n_samples, rng)
    t = np.arange(n_frames) / frame_rate_hz
    probe_samples = amplitude_m * np.sin(2 * np.pi * frequency_hz * t) / DZ_M
    profile = np.clip(ws.fine_z, 0, n_samples) / n_samples
    rf = np.empty((n_frames, n_lines, n_samples), np.float32)
    for k in range(n_frames):
        rf[k] = ws.frame(-probe_samples[k] * profile[None, :], rng, snr_db=snr_db)

    def truth(z0_samples):
        # Lagrangian displacement of the tissue at rest depth z0 (samples)
        return -probe_samples[:, None] * np.clip(z0_samples, 0, n_samples)[None, :] / n_samples

    return VibratingScan(rf=rf, truth_samples=truth, frame_rate_hz=frame_rate_hz,
                         n_samples=n_samples)


@pytest.fixture(scope="session")
def vibrating():
    return vibrating_scan()
