"""One BLAS thread around small products: set inside the block, restored after."""
import numpy as np
import pytest
import scipy.linalg

from vibroelasto._util.blas import _loaded_openblas, single_blas_thread


def test_each_openblas_runs_one_thread_inside_and_its_count_returns_after():
    scipy.linalg.expm(np.zeros((2, 2)))   # SciPy's OpenBLAS mapped in too
    libs = _loaded_openblas()
    if not libs:
        pytest.skip("no OpenBLAS in this process (another BLAS is left as it is)")
    before = [get() for get, _ in libs]
    with single_blas_thread():
        assert [get() for get, _ in libs] == [1] * len(libs)
    assert [get() for get, _ in libs] == before


def test_the_count_returns_when_the_block_raises():
    libs = _loaded_openblas()
    before = [get() for get, _ in libs]
    with pytest.raises(ZeroDivisionError), single_blas_thread():
        1 / 0
    assert [get() for get, _ in libs] == before
