"""Which exit code a refusal gets (issue 25, "also left from before"): a setting that the
data cannot take is a configuration error (2); a ValueError from inside a library, which
no check of the toolkit judged, is a bug (3) with the line asking for a report."""
from __future__ import annotations

import numpy as np
import pytest

from vibroelasto import testing as fx
from vibroelasto.cli import main
from vibroelasto.cli._boundary import raised_by_the_toolkit
from vibroelasto.errors import ConfigError
from vibroelasto.tracking.product import write_displacement

from .checks import one_line


@pytest.fixture(scope="module")
def displacement(tmp_path_factory):
    # the three-layer chains (testing.chain_displacements): one window per node
    disp = fx.chain_displacements(n_lines=2, duration_s=2.0)
    return write_displacement(tmp_path_factory.mktemp("d") / "d.h5", disp), \
        disp.displacement_m.shape[2]


@pytest.mark.parametrize("method", ["tf", "msd-ls"])
def test_a_node_stride_larger_than_the_column_is_a_configuration_error(
        tmp_path, displacement, method, capsys):
    path, n_windows = displacement
    section = "tf" if method == "tf" else "msd"
    most = (n_windows - 1) // 2          # windows 0, most, 2 * most: the last 3 nodes
    assert len(range(0, n_windows, most)) >= 3 > len(range(0, n_windows, most + 1))
    out = tmp_path / "r.h5"
    assert main(["identify", str(path), "--out", str(out), "--method", method,
                 "--node-stride", str(most + 1), "--no-progress"]) == 2
    line = one_line(capsys.readouterr().err)
    assert line == (f"vibroelasto identify: configuration error: identify.{section}."
                    f"node_stride={most + 1} leaves 2 node(s) per line on {n_windows} "
                    f"tracking windows, and identification needs at least 3 (2 elements): "
                    f"set node_stride to at most {most} (--node-stride {most})")
    assert not out.exists()


def test_the_library_stage_refuses_it_as_the_command_does(tmp_path, displacement):
    from vibroelasto.pipeline import stages
    from vibroelasto.pipeline.config import load_config

    path, n_windows = displacement
    params = load_config(overrides=[f"identify.tf.node_stride={n_windows}"]).identify
    with pytest.raises(ConfigError, match=rf"node_stride={n_windows} leaves 1 node\(s\)"):
        stages.identify(path, tmp_path / "r.h5", params, provenance={})


def _caught(f):
    try:
        f()
    except ValueError as exc:
        return exc
    raise AssertionError("no ValueError")


def test_only_a_value_the_toolkit_judged_is_a_configuration_error():
    from vibroelasto.tracking.params import TrackingParams

    assert raised_by_the_toolkit(_caught(lambda: TrackingParams(overlap=2.0)))
    assert not raised_by_the_toolkit(_caught(lambda: np.ones(3) + np.ones(4)))
    assert not raised_by_the_toolkit(_caught(lambda: np.reshape(np.ones(3), (2, 2))))


@pytest.mark.parametrize("error", [
    lambda: np.ones(3) + np.ones(4),                  # a broadcast inside NumPy
    lambda: np.zeros(3)[7],                           # an IndexError
])
def test_a_bare_library_error_is_a_bug_not_a_configuration_error(error, capsys, monkeypatch,
                                                                 tmp_path):
    import vibroelasto.cli.info as info

    path = fx.write_npz_fixture(tmp_path / "s.npz", fx.example_rf(4, 2, 64), fx.EXAMPLE_METADATA)
    monkeypatch.setattr(info, "_info", lambda args: error())
    assert main(["info", str(path)]) == 3
    line = one_line(capsys.readouterr().err)
    assert line.startswith("vibroelasto info: internal error: ") and "please report" in line
    assert "configuration error" not in line


def test_a_parameter_value_error_is_still_a_configuration_error(capsys, monkeypatch, tmp_path):
    import vibroelasto.cli.info as info
    from vibroelasto.tracking.params import TrackingParams

    path = fx.write_npz_fixture(tmp_path / "s.npz", fx.example_rf(4, 2, 64), fx.EXAMPLE_METADATA)
    monkeypatch.setattr(info, "_info", lambda args: TrackingParams(overlap=2.0))
    assert main(["info", str(path)]) == 2
    assert "configuration error: " in one_line(capsys.readouterr().err)
