"""The plant model on its own: parameters, determinism, and each physical behaviour issue 3 names."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest

from sea_sim.plant import Measurement, PlantError, PlantParams, SeaPlant, Truth

QUIET = {"force_noise_enabled": False, "motor_vibration_enabled": False, "current_noise_enabled": False}


def run_current(plant: SeaPlant, current_a: float, duration_s: float, dt_s: float = 0.0025) -> list[Truth]:
    out = []
    for _ in range(round(duration_s / dt_s)):
        plant.step(current_a, dt_s)
        out.append(plant.truth())
    return out


# ---- parameters ------------------------------------------------------------------------


def test_from_dict_rejects_unknown_key_naming_it() -> None:
    with pytest.raises(ValueError, match=r"plant\.no_such_thing"):
        PlantParams.from_dict({"plant.no_such_thing": 1.0})


def test_from_dict_accepts_prefixed_and_plain_names() -> None:
    p = PlantParams.from_dict({"plant.pendulum_mass_kg": 10, "stiction_enabled": False})
    assert p.pendulum_mass_kg == 10.0 and isinstance(p.pendulum_mass_kg, float)
    assert p.stiction_enabled is False


@pytest.mark.parametrize(
    ("name", "value"),
    [("pendulum_mass_kg", -1.0), ("beam_stiffness_n_per_m", math.nan), ("screw_lead_m", math.inf),
     ("integration_step_s", 0.1), ("stiction_enabled", 1.0), ("supply_current_limit_a", "1.5")],
)
def test_invalid_values_raise_naming_the_parameter(name: str, value: object) -> None:
    with pytest.raises(PlantError, match=name):
        PlantParams.from_dict({name: value})


def test_stiction_below_coulomb_is_rejected() -> None:
    with pytest.raises(PlantError, match="friction_stiction_n"):
        PlantParams(friction_coulomb_n=50.0, friction_stiction_n=40.0)


def test_every_field_has_a_unit_or_is_a_switch_and_a_description() -> None:
    for spec in PlantParams.field_specs():
        assert spec["doc"], spec["name"]
        if isinstance(spec["default"], bool):
            assert spec["name"].endswith("_enabled")
        else:
            assert spec["unit"], spec["name"]
            assert spec["low"] <= spec["default"] <= spec["high"], spec["name"]


# ---- determinism and batching ---------------------------------------------------------------


def _trajectory(seed: int, batch: int, steps: int = 400) -> tuple[np.ndarray, np.ndarray]:
    plant = SeaPlant(PlantParams(encoder_slip_rate_hz=5.0), batch_size=batch, seed=seed)
    rng = np.random.default_rng(123)
    states, meas = [], []
    for _ in range(steps):
        plant.step(rng.uniform(-0.75, 0.75, batch), 0.0025)
        states.append(plant.state_array())
        m = plant.measure()
        meas.append(np.stack([m.q_joint_rad, m.q_motor_rad, m.force_n, m.current_a]))
    return np.array(states), np.array(meas)


def test_same_seed_same_commands_give_identical_arrays_bit_for_bit() -> None:
    s1, m1 = _trajectory(7, 3)
    s2, m2 = _trajectory(7, 3)
    assert np.array_equal(s1, s2) and np.array_equal(m1, m2)


def test_another_seed_gives_other_noise() -> None:
    _, m1 = _trajectory(7, 1)
    _, m2 = _trajectory(8, 1)
    assert not np.array_equal(m1[:, 2], m2[:, 2])


def test_element_b_does_not_depend_on_batch_size() -> None:
    p = PlantParams()
    small, big = SeaPlant(p, 1, seed=3), SeaPlant(p, 4, seed=3)
    for k in range(300):
        u = 0.5 * math.sin(0.05 * k)
        small.step(u, 0.0025)
        big.step(np.array([u, -u, 0.1, 0.0]), 0.0025)
    assert np.array_equal(small.state_array()[0], big.state_array()[0])
    assert small.measure().force_n[0] == big.measure().force_n[0]


def test_measure_and_truth_return_copies_of_shape_b() -> None:
    plant = SeaPlant(PlantParams(), batch_size=3)
    m, t = plant.measure(), plant.truth()
    assert isinstance(m, Measurement) and isinstance(t, Truth)
    for f in fields(m):
        assert getattr(m, f.name).shape == (3,)
    for f in fields(t):
        assert getattr(t, f.name).shape == (3,)
    m.force_n[:] = 1e9
    assert plant.measure().force_n[0] != 1e9


def test_masked_reset_leaves_other_elements_alone() -> None:
    plant = SeaPlant(PlantParams(), batch_size=2)
    run_current(plant, 0.3, 0.3)
    before = plant.state_array()
    plant.reset(np.array([True, False]), q0_rad=0.1)
    after = plant.state_array()
    assert np.array_equal(before[1], after[1])
    assert plant.truth().q_true_rad[0] == pytest.approx(0.1)
    assert plant.truth().q_dot_true_rad_s[0] == 0.0


@pytest.mark.parametrize("bad", [0.00251, -0.0025, math.nan])
def test_step_rejects_durations_that_are_not_whole_steps(bad: float) -> None:
    with pytest.raises(PlantError, match="duration_s"):
        SeaPlant(PlantParams()).step(0.0, bad)


def test_step_rejects_a_non_finite_setpoint() -> None:
    plant = SeaPlant(PlantParams(), batch_size=2)
    with pytest.raises(PlantError, match="finite"):
        plant.step(np.array([0.1, math.nan]), 0.0025)
    with pytest.raises(PlantError, match="finite"):
        plant.step(math.inf, 0.0025)


def test_time_advances_by_the_held_duration() -> None:
    plant = SeaPlant(PlantParams())
    for _ in range(400):
        plant.step(0.0, 0.0025)
    assert plant.time_s == pytest.approx(1.0, abs=1e-9)


# ---- physics ------------------------------------------------------------------------------


def test_rest_at_zero_current() -> None:
    plant = SeaPlant(PlantParams(**QUIET))
    truth = run_current(plant, 0.0, 5.0)[-1]
    assert abs(truth.q_true_rad[0]) < 1e-9
    assert abs(truth.force_true_n[0]) < 1e-6
    assert abs(truth.motor_current_a[0]) < 1e-9


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_current_step_gives_force_of_the_expected_sign_and_order(sign: float) -> None:
    plant = SeaPlant(PlantParams(**QUIET))
    trace = run_current(plant, sign * 0.3, 0.3)
    force = np.array([t.force_true_n[0] for t in trace])
    q = np.array([t.q_true_rad[0] for t in trace])
    # Positive current pushes the pendulum to +q with a positive force (architecture.md).
    assert np.sign(np.mean(force)) == sign
    assert 10.0 < np.max(np.abs(force)) < 500.0
    assert np.sign(q[-1]) == sign


@pytest.mark.parametrize("current_a", [0.75, -0.75])
def test_blocked_output_holds_a_few_hundred_newtons_at_0_75_a(current_a: float) -> None:
    # An arm far too heavy to move stands in for a blocked output: the actuator's force capability.
    blocked = PlantParams(pendulum_mass_kg=200.0, pendulum_length_m=2.0, **QUIET)
    plant = SeaPlant(blocked)
    force = run_current(plant, current_a, 3.0)[-1].force_true_n[0]
    assert 250.0 < abs(force) < 600.0
    assert np.sign(force) == np.sign(current_a)


def test_0_75_a_cannot_be_held_inside_the_estop_limit_on_the_stand() -> None:
    # Why the learning boundary exists: the saturated agent current swings the arm past 0.35 rad.
    plant = SeaPlant(PlantParams(**QUIET))
    q = [t.q_true_rad[0] for t in run_current(plant, 0.75, 2.0)]
    assert max(q) > 0.35


def test_supply_limits_the_current_to_1_5_a() -> None:
    plant = SeaPlant(PlantParams(**QUIET, back_emf_limit_enabled=False))
    truth = run_current(plant, 5.0, 0.02)[-1]
    assert truth.current_setpoint_a[0] == pytest.approx(1.5)
    assert truth.motor_current_a[0] == pytest.approx(1.5, abs=1e-3)


def test_disabled_motor_carries_no_current() -> None:
    plant = SeaPlant(PlantParams(**QUIET))
    run_current(plant, 0.5, 0.05)
    for _ in range(8):
        plant.step(0.5, 0.0025, motor_enabled=False)
    assert abs(plant.truth().motor_current_a[0]) < 1e-6
    assert plant.truth().current_setpoint_a[0] == 0.0


def _ramp_motion(**switches: bool) -> tuple[int, float]:
    """Slow current ramp 0 -> 0.2 A over 40 s: (number of starts of the nut, fraction of time moving)."""
    plant = SeaPlant(PlantParams(**QUIET, **switches))
    n = 16000
    x = []
    for k in range(n):
        plant.step(0.2 * k / n, 0.0025)
        x.append(plant.truth().nut_pos_m[0])
    moving = np.abs(np.diff(x)) / 0.0025 > 1e-5
    return int(np.sum(moving[1:] & ~moving[:-1])), float(np.mean(moving))


def test_slow_current_ramp_shows_stiction_start_stop() -> None:
    starts, moving = _ramp_motion()
    assert starts >= 3  # several breakaways ...
    assert moving < 0.3  # ... between long stuck phases
    _, moving_without = _ramp_motion(stiction_enabled=False)
    assert moving_without > 0.5  # without stiction the nut creeps along instead


def _reversal_force(**switches: bool) -> np.ndarray:
    """True force every 0.5 ms under a +-0.3 A square wave at 1 Hz (four direction reversals)."""
    plant = SeaPlant(PlantParams(**QUIET, **switches))
    force = []
    for k in range(8000):
        plant.step(0.3 if (k * 0.0005) % 1.0 < 0.5 else -0.3, 0.0005)
        force.append(plant.truth().force_true_n[0])
    return np.array(force)


def test_direction_reversal_shows_the_backlash_spike() -> None:
    with_play = _reversal_force()
    without = _reversal_force(joint_backlash_enabled=False, nut_backlash_enabled=False)
    # Crossing the play the chain goes slack (no force at all), then closes with an impact: the force
    # rate spikes far above what the same reversal gives without play.
    assert np.mean(with_play == 0.0) > 0.05
    assert np.mean(without == 0.0) < 0.01
    assert np.max(np.abs(np.diff(with_play))) > 3.0 * np.max(np.abs(np.diff(without)))


def test_encoder_slip_shifts_the_measured_angle_only() -> None:
    base = {"encoder_quantization_enabled": False, **QUIET}
    slipping = SeaPlant(PlantParams(**base, encoder_slip_rate_hz=20.0))
    steady = SeaPlant(PlantParams(**base, encoder_slip_enabled=False))
    offsets = []
    for k in range(800):
        u = 0.2 * math.sin(2 * math.pi * 0.5 * k * 0.0025)
        slipping.step(u, 0.0025)
        steady.step(u, 0.0025)
        t_s, t_0 = slipping.truth(), steady.truth()
        # The true motion is the same with or without slips ...
        assert t_s.q_true_rad[0] == t_0.q_true_rad[0]
        # ... the reading is the true angle plus the accumulated offset.
        assert slipping.measure().q_joint_rad[0] == pytest.approx(t_s.q_true_rad[0] + t_s.encoder_offset_rad[0])
        offsets.append(t_s.encoder_offset_rad[0])
    assert len(set(offsets)) > 3  # it did slip, in jumps
    assert max(abs(o) for o in offsets) <= 0.1
    assert t_s.encoder_slips[0] >= 3


def test_encoder_offset_never_exceeds_its_maximum() -> None:
    plant = SeaPlant(PlantParams(encoder_slip_rate_hz=100.0, encoder_slip_max_step_rad=0.05))
    for _ in range(2000):
        plant.step(0.0, 0.0025)
        assert abs(plant.truth().encoder_offset_rad[0]) <= 0.1 + 1e-12


def test_encoder_quantization_steps() -> None:
    plant = SeaPlant(PlantParams(**QUIET, encoder_slip_enabled=False))
    run_current(plant, 0.2, 0.3)
    quantum = 2 * math.pi / 16384
    q = plant.measure().q_joint_rad[0]
    assert q / quantum == pytest.approx(round(q / quantum), abs=1e-6)
    assert abs(q - plant.truth().q_true_rad[0]) <= quantum / 2 + 1e-12


def test_recalibration_clears_the_encoder_offset() -> None:
    plant = SeaPlant(PlantParams(encoder_slip_rate_hz=50.0))
    run_current(plant, 0.0, 0.5)
    assert plant.truth().encoder_offset_rad[0] != 0.0
    plant.recalibrate_encoder()
    assert plant.truth().encoder_offset_rad[0] == 0.0


def test_force_noise_has_the_configured_spread_at_rest() -> None:
    plant = SeaPlant(PlantParams(motor_vibration_enabled=False))
    samples = []
    for _ in range(4000):
        plant.step(0.0, 0.0025)
        samples.append(plant.measure().force_n[0])
    assert np.std(samples) == pytest.approx(1.5, rel=0.1)
    assert abs(np.mean(samples)) < 0.2


def test_gear_slip_happens_only_under_overload() -> None:
    plant = SeaPlant(PlantParams(**QUIET))
    run_current(plant, 0.3, 1.0)
    assert plant.truth().gear_slips[0] == 0
    # A very low tooth-jump load makes the belt skip under ordinary driving.
    weak = SeaPlant(PlantParams(**QUIET, gear_slip_force_n=20.0, gear_slip_rate_hz=200.0))
    run_current(weak, 0.3, 1.0)
    assert weak.truth().gear_slips[0] > 0


# ---- per-element parameters ----------------------------------------------------------------

OTHER = PlantParams(pendulum_mass_kg=15.0, lever_arm_m=0.2, chain_stiffness_n_per_m=1.5e7, friction_coulomb_n=30.0,
                    force_noise_std_n=3.0, encoder_slip_rate_hz=20.0, current_time_constant_s=1e-3)


def _drive(plant: SeaPlant, gains: tuple[float, ...] = (1.0, 0.8), steps: int = 300) -> np.ndarray:
    """States and sensor samples (steps, B, n) under a sine command of amplitude 0.4 A x gains[b]."""
    out = []
    for k in range(steps):
        plant.step(0.4 * math.sin(0.03 * k) * np.array(gains), 0.0025)
        m = plant.measure()
        out.append(np.column_stack([plant.state_array(), m.q_joint_rad, m.q_motor_rad, m.force_n, m.current_a]))
    return np.array(out)


def test_element_params_change_only_their_element_and_match_a_plant_built_with_them() -> None:
    plain = SeaPlant(PlantParams(), 2, seed=3)
    mixed = SeaPlant(PlantParams(), 2, seed=3)
    mixed.set_element_params(1, OTHER)
    for plant in (plain, mixed):
        plant.seed_element(1, 3, spawn=1)  # a reset on a fresh stream: state depends only on params and seed
        plant.reset(np.array([False, True]), q0_rad=0.1)
    alone = SeaPlant(OTHER, 1, seed=3)
    alone.seed_element(0, 3, spawn=1)
    alone.reset(q0_rad=0.1)
    a, b, c = _drive(plain), _drive(mixed), _drive(alone, (0.8,))
    assert np.array_equal(a[:, 0], b[:, 0])
    assert np.array_equal(b[:, 1], c[:, 0])
    assert not np.allclose(a[:, 1], b[:, 1])  # the other parameters did act
    assert mixed.element_params(1) is OTHER and mixed.element_params(0) == PlantParams()
    assert mixed.params == PlantParams()
    assert mixed.truth().motor_pos_rad[1] == alone.truth().motor_pos_rad[0]


def test_element_params_take_a_mask_and_keep_the_state() -> None:
    plant = SeaPlant(PlantParams(), 3)
    run_current(plant, 0.3, 0.1)
    before = plant.state_array()
    plant.set_element_params(np.array([True, False, True]), OTHER)
    assert np.array_equal(plant.state_array(), before)
    assert [plant.element_params(b) is OTHER for b in range(3)] == [True, False, True]


def test_element_params_must_share_the_integration_step() -> None:
    plant = SeaPlant(PlantParams(), 2)
    with pytest.raises(PlantError, match="integration_step_s"):
        plant.set_element_params(0, PlantParams(integration_step_s=2.5e-5))


@pytest.mark.parametrize("elements", [2, -1, np.array([True, False, True]), 0.5, np.array([[0]])])
def test_element_params_reject_elements_that_do_not_exist(elements: object) -> None:
    plant = SeaPlant(PlantParams(), 2)
    with pytest.raises(PlantError, match="element"):
        plant.set_element_params(elements, OTHER)  # type: ignore[arg-type]
    with pytest.raises(PlantError, match="PlantParams"):
        plant.set_element_params(0, {"pendulum_mass_kg": 1.0})  # type: ignore[arg-type]
    with pytest.raises(PlantError, match="element"):
        plant.element_params(elements)  # type: ignore[arg-type]


# ---- per-element command latency ---------------------------------------------------------------


def _commands(steps: int, batch: int) -> np.ndarray:
    return np.random.default_rng(9).uniform(-0.8, 0.8, (steps, batch))


def _record(plant: SeaPlant, out: list[np.ndarray], rngs: list[np.ndarray]) -> None:
    m = plant.measure()
    out.append(np.column_stack([plant.state_array(), m.q_joint_rad, m.q_motor_rad, m.force_n, m.current_a]))
    rngs.append(plant.rng_state())


def _two_steps(plant: SeaPlant, cmds: np.ndarray, d: int, enabled: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(states and samples, random streams) per 10 ms period, the previous command held d internal steps."""
    dt, out, rngs, prev = plant.integration_step_s, [], [], np.zeros(plant.batch_size)
    for k, u in enumerate(cmds):
        plant.step(prev, d * dt, enabled[k])
        plant.step(u, 0.01 - d * dt, enabled[k])
        prev = u
        _record(plant, out, rngs)
    return np.array(out), np.array(rngs)


def _delayed(plant: SeaPlant, cmds: np.ndarray, delay: np.ndarray,
             enabled: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    out, rngs, prev = [], [], np.zeros(plant.batch_size)
    for k, u in enumerate(cmds):
        plant.step_delayed(prev, u, delay, 0.01, enabled[k])
        prev = u
        _record(plant, out, rngs)
    return np.array(out), np.array(rngs)


@pytest.mark.parametrize("d", [0, 1, 37, 199, 200])
def test_step_delayed_equals_two_steps_bit_for_bit(d: int) -> None:
    params = PlantParams(encoder_slip_rate_hz=20.0)
    cmds = _commands(200, 3)
    enabled = np.random.default_rng(1).uniform(size=(200, 3)) > 0.05
    (a, rng_a), (b, rng_b) = (_two_steps(SeaPlant(params, 3, seed=4), cmds, d, enabled),
                              _delayed(SeaPlant(params, 3, seed=4), cmds, np.full(3, d), enabled))
    assert np.array_equal(a, b) and np.array_equal(rng_a, rng_b)


def test_step_delayed_gives_each_element_its_own_delay() -> None:
    delays = np.array([0, 20, 200])
    cmds = _commands(150, 3)
    enabled = np.ones((150, 3), bool)
    mixed, mixed_rng = _delayed(SeaPlant(PlantParams(), 3, seed=2), cmds, delays, enabled)
    for b, d in enumerate(delays):
        alone, alone_rng = _two_steps(SeaPlant(PlantParams(), 3, seed=2), cmds, int(d), enabled)
        assert np.array_equal(mixed[:, b], alone[:, b]), f"element {b}, delay {d}"
        assert np.array_equal(mixed_rng[:, b], alone_rng[:, b]), f"element {b}, delay {d}"
    uniform, _ = _delayed(SeaPlant(PlantParams(), 3, seed=2), cmds, np.zeros(3, int), enabled)
    assert not np.array_equal(mixed[:, 1], uniform[:, 1])  # the delay did act


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [({"prev_cmd_a": np.array([0.1, math.nan])}, "prev_cmd_a"), ({"cmd_a": math.inf}, "cmd_a"),
     ({"cmd_a": np.zeros(3)}, "cmd_a"), ({"cmd_a": "fast"}, "cmd_a"),
     ({"delay_steps": np.array([0, 201])}, "delay_steps"), ({"delay_steps": -1}, "delay_steps"),
     ({"delay_steps": np.array([1.0, 2.0])}, "delay_steps"), ({"delay_steps": np.zeros((2, 1), int)}, "delay_steps"),
     ({"duration_s": 0.01001}, "duration_s"), ({"motor_enabled": np.array([1.0, 0.0])}, "motor_enabled")],
)
def test_step_delayed_rejects_bad_arguments_naming_them(kwargs: dict[str, object], name: str) -> None:
    plant = SeaPlant(PlantParams(), 2)
    before = plant.state_array()
    args: dict[str, object] = {"prev_cmd_a": 0.0, "cmd_a": np.array([0.1, 0.2]), "delay_steps": np.array([3, 4]),
                               "duration_s": 0.01, **kwargs}
    with pytest.raises(PlantError, match=name):
        plant.step_delayed(**args)  # type: ignore[arg-type]
    assert np.array_equal(plant.state_array(), before)
    assert plant.time_s == 0.0
