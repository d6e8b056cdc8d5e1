"""The tracking kernel's buffers hold every index it uses, on the cases that once overran
them and the paths that run rarely (issue 15: a guided range beyond the largest search wrote
past the lag buffer): tracked in a child process with Numba's bounds checking on
(NUMBA_BOUNDSCHECK=1 turns an out-of-bounds index into an IndexError) and its own cache."""
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

#: Slow (the tracking kernel recompiled with Numba's bounds checking, about 30 s): left out
#: of `make test-fast`.
pytestmark = pytest.mark.slow

SCRIPT = textwrap.dedent("""
    import numba
    import numpy as np

    @numba.njit
    def past_the_end(x):
        return x[x.size]

    try:                                  # the control: bounds checking is on in here
        past_the_end(np.zeros(3))
        raise SystemExit("NUMBA_BOUNDSCHECK had no effect")
    except IndexError:
        pass

    from tests.tracking.speckle import GEOMETRY, WarpedSpeckle, band_noise, shifted_pair
    from vibroelasto.tracking import TrackingParams, track

    rng = np.random.default_rng(61)
    cases = []
    # a guided range as wide as the largest search, and a search wider than the line
    a, b = shifted_pair((6, 300), 2.3, rng)
    cases.append((np.stack([a, b]), TrackingParams(guided_m=1.5e-3, max_search_m=1.5e-3)))
    cases.append((np.stack([a, b]), TrackingParams(search_m=3e-3, max_search_m=5e-3)))
    # a window nearly the line's length; a single line (no neighbours to re-search over)
    cases.append((np.stack([a, b])[:, :, :100], TrackingParams(window_m=1.6e-3)))
    cases.append((np.stack([a, b])[:, :1], TrackingParams()))
    # noise below speckle (re-search, pruning, companding tried and given up), int16
    sp = WarpedSpeckle(8, 1024, rng)
    f = [sp.frame((0.95 ** k - 1) * sp.fine_z, rng, snr_db=30.0) for k in range(4)]
    rf = np.stack(f)
    rf[:, :, 600:] = band_noise((4, 8, 424), rng)
    cases.append((rf, TrackingParams()))
    cases.append(((rf * 3000).astype(np.int16), TrackingParams(mode="reference")))
    cases.append((rf, TrackingParams(subsample="parabolic", guided=False)))
    # a zero-padded tail
    z = rf.copy()
    z[:, :, 900:] = 0
    cases.append((z, TrackingParams()))
    for x, p in cases:
        d = track(x if x.dtype == np.int16 else x.astype(np.float32), **GEOMETRY, params=p)
        assert np.isfinite(d.displacement_m).all()
    print("ok", len(cases))
""")


def test_the_kernel_stays_in_its_buffers_with_bounds_checking_on(tmp_path):
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, NUMBA_BOUNDSCHECK="1", NUMBA_CACHE_DIR=str(tmp_path / "cache"),
               PYTHONPATH=str(root))
    done = subprocess.run([sys.executable, "-c", SCRIPT], env=env, cwd=root,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "ok 8"
