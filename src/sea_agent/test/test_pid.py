"""The paper's PID baseline: the controller on its own, and on the simulated stand (issue 3's checks)."""

from __future__ import annotations

import itertools
import math

import pytest

from sea_agent.control.pid import PidController, PidError, PidGains
from sea_sim.closed_loop import TrackingResult, run_tracking, sine_force
from sea_sim.llc import LlcConfig

EPISODE_S = 60.0  # the paper's episode


@pytest.mark.parametrize(("name", "value"), [("kp_a_per_n", -0.1), ("dt_s", 0.0), ("output_limit_a", 0.0),
                                             ("error_filter_hz", math.nan), ("ki_a_per_n_s", True)])
def test_bad_gains_are_named(name: str, value: object) -> None:
    with pytest.raises(PidError, match=name):
        PidGains(**{name: value})  # type: ignore[arg-type]


def test_defaults_are_the_papers() -> None:
    g = PidGains()
    assert (g.kp_a_per_n, g.ki_a_per_n_s, g.kd_a_s_per_n, g.error_filter_hz, g.output_limit_a) == (
        0.02, 0.002, 0.0, 1.0, 0.75)


def test_error_filter_is_a_first_order_1_hz_low_pass() -> None:
    pid = PidController(PidGains(ki_a_per_n_s=0.0))
    outputs = [pid.step(10.0, 0.0) for _ in range(16)]  # 10 N error step; tau = 1/(2 pi) s = 16 ticks
    assert pid.filtered_error_n == pytest.approx(10.0 * (1 - math.exp(-2 * math.pi * 0.16)), rel=1e-9)
    assert outputs[-1] == pytest.approx(0.02 * pid.filtered_error_n)
    assert all(b > a for a, b in itertools.pairwise(outputs))


def test_without_filter_the_output_is_proportional_at_once() -> None:
    pid = PidController(PidGains(ki_a_per_n_s=0.0, error_filter_hz=0.0))
    assert pid.step(10.0, 4.0) == pytest.approx(0.12)


def test_integral_accumulates_the_filtered_error() -> None:
    pid = PidController(PidGains(kp_a_per_n=0.0, error_filter_hz=0.0))
    for _ in range(100):
        out = pid.step(5.0, 0.0)
    assert out == pytest.approx(0.002 * 5.0 * 1.0)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_output_saturates_at_0_75_a(sign: float) -> None:
    pid = PidController()
    for _ in range(200):
        out = pid.step(sign * 1000.0, 0.0)
    assert out == sign * 0.75 and pid.saturated


def test_anti_windup_keeps_the_integral_from_running_away() -> None:
    pid = PidController()
    for _ in range(3000):  # 30 s against a stuck actuator
        pid.step(200.0, 0.0)
    # Without anti-windup the integral would be 6000 N s (12 A of integral action).
    assert 0.0 < pid.integral_n_s * pid.gains.ki_a_per_n_s <= 0.75 + 1e-9
    # When the error reverses, the output leaves saturation within a few filter time constants.
    steps = 0
    while pid.step(-20.0, 0.0) > 0.0:
        steps += 1
        assert steps < 200


def test_non_finite_input_gives_zero_and_keeps_the_state() -> None:
    pid = PidController()
    for _ in range(10):
        pid.step(10.0, 0.0)
    state = (pid.filtered_error_n, pid.integral_n_s)
    assert pid.step(math.nan, 0.0) == 0.0
    assert pid.step(10.0, math.inf) == 0.0
    assert (pid.filtered_error_n, pid.integral_n_s) == state


def test_reset_forgets_everything() -> None:
    pid = PidController()
    for _ in range(50):
        pid.step(30.0, 0.0)
    pid.reset()
    assert (pid.filtered_error_n, pid.integral_n_s, pid.output_a) == (0.0, 0.0, 0.0)


# ---- on the simulated stand -------------------------------------------------------------------------


def track(frequency_hz: float, kp_scale: float = 1.0, seed: int = 0) -> TrackingResult:
    pid = PidController(PidGains(kp_a_per_n=0.02 * kp_scale))
    return run_tracking(pid.step, sine_force(50.0, frequency_hz), EPISODE_S, config=LlcConfig(seed=seed))


@pytest.fixture(scope="module")
def baseline() -> dict[float, TrackingResult]:
    return {f: track(f) for f in (0.05, 0.15, 0.35)}


def test_paper_pid_is_stable_from_0_05_to_0_35_hz(baseline: dict[float, TrackingResult]) -> None:
    for f, r in baseline.items():
        assert not r.estop, f
        assert r.max_abs_force_true_n < 300.0, f  # 50 N target: no violent excursion
        assert max(abs(r.q_true_rad)) < 0.25, f  # stays inside the learning boundary
        assert r.mae_n() < 30.0, f


def test_paper_pid_error_grows_with_frequency(baseline: dict[float, TrackingResult]) -> None:
    mae = [baseline[f].mae_n() for f in (0.05, 0.15, 0.35)]
    assert mae[0] < mae[1] < mae[2], mae


@pytest.mark.parametrize("frequency_hz", [0.05, 0.15, 0.35])
def test_ten_times_the_gain_turns_violent(frequency_hz: float) -> None:
    r = track(frequency_hz, kp_scale=10.0)
    assert r.estop or r.max_abs_force_true_n > 1500.0, (r.estop, r.max_abs_force_true_n)
    assert r.mae_n() > 200.0


def test_the_baseline_holds_for_another_seed() -> None:
    mae = [track(f, seed=5).mae_n() for f in (0.05, 0.15, 0.35)]
    assert mae[0] < mae[1] < mae[2] < 30.0, mae
