"""RF of a 2-D (axial + lateral) displacement field: RFRenderer.frames_field."""
import dataclasses

import numpy as np
import pytest

from tests.data.test_rf import spectrum_centre_and_width
from vibroelasto.data import RFParams, RFRenderer, make_scatterers
from vibroelasto.data.rf import beam_profile, line_lateral_m

DEPTH = 0.04
N_NODES = 40
DL = 1e-3
N_LINES = 32


def _scatterers(params, *, n_lines=N_LINES, seed=0, centred=False):
    """Scatterers with lateral positions uniform in their cells, or (``centred``) every
    scatterer at its column's centre, where the column model puts it."""
    sc = make_scatterers(params, n_lines=n_lines, tissue_depth_m=DEPTH,
                         rng=np.random.default_rng(seed),
                         lateral_rng=np.random.default_rng(seed + 1000))
    if centred:
        centre = line_lateral_m(params, n_lines, n_pad=sc.n_pad)[:, None]
        sc = dataclasses.replace(sc, lateral_m=np.repeat(centre, sc.depth_m.shape[1], axis=1))
    return sc


def _field_renderer(params, sc):
    return RFRenderer(params, sc, n_samples=params.n_samples(DEPTH))


def _uniform(uz_m, ux_m):
    """A translation per frame, ``uz_m[k], ux_m[k]`` everywhere, on a coarse grid that
    covers the scatterers (lines at +-4.65 mm, the padded field to +-5.4 mm)."""
    gz = np.linspace(0.0, DEPTH, 5)
    gx = np.linspace(-0.01, 0.01, 5)
    ones = np.ones((len(uz_m), gz.size, gx.size))
    return (np.asarray(uz_m, float)[:, None, None] * ones,
            np.asarray(ux_m, float)[:, None, None] * ones, gz, gx)


def _ncc_delay(a, b, max_lag=4):
    """Delay of ``b`` after ``a`` in samples: normalized cross-correlation at integer lags
    and a cosine fitted through the peak and its neighbours (Cespedes et al. 1995; its
    bias on this pulse's autocorrelation, exp(-tau^2 / 4 s^2) cos(2 pi f0 tau), is below
    0.002 sample)."""
    n = len(a)
    lags = np.arange(-max_lag, max_lag + 1)
    ncc = []
    for k in lags:
        lo, hi = max(0, -k), n - max(0, k)
        x, y = a[lo:hi], b[lo + k:hi + k]
        ncc.append(np.sum(x * y) / np.sqrt(np.sum(x * x) * np.sum(y * y)))
    ncc = np.array(ncc)
    i = int(np.argmax(ncc[1:-1])) + 1
    cm, c0, cp = ncc[i - 1], ncc[i], ncc[i + 1]
    w = np.arccos((cm + cp) / (2 * c0))
    return lags[i] + np.arctan((cp - cm) / (2 * c0 * np.sin(w))) / w


def _correlation(a, b):
    """Correlation coefficient of two stacks of lines, pooled over lines and samples."""
    a, b = a.ravel().astype(float), b.ravel().astype(float)
    return np.sum(a * b) / np.sqrt(np.sum(a * a) * np.sum(b * b))


def _beam(params, x_m):
    """The lateral beam, 0 beyond its reach (the renderer's rule)."""
    k, reach_m = beam_profile(params)
    return np.where(np.abs(x_m) <= reach_m, np.exp(-k * np.asarray(x_m) ** 2), 0.0)


def test_chain_field_without_lateral_motion_is_the_column_model():
    # construction: every scatterer at its column's centre (where the column model puts
    # it), each line's own chain written as the grid's column at that line (node i at row
    # i, the fixed boundary as the last row, zero), no lateral motion: the same echoes with
    # the same weights, delays and elevation weighting, and the same noise keys
    p = RFParams(dtype="float32", out_of_plane_fraction=2.0)
    sc = _scatterers(p, centred=True)
    rng = np.random.default_rng(7)
    n_frames = 3
    disp = rng.uniform(-2e-4, 2e-4, (n_frames, N_LINES, N_NODES))
    probe = rng.uniform(-1e-4, 1e-4, n_frames)
    chain = RFRenderer(p, sc, node_spacing_m=DL, n_nodes=N_NODES, n_samples=p.n_samples(DEPTH))
    want = chain.frames(disp, probe, first_frame=5, noise_seed=11)
    uz = np.concatenate([disp.transpose(0, 2, 1), np.zeros((n_frames, 1, N_LINES))], axis=1)
    got = _field_renderer(p, sc).frames_field(uz, np.zeros_like(uz), np.arange(N_NODES + 1) * DL,
                                              line_lateral_m(p, N_LINES), probe,
                                              first_frame=5, noise_seed=11)
    # the column path rounds each column to float32 and mixes five of them in float32
    # (a few 1e-7 of the peak); one echo delayed by another 1/1024 phase would differ by
    # about 2 pi f0 / fs / 1024 = 8e-4 of its amplitude, far above this bound
    assert np.abs(got - want).max() <= 1e-5 * np.abs(want).max()


def test_positions_within_the_cell_are_the_one_difference_from_the_column_model():
    # the same scatterers but each at its own lateral position in the cell: line l weights
    # a scatterer of the column d lines away by w(d pitch + xi) instead of w(d pitch), xi
    # uniform in +-pitch/2, so the two RFs correlate as
    # sum_d w(d p) E[w(d p + xi)] / sqrt(sum_d w(d p)^2 sum_d E[w(d p + xi)^2])
    p = RFParams(snr_db=None, dtype="float32")
    sc = _scatterers(p)
    chain = RFRenderer(p, sc, node_spacing_m=DL, n_nodes=N_NODES, n_samples=p.n_samples(DEPTH))
    column = chain.frames(np.zeros((1, N_LINES, N_NODES)), np.zeros(1))
    field = _field_renderer(p, sc).frames_field(*_uniform([0.0], [0.0]), np.zeros(1))
    pitch = p.line_pitch_m
    xi = np.linspace(-pitch / 2, pitch / 2, 20001)
    d = np.arange(-3, 4)[:, None] * pitch
    w_col = _beam(p, d[:, 0]) * (np.abs(d[:, 0]) <= 2 * pitch)     # beam_weights: d = -2..2
    expected = np.sum(w_col * _beam(p, d + xi).mean(axis=1)) / np.sqrt(
        np.sum(w_col ** 2) * np.sum((_beam(p, d + xi) ** 2).mean(axis=1)))
    assert expected == pytest.approx(0.972, abs=0.001)
    # interior lines (the field's edge is 2.5 pitches out): about 30 lines x 170 cells, a
    # sample correlation near 0.97 scatters by about (1 - rho^2) / sqrt(2500) = 0.001
    rho = _correlation(field[0, 3:-3, 100:-100], column[0, 3:-3, 100:-100])
    assert rho == pytest.approx(expected, abs=0.01)


@pytest.mark.parametrize("tissue_m, probe_m", [(50e-6, 20e-6), (-13e-6, 7e-6)])
def test_uniform_axial_translation_recovered_by_ncc(tissue_m, probe_m):
    # construction: every scatterer moves by the tissue's d and every echo is timed from
    # the probe, so the RF moves by (d - probe) / axial_step samples
    p = RFParams()                                      # int16 with 40 dB of noise
    r = _field_renderer(p, _scatterers(p, n_lines=8))
    uz, ux, gz, gx = _uniform([0.0, tissue_m], [0.0, 0.0])
    rf = r.frames_field(uz, ux, gz, gx, np.array([0.0, probe_m])).astype(float)
    got = np.mean([_ncc_delay(rf[0, i, 100:-100], rf[1, i, 100:-100]) for i in range(8)])
    # the estimator's bias (< 0.002 sample), the 1/1024-sample delay rounding (random per
    # scatterer) and the noise over 8 x 1900 samples: well within 0.01 sample (0.2 um)
    assert got * p.axial_step_m == pytest.approx(tissue_m - probe_m, abs=0.01 * p.axial_step_m)


def test_motion_stops_at_the_fixed_bottom():
    # construction: the grid ends at 20 mm, and a bottom at 20 mm holds the deeper half
    # still; echoes from the shallow half move by the tissue's 30 um (1.56 samples)
    p = RFParams(snr_db=None, dtype="float32")
    r = _field_renderer(p, _scatterers(p, n_lines=8))
    d = 30e-6
    uz, ux, _, gx = _uniform([0.0, d], [0.0, 0.0])
    gz = np.linspace(0.0, 0.02, 5)
    rf = r.frames_field(uz, ux, gz, gx, np.zeros(2)).astype(float)
    dz = p.axial_step_m
    shallow = slice(int(0.003 / dz), int(0.017 / dz))
    deep = slice(int(0.023 / dz), int(0.037 / dz))
    for i in range(8):
        # 14 mm windows: the estimator's bias and the delay rounding, well below 0.01 sample
        assert _ncc_delay(rf[0, i, shallow], rf[1, i, shallow]) == pytest.approx(d / dz, abs=0.01)
        assert _ncc_delay(rf[0, i, deep], rf[1, i, deep]) == pytest.approx(0.0, abs=0.01)


@pytest.mark.parametrize("lines", [1, -1])
def test_lateral_translation_by_one_pitch_shifts_the_image_by_one_line(lines):
    # construction: moved by one pitch towards larger lateral position, every scatterer is
    # where its neighbour column's was, so line l sees what line l - 1 saw at rest, with the
    # same weights: exact in every line but the edge one (it would need scatterers beyond
    # the padded field, which ends 2.5 pitches out); per-scatterer positions have no column
    # boundaries, so the interior lines carry no boundary effect
    p = RFParams(snr_db=None, dtype="float32")
    r = _field_renderer(p, _scatterers(p))
    rf = r.frames_field(*_uniform([0.0, 0.0], [0.0, lines * p.line_pitch_m]), np.zeros(2))
    moved, rest = (rf[1, 1:], rf[0, :-1]) if lines > 0 else (rf[1, :-1], rf[0, 1:])
    # the weights' arguments differ by rounding (1e-19 m) and both sums are rounded to
    # float32 once: a few 1e-7 of the peak
    assert np.abs(moved - rest).max() <= 1e-5 * np.abs(rf).max()


def test_lateral_translation_decorrelates_as_the_beam_autocorrelation():
    # scatterers uniform laterally, each weighted by the beam w(x) = exp(-k x^2): frames
    # before and after a translation by d correlate as int w(x) w(x + d) / int w^2 =
    # exp(-k d^2 / 2) = exp(-(4 ln 2) d^2 / (2 fwhm^2)) (the cut at the 1e-2 point moves it
    # by less than 0.002 up to d = 1.5 pitches)
    p = RFParams(snr_db=None, dtype="float32")
    pitch, fwhm = p.line_pitch_m, p.beam_fwhm_m
    fractions = np.array([0.0, 0.25, 0.5, 1.0, 1.5])
    n_lines = 64
    r = _field_renderer(p, _scatterers(p, n_lines=n_lines, seed=3))
    rf = r.frames_field(*_uniform(np.zeros(5), fractions * pitch), np.zeros(5))
    rf = rf[:, :, 100:-100]

    def rho(d_m):
        return np.exp(-4 * np.log(2) * d_m ** 2 / (2 * fwhm ** 2))

    # lines 3..60: the padded field reaches every scatterer they see (1.5 pitches of
    # motion + the beam's 2.6-pitch reach from line 3 is inside 2.5 + 3 pitches); about
    # 29 independent lateral samples x 190 axial cells: a sample correlation scatters by
    # about (1 - rho^2) / sqrt(5500), below 0.011 (over 20 seeds: standard deviation
    # 0.0004 at a quarter pitch, 0.008 at 1.5 pitches), so 0.03 is over 3 of them
    inner = slice(3, n_lines - 3)
    for k, fraction in enumerate(fractions[1:], start=1):
        got = _correlation(rf[0, inner], rf[k, inner])
        assert got == pytest.approx(rho(fraction * pitch), abs=0.03), fraction
    # half a pitch: line l sits midway between where lines l - 1 and l were at rest, so it
    # correlates equally with both, rho(pitch / 2), and with line l + 1 as rho(3 pitch / 2)
    half = rf[2]
    lines = np.arange(3, n_lines - 3)
    assert _correlation(half[lines], rf[0, lines - 1]) == pytest.approx(rho(pitch / 2), abs=0.03)
    assert _correlation(half[lines], rf[0, lines]) == pytest.approx(rho(pitch / 2), abs=0.03)
    assert _correlation(half[lines], rf[0, lines + 1]) == pytest.approx(rho(1.5 * pitch), abs=0.03)


def test_field_rf_centre_frequency_and_bandwidth():
    # as the column model's check (test_rf): centre RFParams.center_frequency_hz, -6 dB
    # width fractional_bandwidth x centre, each within 5 %; here with the tissue moving
    # (a sheared, compressed field) and the probe displaced
    p = RFParams(snr_db=None, dtype="float32", center_frequency_hz=6e6,
                 fractional_bandwidth=0.5, sampling_frequency_hz=40e6)
    r = _field_renderer(p, _scatterers(p))
    gz = np.linspace(0.0, DEPTH, 9)
    gx = np.linspace(-0.005, 0.005, 5)
    uz = (1e-4 * (1 - gz / DEPTH))[None, :, None] * np.ones((1, 1, gx.size))
    ux = (5e-5 * gz / DEPTH)[None, :, None] * np.ones((1, 1, gx.size))
    rf = r.frames_field(uz, ux, gz, gx, np.array([3e-5])).astype(float)
    centre_hz, width_hz, _, _ = spectrum_centre_and_width(rf[0, :, 200:1900], 40e6)
    assert centre_hz == pytest.approx(6e6, rel=0.05)
    assert width_hz == pytest.approx(3e6, rel=0.05)


def test_lateral_positions_drawn_apart_from_the_chain_draws():
    p = RFParams()
    plain = make_scatterers(p, n_lines=8, tissue_depth_m=DEPTH, rng=np.random.default_rng(4))
    sc = _scatterers(p, n_lines=8, seed=4)
    assert plain.lateral_m is None
    for name in ("depth_m", "amplitude", "elevation_m", "column_line"):
        np.testing.assert_array_equal(getattr(sc, name), getattr(plain, name))
    centre = line_lateral_m(p, 8, n_pad=sc.n_pad)[:, None]
    assert np.all(np.abs(sc.lateral_m - centre) <= p.line_pitch_m / 2)
    # uniform in the cell: mean offset 0, variance pitch^2 / 12 (about 10^4 draws: the
    # mean scatters by 0.003 pitch, the variance by 1 %)
    offset = (sc.lateral_m - centre) / p.line_pitch_m
    assert offset.mean() == pytest.approx(0.0, abs=0.01)
    assert offset.var() == pytest.approx(1 / 12, rel=0.05)


def test_bad_field_input():
    p = RFParams()
    uz, ux, gz, gx = _uniform([0.0], [0.0])
    chain_only = _field_renderer(p, make_scatterers(p, n_lines=4, tissue_depth_m=DEPTH,
                                                    rng=np.random.default_rng(0)))
    with pytest.raises(ValueError, match="lateral position.*lateral_rng"):
        chain_only.frames_field(uz, ux, gz, gx, np.zeros(1))
    with pytest.raises(ValueError, match="node_spacing_m and n_nodes"):
        chain_only.frames(np.zeros((1, 4, 3)), np.zeros(1))
    r = _field_renderer(p, _scatterers(p, n_lines=4))
    with pytest.raises(ValueError, match="grid_depth_m must be increasing and evenly spaced"):
        r.frames_field(uz, ux, gz ** 2, gx, np.zeros(1))
    with pytest.raises(ValueError, match="grid_lateral_m must be a 1-D array of at least 2"):
        r.frames_field(uz[:, :, :1], ux[:, :, :1], gz, gx[:1], np.zeros(1))
    with pytest.raises(ValueError, match=r"must both be \(n_frames, nz=5, nx=5\)"):
        r.frames_field(uz, ux[:, :4], gz, gx, np.zeros(1))
    with pytest.raises(ValueError, match=r"probe_displacement_m has shape \(2,\)"):
        r.frames_field(uz, ux, gz, gx, np.zeros(2))
    with pytest.raises(ValueError, match="must be finite"):
        r.frames_field(uz * np.nan, ux, gz, gx, np.zeros(1))
