"""The regularised estimator (tracking._regularised) on speckle compressed around a stiff
inclusion: a strain that changes along the line, which one stretch per line (the kernel's
companding) does not fit."""
import numpy as np
import pytest

from tests.tracking.speckle import (C_M_S, F0_HZ, FS_HZ, GEOMETRY, ScattererPhantom,
                                    compression)
from vibroelasto.tracking import TrackingParams, track
from vibroelasto.tracking._regularised import needs_regularising
from vibroelasto.errors import ConfigError

DZ = C_M_S / (2 * FS_HZ)
QUARTER_M = 0.25 * C_M_S / F0_HZ


@pytest.fixture(scope="module")
def inclusion_pair():
    # construction: 24 lines 0.2 mm apart, 2048 samples (39 mm); the post frame's
    # scatterers compressed 5 % from the probe face, 1.25 % inside a 4 mm disc at the
    # centre; 30 dB SNR. Seed 2 is a draw on which the search alone loses lines
    rng = np.random.default_rng(2)
    ph = ScattererPhantom(24, 2048, rng)
    x = ph.line_positions_m()
    u = compression(0.05, inclusion=(x[-1] / 2, 1024 * DZ, 4e-3, 0.25))
    rf = np.stack([ph.frame(rng=rng, snr_db=30),
                   ph.frame(u, rng=rng, snr_db=30)]).astype(np.float32)
    return rf, lambda depth: u(x[:, None], depth[None, :])[1]


def _score(rf, truth, how):
    d = track(rf, params=TrackingParams(regularisation=how), **GEOMETRY)
    err = d.displacement_m[1] - truth(d.depth_m)
    o = d.outlier[1]
    return (o.mean(), ((np.abs(err) > QUARTER_M) & ~o).mean(),
            float(np.sqrt(np.mean(err[~o] ** 2))))


def test_the_inclusion_pair_the_search_loses_is_tracked_with_honest_flags(inclusion_pair):
    rf, truth = inclusion_pair
    flagged_off, wrong_off, rmse_off = _score(rf, truth, "off")
    flagged, wrong, rmse = _score(rf, truth, "auto")
    # measured on this construction: the search alone 0.90 % flagged, 0.25 % of the
    # windows unflagged yet a quarter wavelength wrong (RMSE 79 um); regularised 0.16 %,
    # none, 3.7 um
    assert wrong_off > 0.002 and rmse_off > 50e-6
    assert flagged < flagged_off / 2
    assert wrong == 0.0
    # the unflagged windows within a few micrometres: a 5 % compression leaves the pulse
    # stretched across a window, and the estimator's stretch grid is 2 % (so 0.2 um of
    # the 1-D construction is not reached)
    assert rmse < 6e-6


def test_the_trigger_is_the_search_s_flagged_share():
    # construction: 10 windows; one line with 2 flagged (20 %), one with 1 (10 %, not
    # more than TRIGGER_FLAGGED)
    o = np.zeros((2, 10), bool)
    o[0, [3, 4]] = True
    o[1, 5] = True
    assert needs_regularising(o).tolist() == [True, False]


def test_regularisation_is_a_checked_option():
    with pytest.raises(ConfigError, match="regularisation"):
        TrackingParams(regularisation="dp")
