"""Shared fixtures of the io tests: a small seeded RF scan and its metadata."""
import numpy as np
import pytest

from vibroelasto.testing import EXAMPLE_METADATA, example_rf


@pytest.fixture
def meta():
    return dict(EXAMPLE_METADATA)


@pytest.fixture
def rf():
    # 4 frames x 8 lines x 256 samples of seeded int16 speckle
    return example_rf(4, 8, 256, seed=1)


@pytest.fixture
def ramp():
    """(3, 5, 64) int16 RF whose values tell their position (origin: construction):
    ``value = 1000 * frame + 100 * line + sample % 100``."""
    f, l, s = np.meshgrid(np.arange(3), np.arange(5), np.arange(64), indexing="ij")
    return (1000 * f + 100 * l + s % 100).astype(np.int16)


def listing(folder):
    """Names in ``folder`` (hidden temp files included)."""
    import os

    return sorted(os.listdir(folder))
