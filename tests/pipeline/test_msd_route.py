"""The pipeline's routing for the MSD methods: they identify the motion relative to the
probe (displacement.h5) with the scan's records, compensated.h5 keeps the records and says
its reference, and a probe model that would take an accelerating reference as inertial is
refused."""
import h5py
import numpy as np
import pytest

from tests.pipeline.conftest import simulate_small
from vibroelasto import cli


@pytest.fixture(scope="module")
def msd_run(tmp_path_factory):
    from vibroelasto.pipeline.config import load_config
    from vibroelasto.pipeline.runner import run_scan

    d = tmp_path_factory.mktemp("msd")
    scan = simulate_small(d / "scan.h5", write_probe_acceleration=True, frame_rate_hz=200.0)
    out = d / "run"
    run_scan(scan, out, load_config(overrides={"image.dpi": 60,
                                               "identify.method": "msd-iv"}), progress=False)
    return scan, out


def test_msd_identifies_the_tracked_motion_with_the_accelerometer(msd_run):
    scan, out = msd_run
    with h5py.File(out / "results.h5") as f:
        a = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        assert a["method"] == "msd-iv"
        assert a["param_identified_from"] == "displacement.h5"
        assert a["param_probe_used"] == "external"
        assert a["param_probe_record_used"] == "acceleration"
        assert a["param_motion_reference"] == "probe"
    with h5py.File(scan) as s, h5py.File(out / "compensated.h5") as c:
        # the compensated product keeps both records and says what it is relative to
        np.testing.assert_array_equal(c["probe_acceleration_m_s2"][...],
                                      s["probe_acceleration_m_s2"][...])
        assert c.attrs["motion_reference"] == "node" and c.attrs["motion_reference_node"] == 0
    for name in ("damping.png", "mass.png"):
        assert (out / name).stat().st_size > 1000
    import json

    msd = json.loads((out / "summary.json").read_text())["figures"]["msd"]
    assert msd["probe_used"] == "external" and "accelerometer" in msd["probe_reason"]
    assert len(msd["damping_rse_median"]) == len(msd["element_depth_m"])


def test_msd_on_node_referenced_motion_with_a_probe_record_is_refused(msd_run, tmp_path,
                                                                      capsys):
    _, out = msd_run
    rc = cli.main(["identify", str(out / "compensated.h5"), "--out", str(tmp_path / "r.h5"),
                   "--method", "msd-ls", "--probe", "external"])
    err = capsys.readouterr().err
    assert rc == 2 and "relative to node 0" in err and "displacement.h5" in err
    assert not (tmp_path / "r.h5").exists()
    # auto on the same file: the probe unknown, said why
    rc = cli.main(["identify", str(out / "compensated.h5"), "--out", str(tmp_path / "r.h5"),
                   "--method", "msd-ls", "--json"])
    assert rc == 0
    with h5py.File(tmp_path / "r.h5") as f:
        assert f.attrs["param_probe_used"] == "unknown"
