"""config/driver.yaml: the driver's parameters, valid, and the same as the declared defaults."""

from pathlib import Path

import yaml

from sea_common.params import validate_values
from sea_common.realtime import DEFAULT_PRIORITY
from sea_driver.driver_node import NODE_NAME, PARAMS

CONFIG = Path(__file__).resolve().parents[3] / "config" / "driver.yaml"
# Deliberate differences between the stand's file and the code's defaults (see the file's header).
STAND_ONLY = {"realtime_priority": DEFAULT_PRIORITY}


def test_driver_yaml_is_valid_and_matches_the_defaults() -> None:
    values = yaml.safe_load(CONFIG.read_text())[NODE_NAME]["ros__parameters"]
    validated = validate_values(PARAMS, values)
    assert set(values) == {spec.name for spec in PARAMS}, "every parameter is in the file, and only those"
    assert validated == {spec.name: spec.default for spec in PARAMS} | STAND_ONLY
