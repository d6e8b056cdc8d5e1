"""Phantoms, their chains and TOML phantom files."""
import numpy as np
import pytest

from vibroelasto.data import (Inclusion, Layer, Phantom, load_phantom, named_phantom,
                              phantom_chains)
from vibroelasto.errors import ConfigError


def test_uniform_column_matches_closed_form():
    # k = E A / dl, m = rho A dl, b = eta A / dl (docs/theory.md section 2)
    ph = Phantom(depth_m=0.04, youngs_modulus_pa=20e3, viscosity_pa_s=40.0, density_kg_m3=1000)
    ch = phantom_chains(ph, [0.0], n_elements=5, column_area_m2=1e-4)
    dl = 0.008
    np.testing.assert_allclose(ch.stiffness_n_per_m, 20e3 * 1e-4 / dl)
    np.testing.assert_allclose(ch.mass_kg, 1000 * 1e-4 * dl)
    np.testing.assert_allclose(ch.damping_n_s_per_m, 40.0 * 1e-4 / dl)
    # thesis 5.1.4: k/m = E / (rho dl^2) = 3e5 1/s^2 for 20 kPa and dl = 8 mm (to 4 %)
    np.testing.assert_allclose(ch.stiffness_n_per_m / ch.mass_kg, 20e3 / (1000 * dl ** 2))
    np.testing.assert_allclose(ch.node_depth_m, np.arange(5) * dl)


def test_default_viscosity_gives_k_over_b_500():
    # default relaxation time 2 ms: k/b = E/eta = 500 1/s (thesis 5.1.4)
    ch = phantom_chains(named_phantom("homogeneous"), [0.0])
    np.testing.assert_allclose(ch.stiffness_n_per_m / ch.damping_n_s_per_m, 500.0)


def test_element_straddling_a_layer_is_series_springs():
    # an element half in E1, half in E2: k = A / (dl/2/E1 + dl/2/E2) (series springs)
    ph = Phantom(depth_m=0.01, youngs_modulus_pa=10e3,
                 layers=(Layer(top_m=0.0025, bottom_m=0.01, youngs_modulus_pa=40e3),))
    ch = phantom_chains(ph, [0.0], n_elements=2, column_area_m2=1e-4, subsamples=64)
    dl = 0.005
    expect0 = 1e-4 / (dl / 2 / 10e3 + dl / 2 / 40e3)
    np.testing.assert_allclose(ch.stiffness_n_per_m[0], [expect0, 40e3 * 1e-4 / dl])


def test_three_layer_and_inclusion_modulus_images():
    three = named_phantom("three-layer")
    z = np.array([0.005, 0.02, 0.035])
    img = three.relative_modulus(z, np.array([-0.01, 0.0, 0.01]))
    np.testing.assert_allclose(img, [[1, 1, 1], [3, 3, 3], [1, 1, 1]])  # by construction
    inc = named_phantom("inclusion")
    img = inc.relative_modulus(np.array([0.02]), np.array([0.0, 0.01]))
    np.testing.assert_allclose(img, [[3.0, 1.0]])
    e, _, rho = three.properties(z, 0.0)
    np.testing.assert_allclose(rho, 1000.0)  # same acoustic/mass properties in every layer


def test_inclusion_only_stiffens_lines_through_it():
    ph = named_phantom("inclusion")
    ch = phantom_chains(ph, [0.0, 0.015], n_elements=40)
    k_bg = 15e3 * 1e-4 / 1e-3
    np.testing.assert_allclose(ch.stiffness_n_per_m[1], k_bg)
    assert ch.stiffness_n_per_m[0].max() == pytest.approx(3 * k_bg)  # elements inside


def test_toml_phantom(tmp_path):
    p = tmp_path / "ph.toml"
    p.write_text("""
name = "mine"
depth_m = 0.03
youngs_modulus_pa = 12e3
[[layer]]
top_m = 0.01
bottom_m = 0.02
youngs_modulus_pa = 24e3
[[inclusion]]
depth_m = 0.025
lateral_m = -0.005
radius_m = 0.003
youngs_modulus_pa = 60e3
viscosity_pa_s = 100
density_kg_m3 = 1050
""")
    ph = load_phantom(p)
    assert ph.name == "mine" and ph.depth_m == 0.03
    assert ph.layers == (Layer(0.01, 0.02, 24e3),)
    assert ph.inclusions == (Inclusion(0.025, -0.005, 0.003, 60e3, 100.0, 1050.0),)


@pytest.mark.parametrize("text, match", [
    ("depth_m = 0.04\nyoungs_modulus = 1e4\n", r"unknown key 'youngs_modulus' in the top level"),
    ("[[layer]]\ntop_m = 0.0\nbottom_m = 0.01\nyoungs_modulus_pa = 1e4\nstiff = 1\n",
     r"unknown key 'stiff' in \[\[layer\]\] number 1"),
    ("[[inclusion]]\ndepth_m = 0.01\nlateral_m = 0\nyoungs_modulus_pa = 1e4\n",
     r"\[\[inclusion\]\] number 1 lacks radius_m"),
    ("[[layer]]\ntop_m = 0.02\nbottom_m = 0.01\nyoungs_modulus_pa = 1e4\n", r"top_m < bottom_m"),
    ("depth_m = 'deep'\n", r"depth_m='deep' must be a number"),
])
def test_bad_toml_is_rejected_naming_the_key(tmp_path, text, match):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_phantom(p)


def test_unknown_named_phantom():
    with pytest.raises(ValueError, match="not built in"):
        named_phantom("liver")
