"""Images: B-mode log compression against closed forms; true aspect; PNG size and
provenance chunks."""
import numpy as np
import pytest
from PIL import Image

from vibroelasto.pipeline.figures import write_image
from vibroelasto.plotting import agg_axes, bmode_db, draw_image, figure_size_in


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


def test_an_image_is_drawn_at_true_aspect():
    # construction: 64 rows 0.5 mm apart (32 mm deep) and 16 lines 0.3 mm apart (4.8 mm
    # wide): the drawn box must be 32 / 4.8 = 6.67 times as tall as it is wide, to the
    # pixel rounding of a 100 dpi figure (a pixel of about 250: 0.4 %)
    depth = (np.arange(64) + 0.5) * 0.5e-3
    lat = (np.arange(16) - 7.5) * 0.3e-3
    fig, ax, cax = agg_axes(depth, lat)
    draw_image(np.ones((64, 16)), depth_m=depth, lateral_m=lat, ax=ax, cax=cax, label="x")
    fig.canvas.draw()
    box = ax.get_window_extent()
    assert box.height / box.width == pytest.approx(32.0 / 4.8, rel=0.01)
    assert ax.get_ylim() == pytest.approx((32.0, 0.0))       # depth grows downwards, in mm
    assert ax.get_xlim() == pytest.approx((-2.4, 2.4))
    # a wide shallow image the other way round: 40 mm wide, 10 mm deep
    depth = (np.arange(20) + 0.5) * 0.5e-3
    lat = (np.arange(100) - 49.5) * 0.4e-3
    fig, ax, cax = agg_axes(depth, lat)
    draw_image(np.ones((20, 100)), depth_m=depth, lateral_m=lat, ax=ax, cax=cax)
    fig.canvas.draw()
    box = ax.get_window_extent()
    assert box.width / box.height == pytest.approx(4.0, rel=0.01)


def test_png_size_and_provenance(tmp_path):
    depth = np.arange(64) * 0.5e-3
    lat = (np.arange(16) - 7.5) * 0.3e-3
    rng = np.random.default_rng(1)
    md = {"input_sha256": "abc", "config_sha256": "def"}
    image = np.exp(rng.standard_normal((64, 16)))

    def draw(**kw):
        return draw_image(image, depth_m=depth, lateral_m=lat, log=True, **kw)

    write_image(tmp_path / "k.png", draw, depth_m=depth, lateral_m=lat, dpi=50, metadata=md)
    (w, h), _ = figure_size_in(depth, lat)
    with Image.open(tmp_path / "k.png") as im:
        assert im.size == (round(w * 50), round(h * 50))   # the figure's size at 50 dpi
        assert im.text["input_sha256"] == "abc" and im.text["config_sha256"] == "def"

    def wrong(**kw):
        return draw_image(np.zeros((16, 64)), depth_m=depth, lateral_m=lat, **kw)

    with pytest.raises(ValueError, match=r"expected \(n_depths=64, n_lines=16\)"):
        write_image(tmp_path / "x.png", wrong, depth_m=depth, lateral_m=lat)
    assert not (tmp_path / "x.png").exists()
