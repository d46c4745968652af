"""Scenario dataclasses: defaults that run, YAML round trip, errors naming the key and file."""

from __future__ import annotations

import dataclasses

import pytest

from palpate.diagrams.scenario import (Scenario, default_scenario_path, load_scenario,
                                       scenario_from_yaml, scenario_to_yaml, scenarios_equal)
from palpate.errors import InputError


def test_defaults_round_trip_through_yaml():
    s = Scenario()
    text = scenario_to_yaml(s)
    assert scenarios_equal(scenario_from_yaml(text), s)
    # Every top-level field is written out.
    for f in dataclasses.fields(Scenario):
        assert f"\n{f.name}:" in "\n" + text


def test_modified_scenario_round_trips():
    s = scenario_from_yaml("""
seed: 7
plant: {time_step: 0.001, discrete_contact_approximation: sap}
surface: {name: tilted_plane, centre: [0.14, 0.01], size: [0.06, 0.05],
          params: {slope_deg: 12.5, base: 0.03}}
module: {tilt_stiffness_Nm_per_rad: 0.03}
accelerometer: {rate_hz: 200, bias_std: 0.0}
magnetometer: {hard_iron_uT: [1, 2, 3]}
survey: {lines: 3, points: 4, region: [0.12, -0.02, 0.18, 0.02], dwell_s: 0.25}
hardware: {arm_port: /dev/ttyUSB3, joint_ids: [1, 2, 3, 4]}
""")
    assert s.seed == 7 and s.plant.time_step == 0.001
    assert s.plant.discrete_contact_approximation == "sap"
    assert s.surface.params == {"slope_deg": 12.5, "base": 0.03}
    assert s.magnetometer.hard_iron_uT == [1.0, 2.0, 3.0]
    assert s.hardware.joint_ids == [1, 2, 3, 4]
    # Fields not named keep their defaults.
    assert s.survey.force_limit_N == Scenario().survey.force_limit_N
    again = scenario_from_yaml(scenario_to_yaml(s))
    assert scenarios_equal(again, s)
    assert not scenarios_equal(again, Scenario())


def test_bundled_default_file_loads_and_layers_overrides():
    s = load_scenario(default_scenario_path())
    assert s.surface.name == "convex_peak"
    t = load_scenario(default_scenario_path(), overrides="seed: 11\nsurvey: {lines: 2}")
    assert t.seed == 11 and t.survey.lines == 2
    assert t.survey.points == s.survey.points  # the file's value survives the override
    assert t.surface.params == s.surface.params


def test_defaults_are_not_mutated_by_loading():
    base = Scenario()
    scenario_from_yaml("seed: 5\nservo: {q0: [0.1, 0.2, 0.3, 0.4]}", defaults=base)
    assert base.seed == 0 and base.servo.q0 == Scenario().servo.q0


@pytest.mark.parametrize("text, key", [
    ("survey: {grid: 3}", "survey.grid"),
    ("foo: 1", "'foo'"),
    ("plant: {time_stepp: 0.002}", "plant.time_stepp"),
    ("hardware: {arm_prot: /dev/x}", "hardware.arm_prot"),
    ("barometer: {bits: ten}", "barometer.bits"),
    ("surface: {centre: [0.1, abc]}", "surface.centre[1]"),
    ("surface: {params: {slope_deg: steep}}", "surface.params.slope_deg"),
    ("servo: {q0: [0.0, 1.0]}", "servo.q0"),
    ("barometer: {baseline_kPa: 20}", "barometer.baseline_kPa"),
    ("plant: {contact_model: hydro}", "plant.contact_model"),
    ("survey: {region: [0.2, 0.0, 0.1, 0.1]}", "survey.region"),
    ("module: {tilt_stiffness_Nm_per_rad: -1}", "module.tilt_stiffness_Nm_per_rad"),
    ("seed: 1.5", "'seed'"),
    ("survey: 3", "survey"),
])
def test_bad_input_names_the_key_and_the_file(text, key):
    with pytest.raises(InputError) as info:
        scenario_from_yaml(text, where="my.yaml")
    message = str(info.value)
    assert message.startswith("my.yaml: ")
    assert key in message


def test_unknown_key_lists_the_valid_ones(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("survey:\n  line: 3\n")
    with pytest.raises(InputError) as info:
        load_scenario(path)
    assert str(path) in str(info.value) and "lines" in str(info.value)


def test_invalid_yaml_and_missing_file(tmp_path):
    with pytest.raises(InputError, match="not valid YAML"):
        scenario_from_yaml("survey: [1, 2", where="x.yaml")
    with pytest.raises(InputError, match="cannot read the file"):
        load_scenario(tmp_path / "absent.yaml")


def test_exponent_without_sign_is_a_number():
    # YAML 1.1 reads 5.0e4 as a string; it is still accepted for a float field.
    s = scenario_from_yaml("module: {hydroelastic_modulus_Pa: 5.0e4}")
    assert s.module.hydroelastic_modulus_Pa == 5.0e4


def test_relative_mesh_path_is_taken_from_the_scenario_folder(tmp_path):
    (tmp_path / "thing.obj").write_text("v 0 0 0\n")
    path = tmp_path / "s.yaml"
    path.write_text("surface: {mesh: thing.obj}\n")
    s = load_scenario(path)
    assert s.surface.mesh == str(tmp_path / "thing.obj")


@pytest.mark.parametrize("path", sorted(default_scenario_path().parent.glob("*.yaml")),
                         ids=lambda p: p.name)
def test_every_bundled_scenario_loads_and_round_trips(path):
    s = load_scenario(path)
    assert scenarios_equal(scenario_from_yaml(scenario_to_yaml(s)), s)


def test_plant_step_default_file_matches_dataclass_and_precise_is_2ms():
    # The 10 ms default (same survey metrics as 2 ms, docs/station.md) must be the same in the
    # dataclass and the bundled file, and a whole number of plant steps per 10 ms bus tick and
    # IMU sample (so that no event falls between plant steps); precise.yaml keeps 2 ms.
    s = Scenario()
    assert s.plant.time_step == pytest.approx(0.01)
    assert load_scenario(default_scenario_path()).plant.time_step == pytest.approx(0.01)
    for period in (s.hardware.control_period_s, 1.0 / s.gyroscope.rate_hz,
                   1.0 / s.accelerometer.rate_hz, 1.0 / s.barometer.rate_hz):
        assert period / s.plant.time_step == pytest.approx(round(period / s.plant.time_step))
    precise = load_scenario(default_scenario_path().parent / "precise.yaml")
    assert precise.plant.time_step == pytest.approx(0.002)
