"""config/safety.yaml: the supervisor's parameters, valid, consistent, equal to the declared defaults."""

from pathlib import Path

import yaml

from sea_common.params import validate_values
from sea_common.realtime import DEFAULT_PRIORITY
from sea_safety.supervisor import SafetyConfig
from sea_safety.supervisor_node import NODE_NAME, PARAMS

CONFIG = Path(__file__).resolve().parents[3] / "config" / "safety.yaml"
# Deliberate differences between the stand's file and the code's defaults (see the file's header).
STAND_ONLY = {"realtime_priority": DEFAULT_PRIORITY}


def test_safety_yaml_is_valid_and_matches_the_defaults() -> None:
    values = yaml.safe_load(CONFIG.read_text())[NODE_NAME]["ros__parameters"]
    validated = validate_values(PARAMS, values)
    assert set(values) == {spec.name for spec in PARAMS}, "every parameter is in the file, and only those"
    assert validated == {spec.name: spec.default for spec in PARAMS} | STAND_ONLY
    config = SafetyConfig.from_mapping(validated)
    assert config == SafetyConfig(), "the state machine's defaults are the node's defaults"


def test_paper_numbers() -> None:
    c = SafetyConfig()
    assert (c.agent_limit_a, c.boundary_rad, c.estop_q_rad, c.estop_force_n, c.current_limit_a) == (
        0.75, 0.25, 0.35, 1700.0, 1.5)
    assert c.agent_timeout_s < 0.05, "the supervisor must act before the driver's 50 ms watchdog"
