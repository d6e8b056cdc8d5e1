"""The external probe records, /probe_displacement_m and the accelerometer's
/probe_acceleration_m_s2: round trips through every format that carries them, and the
wrong-length, non-finite and wrong-unit records refused through the CLI (exit 1, the
message naming the record and the file, nothing written)."""
import json
import re

import h5py
import numpy as np
import pytest
import scipy.io

from vibroelasto import cli
from vibroelasto import testing as fx
from vibroelasto.errors import SchemaError
from vibroelasto.io import RFScan, read_native, read_rf, write_native
from vibroelasto.io.container import Truth

from .conftest import listing

META = fx.EXAMPLE_METADATA
RF = fx.example_rf(4, 8, 64, seed=3)
N_FRAMES = RF.shape[0]
T_S = np.arange(N_FRAMES) / META["frame_rate_hz"]
# construction: a 10 Hz probe vibration of 0.1 mm, its acceleration -w^2 x
W = 2 * np.pi * 10.0
DISP_M = 1e-4 * np.sin(W * T_S + 0.3)
ACC_M_S2 = -W ** 2 * DISP_M
# a force-sensor record (N, + into the tissue): a 2 N press with a 0.5 N vibration at
# 10 Hz; its largest value is at frame 2 (phase 0.3 + 4 pi / 10 = 1.557 rad): 2.49998 N
FORCE_N = 2.0 + 0.5 * np.sin(W * T_S + 0.3)


def test_native_round_trip_of_the_records_and_the_truth(tmp_path):
    n_f, n_l, _ = RF.shape
    truth = Truth(node_depth_m=np.array([1e-3, 2e-3]),
                  node_displacement_m=np.zeros((n_f, n_l, 2), np.float32),
                  probe_displacement_m=DISP_M, mass_kg=np.ones((n_l, 2)),
                  damping_n_s_per_m=np.ones((n_l, 2)), stiffness_n_per_m=np.ones((n_l, 2)),
                  relative_modulus=np.ones((3, n_l)), relative_modulus_depth_m=np.arange(3.0),
                  probe_acceleration_m_s2=ACC_M_S2)
    scan = RFScan(rf=RF, **META, probe_displacement_m=DISP_M, probe_acceleration_m_s2=ACC_M_S2,
                  truth=truth)
    path = write_native(tmp_path / "rf.h5", scan)
    with read_native(path) as s:
        # float64 datasets: exact
        np.testing.assert_array_equal(s.probe_acceleration_m_s2, ACC_M_S2)
        np.testing.assert_array_equal(s.probe_displacement_m, DISP_M)
        np.testing.assert_array_equal(s.truth.probe_acceleration_m_s2, ACC_M_S2)
        assert "probe_acceleration_m_s2" not in s.truth.extra
    with h5py.File(path) as f:
        assert f["probe_acceleration_m_s2"].dtype == np.float64
        assert f["probe_acceleration_m_s2"].fletcher32
    # without the record nothing appears
    with read_native(write_native(tmp_path / "bare.h5", RFScan(rf=RF, **META))) as s:
        assert s.probe_acceleration_m_s2 is None


@pytest.mark.parametrize("compressed", [False, True])
def test_npz_default_name_and_variable_mapping(tmp_path, compressed):
    path = fx.write_npz_fixture(tmp_path / "scan.npz", RF, META, compressed=compressed,
                                extra={"probe_acceleration_m_s2": ACC_M_S2})
    with read_rf(path) as s:
        np.testing.assert_array_equal(s.probe_acceleration_m_s2, ACC_M_S2)
        assert s.probe_displacement_m is None
    mapped = fx.write_npz_fixture(tmp_path / "mapped.npz", RF, META,
                                  extra={"acc": ACC_M_S2, "xp": DISP_M})
    with read_rf(mapped, variables={"probe_acceleration_m_s2": "acc",
                                    "probe_displacement_m": "xp"}) as s:
        np.testing.assert_array_equal(s.probe_acceleration_m_s2, ACC_M_S2)
        np.testing.assert_array_equal(s.probe_displacement_m, DISP_M)


@pytest.mark.parametrize("version", ["v5", "v7.3"])
@pytest.mark.parametrize("record, values", [("probe_acceleration_m_s2", ACC_M_S2),
                                            ("probe_force_n", FORCE_N)])
def test_mat_default_name_and_sidecar_mapping(tmp_path, version, record, values):
    write = fx.write_mat_v5_fixture if version == "v5" else fx.write_mat_v73_fixture
    path = write(tmp_path / "scan.mat", RF, META, extra={record: values})
    with read_rf(path) as s:
        np.testing.assert_array_equal(getattr(s, record), values)
    # a struct field named in the sidecar's [variables] table (v5: a MATLAB struct)
    extra = ({"sensor": {"rec": values[:, None]}} if version == "v5"
             else {"sensor_rec": values})
    name = "sensor.rec" if version == "v5" else "sensor_rec"
    other = write(tmp_path / "other.mat", RF, META, extra=extra)
    (tmp_path / "other.toml").write_text(f'[variables]\n{record} = "{name}"\n')
    with read_rf(other) as s:
        np.testing.assert_array_equal(getattr(s, record), values)


def test_convert_and_info_carry_the_record(tmp_path, capsys):
    path = fx.write_npz_fixture(tmp_path / "scan.npz", RF, META,
                                extra={"acc": ACC_M_S2})
    out = tmp_path / "rf.h5"
    assert cli.main(["convert", str(path), str(out), "-O",
                     "variables.probe_acceleration_m_s2=acc"]) == 0
    capsys.readouterr()
    with read_native(out) as s:
        np.testing.assert_array_equal(s.probe_acceleration_m_s2, ACC_M_S2)
    assert cli.main(["info", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["has_probe_acceleration"] is True
    assert summary["has_probe_displacement"] is False
    assert cli.main(["info", str(out)]) == 0
    assert "also holds: probe acceleration record" in capsys.readouterr().out
    assert cli.main(["info", str(path), "--json"]) == 0      # unmapped: not found
    assert json.loads(capsys.readouterr().out)["has_probe_acceleration"] is False


# -- records the readers refuse --------------------------------------------------------------
def _native_with(p, name, values):
    path = write_native(p / "scan.h5", RFScan(rf=RF, **META))
    with h5py.File(path, "a") as f:
        f[name] = values
    return path


def _npz_with(p, name, values):
    return fx.write_npz_fixture(p / "scan.npz", RF, META, extra={name: values})


def _mat_with(p, name, values):
    return fx.write_mat_v5_fixture(p / "scan.mat", RF, META, extra={name: values})


def _nan_at_2(values):
    v = np.array(values, dtype=float)
    v[2] = np.nan
    return v


BAD = {
    # (writer, record, values, the message expected)
    "acceleration-too-short-native": (
        _native_with, "probe_acceleration_m_s2", ACC_M_S2[:3],
        r"probe_acceleration_m_s2 has shape \(3,\), expected \(n_frames=4,\)"),
    "acceleration-too-long-npz": (
        _npz_with, "probe_acceleration_m_s2", np.zeros(5),
        r"probe_acceleration_m_s2 has shape \(5,\), expected \(n_frames=4,\)"),
    "acceleration-nan-native": (
        _native_with, "probe_acceleration_m_s2", _nan_at_2(ACC_M_S2),
        r"probe_acceleration_m_s2 holds 1 non-finite value\(s\).*index \(2,\)"),
    "acceleration-nan-mat": (
        _mat_with, "probe_acceleration_m_s2", _nan_at_2(ACC_M_S2),
        r"probe_acceleration_m_s2 holds 1 non-finite value\(s\).*index \(2,\)"),
    # the record in um/s^2: its largest |value| is at frame 2 (phase 0.3 + 4 pi / 10 =
    # 1.557 rad, nearest pi / 2), -0.395 m/s^2 = -3.9e5 um/s^2, beyond 2000
    "acceleration-in-um-npz": (
        _npz_with, "probe_acceleration_m_s2", 1e6 * ACC_M_S2,
        rf"probe_acceleration_m_s2\[2\]={1e6 * ACC_M_S2[2]:g} m/s\^2 must be within "
        r"\+-2000 m/s\^2 .*mm/s\^2 or um/s\^2\? the format wants m/s\^2"),
    "displacement-too-short-native": (
        _native_with, "probe_displacement_m", DISP_M[:2],
        r"probe_displacement_m has shape \(2,\), expected \(n_frames=4,\)"),
    "displacement-nan-npz": (
        _npz_with, "probe_displacement_m", _nan_at_2(DISP_M),
        r"probe_displacement_m holds 1 non-finite value\(s\).*index \(2,\)"),
    # the record in um: 1e-4 m sin(1.557) at frame 2 = 99.99 um, beyond 0.05 "m"
    "displacement-in-um-mat": (
        _mat_with, "probe_displacement_m", 1e6 * DISP_M,
        rf"probe_displacement_m\[2\]={1e6 * DISP_M[2]:g} m must be within \+-0\.05 m \(a "
        r"hand-held probe\); metres-sized motion: is the record in mm or um\? the format "
        r"wants metres"),
    "displacement-in-mm-native": (
        _native_with, "probe_displacement_m", np.full(4, 0.2),   # 0.2 mm written as 0.2
        r"probe_displacement_m\[0\]=0\.2 m must be within \+-0\.05 m"),
    "force-too-short-native": (_native_with, "probe_force_n", FORCE_N[:3],
                               r"probe_force_n has shape \(3,\), expected \(n_frames=4,\)"),
    "force-too-long-npz": (_npz_with, "probe_force_n", np.zeros(5),
                           r"probe_force_n has shape \(5,\), expected \(n_frames=4,\)"),
    "force-two-axes-native": (_native_with, "probe_force_n", np.zeros((4, 2)),
                              r"dataset /probe_force_n has shape \(4, 2\), expected a vector"),
    "force-nan-native": (_native_with, "probe_force_n", _nan_at_2(FORCE_N),
                         r"probe_force_n holds 1 non-finite value\(s\).*index \(2,\)"),
    "force-nan-mat": (_mat_with, "probe_force_n", _nan_at_2(FORCE_N),
                      r"probe_force_n holds 1 non-finite value\(s\).*index \(2,\)"),
    # the force in mN: 2.49998 N at frame 2 written as 2499.98, beyond 200
    "force-in-mn-npz": (_npz_with, "probe_force_n", 1e3 * FORCE_N,
                        rf"probe_force_n\[2\]={1e3 * FORCE_N[2]:g} N must be within \+-200 N "
                        r"\(a hand-held probe\); is the record in mN, or in grams-force\? the "
                        r"format wants newtons"),
    # grams-force: 2.5 N is 255 gf
    "force-in-grams-force-mat": (_mat_with, "probe_force_n", FORCE_N / 9.80665e-3,
                                 r"probe_force_n\[2\]=254\.9\d* N must be within \+-200 N"),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_record_exit_1_naming_it(tmp_path, case, capsys):
    write, name, values, match = BAD[case]
    inp = tmp_path / "in"
    inp.mkdir()
    path = write(inp, name, values)
    before = listing(inp)
    assert cli.main(["info", str(path)]) == 1
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"vibroelasto info: error: {path}: ")
    assert re.search(match, err), err
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    assert cli.main(["convert", str(path), str(out_dir / "rf.h5")]) == 1
    _, err = capsys.readouterr()
    assert re.search(match, err), err
    assert listing(out_dir) == [] and listing(inp) == before


def test_largest_plausible_values_are_accepted(tmp_path):
    # the limits themselves pass (origin: the documented ranges, |x| <= 0.05 m and
    # |a| <= 2000 m/s^2)
    scan = RFScan(rf=RF, **META, probe_displacement_m=np.array([0.05, -0.05, 0.0, 0.01]),
                  probe_acceleration_m_s2=np.array([2000.0, -2000.0, 0.0, 9.81]))
    with read_native(write_native(tmp_path / "rf.h5", scan)) as s:
        assert s.probe_acceleration_m_s2[0] == 2000.0


def test_v5_mat_record_that_is_not_a_vector(tmp_path):
    path = tmp_path / "scan.mat"
    scipy.io.savemat(path, {"rf": np.transpose(RF, (2, 1, 0)),
                            **{k: float(v) for k, v in META.items()},
                            "probe_acceleration_m_s2": np.zeros((4, 2))})
    with pytest.raises(SchemaError, match=r"variable 'probe_acceleration_m_s2' has size "
                                          r"\[4, 2\], expected a real vector"):
        read_rf(path)
