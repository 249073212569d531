"""ParamSpec validation: a bad value is rejected with a message naming the parameter."""

import math

import pytest

from sea_common.params import ParameterError, ParamSpec, validate_values

SPECS = [
    ParamSpec("rate_hz", 100.0, "control rate", "Hz", low=1.0, high=1000.0),
    ParamSpec("port", 5000, "UDP port", low=1, high=65535),
    ParamSpec("enabled", True, "switch"),
    ParamSpec("mode", "lockstep", "clock mode", choices=("realtime", "lockstep", "scaled")),
]


@pytest.mark.parametrize(("name", "value", "fragment"), [
    ("rate_hz", 0.5, "below the minimum"),
    ("rate_hz", 1e4, "above the maximum"),
    ("rate_hz", math.nan, "finite"),
    ("rate_hz", "fast", "expected float"),
    ("port", 70000, "above the maximum"),
    ("port", 1.5, "expected int"),
    ("enabled", 1, "true/false"),
    ("mode", "turbo", "not one of"),
    ("nonsense", 1, "unknown"),
])
def test_bad_values_name_the_parameter(name: str, value: object, fragment: str) -> None:
    with pytest.raises(ParameterError) as info:
        validate_values(SPECS, {name: value})
    assert f"'{name}'" in str(info.value)
    assert fragment in str(info.value)


def test_good_values_and_int_to_float() -> None:
    values = validate_values(SPECS, {"rate_hz": 200, "mode": "scaled"})
    assert values == {"rate_hz": 200.0, "port": 5000, "enabled": True, "mode": "scaled"}
    assert isinstance(values["rate_hz"], float)
