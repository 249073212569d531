"""config/sim.yaml, the node's ParamSpecs and PlantParams agree; loading rejects what is wrong."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import pytest
import yaml

from sea_common.params import ParameterError, validate_values
from sea_sim.plant import PlantError, PlantParams, default_config_path, load_plant_params
from sea_sim.sim_node import PARAMS

WORKSPACE = Path(__file__).resolve().parents[3]
SIM_YAML = WORKSPACE / "config" / "sim.yaml"


def _flat() -> dict[str, object]:
    params = yaml.safe_load(SIM_YAML.read_text())["sea_sim"]["ros__parameters"]
    flat = {k: v for k, v in params.items() if k != "plant"}
    flat.update({f"plant.{k}": v for k, v in params["plant"].items()})
    return flat


def test_default_config_path_is_this_checkouts_file() -> None:
    assert default_config_path().resolve() == SIM_YAML.resolve()


def test_yaml_plant_section_equals_plant_params_defaults() -> None:
    assert load_plant_params(SIM_YAML) == PlantParams()
    assert load_plant_params() == PlantParams()
    plant = yaml.safe_load(SIM_YAML.read_text())["sea_sim"]["ros__parameters"]["plant"]
    assert set(plant) == {f.name for f in fields(PlantParams)}


def test_yaml_values_equal_the_node_parameter_defaults() -> None:
    flat = _flat()
    by_name = {s.name: s for s in PARAMS}
    assert set(flat) == set(by_name)
    for name, value in flat.items():
        assert by_name[name].validate(value) == by_name[name].default, name


def test_yaml_values_pass_the_node_validation() -> None:
    validate_values(PARAMS, _flat())


def test_unknown_plant_key_in_a_file_is_named(tmp_path: Path) -> None:
    f = tmp_path / "sim.yaml"
    f.write_text("sea_sim:\n  ros__parameters:\n    plant:\n      pendulum_mas_kg: 22.6\n")
    with pytest.raises(PlantError, match="pendulum_mas_kg"):
        load_plant_params(f)


def test_bad_plant_value_in_a_file_is_named(tmp_path: Path) -> None:
    f = tmp_path / "sim.yaml"
    f.write_text("sea_sim:\n  ros__parameters:\n    plant.beam_stiffness_n_per_m: -5.0\n")
    with pytest.raises(PlantError, match="beam_stiffness_n_per_m"):
        load_plant_params(f)


def test_file_without_the_section_is_an_error(tmp_path: Path) -> None:
    f = tmp_path / "sim.yaml"
    f.write_text("sea_driver:\n  ros__parameters: {}\n")
    with pytest.raises(PlantError, match="sea_sim"):
        load_plant_params(f)


def test_node_rejects_an_unknown_clock_mode() -> None:
    with pytest.raises(ParameterError, match="clock_mode"):
        validate_values(PARAMS, {"clock_mode": "warp"})
