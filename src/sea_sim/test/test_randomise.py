"""Domain randomisation: range checks, draws inside their ranges, determinism, and a randomised batch that runs."""

from __future__ import annotations

import math
import re
from dataclasses import fields
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sea_sim.plant import PlantParams, SeaPlant, load_plant_params
from sea_sim.randomise import MAX_COMMAND_LATENCY_S, STAND_RANGES, Draw, ParamRanges, RandomiseError

SPECS = {s["name"]: s for s in PlantParams.field_specs()}
BASE = PlantParams()
DT_S = BASE.integration_step_s


# ---- validation ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("mapping", "key"),
    [
        ({"no_such_field_kg": [1.0, 2.0]}, "no_such_field_kg"),
        ({"stiction_enabled": [0.0, 1.0]}, "stiction_enabled"),
        ({"integration_step_s": [5e-5, 5e-5]}, "integration_step_s"),
        ({"pendulum_mass_kg": [30.0, 20.0]}, "pendulum_mass_kg"),
        ({"pendulum_mass_kg": [10.0, math.nan]}, "pendulum_mass_kg"),
        ({"lever_arm_m": [-math.inf, 0.2]}, "lever_arm_m"),
        ({"pendulum_mass_kg": [10.0, 300.0]}, "pendulum_mass_kg"),  # valid range ends at 200 kg
        ({"pendulum_mass_kg": {"scale": [0.5, 10.0]}}, "pendulum_mass_kg"),  # 22.6 x 10 > 200 kg
        ({"pendulum_mass_kg": {"scale": [0.0, 1.0]}}, "pendulum_mass_kg"),  # log-uniform needs > 0
        ({"pendulum_mass_kg": {"factor": [0.5, 1.0]}}, "pendulum_mass_kg"),
        ({"pendulum_mass_kg": [10.0]}, "pendulum_mass_kg"),
        ({"pendulum_mass_kg": "10-20"}, "pendulum_mass_kg"),
        ({"pendulum_mass_kg": [True, 20.0]}, "pendulum_mass_kg"),
        ({"command_latency_s": [0.0, 0.01]}, "command_latency_s"),  # one whole control period
        ({"command_latency_s": [-0.001, 0.001]}, "command_latency_s"),
        ({"command_latency_s": [1e-5, 2e-5]}, "command_latency_s"),  # no multiple of 50 us inside
        ({"command_latency_s": {"scale": [0.5, 2.0]}}, "command_latency_s"),
        ({"encoder_offset_rad": [-2.0, 0.0]}, "encoder_offset_rad"),
        ({"friction_coulomb_n": [10.0, 100.0]}, "friction_stiction_n"),  # could draw above stiction's 80 N
        ({"friction_stiction_n": {"scale": [0.25, 1.0]}}, "friction_stiction_n"),  # 20 N < Coulomb's 40 N
    ],
)
def test_bad_ranges_raise_naming_the_key(mapping: dict[str, Any], key: str) -> None:
    with pytest.raises(RandomiseError, match=re.escape(f"'{key}'")):
        ParamRanges.from_mapping(mapping, BASE)


def test_a_scale_on_a_zero_base_value_is_refused() -> None:
    with pytest.raises(RandomiseError, match="nut_backlash_m"):
        ParamRanges.from_mapping({"nut_backlash_m": {"scale": [0.5, 2.0]}}, PlantParams(nut_backlash_m=0.0))


def test_bad_arguments_are_refused_with_a_message() -> None:
    assert issubclass(RandomiseError, ValueError)
    with pytest.raises(RandomiseError, match="mapping"):
        ParamRanges.from_mapping([("pendulum_mass_kg", [1.0, 2.0])])  # type: ignore[arg-type]
    with pytest.raises(RandomiseError, match="rng"):
        ParamRanges.from_mapping({}).draw(42)  # type: ignore[arg-type]


# ---- draws inside their ranges (generated ranges) -------------------------------------------------

# The friction pair has a cross-field rule (stiction >= Coulomb) and is generated on its own.
_FREE = [n for n, s in SPECS.items()
         if not isinstance(s["default"], bool) and n not in ("integration_step_s", "friction_coulomb_n",
                                                             "friction_stiction_n")]


@st.composite
def _field_range(draw: st.DrawFn, name: str) -> Any:
    low, high, base = SPECS[name]["low"], SPECS[name]["high"], getattr(BASE, name)
    if base > 0.0 and draw(st.booleans()):
        # Factors a hair inside the valid range, so that base x factor stays inside it after rounding.
        f_low, f_high = max(low / base, 1e-3) * (1 + 1e-12), high / base * (1 - 1e-12)
        pair = sorted(draw(st.floats(f_low, f_high)) for _ in range(2))
        return {"scale": pair}
    return sorted(draw(st.floats(low, high)) for _ in range(2))


@st.composite
def _mappings(draw: st.DrawFn) -> dict[str, Any]:
    names = draw(st.lists(st.sampled_from(_FREE), unique=True, max_size=10))
    mapping: dict[str, Any] = {name: draw(_field_range(name)) for name in names}
    if draw(st.booleans()):
        split = draw(st.floats(0.0, 1e4))
        mapping["friction_coulomb_n"] = sorted(draw(st.floats(0.0, split)) for _ in range(2))
        mapping["friction_stiction_n"] = sorted(draw(st.floats(split, 1e4)) for _ in range(2))
    if draw(st.booleans()):
        low = draw(st.floats(0.0, 0.0094))
        mapping["command_latency_s"] = [low, low + draw(st.floats(DT_S, 0.00999 - low))]
    if draw(st.booleans()):
        mapping["encoder_offset_rad"] = sorted(draw(st.floats(-1.0, 1.0)) for _ in range(2))
    return mapping


def _drawn_bounds(mapping: dict[str, Any], name: str) -> tuple[float, float]:
    spec = mapping[name]
    if isinstance(spec, dict):
        return getattr(BASE, name) * spec["scale"][0], getattr(BASE, name) * spec["scale"][1]
    return spec[0], spec[1]


@settings(max_examples=80, deadline=None)
@given(_mappings(), st.integers(0, 2**32))
def test_generated_ranges_draw_valid_params_inside_them(mapping: dict[str, Any], seed: int) -> None:
    ranges = ParamRanges.from_mapping(mapping, BASE)
    assert ParamRanges.from_mapping(ranges.to_mapping(), BASE) == ranges
    rng = np.random.default_rng(seed)
    for _ in range(3):
        d = ranges.draw(rng)
        again = PlantParams(**{f.name: getattr(d.params, f.name) for f in fields(PlantParams)})
        assert again == d.params
        for f in fields(PlantParams):
            value = getattr(d.params, f.name)
            if f.name in mapping:
                low, high = _drawn_bounds(mapping, f.name)
                assert low <= value <= high, f.name
                assert SPECS[f.name]["low"] <= value <= SPECS[f.name]["high"], f.name
            else:
                assert value == getattr(BASE, f.name), f.name
        if "command_latency_s" in mapping:
            low, high = mapping["command_latency_s"]
            assert d.command_latency_s is not None and d.command_latency_steps is not None
            # The grid points the range allows, within 1e-9 of a step (a bound a rounding error past one).
            slack = 1e-9 * DT_S
            assert low - slack <= d.command_latency_s <= high + slack and d.command_latency_s < MAX_COMMAND_LATENCY_S
            assert d.command_latency_s == d.command_latency_steps * DT_S
        else:
            assert d.command_latency_s is None and d.command_latency_steps is None
        if "encoder_offset_rad" in mapping:
            low, high = mapping["encoder_offset_rad"]
            assert d.encoder_offset_rad is not None and low <= d.encoder_offset_rad <= high
        else:
            assert d.encoder_offset_rad is None


# ---- determinism -------------------------------------------------------------------------------


def test_the_same_seed_gives_the_same_draws_whatever_the_key_order() -> None:
    ranges = ParamRanges.from_mapping(STAND_RANGES, BASE)
    reordered = ParamRanges.from_mapping(dict(reversed(list(STAND_RANGES.items()))), BASE)
    first = [ranges.draw(np.random.default_rng(5)) for _ in range(2)]
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    a = [ranges.draw(rng_a) for _ in range(4)]
    b = [reordered.draw(rng_b) for _ in range(4)]
    assert a == b and first[0] == first[1] == a[0]
    assert a[0] != a[1]  # one generator moves on between draws
    assert ranges.draw(np.random.default_rng(6)) != a[0]


def test_latency_is_drawn_on_the_integration_grid_over_its_whole_range() -> None:
    ranges = ParamRanges.from_mapping({"command_latency_s": [0.00101, 0.0012]}, BASE)
    rng = np.random.default_rng(0)
    steps = {ranges.draw(rng).command_latency_steps for _ in range(200)}
    assert steps == {21, 22, 23, 24}  # 1.05, 1.10, 1.15, 1.20 ms: each multiple inside, each drawn


def test_absolute_draws_are_uniform_and_scales_log_uniform_about_the_base() -> None:
    ranges = ParamRanges.from_mapping({"lever_arm_m": [0.1, 0.3], "pendulum_mass_kg": {"scale": [0.5, 2.0]}}, BASE)
    rng = np.random.default_rng(3)
    draws = [ranges.draw(rng).params for _ in range(4000)]
    lever = np.array([p.lever_arm_m for p in draws])
    log_factor = np.log2(np.array([p.pendulum_mass_kg for p in draws]) / BASE.pendulum_mass_kg)
    # Uniform on [a, b]: mean (a + b) / 2, a quarter of the draws in each quarter of the range.
    assert np.mean(lever) == pytest.approx(0.2, abs=0.005)
    assert np.histogram(lever, bins=4, range=(0.1, 0.3))[0] / 4000 == pytest.approx([0.25] * 4, abs=0.03)
    # Log-uniform factor on [1/2, 2]: log2 of it uniform on [-1, 1].
    assert np.mean(log_factor) == pytest.approx(0.0, abs=0.03)
    assert np.histogram(log_factor, bins=4, range=(-1.0, 1.0))[0] / 4000 == pytest.approx([0.25] * 4, abs=0.03)


# ---- the stand ranges --------------------------------------------------------------------------


def test_stand_ranges_cover_the_stand_and_fit_config_sim_yaml() -> None:
    for key in ("pendulum_mass_kg", "lever_arm_m", "belt_stiffness_n_per_m", "chain_stiffness_n_per_m",
                "friction_coulomb_n", "friction_stiction_n", "belt_backlash_rad", "nut_backlash_m",
                "torque_constant_nm_per_a", "current_time_constant_s", "command_latency_s", "force_noise_std_n",
                "encoder_offset_rad"):
        assert key in STAND_RANGES, key
    for base in (BASE, load_plant_params()):
        for key, spec in STAND_RANGES.items():
            # Around the configured value: it lies inside its own range.
            if key in ("command_latency_s", "encoder_offset_rad"):
                continue
            low, high = (spec["scale"][0] * getattr(base, key), spec["scale"][1] * getattr(base, key)) \
                if isinstance(spec, dict) else spec
            assert low <= getattr(base, key) <= high, key
        assert ParamRanges.from_mapping(STAND_RANGES, base).to_mapping() == STAND_RANGES


def test_a_batch_of_20_stand_draws_runs_0_2_a_with_finite_state() -> None:
    ranges = ParamRanges.from_mapping(STAND_RANGES, BASE)
    rng = np.random.default_rng(2024)
    draws: list[Draw] = [ranges.draw(rng) for _ in range(20)]
    plant = SeaPlant(BASE, batch_size=20, seed=1)
    for b, d in enumerate(draws):
        plant.set_element_params(b, d.params)
    plant.reset()
    for b, d in enumerate(draws):
        assert d.encoder_offset_rad is not None
        plant.set_encoder_offset(d.encoder_offset_rad, np.arange(20) == b)
    delay = np.array([d.command_latency_steps for d in draws])
    q_max = np.zeros(20)
    for _ in range(300):
        plant.step_delayed(0.0, 0.2, delay, 0.01)
        assert np.all(np.isfinite(plant.state_array()))
        q_max = np.maximum(q_max, plant.truth().q_true_rad)
    m = plant.measure()
    assert all(np.all(np.isfinite(a)) for a in (m.q_joint_rad, m.q_motor_rad, m.force_n, m.current_a))
    assert np.all(q_max > 0.1)  # 0.2 A pushed every pendulum to +q ...
    assert len(set(np.round(q_max, 9))) == 20  # ... each stand its own way
