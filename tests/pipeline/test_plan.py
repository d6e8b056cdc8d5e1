"""The rule of whether a scan is long enough to identify, held to the identification
methods' own refusals at the threshold (so that a change there fails here)."""
import dataclasses

import pytest

from vibroelasto.errors import InputError
from vibroelasto.identification import IdentificationParams, identify
from vibroelasto.pipeline import identification_plan
from vibroelasto.testing import chain_displacements


def _first(d, n):
    cut = {f: getattr(d, f)[:n] for f in ("displacement_m", "correlation", "outlier",
                                          "time_s", "probe_displacement_m")}
    return dataclasses.replace(d, **cut)


@pytest.fixture(scope="module")
def chain():
    return chain_displacements(duration_s=1.5)      # 300 frames at 200 frames/s


def test_tf_needs_16_frames_as_the_method_does(chain):
    # tf's check_input: two Welch segments of 8 frames
    short = identification_plan(15, frame_rate_hz=200.0)
    assert (short.run, short.min_frames) == (False, 16)
    assert short.message.startswith("identification not run: 15 frames, transfer functions "
                                    "need at least 16")
    with pytest.raises(InputError, match="15 frames are too few for transfer functions"):
        identify(_first(chain, 15))
    assert identification_plan(16, frame_rate_hz=200.0).run
    assert identify(_first(chain, 16)).relative_stiffness.shape == (9, 4)


def test_msd_band_pass_edge_as_the_method_does(chain):
    # the 2 Hz high-pass's Gaussian spoils 54 frames at each end at 200 frames/s (the
    # method's own message below); it needs more than 4 x 54 = 216 frames
    p = IdentificationParams(method="msd-ls")
    plan = identification_plan(216, frame_rate_hz=200.0, params=p)
    assert (plan.run, plan.min_frames) == (False, 217)
    assert "needs more than 216 frames (1.08 s" in plan.reason
    with pytest.raises(InputError, match="216 frames .* spoils 54 frames"):
        identify(_first(chain, 216), p)
    assert identification_plan(217, frame_rate_hz=200.0, params=p).run
    # a derivative without a high-pass: the common floor of 16 frames alone
    kalman = IdentificationParams(method="msd-ls", derivative="kalman")
    assert identification_plan(16, frame_rate_hz=200.0, params=kalman).run
    assert not identification_plan(15, frame_rate_hz=200.0, params=kalman).run
