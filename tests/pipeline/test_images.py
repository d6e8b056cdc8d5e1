"""Images: B-mode log compression against closed forms; PNG size and provenance chunks."""
import numpy as np
import pytest
from PIL import Image

from vibroelasto.pipeline.figures import write_bmode, write_coherence, write_stiffness
from vibroelasto.tracking.envelope import bmode_db


def _tone(n=2048, cycles_per_sample=0.125):
    return np.cos(2 * np.pi * cycles_per_sample * np.arange(n))


def test_bmode_of_two_amplitudes():
    # a cosine (a whole number of cycles on the line) whose amplitude falls smoothly from 1
    # to 0.5 mid-line: its envelope (the analytic signal's magnitude) is that amplitude,
    # i.e. 0 dB then 20 log10(0.5) = -6.02 dB
    n = np.arange(2048)
    ramp = np.clip((n - 900) / 200, 0, 1)
    x = _tone() * (1 - 0.5 * (1 - np.cos(np.pi * ramp)) / 2)
    db = bmode_db(np.stack([x, x]), dynamic_range_db=40)
    assert db.shape == (2048, 2)                        # image orientation (n_samples, n_lines)
    # (the FFT-based analytic signal sees the line as periodic, so the jump from 0.5 back to
    # 1 at the wrap-around overshoots near the ends and sets the 0 dB peak there: compare the
    # two plateaus with each other, each flat to 0.05 dB, an order below the 6 dB step)
    top, bottom = db[200:800, 0], db[1300:1900, 0]
    assert np.ptp(top) < 0.05 and np.ptp(bottom) < 0.05
    assert np.median(bottom) - np.median(top) == pytest.approx(20 * np.log10(0.5), abs=0.05)
    assert db.max() == pytest.approx(0.0)


def test_bmode_clips_at_the_dynamic_range():
    x = _tone()
    x[1024:] *= 1e-4                                    # -80 dB: below a 50 dB range
    db = bmode_db(x[None, :], dynamic_range_db=50)
    assert db.min() == pytest.approx(-50.0)
    assert (db[1300:1900] == -50.0).all()
    with pytest.raises(ValueError, match="dynamic_range_db=0 must be > 0"):
        bmode_db(x[None, :], dynamic_range_db=0)


def test_png_size_and_provenance(tmp_path):
    depth = np.arange(64) * 0.5e-3
    lat = (np.arange(16) - 7.5) * 0.3e-3
    rng = np.random.default_rng(1)
    md = {"input_sha256": "abc", "config_sha256": "def"}
    write_stiffness(tmp_path / "k.png", np.exp(rng.standard_normal((64, 16))), depth_m=depth,
                    lateral_m=lat, dpi=50, metadata=md)
    write_coherence(tmp_path / "c.png", rng.uniform(size=(64, 16)), depth_m=depth,
                    lateral_m=lat, dpi=50, metadata=md)
    write_bmode(tmp_path / "b.png", rng.standard_normal((16, 400)),
                depth_m=np.arange(400) * 1.9e-5, lateral_m=lat, dpi=50, metadata=md)
    for name in ("k.png", "c.png", "b.png"):
        with Image.open(tmp_path / name) as im:
            assert im.size == (320, 240)               # 6.4 x 4.8 in at 50 dpi
            assert im.text["input_sha256"] == "abc" and im.text["config_sha256"] == "def"
    with pytest.raises(ValueError, match=r"expected \(n_depths=64, n_lines=16\)"):
        write_coherence(tmp_path / "x.png", np.zeros((16, 64)), depth_m=depth, lateral_m=lat)
    assert not (tmp_path / "x.png").exists()
