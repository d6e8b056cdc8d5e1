"""The continuum simulator bounded up front: the elements a setting implies (mesh
refinement from soft moduli, thin layers and small inclusions included) are estimated from
the sizes alone and held against the ceiling ``fem_elements`` before any mesh is built; a
setting beyond it is exit 2 naming what sets the size (docs/FORMATS.md, "Ceilings")."""
from __future__ import annotations

from pathlib import Path

import pytest

from vibroelasto.data.fem import FEMModel, FEMParams
from vibroelasto.data.phantom import Layer, Phantom, named_phantom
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
