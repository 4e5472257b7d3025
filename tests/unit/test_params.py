"""Parameter sets: shipped values, units, sources and validation errors."""

from __future__ import annotations

import math

import pytest

from crazympc.errors import ConfigError
from crazympc.params import UNITS, available_sets, load_params
from tests.conftest import FLIGHT_SETS

SET_TEXT = """
name = "t"
[mass]
value = 0.033
unit = "kg"
source = "test"
[arm_length]
value = 0.0325
unit = "m"
source = "test"
[inertia_xx]
value = 1.395e-5
unit = "kg m^2"
source = "test"
[inertia_yy]
value = 1.395e-5
unit = "kg m^2"
source = "test"
[inertia_zz]
value = 2.173e-5
unit = "kg m^2"
source = "test"
[thrust_coefficient]
value = 3.25e-4
unit = "N/krpm^2"
source = "test"
[torque_coefficient]
value = 7.9379e-6
unit = "N m/krpm^2"
source = "test"
[max_motor_speed]
value = 22.0
unit = "krpm"
source = "test"
[gravity]
value = 9.80665
unit = "m/s^2"
source = "test"
"""


def test_shipped_sets_are_the_documented_ones():
    assert set(FLIGHT_SETS) <= set(available_sets())
    assert "seed_as_printed" in available_sets()


@pytest.mark.parametrize("name", available_sets())
def test_every_value_has_unit_and_source(name):
    p = load_params(name)
    for key in UNITS:
        assert getattr(p, key) > 0
        assert p.sources[key].strip()


def test_seed_hover_speed_is_15_78_krpm():
    # docs/model.md: sqrt(m g / (4 Ct)) = 15.78 krpm with the seed's numbers.
    assert load_params("seed_corrected").hover_motor_speed == pytest.approx(15.78, abs=0.005)


@pytest.mark.parametrize("name", FLIGHT_SETS)
def test_thrust_to_weight_is_that_of_a_crazyflie(name):
    # Erratum 8: the bound is 22 krpm, not 22000 (rpm read as krpm would give ~1e5 N of thrust).
    p = load_params(name)
    ratio = 4 * p.max_thrust_per_motor / (p.mass * p.gravity)
    assert 1.3 < ratio < 3.0


@pytest.mark.parametrize("name", FLIGHT_SETS)
def test_moment_arm_is_the_x_configuration_arm(name):
    # Erratum 1: l = 46 mm / sqrt(2) = 32.5 mm, not 0.33 mm.
    assert load_params(name).arm_length == pytest.approx(0.046 / math.sqrt(2), rel=0.01)


def test_seed_corrected_torque_coefficient_is_the_source_value():
    # Erratum 2: Cd = 7.9379e-6 N m/krpm^2 (a torque coefficient), not 9.938e-6 N/krpm^2.
    p = load_params("seed_corrected")
    assert p.torque_coefficient == 7.9379e-6
    assert p.torque_to_thrust == pytest.approx(0.02442, rel=1e-3)


def test_unknown_set_names_the_available_ones():
    with pytest.raises(ConfigError, match=r"unknown parameter set 'nope'; available: \[.*seed_corrected"):
        load_params("nope")


def _write(tmp_path, text):
    path = tmp_path / "set.toml"
    path.write_text(text)
    return path


def test_a_valid_file_loads(tmp_path):
    assert load_params(_write(tmp_path, SET_TEXT)).mass == 0.033


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("[mass]\nvalue = 0.033", "[mass]\nvalue = -0.033", r"mass must be positive, got -0.033 kg"),
        ('unit = "kg"', 'unit = "g"', r"mass.unit must be 'kg', got 'g'"),
        ("[mass]\nvalue = 0.033", '[mass]\nvalue = "heavy"', r"mass.value must be a finite number"),
        ('[gravity]\nvalue = 9.80665\nunit = "m/s^2"\nsource = "test"', "", r"missing field 'gravity'"),
        ("[inertia_zz]\nvalue = 2.173e-5", "[inertia_zz]\nvalue = 5e-5", r"inertia_zz = 5e-05 kg m\^2 exceeds"),
        ("[max_motor_speed]\nvalue = 22.0", "[max_motor_speed]\nvalue = 15.0", r"cannot hover"),
        ('name = "t"', 'name = "t"\ncolour = "red"', r"unknown field\(s\) \['colour'\]"),
        (
            '[arm_length]\nvalue = 0.0325\nunit = "m"\nsource = "test"',
            '[arm_length]\nvalue = 0.0325\nunit = "m"\nsource = " "',
            r"arm_length.source is empty",
        ),
        ('[mass]\nvalue = 0.033\nunit = "kg"\nsource = "test"', "mass = 0.033", r"field 'mass' must be a table"),
    ],
)
def test_malformed_files_name_the_problem(tmp_path, old, new, message):
    assert old in SET_TEXT
    with pytest.raises(ConfigError, match=message):
        load_params(_write(tmp_path, SET_TEXT.replace(old, new)))


def test_invalid_toml_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"not valid TOML"):
        load_params(_write(tmp_path, "[mass\nvalue = 1"))


def test_unreadable_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"cannot be read"):
        load_params(tmp_path / "missing.toml")


def test_with_values_validates():
    p = load_params("seed_corrected")
    assert p.with_values(mass=0.038).mass == 0.038
    with pytest.raises(ConfigError, match="unknown parameter"):
        p.with_values(colour=1.0)
    with pytest.raises(ConfigError, match="cannot hover"):
        p.with_values(mass=0.07)
