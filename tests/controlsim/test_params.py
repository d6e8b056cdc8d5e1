"""Parameter sets and TOML parameter files."""
import pytest

from vibroelasto.controlsim import (AbsorberParams, PrimaryParams, SystemParams, load_parameters,
                                    named_parameters, parameters_to_toml)
from vibroelasto.errors import ConfigError

ISSUE_EXAMPLE = """
[absorber]
mass_kg = 0.2
stiffness_n_per_m = 637.0
damping_n_s_per_m = 3.6
coulomb_friction_n = 0.0
[primary]
mass_kg = 1.0
stiffness_n_per_m = 140.0
damping_n_s_per_m = 2.0
[actuator]              # leave out for an ideal force actuator
resistance_ohm = 6.5
inductance_h = 1.07e-3
force_constant_n_per_a = 5.56
back_emf_v_s_per_m = 5.58
[filters]
lowpass_hz = 80.0       # leave out for none
highpass_hz = 0.5
"""


def test_named_sets_hold_the_thesis_tables():
    p3 = named_parameters("thesis-ch3")
    # Tables 3.1-3.4.
    assert (p3.absorber.mass_kg, p3.absorber.stiffness_n_per_m, p3.absorber.damping_n_s_per_m) == \
        (0.2, 637.0, 3.6)
    assert (p3.primary.mass_kg, p3.primary.stiffness_n_per_m, p3.primary.damping_n_s_per_m) == \
        (1.0, 140.0, 2.0)
    assert p3.actuator.inductance_h == 1.07e-3 and p3.actuator.back_emf_v_s_per_m == 5.58
    assert (p3.filters.lowpass_hz, p3.filters.highpass_hz) == (80.0, 0.5)
    # Table 3.2 quotes 8.9 Hz and zeta 0.16 for these values.
    assert p3.absorber.natural_frequency_hz == pytest.approx(8.98, abs=0.01)
    assert p3.absorber.damping_ratio == pytest.approx(0.16, abs=0.005)
    p4 = named_parameters("thesis-ch4")
    # Tables 4.1-4.2, no actuator dynamics.
    assert p4.actuator is None
    assert (p4.absorber.stiffness_n_per_m, p4.absorber.damping_n_s_per_m) == (200.0, 1.26)
    assert (p4.primary.mass_kg, p4.primary.stiffness_n_per_m, p4.primary.damping_n_s_per_m) == \
        (0.75, 600.0, 5.0)


def test_unknown_named_set():
    with pytest.raises(ConfigError, match="not a named parameter set.*thesis-ch3"):
        named_parameters("thesis-ch9")


def test_issue_example_file_reads_as_thesis_ch3(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text(ISSUE_EXAMPLE)
    assert load_parameters(f) == named_parameters("thesis-ch3")


def test_round_trip_without_actuator_and_filters(tmp_path):
    p = named_parameters("thesis-ch4").without_filters()
    f = tmp_path / "p.toml"
    f.write_text(parameters_to_toml(p))
    assert load_parameters(f) == p


def test_unknown_key_is_named_with_the_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(ISSUE_EXAMPLE.replace("mass_kg = 1.0", "mas_kg = 1.0"))
    with pytest.raises(ConfigError, match=r"bad\.toml: unknown key 'mas_kg' in \[primary\]"):
        load_parameters(f)


def test_unknown_table(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(ISSUE_EXAMPLE + "\n[hand]\nmass_kg = 1\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: unknown table \[hand\]"):
        load_parameters(f)


def test_bad_value_in_file_names_field_and_rule(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(ISSUE_EXAMPLE.replace("stiffness_n_per_m = 637.0", "stiffness_n_per_m = -637.0"))
    with pytest.raises(ConfigError, match=r"\[absorber\].*stiffness_n_per_m=-637.0 must be > 0"):
        load_parameters(f)
    f.write_text(ISSUE_EXAMPLE.replace("mass_kg = 0.2", 'mass_kg = "heavy"'))
    with pytest.raises(ConfigError, match=r"\[absorber\] mass_kg='heavy' must be a number"):
        load_parameters(f)


@pytest.mark.parametrize("kind, field", [(AbsorberParams, "mass_kg"),
                                         (AbsorberParams, "stiffness_n_per_m"),
                                         (PrimaryParams, "mass_kg"),
                                         (PrimaryParams, "stiffness_n_per_m")])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_masses_and_stiffnesses(kind, field, value):
    with pytest.raises(ValueError, match=rf"{field}={value!r} must be > 0"):
        kind(**{field: value})


def test_system_params_type_checked():
    with pytest.raises(TypeError, match="SystemParams.absorber must be a AbsorberParams"):
        SystemParams(absorber=PrimaryParams())
