"""The force sensor's record /probe_force_n: round trips through every format that carries
the probe records (native with its truth, .npz, .mat v5 and v7.3, a frame sequence,
convert, info), sliced with the frames, and the wrong-length, non-finite and wrong-unit
records refused (exit 1, the message naming the record, the rule and the fix)."""
import json

import h5py
import numpy as np
import pytest

from vibroelasto import cli
from vibroelasto import testing as fx
from vibroelasto.errors import PhysicalRangeError, SchemaError
from vibroelasto.io import RFScan, read_native, read_rf, write_native
from vibroelasto.io.container import PROBE_RECORD_FIELDS, Truth, check_probe_record


META = fx.EXAMPLE_METADATA
RF = fx.example_rf(4, 8, 64, seed=3)
N_FRAMES = RF.shape[0]
T_S = np.arange(N_FRAMES) / META["frame_rate_hz"]
# construction: a 2 N press with a 0.5 N vibration at 10 Hz; its largest value is at frame 2
# (phase 0.3 + 4 pi / 10 = 1.557 rad, nearest pi / 2): 2.49998 N
FORCE_N = 2.0 + 0.5 * np.sin(2 * np.pi * 10.0 * T_S + 0.3)


def _truth(**records):
    n_f, n_l, _ = RF.shape
    return Truth(node_depth_m=np.array([1e-3, 2e-3]),
                 node_displacement_m=np.zeros((n_f, n_l, 2), np.float32),
                 probe_displacement_m=np.zeros(n_f), mass_kg=np.ones((n_l, 2)),
                 damping_n_s_per_m=np.ones((n_l, 2)), stiffness_n_per_m=np.ones((n_l, 2)),
                 relative_modulus=np.ones((3, n_l)), relative_modulus_depth_m=np.arange(3.0),
                 **records)


def test_the_force_is_one_of_the_probe_records():
    assert PROBE_RECORD_FIELDS[-1] == "probe_force_n"


def test_native_round_trip_of_the_record_and_its_truth(tmp_path):
    scan = RFScan(rf=RF, **META, probe_force_n=FORCE_N,
                  truth=_truth(probe_force_n=FORCE_N - 0.01))
    path = write_native(tmp_path / "rf.h5", scan)
    with h5py.File(path) as f:
        assert f["probe_force_n"].dtype == np.float64 and f["probe_force_n"].fletcher32
        assert "probe_force_n" in f["truth"]
    with read_native(path) as s:
        np.testing.assert_array_equal(s.probe_force_n, FORCE_N)          # float64: exact
        np.testing.assert_array_equal(s.truth.probe_force_n, FORCE_N - 0.01)
        assert "probe_force_n" not in s.truth.extra
        assert s.probe_displacement_m is None and s.probe_acceleration_m_s2 is None
        # sliced with the frames, the record and its truth alike; a crop keeps them
        part = s[1:3]
        np.testing.assert_array_equal(part.probe_force_n, FORCE_N[1:3])
        np.testing.assert_array_equal(part.truth.probe_force_n, FORCE_N[1:3] - 0.01)
        cut = s.crop(lines=(2, 5))
        np.testing.assert_array_equal(cut.probe_force_n, FORCE_N)
        np.testing.assert_array_equal(cut.truth.probe_force_n, FORCE_N - 0.01)
    with read_native(write_native(tmp_path / "bare.h5", RFScan(rf=RF, **META))) as s:
        assert s.probe_force_n is None
    with h5py.File(tmp_path / "bare.h5") as f:
        assert "probe_force_n" not in f


def test_a_truth_record_of_the_wrong_length_is_refused():
    with pytest.raises(SchemaError, match=r"truth probe_force_n has shape \(3,\), expected "
                                          r"\(4,\)"):
        RFScan(rf=RF, **META, truth=_truth(probe_force_n=FORCE_N[:3]))


@pytest.mark.parametrize("compressed", [False, True])
def test_npz_default_name_and_variable_mapping(tmp_path, compressed):
    path = fx.write_npz_fixture(tmp_path / "scan.npz", RF, META, compressed=compressed,
                                extra={"probe_force_n": FORCE_N})
    with read_rf(path) as s:
        np.testing.assert_array_equal(s.probe_force_n, FORCE_N)
    mapped = fx.write_npz_fixture(tmp_path / "mapped.npz", RF, META, extra={"load_cell": FORCE_N})
    with read_rf(mapped, variables={"probe_force_n": "load_cell"}) as s:
        np.testing.assert_array_equal(s.probe_force_n, FORCE_N)
    with pytest.raises(SchemaError, match="probe_force_n"):     # a mapping is never ignored
        read_rf(mapped, variables={"probe_force_n": "absent"})


# the .mat default name and sidecar mapping: tests/io/test_probe_records.py, for every record


def test_a_sequence_joins_the_records_when_every_file_has_one(tmp_path):
    for i in range(2):
        fx.write_npz_fixture(tmp_path / "all" / f"f{i}.npz", RF[2 * i:2 * i + 2], META,
                             extra={"probe_force_n": FORCE_N[2 * i:2 * i + 2]})
    with read_rf(tmp_path / "all") as s:
        assert s.n_frames == 4
        np.testing.assert_array_equal(s.probe_force_n, FORCE_N)
    fx.write_npz_fixture(tmp_path / "some" / "f0.npz", RF[:2], META,
                         extra={"probe_force_n": FORCE_N[:2]})
    fx.write_npz_fixture(tmp_path / "some" / "f1.npz", RF[2:], META)
    with read_rf(tmp_path / "some") as s:
        assert s.probe_force_n is None
        assert "probe_force_n=dropped (not every file of the sequence has one)" in s.notes


def test_convert_and_info_carry_the_record(tmp_path, capsys):
    path = fx.write_npz_fixture(tmp_path / "scan.npz", RF, META, extra={"f": FORCE_N})
    out = tmp_path / "rf.h5"
    assert cli.main(["convert", str(path), str(out), "-O", "variables.probe_force_n=f"]) == 0
    capsys.readouterr()
    with read_native(out) as s:
        np.testing.assert_array_equal(s.probe_force_n, FORCE_N)
    assert cli.main(["info", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["has_probe_force"] is True
    assert summary["has_probe_acceleration"] is summary["has_probe_displacement"] is False
    assert cli.main(["info", str(out)]) == 0
    assert "also holds: probe force record" in capsys.readouterr().out
    assert cli.main(["info", str(path), "--json"]) == 0      # unmapped: not found
    assert json.loads(capsys.readouterr().out)["has_probe_force"] is False


# -- records the readers refuse: tests/io/test_probe_records.py (BAD), for every record


def test_the_limit_itself_passes_and_beyond_it_is_refused():
    # origin: the documented range, |F| <= 200 N, either sign (a probe lifted off the skin
    # pulls: the sensor reads below its zero)
    ok = np.array([200.0, -200.0, 0.0, 2.0])
    np.testing.assert_array_equal(check_probe_record("probe_force_n", ok, 4), ok)
    with pytest.raises(PhysicalRangeError, match=r"probe_force_n\[1\]=-200\.000001 N must "
                                                 r"be within \+-200 N"):
        check_probe_record("probe_force_n", [0.0, -200.000001, 0.0, 0.0], 4)
    with pytest.raises(SchemaError, match="probe_force_n holds complex numbers"):
        check_probe_record("probe_force_n", np.ones(4) * 1j, 4)
