"""USTB UFF beamformed_data: independent h5py files, IQ remodulation, scan checks."""
import h5py
import numpy as np
import pytest

from vibroelasto.errors import ConfigError, SchemaError, UnsupportedFormatError
from vibroelasto.io import detect_format, read_rf
from vibroelasto.testing import write_uff_fixture


def _matlab_uff(path, pixels_matlab, x, z, *, fs=None, f0=None, c=None, frame_rate=None,
                iq_imag=None, f_mod=None, scan_class="uff.linear_scan"):
    """A UFF file as MATLAB's uff.write_object lays it out, written with plain h5py.

    ``pixels_matlab`` is MATLAB's data array [pixel x channel x wave x frame]; h5py
    stores it with the axes reversed. Strings are fixed-length attributes, vectors
    (1, N), scalars (1, 1), all single precision.
    """
    def scalar(g, name, v):
        d = g.create_dataset(name, data=np.array([[v]], dtype=np.float32))
        d.attrs["class"] = np.bytes_("double")

    with h5py.File(path, "w") as f:
        f.attrs["version"] = np.bytes_("v1.0.2")
        g = f.create_group("b_data")
        g.attrs["class"] = np.bytes_("uff.beamformed_data")
        g.attrs["name"] = np.bytes_("b_data")
        h5 = np.transpose(pixels_matlab, (3, 2, 1, 0)).astype(np.float32)
        if iq_imag is None:
            g["data"] = h5
            g["data"].attrs["complex"] = 0.0
        else:
            d = g.create_group("data")
            d["real"] = h5
            d["imag"] = np.transpose(iq_imag, (3, 2, 1, 0)).astype(np.float32)
            d.attrs["complex"] = 1.0
        s = g.create_group("scan")
        s.attrs["class"] = np.bytes_(scan_class)
        s["x_axis"] = np.asarray(x, dtype=np.float32)[None, :]
        s["z_axis"] = np.asarray(z, dtype=np.float32)[None, :]
        if fs is not None:
            scalar(g, "sampling_frequency", fs)
        if frame_rate is not None:
            scalar(g, "frame_rate", frame_rate)
        if f_mod is not None:
            scalar(g, "modulation_frequency", f_mod)
        if f0 is not None:
            p = g.create_group("pulse")
            p.attrs["class"] = np.bytes_("uff.pulse")
            scalar(p, "center_frequency", f0)
        if c is not None:
            w = g.create_group("sequence").create_group("sequence_0001")
            w.attrs["class"] = np.bytes_("uff.wave")
            scalar(w, "sound_speed", c)


def _grid(n_x=5, n_z=64, fs=40e6, c=1540.0, z0=1e-3):
    x = (np.arange(n_x) - 2) * 3e-4
    z = z0 + np.arange(n_z) * c / (2 * fs)
    return x, z


def test_independent_rf_file(tmp_path, ramp):
    n_f, n_x, n_z = ramp.shape
    x, z = _grid(n_x, n_z)
    # MATLAB pixel order is meshgrid(x, z)(:): depth fastest, p = ix * n_z + iz
    pix = np.zeros((n_x * n_z, 1, 1, n_f))
    for k in range(n_f):
        pix[:, 0, 0, k] = ramp[k].reshape(-1)
    path = tmp_path / "scan.uff"
    _matlab_uff(path, pix, x, z, fs=40e6, f0=5e6, c=1540.0, frame_rate=50.0)
    assert detect_format(path) == "uff"
    with read_rf(path) as s:
        assert s.shape == ramp.shape
        np.testing.assert_array_equal(s.frames(), ramp)     # values tell their position
        assert s.sampling_frequency_hz == pytest.approx(40e6, rel=1e-6)  # float32 storage
        assert s.center_frequency_hz == pytest.approx(5e6, rel=1e-7)
        assert s.speed_of_sound_m_s == pytest.approx(1540.0, rel=1e-7)
        assert s.frame_rate_hz == 50.0
        assert s.start_depth_m == pytest.approx(1e-3, rel=1e-7)
        assert s.line_pitch_m == pytest.approx(3e-4, rel=1e-6)
        np.testing.assert_allclose(s.lateral_positions_m, x, rtol=1e-6)
        np.testing.assert_allclose(s.depth_m, z, rtol=1e-5)
        assert s.defaults_used == ()


def test_sampling_frequency_from_depth_step_when_absent(tmp_path, ramp):
    x, z = _grid(5, 64, fs=20e6)
    pix = np.transpose(ramp.reshape(3, -1), (1, 0))[:, None, None, :]
    path = tmp_path / "scan.uff"
    _matlab_uff(path, pix, x, z, f0=5e6, frame_rate=50.0)      # no fs, no c
    with read_rf(path) as s:
        assert s.speed_of_sound_m_s == 1540.0                  # documented default
        assert "speed_of_sound_m_s=1540" in s.defaults_used
        # fs = c / (2 dz), dz = c / (2 * 20 MHz) by construction
        assert s.sampling_frequency_hz == pytest.approx(20e6, rel=1e-5)


def test_fixture_round_trip(tmp_path, rf, meta):
    path = write_uff_fixture(tmp_path / "b.uff", rf, meta)
    with read_rf(path) as s:
        np.testing.assert_array_equal(s.frames(), rf)
        assert s.sampling_frequency_hz == meta["sampling_frequency_hz"]


@pytest.mark.parametrize("layout", ["group", "compound"])
def test_iq_without_upsampling_gives_back_the_rf(tmp_path, rf, meta, layout):
    # Re{hilbert(x)} = x exactly, so with U = 1 the remodulated RF is the input
    # (float32 storage of IQ: relative error ~1e-7 of the peak)
    path = write_uff_fixture(tmp_path / "iq.uff", rf, meta, iq=True, complex_layout=layout)
    with read_rf(path, upsample=1) as s:
        assert s.rf.dtype == np.float32
        np.testing.assert_allclose(s.frames(), rf, atol=1e-5 * np.abs(rf).max())


def test_iq_remodulation_matches_closed_form(tmp_path):
    # An echo with Gaussian envelope at f0, demodulated at f_mod, sampled at fs_iq:
    # iq(tau) = A(tau) exp(j 2 pi (f0 - f_mod) tau) exp(j phi); rf = A cos(2 pi f0 tau + phi)
    c, fs_iq, f0, f_mod = 1540.0, 10e6, 5e6, 4.5e6
    n_z, n_x, n_f = 200, 2, 2
    z = np.arange(n_z) * c / (2 * fs_iq)
    x = np.array([0.0, 3e-4])
    tau = 2 * z / c
    t_c, sigma = tau[n_z // 2], 0.4e-6
    amp = lambda t: np.exp(-(t - t_c) ** 2 / (2 * sigma ** 2))   # noqa: E731
    iq = amp(tau) * np.exp(2j * np.pi * (f0 - f_mod) * tau + 0.3j)
    pix = np.repeat(iq[:, None], n_x, axis=1).T.reshape(-1)       # p = ix * n_z + iz
    pix = np.repeat(pix[:, None, None, None], n_f, axis=3)
    path = tmp_path / "iq.uff"
    _matlab_uff(path, pix.real, x, z, fs=fs_iq, f0=f0, c=c, frame_rate=20.0,
                iq_imag=pix.imag, f_mod=f_mod)
    with read_rf(path) as s:
        u = 2   # floor(2 f_mod / fs + 1) + 1 = floor(1.9) + 1 (the reader's rule)
        assert s.n_samples == u * n_z
        assert s.sampling_frequency_hz == pytest.approx(u * fs_iq, rel=1e-5)
        assert s.center_frequency_hz < s.sampling_frequency_hz / 2
        t = np.arange(s.n_samples) / s.sampling_frequency_hz
        expect = amp(t) * np.cos(2 * np.pi * f0 * t + 0.3)
        got = s.frames(0, 1)[0, 1]
        inner = slice(40, -40)   # away from the polyphase filter's edge transients
        # resample_poly's Kaiser FIR passes the narrow band (~0.4 MHz) with ripple and
        # leakage ~1e-3 of the unit amplitude; a wrong phase or carrier gives O(1) errors
        np.testing.assert_allclose(got[inner], expect[inner], atol=2e-3)


def test_pixel_count_must_match_scan(tmp_path, ramp):
    x, z = _grid(5, 64)
    pix = np.zeros((5 * 64 - 1, 1, 1, 3))
    path = tmp_path / "bad.uff"
    _matlab_uff(path, pix, x, z, fs=40e6, f0=5e6, c=1540.0, frame_rate=50.0)
    with pytest.raises(SchemaError, match=r"319 pixels but its linear_scan has 5 x_axis x 64 "
                                          r"z_axis = 320"):
        read_rf(path)


def test_missing_frame_rate_needs_an_option(tmp_path, ramp):
    x, z = _grid(5, 64)
    pix = np.transpose(ramp.reshape(3, -1), (1, 0))[:, None, None, :]
    path = tmp_path / "scan.uff"
    _matlab_uff(path, pix, x, z, fs=40e6, f0=5e6, c=1540.0)
    with pytest.raises(SchemaError, match="frame_rate_hz is missing.*frame_rate"):
        read_rf(path)
    with read_rf(path, frame_rate_hz=25.0) as s:
        assert s.frame_rate_hz == 25.0


def test_sector_scan_is_not_read(tmp_path):
    x, z = _grid(5, 64)
    path = tmp_path / "sector.uff"
    _matlab_uff(path, np.zeros((320, 1, 1, 3)), x, z, fs=40e6, f0=5e6, c=1540.0,
                frame_rate=50.0, scan_class="uff.sector_scan")
    with pytest.raises(UnsupportedFormatError, match="only uff.linear_scan"):
        read_rf(path)


def test_unknown_option_named(tmp_path, rf, meta):
    path = write_uff_fixture(tmp_path / "b.uff", rf, meta)
    with pytest.raises(ConfigError, match="'rf_variable'.*applies to mat, npz"):
        read_rf(path, rf_variable="x")


def test_several_groups_need_a_choice(tmp_path, rf, meta):
    path = write_uff_fixture(tmp_path / "b.uff", rf, meta)
    with h5py.File(path, "a") as f:
        f.copy("b_data", "b_data2")
    with pytest.raises(SchemaError, match="several beamformed_data groups"):
        read_rf(path)
    with read_rf(path, group="b_data2") as s:
        np.testing.assert_array_equal(s.frames(), rf)


def test_several_waves_pick_one(tmp_path, ramp):
    n_f, n_x, n_z = ramp.shape
    x, z = _grid(n_x, n_z)
    pix = np.zeros((n_x * n_z, 1, 2, n_f))           # [pixel x channel x wave x frame]
    for k in range(n_f):
        pix[:, 0, 0, k] = ramp[k].reshape(-1)
        pix[:, 0, 1, k] = -ramp[k].reshape(-1)       # wave 1 is the negative (construction)
    path = tmp_path / "waves.uff"
    _matlab_uff(path, pix, x, z, fs=40e6, f0=5e6, c=1540.0, frame_rate=50.0)
    with read_rf(path) as s:
        np.testing.assert_array_equal(s.frames(), ramp)
        assert "wave=0" in s.defaults_used
    with read_rf(path, wave=1) as s:
        np.testing.assert_array_equal(s.frames(), -ramp)
        assert "wave=0" not in s.defaults_used
    with pytest.raises(SchemaError, match="option wave=2 but the data has 2 wave"):
        read_rf(path, wave=2)


def test_external_link_in_uff_is_refused(tmp_path, rf, meta):
    path = write_uff_fixture(tmp_path / "b.uff", rf, meta)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = np.zeros((1, 8), np.float32)
    with h5py.File(path, "a") as f:
        del f["b_data/scan/x_axis"]
        f["b_data/scan/x_axis"] = h5py.ExternalLink(str(other), "/x")
    from vibroelasto.errors import InputError

    with pytest.raises(InputError, match="external link"):
        read_rf(path)


def test_upsample_is_for_iq_only(tmp_path, rf, meta):
    path = write_uff_fixture(tmp_path / "b.uff", rf, meta)
    with pytest.raises(ConfigError, match="upsample=2 applies to IQ data"):
        read_rf(path, upsample=2)
