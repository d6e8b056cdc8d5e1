"""The simulated force sensor between the exciter and the probe face: /probe_force_n against
the closed-form statics of the tissue under a slow push (springs in series for the chains,
a confined column for the continuum), its noise, its attributes, and the scans without it
unchanged."""
import json

import h5py
import numpy as np
import pytest

from vibroelasto.cli import main
from vibroelasto.data import (Excitation, RFParams, ScanConfig, named_phantom,
                              simulate_motion, simulate_scan)
from vibroelasto.data.excitation import make_force
from vibroelasto.data.fem import FEMModel, FEMParams
from vibroelasto.data.scan import probe_force_at_frames
from vibroelasto.data.simulate import options, scan_config
from vibroelasto.errors import ConfigError

PUSH_N = 0.5
PUSH_S, DURATION_S = 0.3, 1.0


def _push():
    """A slow push: the exciter's force rises from 0 to 0.5 N as a raised cosine over 0.3 s
    and holds to 1 s. The tissue's slowest free motion decays within 0.1 s (the chain's
    first mode, about 24 Hz for 15 kPa over 4 cm, damped by a 2 ms relaxation time:
    ``1 / (zeta w1)`` = 0.04 s), so at the end the tissue is at rest in its static state."""
    t = np.arange(0, DURATION_S + 0.01, 0.01)
    return Excitation(kind="array", sample_rate_hz=100.0,
                      samples_n=PUSH_N * 0.5 * (1 - np.cos(np.pi * np.clip(t / PUSH_S, 0, 1))))


def _config(**kw):
    # 4 lines and 5 mm of RF: the force and the tissue's motion do not depend on the RF
    base = dict(phantom=named_phantom("homogeneous"), duration_s=DURATION_S, n_lines=4,
                excitation=_push(), rf=RFParams(snr_db=None, dtype="float32", depth_m=0.005),
                write_probe_force=True, force_noise_n=0.0)
    base.update(kw)
    return ScanConfig(**base)


def _read(path):
    with h5py.File(path) as f:
        return dict(record=f["probe_force_n"][...], truth=f["truth/probe_force_n"][...],
                    total=f["truth/total_force_n"][...],
                    skin=f["truth/node_displacement_m"][:, :, 0].astype(float),
                    attrs=dict(f["probe_force_n"].attrs),
                    truth_attrs=dict(f["truth/probe_force_n"].attrs),
                    noise=float(f["truth"].attrs["force_noise_n"]))


def _face_force(c):
    """Oracle: the exciter's force sampled again (``make_force``; the kinds here draw no
    random numbers), the mean of the steps either side of each frame instant (0 before
    t = 0), over the face's share of the area."""
    q = c.steps_per_frame
    f = make_force(c.excitation, c.n_frames * q, c.dt_s,
                   rng=np.random.default_rng(0)).force_n
    before = np.concatenate([[0.0], f[q * np.arange(1, c.n_frames) - 1]])
    return 0.5 * (f[::q] + before) * c.probe_face_width_m * c.probe_elevation_m \
        / c.force_area_m2


# float32 truth displacements (a relative 2^-24 = 6e-8) and the push's transient decayed
# by e^-17 at least by the end (0.7 s of hold over a 0.04 s decay time): 1e-6 is generous
STATIC_RTOL = 1e-6


@pytest.mark.parametrize("phantom", ["homogeneous", "three-layer"])
def test_chain_force_is_the_series_stiffness_times_the_skin_push(tmp_path, phantom):
    c = _config(phantom=named_phantom(phantom))
    r = _read(simulate_scan(c, tmp_path / "s.h5", progress=False))
    assert r["noise"] == 0.0
    np.testing.assert_array_equal(r["record"], r["truth"])        # no noise: the truth
    # the face's area, 4 lines x 0.3 mm by 1 cm
    area = c.probe_face_width_m * c.probe_elevation_m
    assert (c.probe_face_width_m, c.probe_elevation_m) == (pytest.approx(1.2e-3), 0.01)
    assert r["attrs"] == r["truth_attrs"] == {"probe_elevation_m": 0.01,
                                              "probe_face_width_m": c.probe_face_width_m}
    # closed form: the face pushes the tissue below it with the pressure p = F / force_area
    # (each line's column of area A with p A on its skin node); springs in series, a
    # column of area A over the fixed boundary at L is as stiff as A / integral(dz / E),
    # so at rest the skin is pushed d = p integral(dz / E) and the face's force is
    # p area = area d / integral(dz / E); the three-layer phantom: 10 kPa over 26 mm and
    # 30 kPa over 14 mm
    compliance = {"homogeneous": 0.04 / 15e3,
                  "three-layer": 0.026 / 10e3 + 0.014 / 30e3}[phantom]    # m/Pa
    d = r["skin"][-1]
    assert np.all(d > 0)                                  # pushed deeper (+ into the tissue)
    assert r["record"][-1] == pytest.approx(PUSH_N * area / c.force_area_m2, rel=1e-12)
    np.testing.assert_allclose(r["record"][-1], area * d / compliance, rtol=STATIC_RTOL)
    # at every frame: the exciter's pressure over the face, + into the tissue as the
    # exciter's force; where it holds, the exciter's own /truth/total_force_n
    np.testing.assert_allclose(r["record"], _face_force(c), rtol=1e-14, atol=0)
    hold = np.arange(c.n_frames) / c.frame_rate_hz > PUSH_S + 0.02
    np.testing.assert_allclose(r["record"][hold], r["total"][hold] * area / c.force_area_m2,
                               rtol=1e-14)
    assert r["record"].min() >= 0 and r["record"].max() > 0


@pytest.mark.parametrize("poisson_ratio", [0.3, 0.495])
def test_fem_force_is_the_confined_columns_stiffness_times_the_face_push(tmp_path,
                                                                        poisson_ratio):
    # a continuum exactly as wide as the face (no margin) between rollers (u_x = 0) on a
    # fixed bottom: uniaxial strain, u_z linear in depth, which the P2 elements hold
    # exactly; the lines' beam narrowed so that the RF needs no field beyond the face
    c = _config(tissue="fem", fem=FEMParams(margin_m=0.0, sides="roller",
                                            poisson_ratio=poisson_ratio),
                rf=RFParams(snr_db=None, dtype="float32", depth_m=0.005, beam_fwhm_m=1e-4))
    r = _read(simulate_scan(c, tmp_path / "s.h5", progress=False))
    np.testing.assert_array_equal(r["record"], r["truth"])
    # closed form: sigma_zz = M eps_zz with the constrained modulus
    # M = E (1 - nu) / ((1 + nu) (1 - 2 nu)), so at rest d = p L / M, and the face's force,
    # the pressure over its width times the elevation (the plane-strain force per metre
    # times the length of the face across the plane), is M width elevation d / L
    nu, e_pa, depth_m = poisson_ratio, 15e3, 0.04
    m_pa = e_pa * (1 - nu) / ((1 + nu) * (1 - 2 * nu))
    area = c.probe_face_width_m * c.probe_elevation_m
    d = r["skin"][-1]
    assert np.all(d > 0)
    np.testing.assert_allclose(r["record"][-1], m_pa * area * d / depth_m, rtol=STATIC_RTOL)


def test_fem_load_on_the_face_sums_to_its_width():
    # the continuum's load vector of a unit pressure over the face (free sides, tissue on
    # either side of it): its sum over the face's axial degrees of freedom is the force per
    # metre of elevation, integral of 1 Pa over |x| <= width / 2 (the P2 basis functions
    # sum to 1), i.e. the width the record multiplies with the elevation; no load beyond
    # the face, none lateral
    model = FEMModel(named_phantom("homogeneous"), aperture_m=1.2e-3,
                     params=FEMParams(margin_m=4e-3))
    assert model.load.sum() == pytest.approx(1.2e-3, rel=1e-12)
    loaded = np.asarray(model.basis.doflocs)[:, model.free[model.load != 0]]
    assert np.all(np.abs(loaded[0]) <= 0.6e-3 * (1 + 1e-9)) and np.all(loaded[1] == 0)


def test_simulate_motion_holds_the_noise_free_force():
    c = _config(write_probe_force=False, excitation=Excitation(kind="tone"))
    np.testing.assert_allclose(simulate_motion(c).probe_force_n, _face_force(c), rtol=1e-14,
                               atol=1e-18)


def test_the_force_at_a_frame_is_the_mean_of_the_steps_either_side():
    # construction: a force that steps at every instant; frame k is step 3 k, and before
    # t = 0 the force is 0
    f = np.arange(1.0, 13.0)                      # 12 steps, 4 frames of 3
    np.testing.assert_array_equal(probe_force_at_frames(f, 3), [0.5, 3.5, 6.5, 9.5])
    np.testing.assert_array_equal(probe_force_at_frames(f, 1), np.r_[0.5, f[1:] - 0.5])
    # a tone held over steps of dt lags its samples by dt / 2: the mean of the steps
    # either side, g(t - dt) and g(t), is within (w dt)^2 / 8 of g(t - dt / 2)
    dt, w, q = 1e-3, 2 * np.pi * 25.0, 10
    t = np.arange(1000) * dt
    got = probe_force_at_frames(np.sin(w * t), q)[1:]
    np.testing.assert_allclose(got, np.sin(w * (t[::q][1:] - dt / 2)), rtol=0,
                               atol=(w * dt) ** 2 / 8)


def _tone(**kw):
    base = dict(excitation=Excitation(kind="tone", frequency_hz=10.0), n_lines=1,
                duration_s=10.0)
    base.update(kw)
    return _config(**base)


@pytest.mark.slow      # three 10 s scans, 1.5 s
def test_noise_is_white_of_the_requested_rms_from_its_own_stream(tmp_path):
    n = 1000
    c = _tone(force_noise_n=1e-3)                                 # the default
    assert c.force_noise_n == ScanConfig().force_noise_n == 1e-3 and c.n_frames == n
    r = _read(simulate_scan(c, tmp_path / "a.h5", progress=False))
    assert r["noise"] == 1e-3
    e = r["record"] - r["truth"]
    # n independent N(0, s^2) samples: the sample RMS has a relative standard deviation of
    # 1/sqrt(2n) (2.2 %), the mean s/sqrt(n), the lag-1 correlation 1/sqrt(n); 4 sigma each
    assert np.sqrt(np.mean(e ** 2)) == pytest.approx(1e-3, rel=4 / np.sqrt(2 * n))
    assert abs(e.mean()) < 4 * 1e-3 / np.sqrt(n)
    assert abs(np.corrcoef(e[1:], e[:-1])[0, 1]) < 4 / np.sqrt(n)
    # construction: the same seed draws the same standard normals whatever the RMS, and
    # they are not the accelerometer's
    twice = _read(simulate_scan(_tone(force_noise_n=2e-3, write_probe_acceleration=True),
                                tmp_path / "b.h5", progress=False))
    np.testing.assert_array_equal(twice["truth"], r["truth"])
    np.testing.assert_allclose(twice["record"] - twice["truth"], 2 * e, rtol=0, atol=1e-15)
    with h5py.File(tmp_path / "b.h5") as f:
        acc_noise = f["probe_acceleration_m_s2"][...] - f["truth/probe_acceleration_m_s2"][...]
    assert abs(np.corrcoef(acc_noise, e)[0, 1]) < 4 / np.sqrt(n)
    other = _read(simulate_scan(_tone(force_noise_n=1e-3, seed=1), tmp_path / "c.h5",
                                progress=False))
    assert not np.allclose(other["record"] - other["truth"], e)


def test_the_flag_adds_the_record_and_changes_nothing_else(tmp_path):
    def content(path):
        out = {}
        with h5py.File(path) as f:
            f.visititems(lambda n, o: out.__setitem__(n, o[...].tobytes())
                         if isinstance(o, h5py.Dataset) else None)
            attrs = {k: np.asarray(v).tobytes() for k, v in f["truth"].attrs.items()}
        return out, attrs

    kw = dict(duration_s=0.3, n_lines=3, absorber="pi", rf=RFParams(depth_m=0.01),
              excitation=Excitation())
    with_, with_attrs = content(simulate_scan(_config(**kw, force_noise_n=1e-3),
                                              tmp_path / "with.h5", progress=False))
    without, attrs = content(simulate_scan(_config(**kw, write_probe_force=False),
                                           tmp_path / "without.h5", progress=False))
    assert set(with_) - set(without) == {"probe_force_n", "truth/probe_force_n"}
    assert all(with_[k] == without[k] for k in without)      # RF with its noise included
    assert set(with_attrs) - set(attrs) == {"force_noise_n"}
    assert all(with_attrs[k] == attrs[k] for k in attrs)


def test_configuration_errors():
    with pytest.raises(ConfigError, match=r"force_noise_n=-0.1 must be in \[0, 10\] N; the "
                                          r"RMS of the force sensor's noise in newtons"):
        _config(force_noise_n=-0.1)
    with pytest.raises(ConfigError, match=r"probe_elevation_m=10.0 must be in \[0.0001, 0.1\] "
                                          r"m; the probe face's length across the imaging "
                                          r"plane, in metres"):
        _config(probe_elevation_m=10.0)         # 10 mm written as 10
    for name, value, flag in (("force_noise_n", 0.01, "--force-noise"),
                              ("probe_elevation_m", 0.005, "--probe-elevation-mm")):
        with pytest.raises(ConfigError, match=rf"{name}={value} \(the command's {flag}\) does "
                                              r"nothing without a force record: add "
                                              r"probe_force=True \(--probe-force\)"):
            scan_config(options(**{name: value}))


def test_simulate_command_flags(tmp_path, capsys):
    out = tmp_path / "s.h5"
    argv = ["simulate", "--duration", "0.2", "--lines", "2", "--out", str(out),
            "--probe-force", "--force-noise", "0.002", "--probe-elevation-mm", "5"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "force record /probe_force_n: probe face force RMS" in text
    assert "over 0.6 x 5 mm, noise RMS 0.002 N" in text
    r = _read(out)
    assert r["noise"] == 0.002 and r["record"].shape == r["truth"].shape == (20,)
    assert r["attrs"]["probe_elevation_m"] == pytest.approx(0.005)
    # the default sweep's force over 2 lines x 0.3 mm by 5 mm of the 100 cm^2 it is spread
    # over: 3e-4 of the exciter's
    c = scan_config(options(duration_s=0.2, n_lines=2, probe_force=True,
                            probe_elevation_m=5e-3))
    assert c.probe_force_per_exciter_n == pytest.approx(3e-4, rel=1e-12)
    np.testing.assert_allclose(r["truth"], _face_force(c), rtol=1e-14, atol=1e-18)
    assert main(["simulate", "--duration", "0.2", "--lines", "2", "--out",
                 str(tmp_path / "j.h5"), "--probe-force", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["probe_force_record"] is True and s["force_noise_n"] == 1e-3
    assert s["probe_face_m"] == [pytest.approx(0.6e-3), 0.01]
    assert s["probe_force_rms_n"] == pytest.approx(
        np.sqrt(np.mean(_read(tmp_path / "j.h5")["truth"] ** 2)))
    assert main(["simulate", "--duration", "0.2", "--lines", "2", "--out",
                 str(tmp_path / "n.h5"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["probe_force_record"] is False
    with h5py.File(tmp_path / "n.h5") as f:
        assert "probe_force_n" not in f and "probe_force_n" not in f["truth"]
        assert "force_noise_n" not in f["truth"].attrs
    for flags, message in ((["--force-noise", "0.01"], "force_noise_n=0.01 (the command's "
                                                       "--force-noise) does nothing without "
                                                       "a force record"),
                           (["--probe-elevation-mm", "5"], "probe_elevation_m=0.005 (the "
                                                           "command's --probe-elevation-mm)"),
                           (["--probe-force", "--force-noise", "-1"],
                            "force_noise_n=-1.0 must be in [0, 10] N")):
        assert main(["simulate", "--out", str(tmp_path / "x.h5"), *flags]) == 2
        assert message in capsys.readouterr().err
        assert not (tmp_path / "x.h5").exists()
