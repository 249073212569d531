"""Forward Euler on timestamped samples (the driver's q_dot/q_ddot and the in-process env's), without ROS."""

import numpy as np
import pytest

from sea_common.derivatives import ForwardEuler


def test_euler_first_samples_are_zero_then_exact_for_constant_velocity() -> None:
    euler = ForwardEuler(max_gap_s=0.1)
    assert euler.update(0.0, 1.0) == (0.0, 0.0)
    q_dot, q_ddot = euler.update(0.01, 1.02)
    assert q_dot == pytest.approx(2.0) and q_ddot == 0.0  # no previous velocity yet
    q_dot, q_ddot = euler.update(0.02, 1.04)
    assert q_dot == pytest.approx(2.0) and q_ddot == pytest.approx(0.0, abs=1e-9)


def test_euler_uses_the_llc_timestamps_not_a_nominal_period() -> None:
    euler = ForwardEuler(max_gap_s=0.1)
    euler.update(0.0, 0.0)
    euler.update(0.01, 0.01)  # 1 rad/s
    q_dot, q_ddot = euler.update(0.03, 0.05)  # a lost tick: 20 ms, 2 rad/s
    assert q_dot == pytest.approx(2.0)
    assert q_ddot == pytest.approx((2.0 - 1.0) / 0.02)


@pytest.mark.parametrize("t_next", [0.2, 0.01, 0.0])  # a long gap; no advance; time going back
def test_euler_restarts_after_a_gap_or_a_clock_that_does_not_advance(t_next: float) -> None:
    euler = ForwardEuler(max_gap_s=0.1)
    euler.update(0.0, 0.0)
    euler.update(0.01, 0.01)
    assert euler.update(t_next, 0.5) == (0.0, 0.0)
    assert euler.restarts == 1
    q_dot, q_ddot = euler.update(t_next + 0.01, 0.51)
    assert q_dot == pytest.approx(1.0) and q_ddot == 0.0


def test_batch_rows_are_independent_and_a_mask_holds_a_row_back() -> None:
    euler = ForwardEuler(max_gap_s=0.1, batch_size=2)
    single = ForwardEuler(max_gap_s=0.1)
    qs = [0.0, 0.02, 0.05, 0.09]
    for k, q in enumerate(qs):
        q_dot, q_ddot = euler.update_batch(k * 0.01, np.array([q, 7.0]))
        assert (q_dot[0], q_ddot[0]) == pytest.approx(single.update(k * 0.01, q))
        assert q_dot[1] == 0.0 and q_ddot[1] == 0.0  # a constant signal
    euler.reset(np.array([False, True]))
    q_dot, _ = euler.update_batch(0.04, np.array([0.14, 9.0]), mask=np.array([False, True]))
    assert q_dot[1] == 0.0, "a reset row starts again from zero"
    q_dot, q_ddot = euler.update_batch(0.05, np.array([0.14, 9.1]))
    assert q_dot[0] == pytest.approx((0.14 - 0.09) / 0.02), "the masked-out sample was not taken in"
    assert q_dot[1] == pytest.approx(10.0) and q_ddot[1] == 0.0
    assert euler.restarts == 0
