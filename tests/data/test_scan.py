"""Complete synthetic scans: the truth group, its consistency with the RF, the probe."""
import h5py
import numpy as np
import pytest

from vibroelasto.cli import main
from vibroelasto.data import (Excitation, RFParams, ScanConfig, displacement_at_depth,
                              named_phantom, simulate_motion, simulate_scan)
from vibroelasto.io.native import read_native


def _delay(a, b, up=64):
    """Delay of b relative to a in samples: cross-correlation upsampled in frequency."""
    n = len(a)
    cc = np.fft.irfft(np.conj(np.fft.rfft(a, 2 * n)) * np.fft.rfft(b, 2 * n), 2 * n * up)
    cc = np.roll(cc, n * up)
    i = int(np.argmax(cc))
    d = 0.5 * (cc[i - 1] - cc[i + 1]) / (cc[i - 1] - 2 * cc[i] + cc[i + 1])
    return (i + d - n * up) / up


def _small(**kw):
    base = dict(phantom=named_phantom("homogeneous"), duration_s=0.5, n_lines=8,
                excitation=Excitation(kind="tone", frequency_hz=10.0),
                rf=RFParams(snr_db=None, dtype="float32"))
    base.update(kw)
    return ScanConfig(**base)


@pytest.fixture(scope="module")
def scan_file(tmp_path_factory):
    return simulate_scan(_small(), tmp_path_factory.mktemp("scan") / "scan.h5", progress=False)


def test_truth_group_is_complete_and_physical(scan_file):
    with read_native(scan_file) as scan:
        t = scan.truth
        assert scan.shape == (50, 8, 2078)
        # homogeneous 15 kPa, 1 cm^2, dl = 1 mm: k = E A / dl = 1500 N/m, m = rho A dl = 0.1 g
        np.testing.assert_allclose(t.stiffness_n_per_m, 1500.0)
        np.testing.assert_allclose(t.mass_kg, 1e-4)
        np.testing.assert_allclose(t.damping_n_s_per_m, 3.0)     # k / 500
        np.testing.assert_allclose(t.relative_modulus, 1.0)
        np.testing.assert_allclose(t.node_depth_m, np.arange(40) * 1e-3)
        for name in ("absorber_displacement_m", "total_force_n", "column_force_n", "lateral_m"):
            assert t.extra[name].shape in ((50,), (8,))
        # the column is pushed by F A_col / A_force (1 cm^2 / 100 cm^2)
        np.testing.assert_allclose(t.extra["column_force_n"], t.extra["total_force_n"] / 100)
        disp = t.node_displacement_m.read(0, 50)
        assert 1e-5 < np.abs(disp).max() < 1e-3        # tens to hundreds of micrometres
    with h5py.File(scan_file) as f:
        assert f["truth"].attrs["absorber"] == "none"
        assert f["rf"].fletcher32 and f["truth/node_displacement_m"].fletcher32


def test_motion_in_rf_equals_tissue_minus_probe(scan_file):
    with read_native(scan_file) as scan:
        rf = scan.frames(0, 50).astype(float)
        t = scan.truth
        nodes = t.node_displacement_m.read(0, 50)
        probe = t.probe_displacement_m
        dz = scan.axial_step_m
        checked = 0
        for f1 in (20, 33):
            f2 = f1 + 1
            for depth in (0.008, 0.016, 0.024, 0.032):
                n0 = int(depth / dz)
                w = 104                                     # 2 mm window
                line = 4
                # rest depth of the tissue seen at this apparent depth in frame f1
                z = depth - displacement_at_depth(nodes[f1, line], t.node_depth_m, 0.04, depth) \
                    + probe[f1]
                rel = [displacement_at_depth(nodes[f, line], t.node_depth_m, 0.04, z) - probe[f]
                       for f in (f1, f2)]
                expect = (rel[1] - rel[0]) / dz             # samples
                got = _delay(rf[f1, line, n0 - w // 2:n0 + w // 2],
                             rf[f2, line, n0 - w // 2:n0 + w // 2])
                # a fixed window loses/gains edge content and strain spreads the shift:
                # 0.05 sample (1 um) plus 3 % of the shift
                assert got == pytest.approx(expect, abs=0.05 + 0.03 * abs(expect))
                checked += abs(expect) > 0.5
        assert checked >= 4     # the check saw real motion, not only still frames


def test_same_seed_same_datasets(tmp_path, scan_file):
    again = simulate_scan(_small(), tmp_path / "again.h5", progress=False)
    other = simulate_scan(_small(seed=1), tmp_path / "other.h5", progress=False)

    def datasets(path):
        out = {}
        with h5py.File(path) as f:
            f.visititems(lambda n, o: out.__setitem__(n, o[...].tobytes())
                         if isinstance(o, h5py.Dataset) else None)
        return out

    a, b, c = datasets(scan_file), datasets(again), datasets(other)
    assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)
    assert a["rf"] != c["rf"]


def test_pi_absorber_tuned_to_tone_stills_the_probe():
    def probe_amplitude(absorber):
        m = simulate_motion(_small(absorber=absorber, duration_s=8.0, n_lines=1))
        t, p = m.time_s, m.probe_displacement_m
        keep = t >= 6.0
        basis = np.stack([np.sin(2 * np.pi * 10 * t[keep]), np.cos(2 * np.pi * 10 * t[keep])], 1)
        coef, *_ = np.linalg.lstsq(basis, p[keep], rcond=None)
        return np.hypot(*coef)

    none, pi = probe_amplitude("none"), probe_amplitude("pi")
    # no absorber: 0.5 N / |mp s^2 + bp s + kp| at 10 Hz (Table 3.3) = 0.131 mm
    w = 2 * np.pi * 10
    assert none == pytest.approx(0.5 / abs(-1.0 * w ** 2 + 2j * w + 140), rel=0.03)
    # a tuned PI absorber absorbs the tone in steady state (thesis 2.4, 100 % absorption)
    assert pi < 0.05 * none


def test_user_probe_motion_is_used():
    probe = 1e-4 * np.sin(np.arange(50) / 5)
    m = simulate_motion(_small(probe_displacement_m=probe))
    np.testing.assert_array_equal(m.probe_displacement_m, probe)


def test_simulate_command(tmp_path, capsys):
    toml = tmp_path / "ph.toml"
    toml.write_text("depth_m = 0.03\nyoungs_modulus_pa = 10e3\n[[inclusion]]\ndepth_m = 0.015\n"
                    "lateral_m = 0\nradius_m = 0.004\nyoungs_modulus_pa = 40e3\n")
    out = tmp_path / "s.h5"
    rc = main(["simulate", "--phantom", str(toml), "--duration", "0.2", "--lines", "8",
               "--excitation", "noise", "--out", str(out), "--json"])
    assert rc == 0
    assert '"n_frames": 20' in capsys.readouterr().out
    with read_native(out) as scan:
        assert scan.truth.relative_modulus.max() == pytest.approx(4.0)   # 40 kPa / 10 kPa
    toml.write_text("depth_m = 0.03\nstiffness = 3\n")
    assert main(["simulate", "--phantom", str(toml), "--out", str(tmp_path / "t.h5")]) == 2
    assert "unknown key 'stiffness'" in capsys.readouterr().err
    assert not (tmp_path / "t.h5").exists()
    assert main(["simulate", "--duration", "-1", "--out", str(tmp_path / "t.h5")]) == 2
    assert "duration_s=-1.0 must be > 0" in capsys.readouterr().err
