"""Small simulated scans shared by the pipeline tests (simulated once per session)."""
from pathlib import Path

import h5py
import numpy as np
import pytest

from vibroelasto._util.atomic import TMP_PREFIX

# A small three-layer scan: 12 lines, 2 s at 100 frames/s (200 frames), 4 cm at 40 MHz.
SMALL = {"n_lines": 12, "duration_s": 2.0, "frame_rate_hz": 100.0}


def simulate_small(path, *, seed=3, absorber="pi", **changes):
    from vibroelasto.data import simulate_scan
    from vibroelasto.pipeline.demo import demo_scan_config

    kw = {**SMALL, **changes}
    return simulate_scan(demo_scan_config(absorber=absorber, seed=seed, **kw), path,
                         progress=False)


@pytest.fixture(scope="session")
def scan_file(tmp_path_factory):
    return simulate_small(tmp_path_factory.mktemp("scans") / "three_layer.h5")


@pytest.fixture(scope="session")
def scan_file_b(tmp_path_factory):
    return simulate_small(tmp_path_factory.mktemp("scans_b") / "three_layer_b.h5", seed=4)


@pytest.fixture(scope="session")
def small_config():
    from vibroelasto.pipeline.config import load_config

    return load_config(overrides={"image.dpi": 60})


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory, scan_file, small_config):
    from vibroelasto.pipeline.runner import run_scan

    out = tmp_path_factory.mktemp("run1")
    run = run_scan(scan_file, out, small_config, progress=False)
    return out, run


def h5_datasets(path) -> dict:
    """Every dataset of an HDF5 file: {name: array}."""
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[...])
                     if isinstance(obj, h5py.Dataset) else None)
    return out


def assert_same_products(a: Path, b: Path, names=("displacement.h5", "compensated.h5",
                                                  "results.h5")) -> None:
    """Every dataset of every HDF5 product equal, bit for bit (NaN equal to NaN)."""
    for name in names:
        da, db = h5_datasets(Path(a) / name), h5_datasets(Path(b) / name)
        assert sorted(da) == sorted(db), name
        for k in da:
            np.testing.assert_array_equal(da[k], db[k], err_msg=f"{name}:{k}")


def temporaries(folder) -> list:
    return sorted(Path(folder).rglob(TMP_PREFIX + "*"))
