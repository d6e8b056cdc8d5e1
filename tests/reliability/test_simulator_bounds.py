"""The continuum simulator bounded up front: the elements a setting implies (mesh
refinement from soft moduli, thin layers and small inclusions included) are estimated from
the sizes alone and held against the ceiling ``fem_elements`` before any mesh is built; a
setting beyond it is exit 2 naming what sets the size (docs/FORMATS.md, "Ceilings")."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from vibroelasto.data.fem import FEMModel, FEMParams
from vibroelasto.data.phantom import Layer, Phantom, named_phantom
from vibroelasto.cli import main
from vibroelasto.errors import ConfigError

from .checks import one_line, run_limited, temporaries

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["inclusion", "three-layer"])
def test_the_estimate_bounds_the_mesh_built(name):
    # an upper estimate by construction (zones counted whole, overlaps twice): it holds the
    # mesh build_mesh makes, and is within a factor 2 of it for the named phantoms
    model = FEMModel(named_phantom(name), aperture_m=0.038, params=FEMParams())
    actual = model.mesh.t.shape[1]
    assert actual <= model.estimated_elements <= 2 * actual


def _soft_layer(e_pa=100.0):
    return Phantom(name="soft", depth_m=0.04, youngs_modulus_pa=15e3,
                   layers=(Layer(top_m=0.01, bottom_m=0.02, youngs_modulus_pa=e_pa),))


def test_a_soft_region_is_refused_before_any_mesh(monkeypatch):
    import vibroelasto.data.fem as fem

    def no_mesh(**kw):
        raise AssertionError("a mesh was built")

    monkeypatch.setattr(fem, "build_mesh", no_mesh)
    # E = 100 Pa: c_s = sqrt(100 / (2 * 1.495) / 1000) = 0.183 m/s, a wavelength of 3.66 mm
    # at 50 Hz, elements of a tenth of it: 2 x 0.678 m x 0.04 m / (0.366 mm)^2 = 4.0e5
    # triangles over the whole domain at that size (the far field coarser)
    with pytest.raises(ConfigError, match=r"more than the ceiling 200,000 .* "
                                          r"element_size_m=0.000366 \(c_s=0.183 m/s in the "
                                          r"softest region, E=100 Pa"):
        FEMModel(_soft_layer(), aperture_m=0.038, params=FEMParams())


def test_the_ceiling_can_be_raised(monkeypatch):
    monkeypatch.setenv("VIBROELASTO_LIMIT_FEM_ELEMENTS", "100")
    with pytest.raises(ConfigError, match="more than the ceiling 100 on elements"):
        FEMModel(named_phantom("inclusion"), aperture_m=0.038, params=FEMParams())


@pytest.mark.slow
def test_simulate_with_thin_layers_exits_2_under_limits(tmp_path):
    text = 'name = "thin"\ndepth_m = 0.04\nyoungs_modulus_pa = 15e3\n' + "".join(
        f"[[layer]]\ntop_m = {0.001 + k * 1e-4!r}\nbottom_m = {0.001 + k * 1e-4 + 5e-5!r}\n"
        "youngs_modulus_pa = 30e3\n" for k in range(390))
    (tmp_path / "thin.toml").write_text(text)
    res = run_limited(["simulate", "--tissue", "fem", "--phantom", tmp_path / "thin.toml",
                       "--out", tmp_path / "s.h5"], cwd=ROOT, timeout=120)
    assert res.returncode == 2, res.stderr
    line = one_line(res.stderr)
    assert "390 layer(s), each face a row of the mesh" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thin.toml"]
    assert temporaries(tmp_path) == []


def test_steps_times_unknowns_is_refused_before_any_mesh(tmp_path, monkeypatch, capsys):
    # a 100 Hz tone: max_frequency_hz = 2 x 100 = 200 Hz, a step of 1 / (10 x 200) = 0.5 ms,
    # 100 s / 0.5 ms = 200,000 steps over about 273,000 estimated unknowns: 5.5e10 > 1e10
    from vibroelasto.data.fem import FEMModel

    def no_mesh(*a, **kw):
        raise AssertionError("a mesh was built")

    monkeypatch.setattr(FEMModel, "_assemble", no_mesh)
    out = tmp_path / "x.h5"
    assert main(["simulate", "--tissue", "fem", "--phantom", "three-layer", "--excitation",
                 "tone", "--frequency", "100", "--duration", "100", "--out", str(out)]) == 2
    line = one_line(capsys.readouterr().err)
    assert "the continuum needs 200,000 time steps of 0.0005 s (at least 10 per period of " \
           "max_frequency_hz=200" in line
    assert "more than the ceiling 1e+10 on time steps x unknowns" in line
    assert "VIBROELASTO_LIMIT_FEM_STEP_UNKNOWNS" in line
    assert os.listdir(tmp_path) == []


def test_what_superlu_prints_never_reaches_the_user(monkeypatch, capfd):
    import scipy.sparse as sp

    from vibroelasto import mechanics
    from vibroelasto.errors import OutOfMemoryError

    def failing(*a, **kw):          # as SuperLU does: a line on descriptor 2, then a failure
        os.write(2, b"malloc fails for local dworkptr[].\n")
        raise MemoryError

    monkeypatch.setattr(mechanics.spla, "splu", failing)
    with pytest.raises(OutOfMemoryError, match=r"the sparse factorisation over 3 unknowns "
                                                r"needs more memory than this machine has: "
                                                r"use fewer elements"):
        mechanics.factor(sp.eye(3, format="csr"))
    assert capfd.readouterr().err == ""


def test_out_of_memory_in_the_continuum_names_its_size_not_chunk_frames(monkeypatch, capsys,
                                                                       tmp_path):
    from vibroelasto.data.fem import FEMModel

    def oom(*a, **kw):
        raise MemoryError

    monkeypatch.setattr(FEMModel, "_assemble", oom)
    assert main(["simulate", "--tissue", "fem", "--duration", "1", "--out",
                 str(tmp_path / "x.h5")]) == 1
    line = one_line(capsys.readouterr().err)
    assert line.startswith("vibroelasto simulate: error: out of memory: building the "
                           "continuum over ")
    assert "chunk_frames" not in line and "use fewer elements" in line
