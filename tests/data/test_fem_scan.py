"""A scan of the 2-D continuum (``tissue="fem"``): the truth it writes under its fixed names,
and the RF moving as that truth says (an independent NCC on the RF against the axial field
minus the probe), with a real lateral field."""
import h5py
import numpy as np
import pytest

from vibroelasto.data.excitation import Excitation
from vibroelasto.data.fem import FEMParams
from vibroelasto.data.phantom import Inclusion, Phantom
from vibroelasto.data.rf import RFParams
from vibroelasto.data.scan import ScanConfig, simulate_scan


@pytest.fixture(scope="module")
def fem_scan(tmp_path_factory):
    # a 2 cm deep 15 kPa phantom with a 3x inclusion, 16 lines (4.8 mm aperture), a 20 Hz
    # tone of 0.5 N; the domain 1 cm beyond each side of the probe face (the default is 8
    # depths: here a short test); noise-free float32 RF so that the NCC below measures the
    # motion, not noise
    phantom = Phantom(name="fem-test", depth_m=0.02, youngs_modulus_pa=15e3,
                      inclusions=(Inclusion(depth_m=0.01, lateral_m=0.0, radius_m=0.003,
                                            youngs_modulus_pa=45e3),))
    config = ScanConfig(phantom=phantom, tissue="fem", n_lines=16, duration_s=0.3,
                        frame_rate_hz=100.0, n_elements=20, seed=5,
                        excitation=Excitation(kind="tone", frequency_hz=20.0),
                        fem=FEMParams(margin_m=0.01, max_frequency_hz=50.0),
                        rf=RFParams(snr_db=None, dtype="float32"))
    path = simulate_scan(config, tmp_path_factory.mktemp("fem") / "fem.h5", progress=False)
    return config, path


def test_the_truth_of_a_continuum_scan_has_its_fixed_names_and_shapes(fem_scan):
    config, path = fem_scan
    with h5py.File(path, "r") as f:
        t = f["truth"]
        nz, nx = t["field_depth_m"].size, t["field_lateral_m"].size
        assert t["axial_displacement_m"].shape == (config.n_frames, nz, nx)
        assert t["lateral_displacement_m"].shape == (config.n_frames, nz, nx)
        assert t.attrs["tissue"] == "fem"
        for name in ("relative_modulus", "depth_m", "lateral_m", "probe_displacement_m",
                     "node_displacement_m"):
            assert name in t
        # the grid spans the phantom's depth and the lines with the beam's reach beyond
        assert t["field_depth_m"][0] == 0 and t["field_depth_m"][-1] == pytest.approx(0.02)
        lat = t["field_lateral_m"][...]
        assert lat[0] < t["lateral_m"][0] and lat[-1] > t["lateral_m"][-1]
        ax, la = t["axial_displacement_m"][...], t["lateral_displacement_m"][...]
        # the fixed bottom does not move (to the rounding of the P2 basis evaluated there);
        # the lateral field is real (the bar: RMS at least 1 % of the axial): the
        # tissue under a narrow probe bulges sideways
        top = np.abs(ax).max()
        assert np.abs(ax[:, -1]).max() < 1e-12 * top and np.abs(la[:, -1]).max() < 1e-12 * top
        assert np.sqrt(np.mean(la ** 2)) >= 0.01 * np.sqrt(np.mean(ax ** 2))
        # the node displacement is the axial field at the lines and the chain's nodes
        pad = (nx - config.n_lines) // 2
        node = t["node_displacement_m"][...]
        np.testing.assert_array_equal(node, ax[:, :-1:4, pad:pad + config.n_lines]
                                      .transpose(0, 2, 1))


def _ncc_shift(a, b, max_lag):
    """Lag (samples, parabolic sub-sample) maximising the zero-mean NCC of b against a."""
    a = a - a.mean()
    best, lags = [], np.arange(-max_lag, max_lag + 1)
    for lag in lags:
        seg = b[max_lag + lag: max_lag + lag + a.size]
        s = seg - seg.mean()
        best.append(np.dot(a, s) / np.sqrt(np.dot(a, a) * np.dot(s, s)))
    r = np.array(best)
    i = int(np.argmax(r))
    d = 0.5 * (r[i - 1] - r[i + 1]) / (r[i - 1] - 2 * r[i] + r[i + 1])
    return lags[i] + d


def test_the_rf_moves_as_the_axial_field_minus_the_probe(fem_scan):
    # an NCC written here (not the project's tracker) on 1.5 mm windows of the middle line,
    # frame 0 against the frame of largest motion: the echo delay is the axial field at the
    # window (absolute) minus the probe's displacement, within 0.1 sample (0.2 um; the
    # window averages the field over 1.5 mm, along which it varies by less than that)
    config, path = fem_scan
    with h5py.File(path, "r") as f:
        rf = f["rf"][...]
        t = f["truth"]
        ax = t["axial_displacement_m"][...]
        zf = t["field_depth_m"][...]
        probe = t["probe_displacement_m"][...]
        pad = (t["field_lateral_m"].size - config.n_lines) // 2
    dz = config.rf.axial_step_m
    line = config.n_lines // 2
    k = int(np.argmax(np.abs(ax[:, 20, pad + line] - probe)))
    w, lag = 78, 12
    for s in (200, 500, 800):
        est = _ncc_shift(rf[0, line, s:s + w], rf[k, line, s - lag:s + w + lag], lag)
        zc = (s + (w - 1) / 2) * dz
        truth = (np.interp(zc, zf, ax[k, :, pad + line]) - np.interp(zc, zf, ax[0, :, pad + line])
                 - (probe[k] - probe[0])) / dz
        assert abs(est - truth) < 0.1, (s, est, truth)


def test_the_fem_presets_set_their_flags_and_later_flags_override_them(capsys):
    from vibroelasto.cli import build_parser
    from vibroelasto.cli.simulate import config_from_args
    from vibroelasto.data.simulate import PRESETS, options, scan_config

    argv = ["simulate", "--preset", "fem-inclusion", "--lines", "32", "--out", "x.h5"]
    args = build_parser(argv).parse_args(argv)
    config = config_from_args(args)
    assert (config.tissue, config.phantom.name, config.absorber) == ("fem", "inclusion", "pi")
    assert (config.duration_s, config.frame_rate_hz, config.n_lines) == (2.0, 200.0, 32)
    assert PRESETS["fem-inclusion"][1]["n_lines"] == 64
    # the library builds the same configuration from the same preset and change
    assert scan_config(options("fem-inclusion", n_lines=32)) == config
    # a flag before the preset would be overwritten without a word: refused instead
    argv = ["simulate", "--lines", "32", "--preset", "fem-inclusion", "--out", "x.h5"]
    with pytest.raises(SystemExit) as e:
        build_parser(argv).parse_args(argv)
    assert e.value.code == 2 and "put --preset first" in capsys.readouterr().err
