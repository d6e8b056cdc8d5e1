"""The tracking kernel's named settings: built once from the sample grid, typed so that
every tracker runs the one compiled kernel."""
import typing

import numpy as np
import pytest

from tests.tracking.speckle import GEOMETRY
from vibroelasto.errors import ConfigError
from vibroelasto.tracking import TrackingParams, track
from vibroelasto.tracking import _kernels as K
from vibroelasto.tracking.params import sample_grid


def test_settings_hold_the_default_parameters_in_samples():
    # 40 MHz, 1540 m/s: 19.25 um per sample, so window 1.5 mm = 77.9 -> 78 samples,
    # search 0.3 mm = 15.6 -> 16, max 1.5 mm -> 78, guided 60 um = 3.1 -> 3 lags,
    # jump 50 um = 2.597 samples (docs/tracking.md, "Parameters")
    p = TrackingParams()
    cfg = sample_grid(p, 2048, **GEOMETRY).kernel_settings(p)
    assert cfg._replace(jump=0.0, axial_step_m=0.0) == K.TrackSettings(
        window=78, half=16, max_half=78, guided_half=3, recovery_rho=0.75, min_rho=0.5,
        jump=0.0, axial_step_m=0.0, estimator=K.SINC, accumulate=True, replace=True)
    assert cfg.jump == pytest.approx(2.597, abs=1e-3)
    assert cfg.axial_step_m == pytest.approx(19.25e-6, rel=1e-12)
    # each field of the type it declares, whatever types the parameters came in
    q = TrackingParams(recovery_correlation=1, min_correlation=0, guided=False,
                       mode="reference", subsample="none", replace_outliers=np.True_)
    cfg = sample_grid(q, 2048, **GEOMETRY).kernel_settings(q)
    hints = typing.get_type_hints(K.TrackSettings)
    assert [type(v) for v in cfg] == [hints[f] for f in K.TrackSettings._fields]
    assert (cfg.guided_half, cfg.estimator, cfg.accumulate, cfg.replace) == (0, K.NONE,
                                                                            False, True)


def test_one_compiled_kernel_for_every_setting(vibrating):
    # the settings are one argument of one type: other values, no other signature
    rf = vibrating.rf[:6]
    for p in (TrackingParams(), TrackingParams(guided=False, mode="reference",
                                               subsample="parabolic", replace_outliers=True)):
        track(rf, **GEOMETRY, params=p)
    track(rf.astype(np.int16), **GEOMETRY)
    assert len(K.track_lines.signatures) == 1


def test_a_guided_range_wider_than_the_largest_search_is_refused():
    # the kernel's lag buffer is sized from the largest of its ranges; a guided search
    # wider than the full search's largest range is also no guide: refused, naming both
    with pytest.raises(ConfigError, match="guided_m=0.002.*max_search_m=0.0015"):
        TrackingParams(guided_m=2e-3)


def test_the_parameters_restate_the_kernels_constants():
    # params.py restates them so that parameters load without Numba; they must agree
    from vibroelasto.tracking import params

    assert params.ESTIMATORS == tuple(K.ESTIMATORS)
    assert [K.ESTIMATORS[name] for name in params.ESTIMATORS] == [K.NONE, K.PARABOLIC,
                                                                  K.COSINE, K.SINC]
    assert params.SINC_HALF == K.SINC_HALF
