"""A scan whose tracked motion never changes is refused before any fit (issue 15: msd-vp
printed a RuntimeWarning dividing by its zero ratios and still 'succeeded')."""
import numpy as np
import pytest

from vibroelasto.errors import InputError
from vibroelasto.identification import IdentificationParams
from vibroelasto.identification.api import identify_array


@pytest.mark.parametrize("method", ["tf", "msd-ls", "msd-iv", "msd-vp"])
def test_motion_that_never_changes_is_refused_for_every_method(method):
    x = np.zeros((200, 4, 12))
    with pytest.raises(InputError, match="does not change from frame to frame"):
        identify_array(x, frame_rate_hz=100.0, depth_m=np.arange(12) * 1e-3,
                       params=IdentificationParams(method=method))
