"""The force-sensor record /probe_force_n from the RF scan to the identification: tracked
motion (Displacements, displacement.h5) copies it, compensated motion keeps it, and the
prepared motion of every method holds it as ``records["probe_force_n"]``, through the
library and through ``vibroelasto run``. No method uses it yet; the MSD methods do not take
it for a record of the probe's motion."""
import dataclasses

import h5py
import numpy as np
import pytest

import vibroelasto as ve
from vibroelasto import cli
from vibroelasto.errors import PhysicalRangeError, SchemaError
from vibroelasto.identification import api, identify_array
from vibroelasto.io import write_native
from vibroelasto.testing import chain_displacements, small_scan
from vibroelasto.tracking.product import DisplacementFile, read_displacement, write_displacement

N_FRAMES = 32          # the transfer functions need 16 frames at least (two Welch segments)
# construction: a 2 N press and a 0.5 N vibration, 10 Hz at the scan's 100 frames/s
FORCE_N = 2.0 + 0.5 * np.sin(2 * np.pi * 10.0 * np.arange(N_FRAMES) / 100.0)


@pytest.fixture
def seen(monkeypatch):
    """The records of the motion each method is handed (the method then runs as it would)."""
    got = {}
    for module in (api._tf, api._msd):
        real = module.identify

        def spy(m, *args, _real=real, **kwargs):
            got.update(m.records)
            return _real(m, *args, **kwargs)

        monkeypatch.setattr(module, "identify", spy)
    return got


def _scan():
    return small_scan(n_frames=N_FRAMES).with_changes(probe_force_n=FORCE_N)


def test_from_an_rfscan_to_the_identification(tmp_path, seen):
    d = ve.track(_scan())
    np.testing.assert_array_equal(d.probe_force_n, FORCE_N)
    assert d.probe_displacement_m is None and d.probe_acceleration_m_s2 is None
    path = write_displacement(tmp_path / "displacement.h5", d)
    with h5py.File(path) as f:
        assert f["probe_force_n"].dtype == np.float64 and f["probe_force_n"].fletcher32
    back = read_displacement(path)
    np.testing.assert_array_equal(back.probe_force_n, FORCE_N)          # float64: exact
    c = ve.compensate(back)
    np.testing.assert_array_equal(c.probe_force_n, FORCE_N)
    ve.identify(c)                                                       # tf
    assert set(seen) == {"probe_force_n"}
    np.testing.assert_array_equal(seen["probe_force_n"], FORCE_N)


def test_the_product_writer_and_reader_check_its_length(tmp_path):
    path = write_displacement(tmp_path / "d.h5", ve.track(_scan()))
    with DisplacementFile(path) as src:
        np.testing.assert_array_equal(src.probe_force_n, FORCE_N)
        with src.writer(tmp_path / "other.h5", probe_force_n=np.full(N_FRAMES, 0.25)) as w:
            for first, disp, corr, out, rep in src.iter_blocks(w.chunk_frames):
                w.write_block(first, disp, corr, out, rep)
        with pytest.raises(ValueError, match=rf"probe_force_n has shape \(5,\), expected "
                                             rf"\({N_FRAMES},\)"):
            src.writer(tmp_path / "bad.h5", probe_force_n=np.zeros(5))
        with src.writer(tmp_path / "none.h5") as w:                      # none unless given
            for first, disp, corr, out, rep in src.iter_blocks(w.chunk_frames):
                w.write_block(first, disp, corr, out, rep)
    np.testing.assert_array_equal(read_displacement(tmp_path / "other.h5").probe_force_n,
                                  np.full(N_FRAMES, 0.25))
    assert read_displacement(tmp_path / "none.h5").probe_force_n is None
    with h5py.File(path, "a") as f:
        del f["probe_force_n"]
        f["probe_force_n"] = np.zeros(4)
    with pytest.raises(SchemaError, match=rf"/probe_force_n has shape \(4,\), expected "
                                          rf"\({N_FRAMES},\) \(the frames of /time_s\)"):
        read_displacement(path)


def test_identify_array_checks_the_record_as_the_readers_do(seen):
    d = chain_displacements()
    n = d.n_frames
    kw = dict(frame_rate_hz=d.frame_rate_hz, depth_m=d.depth_m, method="tf")
    identify_array(d.displacement_m, probe_force_n=np.full(n, 1.5), **kw)
    np.testing.assert_array_equal(seen["probe_force_n"], np.full(n, 1.5))
    bad = np.full(n, 1.5)
    bad[7] = np.nan
    with pytest.raises(ValueError, match=r"probe_force_n holds 1 non-finite value\(s\)"
                                         r".*index \(7,\)"):
        identify_array(d.displacement_m, probe_force_n=bad, **kw)
    with pytest.raises(SchemaError, match=rf"probe_force_n has shape \({n - 1},\), expected "
                                          rf"\(n_frames={n},\)"):
        identify_array(d.displacement_m, probe_force_n=np.ones(n - 1), **kw)
    with pytest.raises(PhysicalRangeError, match=r"probe_force_n\[0\]=1500 N must be within "
                                                 r"\+-200 N .*in mN"):
        identify_array(d.displacement_m, probe_force_n=np.full(n, 1500.0), **kw)


def test_the_msd_methods_do_not_take_a_force_for_a_record_of_the_probes_motion(seen):
    # a force record alone: the probe's motion is still unrecorded, so "auto" does not
    # choose "external" and "external" is refused as without any record
    d = dataclasses.replace(chain_displacements(), probe_displacement_m=None,
                            probe_force_n=np.ones(600))
    r = ve.identify(d, method="msd-ls")
    assert r.probe.model != "external"
    assert "no record of the probe's motion" in r.probe.reason
    np.testing.assert_array_equal(seen["probe_force_n"], np.ones(600))
    with pytest.raises(SchemaError, match="probe='external' needs a probe record"):
        ve.identify(d, method="msd-ls", probe="external")
    # with the probe's displacement beside it, the displacement is the record used
    both = dataclasses.replace(d, probe_displacement_m=chain_displacements().probe_displacement_m)
    r = ve.identify(both, method="msd-ls")
    assert r.probe.model == "external" and r.probe.record == "displacement"


def test_vibroelasto_run_carries_it_to_the_identification(tmp_path, seen, capsys):
    rf = write_native(tmp_path / "rf.h5", _scan())
    out = tmp_path / "out"
    assert cli.main(["run", str(rf), "--out", str(out), "--set", "image.dpi=40"]) == 0
    capsys.readouterr()
    for name in ("displacement.h5", "compensated.h5"):
        with h5py.File(out / name) as f:
            np.testing.assert_array_equal(f["probe_force_n"][...], FORCE_N)
    np.testing.assert_array_equal(seen["probe_force_n"], FORCE_N)
