"""The simulated accelerometer on the probe: /probe_acceleration_m_s2 against the second
derivative of /truth/probe_displacement_m, its noise, and the scans without it unchanged."""
import json

import h5py
import numpy as np
import pytest

from vibroelasto.cli import main
from vibroelasto.data import Excitation, RFParams, ScanConfig, named_phantom, simulate_scan
from vibroelasto.data.scan import probe_acceleration_at_frames
from vibroelasto.errors import ConfigError

TONE_HZ = 10.0
# 6th-order central second difference, x'' = sum(c_i x[k+i]) / h^2 + (h^6 / 560) x^(8)
FD6 = np.array([1 / 90, -3 / 20, 3 / 2, -49 / 18, 3 / 2, -3 / 20, 1 / 90])


def _config(**kw):
    # 1 line and 5 mm of RF: the probe's motion does not depend on the RF, which is kept
    # small so that long scans stay quick
    base = dict(phantom=named_phantom("homogeneous"), duration_s=2.0, n_lines=1,
                excitation=Excitation(kind="tone", frequency_hz=TONE_HZ),
                rf=RFParams(snr_db=None, dtype="float32", depth_m=0.005),
                write_probe_acceleration=True)
    base.update(kw)
    return ScanConfig(**base)


def _records(path):
    with h5py.File(path) as f:
        return (f["probe_acceleration_m_s2"][...], f["truth/probe_acceleration_m_s2"][...],
                f["truth/probe_displacement_m"][...],
                float(f["truth"].attrs["accelerometer_noise_m_s2"]))


@pytest.mark.parametrize("absorber,excitation,frame_rate_hz,f_max_hz", [
    ("none", Excitation(kind="tone", frequency_hz=TONE_HZ), 100.0, TONE_HZ),
    ("pi", Excitation(kind="sweep"), 500.0, 25.0),
])
def test_noise_free_record_is_the_second_derivative_of_the_truth(
        tmp_path, absorber, excitation, frame_rate_hz, f_max_hz):
    c = _config(absorber=absorber, excitation=excitation, frame_rate_hz=frame_rate_hz,
                accelerometer_noise_m_s2=0.0)
    record, truth_acc, x, noise = _records(simulate_scan(c, tmp_path / "s.h5", progress=False))
    assert noise == 0.0
    np.testing.assert_array_equal(record, truth_acc)         # no noise: the truth itself
    # oracle: a 6th-order finite difference of the true probe displacement at the frames
    h = 1 / frame_rate_hz
    fd = np.convolve(x, FD6[::-1], mode="valid") / h ** 2   # frames 3 .. n-4
    t = np.arange(x.size)[3:-3] * h
    keep = t >= 0.3      # past the 0.2 s raised-cosine start (its x'' has kinks) + 3 frames
    got = record[3:-3][keep]
    # the two estimates differ by their truncation errors, for a component of frequency f:
    # the record's step-grid central difference (w dt)^2 / 12 (dt = the force step) and the
    # frame-grid stencil (w h)^6 / 560, relative, largest at the highest frequency present
    # (the tone; the sweep's 25 Hz); 1.5x for the lower-frequency hand transient on top
    w = 2 * np.pi * f_max_hz
    rel = (w * c.dt_s) ** 2 / 12 + (w * h) ** 6 / 560
    peak = np.abs(got).max()
    assert peak > 0.2                                        # m/s^2: a real vibration
    np.testing.assert_allclose(got, fd[keep], rtol=0, atol=1.5 * rel * peak)


def test_noise_is_white_of_the_requested_rms_from_its_own_stream(tmp_path):
    n = 1000
    c = _config(duration_s=10.0)                            # default noise: 0.05 m/s^2
    assert c.accelerometer_noise_m_s2 == 0.05 and c.n_frames == n
    record, truth_acc, _, noise_attr = _records(simulate_scan(c, tmp_path / "a.h5",
                                                              progress=False))
    assert noise_attr == 0.05
    e = record - truth_acc
    # n independent N(0, s^2) samples: the sample RMS has a relative standard deviation of
    # 1/sqrt(2n) (2.2 %), the mean s/sqrt(n), the lag-1 correlation 1/sqrt(n); 4 sigma each
    assert np.sqrt(np.mean(e ** 2)) == pytest.approx(0.05, rel=4 / np.sqrt(2 * n))
    assert abs(e.mean()) < 4 * 0.05 / np.sqrt(n)
    assert abs(np.corrcoef(e[1:], e[:-1])[0, 1]) < 4 / np.sqrt(n)
    # construction: the same seed draws the same standard normals whatever the RMS
    twice, truth2, _, _ = _records(simulate_scan(_config(duration_s=10.0,
                                                         accelerometer_noise_m_s2=0.1),
                                                 tmp_path / "b.h5", progress=False))
    np.testing.assert_array_equal(truth2, truth_acc)
    np.testing.assert_allclose(twice - truth2, 2 * e, rtol=0, atol=1e-15)
    # another seed, other noise
    other, truth3, _, _ = _records(simulate_scan(_config(duration_s=10.0, seed=1),
                                                 tmp_path / "c.h5", progress=False))
    assert not np.allclose(other - truth3, e)


def test_the_flag_adds_the_record_and_changes_nothing_else(tmp_path):
    def content(path):
        out = {}
        with h5py.File(path) as f:
            f.visititems(lambda n, o: out.__setitem__(n, o[...].tobytes())
                         if isinstance(o, h5py.Dataset) else None)
            attrs = {k: np.asarray(v).tobytes() for k, v in f["truth"].attrs.items()}
        return out, attrs

    c = _config(duration_s=0.3, n_lines=3, absorber="pi", rf=RFParams(depth_m=0.01))
    with_, with_attrs = content(simulate_scan(c, tmp_path / "with.h5", progress=False))
    without, attrs = content(simulate_scan(_config(
        duration_s=0.3, n_lines=3, absorber="pi", rf=RFParams(depth_m=0.01),
        write_probe_acceleration=False), tmp_path / "without.h5", progress=False))
    assert set(with_) - set(without) == {"probe_acceleration_m_s2",
                                         "truth/probe_acceleration_m_s2"}
    assert all(with_[k] == without[k] for k in without)      # RF with its noise included
    assert set(with_attrs) - set(attrs) == {"accelerometer_noise_m_s2"}
    assert all(with_attrs[k] == attrs[k] for k in attrs)


def test_second_differences_on_the_step_grid_are_exact_for_a_cubic():
    # construction: x = c t^3 from rest (0 before t = 0), x'' = 6 c t; a second difference
    # (central, and the one-sided one of the last frame when there is no step after it) is
    # exact for a cubic wherever its stencil stays in t >= 0, i.e. every frame but frame 0
    dt, cubic = 1e-3, 2.0
    for q in (1, 3):
        t = np.arange(20 * q) * dt
        a = probe_acceleration_at_frames(cubic * t ** 3, dt, q)
        assert a.shape == (20,)
        np.testing.assert_allclose(a[1:], 6 * cubic * t[::q][1:], rtol=1e-9, atol=0)


def test_configuration_errors():
    with pytest.raises(ConfigError, match=r"accelerometer_noise_m_s2=-0.1 must be in \[0, 100\]"):
        _config(accelerometer_noise_m_s2=-0.1)
    with pytest.raises(ConfigError, match="write_probe_acceleration needs the simulated probe "
                                          "motion"):
        _config(probe_displacement_m=np.zeros(200))


def test_simulate_command_flags(tmp_path, capsys):
    out = tmp_path / "s.h5"
    argv = ["simulate", "--duration", "0.2", "--lines", "2", "--out", str(out),
            "--probe-acceleration", "--accelerometer-noise", "0.02"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "accelerometer record /probe_acceleration_m_s2" in text
    assert "noise RMS 0.02 m/s^2" in text
    record, truth_acc, _, noise = _records(out)
    assert noise == 0.02 and record.shape == truth_acc.shape == (20,)
    assert main(["simulate", "--duration", "0.2", "--lines", "2", "--out",
                 str(tmp_path / "j.h5"), "--probe-acceleration", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["probe_acceleration_record"] is True and s["accelerometer_noise_m_s2"] == 0.05
    assert s["probe_acceleration_rms_m_s2"] == pytest.approx(
        np.sqrt(np.mean(_records(tmp_path / "j.h5")[1] ** 2)))
    assert main(["simulate", "--duration", "0.2", "--lines", "2", "--out",
                 str(tmp_path / "n.h5"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["probe_acceleration_record"] is False
    with h5py.File(tmp_path / "n.h5") as f:
        assert "probe_acceleration_m_s2" not in f and "probe_acceleration_m_s2" not in f["truth"]
    assert main(["simulate", "--out", str(tmp_path / "x.h5"), "--probe-acceleration",
                 "--accelerometer-noise", "-1"]) == 2
    assert "accelerometer_noise_m_s2=-1.0 must be in [0, 100]" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()
