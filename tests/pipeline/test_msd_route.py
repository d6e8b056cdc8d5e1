"""The pipeline's routing for the MSD methods: they identify the motion relative to the
probe (displacement.h5) with the scan's records, compensated.h5 keeps the records and says
its reference, and a probe model that would take an accelerating reference as inertial is
refused."""
import h5py
import numpy as np
import pytest

from tests.pipeline.conftest import simulate_small
from vibroelasto import cli

#: The module's run (a simulated scan through the pipeline with msd-iv) takes 9 s.
pytestmark = pytest.mark.slow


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
        assert a["identified_from"] == "displacement.h5"
        assert a["probe_model"] == "external"
        assert a["probe_record"] == "acceleration"
        assert a["motion_reference"] == "probe"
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


def test_msd_on_node_referenced_motion_is_refused_as_the_library_refuses_it(msd_run, tmp_path,
                                                                         capsys):
    # compensated.h5 holds the motion relative to node 0 of each line: the MSD methods need
    # the motion relative to the probe, whatever probe model is asked for; the command and
    # the library say the same (identification.api.motion_rule_error)
    from vibroelasto.errors import ConfigError
    from vibroelasto.identification import identify
    from vibroelasto.tracking.product import read_displacement

    _, out = msd_run
    for probe in (["--probe", "external"], []):
        rc = cli.main(["identify", str(out / "compensated.h5"), "--out",
                       str(tmp_path / "r.h5"), "--method", "msd-ls", *probe])
        err = capsys.readouterr().err
        assert rc == 2 and "relative to node 0 of each line" in err and \
            "displacement.h5" in err
        assert not (tmp_path / "r.h5").exists()
    with pytest.raises(ConfigError) as exc:
        identify(read_displacement(out / "compensated.h5"), method="msd-ls")
    assert str(exc.value) in err
