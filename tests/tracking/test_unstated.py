"""A file that states only its sampling frequency is tracked: the centre frequency
estimated from its spectrum, the frame rate counting frames (and identification refused)."""
import h5py
import numpy as np

from tests.tracking.speckle import F0_HZ, FS_HZ, band_noise, shifted_pair
from vibroelasto.cli import main
from vibroelasto.io.container import estimate_center_frequency_hz


def test_the_centre_frequency_estimate_of_a_symmetric_echo_spectrum_is_its_centre():
    # construction: echoes with a Gaussian amplitude spectrum centred on 5 MHz
    # (tests/tracking/speckle.py); the power spectrum is Gaussian about 5 MHz too (its
    # negative-frequency tail, exp(-2 (f0 / sigma)^2 / 2) with sigma = 1.27 MHz, is nil),
    # so its power-weighted mean frequency is 5 MHz; 64 lines of 2048 samples: within 1 %
    x = band_noise((64, 2048), np.random.default_rng(51))
    assert abs(estimate_center_frequency_hz(x, FS_HZ) / F0_HZ - 1) < 0.01


def test_track_a_pair_that_states_only_its_sampling_frequency(tmp_path, capsys):
    a, b = shifted_pair((8, 1024), 1.5, np.random.default_rng(52))
    src = tmp_path / "pair.npz"
    np.savez(src, rf=np.stack([a, b]).astype(np.float32), sampling_frequency_hz=FS_HZ)
    out = tmp_path / "d.h5"
    assert main(["track", str(src), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "estimated from the RF spectrum" in err and "time counts frames" in err
    with h5py.File(out, "r") as f:
        # the speckle moved 1.5 samples = 28.9 um (c / (2 fs) = 19.25 um per sample)
        d = f["displacement_m"][1]
        assert np.allclose(d[:, 2:-2], 1.5 * 1540 / (2 * FS_HZ), atol=0.05 * 19.25e-6)
        assert not f.attrs["frame_rate_stated"]
    # compensation and identification need the time scale: refused, exit 1
    assert main(["identify", str(out), "--out", str(tmp_path / "r.h5")]) == 1
    assert "does not state its frame rate" in capsys.readouterr().err
    assert not (tmp_path / "r.h5").exists()
